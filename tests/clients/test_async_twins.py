"""The asyncio classes are written from their blocking twins: the checked-in modules are what
``scripts/gen_async_client.py`` writes, and each twin has the same API as coroutines."""

from __future__ import annotations

import importlib.util
import inspect
import sys
import typing
from pathlib import Path

import pytest

import tpvp_client as tc
from tpvp_client._async_transport import AsyncTransport
from tpvp_client._transport import SyncTransport

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "gen_async_client.py"


def _generator():
    spec = importlib.util.spec_from_file_location("gen_async_client", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


GEN = _generator()


@pytest.mark.parametrize("twin", GEN.TWINS, ids=lambda t: t.target)
def test_generated_module_is_current(twin):
    path = GEN.PACKAGE / twin.target
    assert path.read_text() == GEN.render(twin), f"{path.name} is stale: run python scripts/{SCRIPT.name}"


def test_check_mode_names_nothing_when_current():
    assert GEN.stale() == []
    assert GEN.main(["--check"]) == 0


def _methods(cls) -> dict[str, object]:
    """The functions ``cls`` itself defines (not those it inherits), dunders but ``__init__`` left out."""
    return {name: fn for name, fn in vars(cls).items()
            if inspect.isfunction(fn) and (name == "__init__" or not name.startswith("__"))}


@pytest.mark.parametrize("blocking, asyncio_", [(tc.Client, tc.AsyncClient), (SyncTransport, AsyncTransport)],
                         ids=["client", "transport"])
def test_twins_have_the_same_methods_as_coroutines(blocking, asyncio_):
    ours, theirs = _methods(blocking), _methods(asyncio_)
    assert set(ours) == set(theirs)
    for name, fn in ours.items():
        twin = theirs[name]
        assert inspect.iscoroutinefunction(twin) == (name != "__init__"), name
        if name != "__init__":
            assert inspect.signature(twin) == inspect.signature(fn), name
        typing.get_type_hints(twin)  # every name of its annotations is imported
    assert asyncio_.__bases__ == blocking.__bases__


def test_async_client_refers_to_the_blocking_docstrings_and_enters_with_async_with():
    for name, fn in _methods(tc.Client).items():
        twin = getattr(tc.AsyncClient, name)
        assert twin.__doc__ == (f"As :meth:`Client.{name}`." if fn.__doc__ else None), name
    assert all(fn.__doc__ for name, fn in _methods(tc.Client).items() if not name.startswith("_")), \
        "every public method of Client has a docstring"
    assert inspect.iscoroutinefunction(tc.AsyncClient.__aenter__)
    assert inspect.iscoroutinefunction(tc.AsyncClient.__aexit__)
    assert not hasattr(tc.AsyncClient, "__enter__")


def test_only_the_http_client_type_differs_in_init():
    def plain(cls):
        sig = inspect.signature(cls.__init__)
        return [(p.name, p.kind, p.default) for p in sig.parameters.values()], sig.parameters["http_client"].annotation

    (ours, http), (theirs, async_http) = plain(tc.Client), plain(tc.AsyncClient)
    assert ours == theirs
    assert (http, async_http) == ("httpx.Client | None", "httpx.AsyncClient | None")


def test_a_changed_blocking_class_makes_the_module_stale(tmp_path, monkeypatch):
    """The currency check can fail: a method added to the blocking source changes the output."""
    package = tmp_path / "tpvp_client"
    package.mkdir()
    for twin in GEN.TWINS:
        (package / twin.source).write_text((GEN.PACKAGE / twin.source).read_text())
        (package / twin.target).write_text((GEN.PACKAGE / twin.target).read_text())
    monkeypatch.setattr(GEN, "PACKAGE", package)
    assert GEN.stale() == []
    source = package / "client.py"
    source.write_text(source.read_text() + '''
    def ping(self, plant_id: str, *, times: int = 1,
             loud: bool = False) -> Health:
        """Ping."""
        return self._call(_ops.health, LocalBackend.health)
''')
    assert GEN.stale() == [package / "_async_client.py"]
    assert GEN.render(GEN.TWINS[0]).endswith('''
    async def ping(self, plant_id: str, *, times: int = 1,
                   loud: bool = False) -> Health:
        """As :meth:`Client.ping`."""
        return await self._call(_ops.health, LocalBackend.health)
''')
