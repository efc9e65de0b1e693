"""A real uvicorn server (``tpvp serve`` in a subprocess) per store: SQLite and PostgreSQL.

The PostgreSQL run creates its own database on the server at 127.0.0.1:5432 (user postgres,
trust auth) and drops it afterwards; it is skipped when that server is not reachable.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from service.storage import Store

PG_ADMIN = os.environ.get("TPVP_TEST_PG", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
ROOT = Path(__file__).resolve().parents[2]


@dataclass
class Server:
    url: str
    backend: str
    store: Store
    key_a: str
    key_b: str
    proc: subprocess.Popen

    def client(self, key: str | None = "a", **kw) -> httpx.Client:
        headers = {}
        secret = {"a": self.key_a, "b": self.key_b}.get(key, key) if key else None
        if secret:
            headers["Authorization"] = f"Bearer {secret}"
        return httpx.Client(base_url=self.url, headers=headers, timeout=kw.pop("timeout", 120), **kw)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pg_available() -> bool:
    try:
        import psycopg
        with psycopg.connect("host=127.0.0.1 port=5432 user=postgres dbname=test", connect_timeout=3):
            return True
    except Exception:  # noqa: BLE001 - any failure means: skip the PostgreSQL run
        return False


def _pg_admin(sql: str) -> None:
    import psycopg
    with psycopg.connect("host=127.0.0.1 port=5432 user=postgres dbname=test", autocommit=True) as conn:
        conn.execute(sql)


def spawn_server(env_extra: dict[str, str], *, port: int | None = None, args: tuple[str, ...] = ()) -> tuple[subprocess.Popen, str]:
    """Start ``python -m service serve`` without waiting for it."""
    port = port or free_port()
    env = {**os.environ, "TPVP_COMPUTE_WORKERS": "1", "TPVP_QUEUE_SIZE": "2", "TPVP_REQUEST_TIMEOUT_S": "120",
           **env_extra}
    proc = subprocess.Popen([sys.executable, "-m", "service", "serve", "--host", "127.0.0.1", "--port", str(port),
                             "--log-level", "warning", *args], env=env, cwd=ROOT)
    return proc, f"http://127.0.0.1:{port}"


def start_server(env_extra: dict[str, str], *, port: int | None = None, args: tuple[str, ...] = ()) -> tuple[subprocess.Popen, str]:
    proc, url = spawn_server(env_extra, port=port, args=args)
    wait_live(proc, url)
    return proc, url


def wait_live(proc: subprocess.Popen, url: str) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"tpvp serve exited with {proc.returncode}")
        try:
            if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError("tpvp serve did not start in 60 s")


def stop_server(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="session", params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def server(request, tmp_path_factory) -> Server:
    backend = request.param
    data_dir = tmp_path_factory.mktemp(f"tpvp-{backend}")
    dbname = None
    if backend == "postgres":
        if not _pg_available():
            pytest.skip("PostgreSQL on 127.0.0.1:5432 is not reachable")
        dbname = f"tpvp_test_{uuid.uuid4().hex[:12]}"
        _pg_admin(f'CREATE DATABASE "{dbname}"')
        url = f"postgresql+psycopg://postgres@127.0.0.1:5432/{dbname}"
    else:
        url = f"sqlite:///{data_dir / 'tpvp.sqlite3'}"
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
        if dbname:
            _pg_admin(f'DROP DATABASE IF EXISTS "{dbname}" WITH (FORCE)')


@pytest.fixture
def plant_id() -> str:
    return f"plant-{uuid.uuid4().hex[:10]}"


