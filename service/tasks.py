"""The work done in the compute pool's processes (top-level functions, picklable arguments).

Each task takes plain arrays, library objects and dicts, and returns plain data. Exceptions are
re-raised as simple instances of the same library class, so they survive pickling back to the
server, where :mod:`service.errors` maps them to HTTP.
"""

from __future__ import annotations

import functools
import time
from typing import Any, Callable

import numpy as np

from tpvp.errors import TPVPError


def init_worker(warm: bool) -> None:
    """Process initialiser: import the heavy library modules once (open3d, torch, OR-Tools)."""
    if warm:
        for name in ("tpvp.planner", "tpvp.registration", "tpvp.inflation", "tpvp.nbv", "tpvp.path"):
            try:
                __import__(name)
            except ImportError:
                pass


def ping() -> int:
    import os
    return os.getpid()


def _portable(fn: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except TPVPError as exc:
            raise _same_kind(exc) from None
        except ValueError as exc:  # pydantic's ValidationError does not pickle
            raise _same_kind(exc) from None
    return run


def _same_kind(exc: Exception) -> Exception:
    try:
        clone = type(exc)(str(exc))
        return clone if type(clone) is type(exc) else ValueError(str(exc))
    except Exception:  # noqa: BLE001 - a constructor with other arguments
        return TPVPError(str(exc)) if isinstance(exc, TPVPError) else ValueError(str(exc))


def merge(base: dict[str, Any], overrides: dict[str, Any], path: str = "config") -> dict[str, Any]:
    """``base`` with ``overrides`` merged in recursively; unknown keys raise ValueError."""
    out = dict(base)
    for key, value in overrides.items():
        if key not in base:
            raise ValueError(f"{path}.{key} is not a known setting")
        if isinstance(value, dict) and isinstance(base[key], dict):
            out[key] = merge(base[key], value, f"{path}.{key}")
        else:
            out[key] = value
    return out


# ------------------------------------------------------------------------------------------
# Path


@_portable
def path_task(positions: np.ndarray, ids: list[str], start: int | None, metric: str,
              center: list[float], radius: float | None) -> dict[str, Any]:
    """Shortest open path over ``positions (V, 3)`` metres; with ``start`` None the start is free."""
    from tpvp.path import PathConfig, cost_matrix, shortest_path

    cfg = PathConfig()
    radius = cfg.sphere_radius if radius is None else radius
    costs = cost_matrix(positions, metric=metric, center=center, radius=radius)
    if start is None:  # a free start: a zero-cost dummy node in front, dropped afterwards
        padded = np.zeros((len(ids) + 1, len(ids) + 1))
        padded[1:, 1:] = costs
        result = shortest_path(padded, start=0, exact_max_nodes=cfg.exact_max_nodes, time_limit_s=cfg.time_limit_s)
        order = [i - 1 for i in result.order[1:]]
    else:
        result = shortest_path(costs, start=start, exact_max_nodes=cfg.exact_max_nodes, time_limit_s=cfg.time_limit_s)
        order = list(result.order)
    legs = [{"source": ids[a], "target": ids[b], "cost": float(costs[a, b])} for a, b in zip(order, order[1:])]
    return {"order": [ids[i] for i in order], "legs": legs, "total_cost": float(sum(l["cost"] for l in legs)),
            "metric": metric, "method": result.method, "optimal": bool(result.optimal), "seconds": result.seconds}
