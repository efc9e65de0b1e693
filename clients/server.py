"""A real TPVP service in a child process on a free loopback port (for the demo and the tests).

:class:`ServiceProcess` creates an API key with ``tpvp keys create`` against a data directory,
starts ``tpvp serve`` on ``127.0.0.1`` with the embedded SQLite store in that directory, waits
for ``/readyz``, and on :meth:`stop` sends SIGINT (uvicorn's graceful shutdown), falling back to
SIGTERM and SIGKILL, then kills whatever is left of its process group (the server runs in a
session of its own, so its planning processes never outlive it). :meth:`start` on a running
service does nothing, so ``start()`` followed by ``with service:`` starts one server, not two. It
talks to the service through its command line and HTTP; starting, waiting for and stopping the
process are :mod:`tpvp_service.process`'s (the helpers the benchmarks and the tests use too).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path
from typing import Mapping

from tpvp_service.process import free_port, serve_command, spawn, stop, wait_until_up

__all__ = ["ServiceProcess", "free_port"]


def _tpvp_command() -> list[str]:
    return [sys.executable, "-m", "tpvp.cli"]


class ServiceProcess:
    """``tpvp serve`` in a subprocess; use as a context manager.

    Args:
        data_dir: the service's ``TPVP_DATA_DIR`` (SQLite file and nothing else).
        tenant: the tenant of the key created at start (``api_key`` after :meth:`start`).
        env: extra ``TPVP_*`` settings for the server (e.g. ``{"TPVP_COMPUTE_WORKERS": "2"}``).
        ready_timeout: seconds to wait for ``/readyz`` (the workers import torch and open3d).
        log_path: where the server's output goes (default ``data_dir/server.log``).
    """

    def __init__(
        self,
        data_dir: str | os.PathLike,
        *,
        tenant: str = "demo",
        env: Mapping[str, str] | None = None,
        ready_timeout: float = 120.0,
        log_path: str | os.PathLike | None = None,
    ) -> None:
        self.data_dir = Path(data_dir)
        self.tenant = tenant
        self.ready_timeout = ready_timeout
        self.port = free_port()
        self.base_url = f"http://127.0.0.1:{self.port}"
        self.api_key: str | None = None
        self.log_path = Path(log_path) if log_path else self.data_dir / "server.log"
        # The embedded SQLite store in data_dir, whatever database the calling shell points at.
        inherited = {k: v for k, v in os.environ.items() if k != "TPVP_DATABASE_URL"}
        self._env = {**inherited, "TPVP_DATA_DIR": str(self.data_dir), **dict(env or {})}
        self._proc: subprocess.Popen | None = None
        self._log = None

    def create_key(self, tenant: str | None = None) -> str:
        """A new API key for ``tenant`` (default this server's), made by ``tpvp keys create``."""
        out = subprocess.run(
            [*_tpvp_command(), "keys", "create", "--tenant", tenant or self.tenant, "--name", "tpvp-clients"],
            env=self._env, capture_output=True, text=True, timeout=120,
        )
        match = re.search(r"^key:\s*(\S+)\s*$", out.stdout, re.MULTILINE)
        if out.returncode != 0 or match is None:
            raise RuntimeError(f"tpvp keys create failed ({out.returncode}): {out.stderr.strip() or out.stdout.strip()}")
        return match.group(1)

    def start(self) -> "ServiceProcess":
        """Start the service and wait until it is ready; a running service is left as it is."""
        if self.running:
            return self
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.api_key = self.create_key()
        self._log = open(self.log_path, "ab")
        self._proc = spawn(serve_command(self.port, module="tpvp.cli"), env=self._env, inherit=False,
                           stdout=self._log, stderr=subprocess.STDOUT)
        self.wait_ready()
        return self

    def wait_ready(self) -> None:
        try:
            wait_until_up(self._proc, self.base_url, timeout_s=self.ready_timeout, interval_s=0.25,
                          describe=lambda: f"see {self.log_path}:\n{self.log_tail()}")
        except RuntimeError:
            self.stop()
            raise

    def log_tail(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stop(self, timeout: float = 20.0) -> int | None:
        """Stop the service gracefully (then its whole process group); returns its exit code."""
        proc, self._proc = self._proc, None
        code = None if proc is None else stop(proc, grace_s=timeout, first=signal.SIGINT)
        if self._log is not None:
            self._log.close()
            self._log = None
        return code

    def __enter__(self) -> "ServiceProcess":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
