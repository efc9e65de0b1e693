"""The reliability suite: fuzzing of the served contract, a bad-input corpus, tenant isolation,
crash and outage tests. Each test starts the servers it needs (``tpvp serve`` subprocesses);
the helpers are shared with the service tests (``service_testlib``)."""

from __future__ import annotations

import sys
import uuid
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))

from reliability_testlib import ENV  # noqa: E402 - after the path above
from service_testlib import Server, running_server  # noqa: E402


@pytest.fixture(scope="session")
def server(tmp_path_factory) -> Server:
    """A server on SQLite with two tenants' keys (``a``, ``b``) and the limits of :data:`ENV`."""
    with running_server("sqlite", tmp_path_factory.mktemp("reliability-sqlite"), env=ENV) as server:
        yield server


@pytest.fixture(scope="session", params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def each_store(request, tmp_path_factory) -> Server:
    """:func:`server`, and the same on PostgreSQL (for the tests whose answers depend on the store)."""
    if request.param == "sqlite":
        yield request.getfixturevalue("server")
        return
    with running_server("postgres", tmp_path_factory.mktemp("reliability-postgres"), env=ENV) as server:
        yield server


@pytest.fixture
def plant_id() -> str:
    return f"rel-{uuid.uuid4().hex[:10]}"


@pytest.fixture(scope="session", autouse=True)
def no_process_left_behind(tmp_path_factory, live_pids_with):
    """After the suite (every server stopped): no process still runs on one of its data directories.
    Servers that other folders' session fixtures started before this suite began (and stop after
    it) are not this suite's."""
    marker = f"TPVP_DATA_DIR={tmp_path_factory.getbasetemp()}"
    before = set(live_pids_with(marker, settle_s=0))
    yield
    left = sorted(set(live_pids_with(marker)) - before)
    if left:
        pytest.fail(f"processes left behind by the reliability suite: {left}")
