"""A real uvicorn server (``tpvp serve`` in a subprocess) per store: SQLite and PostgreSQL.

The PostgreSQL run creates its own database on the server at 127.0.0.1:5432 (user postgres,
trust auth) and drops it afterwards; it is skipped when that server is not reachable. The
helpers live in ``service_testlib`` (a unique module name, importable from any test folder).
"""

from __future__ import annotations

import uuid

import pytest

from tpvp_service.storage.seaweed import LocalS3
from service_testlib import Server, running_server, s3_server


@pytest.fixture(scope="session", params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def server(request, tmp_path_factory) -> Server:
    with running_server(request.param, tmp_path_factory.mktemp(f"tpvp-{request.param}")) as server:
        yield server


@pytest.fixture
def plant_id() -> str:
    return f"plant-{uuid.uuid4().hex[:10]}"




@pytest.fixture(scope="session")
def s3(tmp_path_factory) -> LocalS3:
    """One SeaweedFS S3 server for the session (each test takes its own bucket)."""
    with s3_server(tmp_path_factory.mktemp("seaweedfs")) as server:
        yield server
