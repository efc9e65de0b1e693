"""``tpvp serve`` in a child process: start it, wait until it answers, stop it and its children.

The one set of helpers the benchmarks, the demo (:mod:`tpvp_scanner.server`) and the tests start
servers with. A server started here runs in a session (process group) of its own unless asked
otherwise, so :func:`stop` reaches its planning processes too and none outlives it.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence

__all__ = ["free_port", "serve_command", "spawn", "stop", "wait_until_up"]


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def serve_command(port: int, *, host: str = "127.0.0.1", args: Sequence[str] = (),
                  module: str = "tpvp_service") -> list[str]:
    """The command line of ``python -m <module> serve`` on ``host:port`` at log level warning."""
    return [sys.executable, "-m", module, "serve", "--host", host, "--port", str(port), "--log-level", "warning",
            *args]


def spawn(command: Sequence[str], *, env: Mapping[str, str] | None = None, inherit: bool = True,
          new_session: bool = True, **popen: object) -> subprocess.Popen:
    """Start ``command`` with ``env`` over this process's environment (``inherit`` False: ``env``
    alone); with ``new_session`` in a process group of its own (which :func:`stop` ends as a
    whole). ``popen``: further :class:`subprocess.Popen` arguments (``stdout``, ``stderr``, ``cwd``)."""
    environment = {**(os.environ if inherit else {}), **dict(env or {})}
    return subprocess.Popen(list(command), env=environment, start_new_session=new_session, **popen)


def wait_until_up(proc: subprocess.Popen, url: str, *, path: str = "/readyz", timeout_s: float = 120.0,
                  interval_s: float = 0.2, describe: Callable[[], str] = lambda: "") -> None:
    """Poll ``url + path`` until it answers 200.

    Raises RuntimeError when the process exits first, or when ``timeout_s`` passes (the process
    is then stopped); ``describe()`` adds to the message (e.g. the tail of the server's log).
    """
    import httpx

    deadline = time.monotonic() + timeout_s
    last = "no answer"
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"tpvp serve exited with {proc.returncode}{_more(describe)}")
        try:
            answer = httpx.get(url + path, timeout=2.0)
            if answer.status_code == 200:
                return
            last = f"{answer.status_code} {answer.text[:200]}"
        except httpx.HTTPError as exc:
            last = str(exc) or type(exc).__name__
        time.sleep(interval_s)
    stop(proc, grace_s=0)
    raise RuntimeError(f"tpvp serve did not answer {path} within {timeout_s:g} s ({last}){_more(describe)}")


def stop(proc: subprocess.Popen, *, grace_s: float = 20.0, first: signal.Signals = signal.SIGTERM) -> int | None:
    """Stop a server: ``first`` (SIGINT is uvicorn's graceful shutdown as well), then SIGTERM and
    SIGKILL each after a wait (``grace_s``, then 5 s); when it leads its own process group,
    whatever of that group is left (planning processes of a server that did not shut down
    cleanly) is killed too. Returns its exit code."""
    own_group = _leads_group(proc.pid)
    steps = [(first, grace_s), *((sig, 5.0) for sig in (signal.SIGTERM, signal.SIGKILL) if sig != first)]
    for sig, wait_s in steps:
        if proc.poll() is not None:
            break
        proc.send_signal(sig)
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            continue
    if proc.poll() is None:
        proc.wait()
    if own_group:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    return proc.returncode


def _leads_group(pid: int) -> bool:
    try:
        return os.getpgid(pid) == pid
    except ProcessLookupError:
        return False


def _more(describe: Callable[[], str]) -> str:
    text = describe()
    return f"; {text}" if text else ""
