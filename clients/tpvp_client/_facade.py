"""What :class:`~tpvp_client.Client` and :class:`~tpvp_client.AsyncClient` share besides their
operations: which backend a client has (HTTP or in-process) and how it names itself."""

from __future__ import annotations

import importlib.util
from typing import Any, Self

from tpvp_client.local import LocalBackend

__all__ = ["Facade"]


def _local_backend(planner_config: Any, tenant: str) -> LocalBackend:
    if importlib.util.find_spec("tpvp") is None:
        raise ImportError(
            "the in-process backend runs the tpvp library, which is not installed: "
            'pip install "tpvp-client[local]" (or use the HTTP client, Client(base_url))'
        )
    return LocalBackend(planner_config=planner_config, tenant=tenant)


class Facade:
    """The base of both clients: a backend in process (``_local``) or over HTTP (``_transport``)."""

    _local: LocalBackend | None = None
    _transport: Any = None

    @classmethod
    def in_process(cls, *, planner_config: Any = None, tenant: str = "local") -> Self:
        """A client whose backend runs ``tpvp`` in this process (no server, state in memory).

        ``planner_config``: a ``tpvp.cycle.PlannerConfig`` (the library default otherwise).
        Needs the ``local`` extra (the ``tpvp`` library); ``ImportError`` says so without it.
        """
        return cls(_local=_local_backend(planner_config, tenant))

    @property
    def base_url(self) -> str | None:
        return None if self._transport is None else self._transport.base_url

    def __repr__(self) -> str:
        name = type(self).__name__
        return f"{name}(in_process)" if self._local is not None else f"{name}({self.base_url!r})"

    @property
    def is_local(self) -> bool:
        """True for the in-process backend."""
        return self._local is not None
