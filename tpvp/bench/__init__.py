"""Benchmarks: commands that print measured figures and write them as JSON / markdown."""

import contextlib
import multiprocessing
import os

__all__ = ["cpu_count", "cpu_load"]


def cpu_count() -> int:
    """The CPUs this process may run on (its affinity where the platform reports one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _spin() -> None:
    while True:
        pass


@contextlib.contextmanager
def cpu_load(processes: int):
    """Run ``processes`` processes that spin on the CPU while the block runs (none for 0): other
    work on the machine, such as a test suite running beside a planner. They are started from
    this light module, so each costs one interpreter, not the planner's imports."""
    if processes < 0:
        raise ValueError(f"processes must be >= 0, got {processes}")
    context = multiprocessing.get_context("spawn")
    spinners = [context.Process(target=_spin, daemon=True) for _ in range(processes)]
    for p in spinners:
        p.start()
    try:
        yield
    finally:
        for p in spinners:
            p.terminate()
        for p in spinners:
            p.join()
