"""A real uvicorn server (``tpvp serve`` in a subprocess) per store: SQLite and PostgreSQL.

The PostgreSQL run creates its own database on the server at 127.0.0.1:5432 (user postgres,
trust auth) and drops it afterwards; it is skipped when that server is not reachable. The
helpers live in ``service_testlib`` (a unique module name, importable from any test folder).
"""

from __future__ import annotations

import uuid

import pytest

from service.storage import Store

from service.storage.seaweed import LocalS3
from service_testlib import Server, fresh_database, s3_server, start_server, stop_server


@pytest.fixture(scope="session", params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def server(request, tmp_path_factory) -> Server:
    backend = request.param
    data_dir = tmp_path_factory.mktemp(f"tpvp-{backend}")
    with fresh_database(backend, data_dir, "tpvp_test") as url:
        store = Store(url)
        store.migrate()
        _, key_a = store.create_key("greenhouse-a", "tests")
        _, key_b = store.create_key("greenhouse-b", "tests")
        proc, base = start_server({"TPVP_DATA_DIR": str(data_dir), "TPVP_DATABASE_URL": url})
        try:
            yield Server(base, backend, store, key_a, key_b, proc)
        finally:
            stop_server(proc)
            store.close()


@pytest.fixture
def plant_id() -> str:
    return f"plant-{uuid.uuid4().hex[:10]}"




@pytest.fixture(scope="session")
def s3(tmp_path_factory) -> LocalS3:
    """One SeaweedFS S3 server for the session (each test takes its own bucket)."""
    with s3_server(tmp_path_factory.mktemp("seaweedfs")) as server:
        yield server
