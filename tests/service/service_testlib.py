"""Helpers of the service tests (a unique module name: the test folders are not packages)."""

from __future__ import annotations

import time

import httpx
import numpy as np


def ready(server: Server, timeout: float = 120) -> None:
    """Wait until the server's planning processes are up."""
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
