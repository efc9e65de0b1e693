"""The compute pool: planning work runs in ``spawn`` worker processes, never in server threads.

open3d's ray casting holds the GIL, so a plan computed in a server thread would stall every
other request, ``/healthz`` included. Work goes to ``workers`` processes started with ``spawn``
(fork plus OpenMP can deadlock), each fed one task at a time over a pipe, behind a bounded queue:

- at most ``workers + queue_size`` tasks are admitted; beyond that :meth:`ComputePool.run`
  raises 503 ``queue_full`` with ``Retry-After``;
- a task that waits longer than ``queue_timeout_s`` for a free process is also 503
  ``queue_full``: waiting is not computing;
- the time limit counts compute time only, from the moment a process took the task. A task past
  it answers 504 ``compute_timeout`` and its process is killed (SIGKILL; the algorithm need not
  cooperate) and reaped before the 504 is raised, so its slot is free at once; a replacement
  process starts in the background;
- a process that dies (crash, out of memory) answers 503 ``worker_crashed`` and is replaced.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import multiprocessing
import threading
from concurrent.futures import Future
from typing import Any, Callable

from .errors import APIError
from . import tasks

log = logging.getLogger("tpvp.service")

#: Seconds a killed or stopped worker is given to exit before it is reaped.
_REAP_S = 1.0


class _Worker:
    """One spawn process running :func:`tpvp_service.tasks.worker_main`, and our end of its pipe."""

    def __init__(self, warm: bool, processes: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=tasks.worker_main, args=(child, warm, processes),
                                   name="tpvp-planner", daemon=True)
        self.process.start()
        child.close()

    def wait_started(self) -> None:
        """Block until the process has imported what it needs (its first message)."""
        self.conn.recv()

    def kill(self) -> None:
        """SIGKILL the process and reap it (at most :data:`_REAP_S` seconds)."""
        if self.process.is_alive():
            self.process.kill()
        self.process.join(_REAP_S)
        self.conn.close()

    def stop(self) -> None:
        """Ask the process to exit (end of its pipe), then kill what is left."""
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.process.join(_REAP_S)
        self.kill()


class ComputePool:
    """A bounded pool of ``workers`` spawn processes with ``queue_size`` waiting places.

    Args:
        workers: planning processes.
        queue_size: admitted tasks that may wait for a process.
        retry_after_s: ``Retry-After`` of the 503 answers.
        warm: import the library in every process when it starts.
        on_depth: called with the number of admitted tasks whenever it changes.
        queue_timeout_s: longest wait for a free process before 503 ``queue_full`` (None: no limit).
    """

    def __init__(self, workers: int, queue_size: int, *, retry_after_s: int = 5, warm: bool = True,
                 on_depth: Callable[[int], None] | None = None, queue_timeout_s: float | None = None) -> None:
        self.workers = workers
        self.capacity = workers + queue_size
        self.retry_after_s = retry_after_s
        self.queue_timeout_s = queue_timeout_s
        self._warm = warm
        self._on_depth = on_depth or (lambda depth: None)
        self._lock = threading.Lock()
        self._depth = 0
        self._idle: list[_Worker] = []
        self._waiters: collections.deque[Future] = collections.deque()
        self._busy: set[_Worker] = set()
        self._started = 0
        self._ready = threading.Event()
        self._closed = False

    @property
    def depth(self) -> int:
        """Tasks admitted and not yet finished (running plus waiting)."""
        return self._depth

    @property
    def ready(self) -> bool:
        return self._ready.is_set()

    def start(self) -> None:
        """Start the worker processes (importing the library there) in the background."""
        with self._lock:
            missing, self._started = self.workers - self._started, self.workers
        for _ in range(missing):
            self._spawn_in_background()

    # -- workers -----------------------------------------------------------------------------

    def _spawn_in_background(self) -> None:
        threading.Thread(target=self._spawn, name="tpvp-spawn", daemon=True).start()

    def _spawn(self) -> None:
        try:
            worker = _Worker(self._warm, self.workers)
            worker.wait_started()
        except Exception:  # noqa: BLE001 - readiness stays false, /readyz reports it
            log.exception("a compute worker failed to start")
            return
        self._give(worker)

    def _give(self, worker: _Worker) -> None:
        """A free worker goes to the longest-waiting task, else to the idle list."""
        with self._lock:
            self._busy.discard(worker)
            if self._closed:
                worker_to_stop = worker
            else:
                worker_to_stop = None
                while self._waiters:
                    waiter = self._waiters.popleft()
                    if waiter.set_running_or_notify_cancel():
                        waiter.set_result(worker)
                        self._busy.add(worker)
                        break
                else:
                    self._idle.append(worker)
                if len(self._idle) + len(self._busy) >= self.workers:
                    self._ready.set()
        if worker_to_stop is not None:
            worker_to_stop.stop()

    def _replace(self, worker: _Worker) -> None:
        """Kill ``worker`` now and start another in its place."""
        with self._lock:
            self._busy.discard(worker)
        worker.kill()
        if not self._closed:
            self._spawn_in_background()

    def _take(self) -> Future:
        """A future of the next free worker (done at once when one is idle)."""
        waiter: Future = Future()
        with self._lock:
            if self._idle:
                worker = self._idle.pop()
                self._busy.add(worker)
                waiter.set_running_or_notify_cancel()
                waiter.set_result(worker)
            else:
                self._waiters.append(waiter)
        return waiter

    def _withdraw(self, waiter: Future) -> None:
        """Give up waiting; a worker handed over meanwhile goes back to the pool."""
        with self._lock:
            handed = not waiter.cancel()
        if handed:
            self._give(waiter.result())

    # -- admission ---------------------------------------------------------------------------

    def _busy_error(self, message: str) -> APIError:
        return APIError(503, "queue_full", message, headers={"Retry-After": str(self.retry_after_s)})

    def _admit(self) -> None:
        with self._lock:
            if self._depth >= self.capacity:
                raise self._busy_error(f"all {self.capacity} planning slots are busy; retry later")
            self._depth += 1
            depth = self._depth
        self._on_depth(depth)

    def _release(self) -> None:
        with self._lock:
            self._depth -= 1
            depth = self._depth
        self._on_depth(depth)

    async def run(self, fn: Callable[..., Any], *args: Any, timeout_s: float) -> Any:
        """Run ``fn(*args)`` in a worker: 503 ``queue_full`` when no slot or no worker in time,
        504 ``compute_timeout`` after ``timeout_s`` seconds of computing."""
        self.start()
        self._admit()
        try:
            worker = await self._wait_for_worker()
            return await self._compute(worker, fn, args, timeout_s)
        finally:
            self._release()

    async def _wait_for_worker(self) -> _Worker:
        waiter = self._take()
        try:
            return await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(waiter)), self.queue_timeout_s)
        except asyncio.TimeoutError:
            self._withdraw(waiter)
            raise self._busy_error(f"no planning process became free within {self.queue_timeout_s:g} s; "
                                   "retry later") from None
        except BaseException:
            self._withdraw(waiter)
            raise

    async def _compute(self, worker: _Worker, fn: Callable[..., Any], args: tuple, timeout_s: float) -> Any:
        loop = asyncio.get_running_loop()
        try:
            await loop.run_in_executor(None, worker.conn.send, (fn, args))
            await asyncio.wait_for(_readable(loop, worker.conn), timeout_s)
            kind, value = await loop.run_in_executor(None, worker.conn.recv)
        except asyncio.TimeoutError:
            self._replace(worker)
            raise APIError(504, "compute_timeout", f"the computation exceeded the {timeout_s:g} s time limit; "
                           "it was stopped") from None
        except (EOFError, OSError):
            self._replace(worker)
            raise APIError(503, "worker_crashed", "a planning process died; retry",
                           headers={"Retry-After": str(self.retry_after_s)}) from None
        except BaseException:  # cancelled (the client went away): the task's result is not wanted
            self._replace(worker)
            raise
        self._give(worker)
        if kind == "error":
            raise value
        return value

    def shutdown(self) -> None:
        """Stop every worker; waiting tasks get 503."""
        with self._lock:
            self._closed = True
            workers = [*self._idle, *self._busy]
            self._idle, self._busy = [], set()
            waiters, self._waiters = list(self._waiters), collections.deque()
        for waiter in waiters:
            waiter.cancel()
        for worker in workers:
            worker.stop()


async def _readable(loop: asyncio.AbstractEventLoop, conn) -> None:  # noqa: ANN001 - a Connection
    """Wait until ``conn`` has data (or its process died: end of file is readable too)."""
    ready = loop.create_future()
    fd = conn.fileno()
    loop.add_reader(fd, lambda: ready.done() or ready.set_result(None))
    try:
        await ready
    finally:
        loop.remove_reader(fd)
