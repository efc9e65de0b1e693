"""Helpers of the service tests (a unique module name: the test folders are not packages)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import httpx
import numpy as np
import pytest

from tpvp_service.process import free_port, serve_command, spawn, wait_until_up
from tpvp_service.process import stop as stop_server  # noqa: F401 - the tests' name for it

if TYPE_CHECKING:  # the planning processes import this module for crash/echo: keep it light
    from tpvp_service.storage import Store

PG_ADMIN_DSN = "host=127.0.0.1 port=5432 user=postgres dbname=test"


def pg_available() -> bool:
    try:
        import psycopg
        with psycopg.connect(PG_ADMIN_DSN, connect_timeout=3):
            return True
    except Exception:  # noqa: BLE001 - any failure means: skip the PostgreSQL run
        return False


def pg_admin(sql: str) -> None:
    import psycopg
    with psycopg.connect(PG_ADMIN_DSN, autocommit=True) as conn:
        conn.execute(sql)


@contextlib.contextmanager
def fresh_database(backend: str, directory: Path, prefix: str) -> Iterator[str]:
    """The SQLAlchemy URL of an empty database: a SQLite file in ``directory``, or a new
    PostgreSQL database ``<prefix>_<random>`` (skips the test when PostgreSQL is unreachable),
    dropped on exit."""
    if backend != "postgres":
        yield f"sqlite:///{directory / 'tpvp.sqlite3'}"
        return
    if not pg_available():
        pytest.skip("PostgreSQL on 127.0.0.1:5432 is not reachable")
    dbname = f"{prefix}_{uuid.uuid4().hex[:12]}"
    pg_admin(f'CREATE DATABASE "{dbname}"')
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:5432/{dbname}"
    finally:
        pg_admin(f'DROP DATABASE IF EXISTS "{dbname}" WITH (FORCE)')


ROOT = Path(__file__).resolve().parents[2]


@dataclass
class Server:
    url: str
    backend: str
    store: Store
    key_a: str
    key_b: str
    proc: subprocess.Popen
    data_dir: Path | None = None

    def client(self, key: str | None = "a", **kw) -> httpx.Client:
        headers = {}
        secret = {"a": self.key_a, "b": self.key_b}.get(key, key) if key else None
        if secret:
            headers["Authorization"] = f"Bearer {secret}"
        return httpx.Client(base_url=self.url, headers=headers, timeout=kw.pop("timeout", 120), **kw)


def spawn_server(env_extra: dict[str, str], *, port: int | None = None, args: tuple[str, ...] = (),
                 new_session: bool = True) -> tuple[subprocess.Popen, str]:
    """Start ``python -m tpvp_service serve`` without waiting for it (``new_session``: in a process group
    of its own, which ``stop_server`` ends together with its planning processes)."""
    port = port or free_port()
    env = {"TPVP_COMPUTE_WORKERS": "1", "TPVP_QUEUE_SIZE": "2", "TPVP_REQUEST_TIMEOUT_S": "120", **env_extra}
    proc = spawn(serve_command(port, args=args), env=env, new_session=new_session, cwd=ROOT)
    return proc, f"http://127.0.0.1:{port}"


def start_server(env_extra: dict[str, str], *, port: int | None = None, args: tuple[str, ...] = (),
                 new_session: bool = True) -> tuple[subprocess.Popen, str]:
    proc, url = spawn_server(env_extra, port=port, args=args, new_session=new_session)
    wait_live(proc, url)
    return proc, url


def wait_live(proc: subprocess.Popen, url: str) -> None:
    """Until the server answers ``/healthz`` (its planning processes may still be starting)."""
    wait_until_up(proc, url, path="/healthz", timeout_s=60, interval_s=0.1)


@contextlib.contextmanager
def running_server(backend: str, data_dir: Path, *, env: dict[str, str] | None = None) -> Iterator[Server]:
    """``tpvp serve`` on a fresh ``backend`` database (``sqlite`` or ``postgres``) with keys of the
    tenants ``greenhouse-a`` and ``greenhouse-b``; stopped and dropped on exit."""
    with fresh_database(backend, data_dir, "tpvp_test") as url:
        from tpvp_service.storage import Store

        store = Store(url)
        store.migrate()
        _, key_a = store.create_key("greenhouse-a", "tests")
        _, key_b = store.create_key("greenhouse-b", "tests")
        proc, base = start_server({"TPVP_DATA_DIR": str(data_dir), "TPVP_DATABASE_URL": url, **(env or {})})
        try:
            yield Server(base, backend, store, key_a, key_b, proc, data_dir)
        finally:
            stop_server(proc)
            store.close()


def ready(server: Server, timeout: float = 120) -> None:
    """Wait until the server's planning processes are up (``server``: anything with a ``url``)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if httpx.get(server.url + "/readyz", timeout=5).status_code == 200:
            return
        time.sleep(0.25)
    raise AssertionError("/readyz never became ready")


def cloud(n: int = 500, seed: int = 0, scale: float = 0.1) -> np.ndarray:
    """A seeded random cloud in a ``scale``-metre cube."""
    return np.random.default_rng(seed).random((n, 3)) * scale


def crash() -> None:
    """A task that kills its worker process (for the pool's recovery test)."""
    import os
    os._exit(3)


def echo(value):
    return value



def s3_server(directory: Path):
    """A SeaweedFS S3 server on loopback for the tests (:func:`tpvp_service.storage.seaweed.local_s3`)."""
    from tpvp_service.storage.seaweed import local_s3

    return local_s3(directory)


def sleeper(seconds: float) -> int:
    """A task that computes for ``seconds`` without ever yielding (for the time-limit tests)."""
    import os
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        pass
    return os.getpid()


def pid() -> int:
    import os
    return os.getpid()
