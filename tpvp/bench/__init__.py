"""Benchmarks: commands that print measured figures and write them as JSON / markdown."""

import os

__all__ = ["cpu_count"]


def cpu_count() -> int:
    """The CPUs this process may run on (its affinity where the platform reports one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
