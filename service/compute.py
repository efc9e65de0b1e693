"""The compute pool: planning work runs in ``spawn`` worker processes, never in server threads.

open3d's ray casting holds the GIL (REFERENCE 5), so a plan computed in a server thread would
stall every other request, ``/healthz`` included. Work goes to a
:class:`~concurrent.futures.ProcessPoolExecutor` started with ``spawn`` (fork plus OpenMP can
deadlock) behind a bounded queue: at most ``workers + queue_size`` tasks are admitted; beyond
that :meth:`ComputePool.submit` raises a 503 with ``Retry-After``. A task's slot is freed when the
task really ends, so a request that timed out still counts until its worker is free again.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable

from .errors import APIError
from . import tasks

log = logging.getLogger("tpvp.service")


class ComputePool:
    """A bounded pool of ``workers`` spawn processes with ``queue_size`` waiting places."""

    def __init__(self, workers: int, queue_size: int, *, retry_after_s: int = 5, warm: bool = True,
                 on_depth: Callable[[int], None] | None = None) -> None:
        self.workers = workers
        self.capacity = workers + queue_size
        self.retry_after_s = retry_after_s
        self._warm = warm
        self._on_depth = on_depth or (lambda depth: None)
        self._lock = threading.Lock()
        self._depth = 0
        self._ready = threading.Event()
        self._executor = self._new_executor()

    def _new_executor(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=tasks.init_worker, initargs=(self._warm, self.workers))

    @property
    def depth(self) -> int:
        """Tasks admitted and not yet finished (running plus waiting)."""
        return self._depth

    @property
    def ready(self) -> bool:
        return self._ready.is_set()

    def start(self) -> None:
        """Start every worker process (importing the library there) in the background."""
        def warm() -> None:
            try:
                futures = [self._executor.submit(tasks.ping) for _ in range(self.workers)]
                for f in futures:
                    f.result()
                self._ready.set()
            except Exception:  # noqa: BLE001 - readiness stays false, /readyz reports it
                log.exception("compute workers failed to start")
        threading.Thread(target=warm, name="tpvp-warm", daemon=True).start()

    def _release(self, _future: Future | None = None) -> None:
        with self._lock:
            self._depth -= 1
            depth = self._depth
        self._on_depth(depth)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Admit ``fn(*args)`` or raise a 503 ``queue_full`` with ``Retry-After``."""
        with self._lock:
            if self._depth >= self.capacity:
                raise APIError(503, "queue_full", f"all {self.capacity} planning slots are busy; retry later",
                               headers={"Retry-After": str(self.retry_after_s)})
            self._depth += 1
            depth = self._depth
        self._on_depth(depth)
        try:
            future = self._executor.submit(fn, *args)
        except (BrokenProcessPool, RuntimeError):
            self._restart()
            try:
                future = self._executor.submit(fn, *args)
            except Exception:
                self._release()
                raise
        future.add_done_callback(self._release)
        return future

    async def run(self, fn: Callable[..., Any], *args: Any, timeout_s: float) -> Any:
        """Run ``fn(*args)`` in a worker; 504 ``compute_timeout`` after ``timeout_s`` seconds."""
        future = self.submit(fn, *args)
        try:
            return await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(future)), timeout_s)
        except asyncio.TimeoutError:
            future.cancel()  # drops it if it has not started; a running task finishes in its worker
            raise APIError(504, "compute_timeout", f"the computation exceeded the {timeout_s:g} s time limit") from None
        except BrokenProcessPool:
            self._restart()
            raise APIError(503, "worker_crashed", "a planning process died; retry",
                           headers={"Retry-After": str(self.retry_after_s)}) from None
        except asyncio.CancelledError:
            if future.cancelled():  # dropped by a pool restart, not by the client going away
                raise APIError(503, "worker_crashed", "the planning pool restarted; retry",
                               headers={"Retry-After": str(self.retry_after_s)}) from None
            raise

    def _restart(self) -> None:
        with self._lock:
            old, self._executor = self._executor, self._new_executor()
        old.shutdown(wait=False, cancel_futures=True)

    def shutdown(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)
