"""Helpers of the reliability suite: a private PostgreSQL cluster and a load loop."""

from __future__ import annotations

import contextlib
import io
import os
import pwd
import shutil
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import pytest

from service_testlib import free_port

#: The reliability servers' settings: a short time limit and small limits (the corpus relies on them).
ENV = {"TPVP_REQUEST_TIMEOUT_S": "20", "TPVP_QUEUE_SIZE": "4", "TPVP_MAX_JSON_POINTS": "5000",
       "TPVP_MAX_BODY_BYTES": str(4 * 1024 * 1024), "TPVP_MAX_POINTS": "200000"}

PG_BIN = Path(os.environ.get("TPVP_PG_BIN", "/usr/lib/postgresql/15/bin"))
#: The unprivileged user that runs a private cluster when the tests run as root (PostgreSQL
#: refuses to run as root).
PG_USER = "postgres"


@dataclass
class Cluster:
    """A private PostgreSQL cluster (``initdb``) on a free loopback port."""

    data: Path
    port: int
    user: str | None  # None: the tests' own (non-root) user

    @property
    def url(self) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/postgres"

    def _run(self, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
        command = [str(PG_BIN / args[0]), *args[1:]]
        if self.user is not None:
            command = ["runuser", "-u", self.user, "--", *command]
        return subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=True)

    def start(self) -> None:
        self._run("pg_ctl", "-D", str(self.data), "-w", "-t", "60", "-l", str(self.data / "server.log"),
                  "-o", f"-p {self.port} -k {self.data} -c listen_addresses=127.0.0.1 -c fsync=off", "start")

    def stop(self, mode: str = "fast") -> None:
        self._run("pg_ctl", "-D", str(self.data), "-w", "-t", "60", "-m", mode, "stop")


def _cluster_user() -> str | None:
    if os.geteuid() != 0:
        return None
    try:
        pwd.getpwnam(PG_USER)
    except KeyError:
        subprocess.run(["useradd", "--system", "--no-create-home", PG_USER], check=True, capture_output=True)
    return PG_USER


@contextlib.contextmanager
def private_cluster() -> Iterator[Cluster]:
    """Start a throw-away cluster (trust authentication, superuser ``postgres``); skips the test
    with the reason when the binaries are missing or no unprivileged user can run them."""
    if not (PG_BIN / "initdb").exists():
        pytest.skip(f"no PostgreSQL binaries in {PG_BIN} (set TPVP_PG_BIN)")
    try:
        user = _cluster_user()
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"running as root and no unprivileged user for PostgreSQL could be made: {exc}")
    root = Path(tempfile.mkdtemp(prefix="tpvp-pg-"))
    data = root / "data"
    data.mkdir()
    if user is not None:
        entry = pwd.getpwnam(user)
        for path in (root, data):
            os.chown(path, entry.pw_uid, entry.pw_gid)
    cluster = Cluster(data, free_port(), user)
    try:
        cluster._run("initdb", "-D", str(data), "-A", "trust", "-U", "postgres", "--no-sync")
        cluster.start()
    except subprocess.CalledProcessError as exc:
        shutil.rmtree(root, ignore_errors=True)
        pytest.skip(f"the private PostgreSQL cluster did not start: {exc.stderr.strip()[-500:]}")
    try:
        yield cluster
    finally:
        with contextlib.suppress(subprocess.CalledProcessError, subprocess.TimeoutExpired):
            cluster.stop("immediate")
        shutil.rmtree(root, ignore_errors=True)


@dataclass
class Load:
    """Client threads repeating one request function; every answer (status, code, Retry-After) is kept."""

    call: object
    threads: int = 4
    answers: list[tuple[float, int, str | None, str | None]] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _workers: list[threading.Thread] = field(default_factory=list)

    def __enter__(self) -> "Load":
        for i in range(self.threads):
            t = threading.Thread(target=self._loop, args=(i,), daemon=True)
            t.start()
            self._workers.append(t)
        return self

    def _loop(self, index: int) -> None:
        with httpx.Client(timeout=30) as http:
            while not self._stop.is_set():
                try:
                    r = self.call(http, index)  # type: ignore[operator]
                except httpx.HTTPError as exc:
                    self.answers.append((time.monotonic(), 0, type(exc).__name__, None))
                    continue
                code = r.json().get("code") if r.headers.get("content-type", "").startswith("application/json") \
                    and r.status_code >= 400 else None
                self.answers.append((time.monotonic(), r.status_code, code, r.headers.get("retry-after")))

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for t in self._workers:
            t.join(60)


@dataclass
class CrashResult:
    """One kill -9 during concurrent uploads: what was acknowledged, and what survived."""

    attempted: int
    acknowledged: int
    lost: int
    corrupt: int


def crash_during_uploads(url: str, data_dir: Path, *, uploads: int = 100, threads: int = 8,
                         kill_after: int = 30) -> CrashResult:
    """Start a server on the database ``url``, upload ``uploads`` priors from ``threads`` clients,
    SIGKILL the server's whole process group once ``kill_after`` were acknowledged, restart it
    and check that every acknowledged prior is there with the acknowledged SHA-256."""
    import hashlib
    import signal
    from concurrent.futures import ThreadPoolExecutor

    from tpvp_service.storage import Store
    from service_testlib import spawn_server, stop_server, wait_live
    from tpvp.data.readers import encode_cloud
    from service_testlib import cloud

    store = Store(url)
    store.migrate()
    _, key = store.create_key("crash")
    store.close()
    auth = {"Authorization": f"Bearer {key}"}
    env = {"TPVP_DATA_DIR": str(data_dir), "TPVP_DATABASE_URL": url, "TPVP_WARM_WORKERS": "false"}
    proc, base = spawn_server(env, new_session=True)
    wait_live(proc, base)
    acknowledged: dict[str, str] = {}
    lock = threading.Lock()
    killed = threading.Event()

    def upload(i: int) -> None:
        points = cloud(2000, 1000 + i)
        if killed.is_set():
            return
        try:
            r = httpx.put(f"{base}/v1/plants/crash-{i}/prior", content=encode_cloud(points, "npy"),
                          headers={**auth, "Content-Type": "application/x-npy"}, timeout=30)
        except httpx.HTTPError:
            return
        if r.status_code == 201:
            sha = hashlib.sha256(np.ascontiguousarray(points, dtype="<f8").tobytes()).hexdigest()
            assert r.json()["sha256"] == sha
            with lock:
                acknowledged[f"crash-{i}"] = sha
                if len(acknowledged) >= kill_after and not killed.is_set():
                    killed.set()
                    os.killpg(proc.pid, signal.SIGKILL)

    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(upload, range(uploads)))
    if not killed.is_set():
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(30)
    proc, base = spawn_server(env, port=None)
    try:
        wait_live(proc, base)
        lost = corrupt = 0
        with httpx.Client(base_url=base, headers=auth, timeout=30) as c:
            for plant, sha in acknowledged.items():
                meta = c.get(f"/v1/plants/{plant}/prior")
                if meta.status_code != 200:
                    lost += 1
                    continue
                data = c.get(f"/v1/plants/{plant}/prior/versions/1/cloud", params={"format": "npy"})
                points = np.load(io.BytesIO(data.content), allow_pickle=False)
                digest = hashlib.sha256(np.ascontiguousarray(points, dtype="<f8").tobytes()).hexdigest()
                corrupt += int(meta.json()["sha256"] != sha or digest != sha)
    finally:
        stop_server(proc)
    return CrashResult(uploads, len(acknowledged), lost, corrupt)
