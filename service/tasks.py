"""The work done in the compute pool's processes (top-level functions, picklable arguments).

The planning requests send the library's own functions through :func:`run_task` (the handlers
of :mod:`tpvp.handlers` choose them: :func:`tpvp.cycle.approximate`,
:func:`tpvp.handlers.approximate_and_plan`, :func:`tpvp.nbv.next_best_view`,
:func:`tpvp.path.route_views`, the row planner), the scans :func:`fuse_task`; each returns the
library's own result. Exceptions are re-raised as simple instances of the same library class, so
they survive pickling back to the server, where :mod:`tpvp_service.errors` maps them to HTTP.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import numpy as np

from tpvp.errors import InputError, TPVPError


#: Planning processes run at a lower CPU priority than the server, so that liveness probes and
#: light requests stay fast while every core plans.
WORKER_NICENESS = 5


def init_worker(warm: bool, processes: int = 1) -> None:
    """Process initialiser: share the cores, lower the priority, import the heavy modules once.

    ``processes`` planning processes share the machine: unless the operator set
    ``OMP_NUM_THREADS``, each gets ``cores // processes`` OpenMP threads (pykdtree's large
    neighbour queries, open3d), set before the libraries load.
    """
    import os

    if "OMP_NUM_THREADS" not in os.environ:
        os.environ["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // max(1, processes)))
    try:
        os.nice(WORKER_NICENESS)
    except (AttributeError, OSError):  # not on this platform, or not permitted
        pass
    if warm:
        for name in ("tpvp.cycle", "tpvp.registration", "tpvp.inflation", "tpvp.nbv", "tpvp.path", "tpvp.fusion"):
            try:
                __import__(name)
            except ImportError:
                pass


def ping() -> int:
    import os
    return os.getpid()


def worker_main(conn, warm: bool, processes: int) -> None:  # noqa: ANN001 - a multiprocessing Connection
    """A planning process: run ``(fn, args)`` tasks from ``conn`` one at a time until ``None``
    or the end of the pipe; answer ``("ok", result)`` or ``("error", exception)``."""
    import pickle

    init_worker(warm, processes)
    conn.send(("started", ping()))
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        fn, args = task
        try:
            answer = ("ok", fn(*args))
        except Exception as exc:  # noqa: BLE001 - every failure goes back to the server
            answer = ("error", exc)
        try:
            conn.send(answer)
        except (pickle.PicklingError, TypeError, AttributeError):
            conn.send(("error", RuntimeError(f"{type(answer[1]).__name__}: {answer[1]}")))


def run_task(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` in a planning process, its library errors made portable."""
    try:
        return fn(*args, **kwargs)
    except (TPVPError, ValueError) as exc:  # pydantic's ValidationError, a ValueError, does not pickle
        raise _same_kind(exc) from None


def _portable(fn: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        return run_task(fn, *args, **kwargs)
    return run


def _same_kind(exc: Exception) -> Exception:
    if isinstance(exc, InputError):
        return type(exc)(str(exc), exc.code, exc.details)
    try:
        clone = type(exc)(str(exc))
        return clone if type(clone) is type(exc) else ValueError(str(exc))
    except Exception:  # noqa: BLE001 - a constructor with other arguments
        return TPVPError(str(exc)) if isinstance(exc, TPVPError) else ValueError(str(exc))


# ------------------------------------------------------------------------------------------
# Scans


@_portable
def fuse_task(depths: list[np.ndarray], records: list[dict[str, Any]], overrides: dict[str, Any] | None,
              plant_scale: float | None):
    """One surface from a scan's frames (:func:`tpvp.fusion.fuse_frames`): ``depths`` (H, W)
    float32 metres with their :func:`tpvp.scan_inputs.frame_record` records, the scan's
    FusionConfig ``overrides`` and the plant scale (None: the config's)."""
    from tpvp.fusion import fuse_frames
    from tpvp.scan_inputs import fusion_config, stored_frames

    return fuse_frames(stored_frames(depths, records), fusion_config(overrides), plant_scale=plant_scale)
