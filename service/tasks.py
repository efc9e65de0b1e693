"""The work done in the compute pool's processes (top-level functions, picklable arguments).

Each task takes plain arrays, library objects and dicts, and returns plain data. Exceptions are
re-raised as simple instances of the same library class, so they survive pickling back to the
server, where :mod:`tpvp_service.errors` maps them to HTTP.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import numpy as np

from tpvp.errors import TPVPError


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
        for name in ("tpvp.planner", "tpvp.registration", "tpvp.inflation", "tpvp.nbv", "tpvp.path"):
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


# ------------------------------------------------------------------------------------------
# Planner configuration


def planner_config(overrides: dict[str, Any] | None):
    """The library's :class:`~tpvp.planner.PlannerConfig` with ``overrides`` merged in and validated
    (:func:`tpvp.planner.config_with_overrides`; a ``"profile"`` key picks the base profile)."""
    from tpvp.planner import config_with_overrides

    return config_with_overrides(overrides)


def check_bounds(overrides: Any, *, max_seconds: float, path: str = "config") -> None:
    """Server-side bounds on config overrides: finite, moderate numbers, bounded work.

    Time limits may not exceed the request's own limit; iteration and sample counts are capped so
    that one request cannot occupy a planning process for long.
    """
    if isinstance(overrides, dict):
        for key, value in overrides.items():
            check_bounds(value, max_seconds=max_seconds, path=f"{path}.{key}")
        return
    if isinstance(overrides, (list, tuple)):
        raise ValueError(f"{path}: lists cannot be overridden")
    if isinstance(overrides, bool) or overrides is None or isinstance(overrides, str):
        return
    if not isinstance(overrides, (int, float)):
        raise ValueError(f"{path}: unsupported value {overrides!r}")
    value = float(overrides)
    leaf = path.rsplit(".", 1)[-1]
    if not np.isfinite(value):
        raise ValueError(f"{path} must be finite")
    if abs(value) > 1e6:
        raise ValueError(f"{path}={value:g} is out of range (|value| <= 1e6)")
    if "time_limit" in leaf and value > max_seconds:
        raise ValueError(f"{path}={value:g} exceeds the request time limit of {max_seconds:g} s")
    if (leaf.endswith("iterations") or leaf.endswith("evaluations")) and value > 5000:
        raise ValueError(f"{path}={value:g} exceeds 5000")
    if ("samples" in leaf or "points" in leaf or "views" in leaf) and value > 1_000_000:
        raise ValueError(f"{path}={value:g} exceeds 1000000")
    if leaf in ("num_workers", "threads") and value > 16:
        raise ValueError(f"{path}={value:g} exceeds 16")
    if leaf in _GRID_LENGTHS and value < MIN_GRID_M:
        raise ValueError(f"{path}={value:g} is below the smallest grid of {MIN_GRID_M:g} m")


#: Grid and node spacings (metres) an override may not make finer than :data:`MIN_GRID_M`.
_GRID_LENGTHS = ("node_voxel", "voxel_size", "grid")
MIN_GRID_M = 0.001

#: Most registration work one request may ask for: optimisation steps x points per step (the
#: `released` profile on a 500 000-point prior fits; the default profile needs 840 000).
MAX_REGISTRATION_WORK = 1.6e8


def registration_work(cfg, prior_points: int, observation_points: int) -> float:
    """Optimisation steps x points per step of one registration with ``cfg`` (a
    :class:`~tpvp.planner.PlannerConfig`): the count :data:`MAX_REGISTRATION_WORK` bounds."""
    reg = cfg.registration
    if cfg.registration_mode != "nonrigid":
        return 0.0
    steps = reg.iterations + (reg.coarse_iterations if reg.optimizer == "lbfgs" else 0)
    if reg.optimizer == "lbfgs":
        steps *= reg.inner_evaluations or reg.inner_iterations
    moving = min(reg.max_prior_points or prior_points, prior_points)
    return float(steps) * (moving + min(reg.chamfer_samples, observation_points))


def check_work(overrides: dict[str, Any] | None, *, prior_points: int, observation_points: int) -> None:
    """Bound the total work of a registration: steps x points <= :data:`MAX_REGISTRATION_WORK`
    (each override may be within its own bound and their product still far too much)."""
    work = registration_work(planner_config(overrides), prior_points, observation_points)
    if work > MAX_REGISTRATION_WORK:
        raise ValueError(f"config: the registration would take {work:.3g} point-steps (optimisation steps x "
                         f"points per step, {prior_points} prior and {observation_points} observation points); "
                         f"the limit is {MAX_REGISTRATION_WORK:.0e}: lower the iterations or the samples")


# ------------------------------------------------------------------------------------------
# Registration


def _registration_fields(result) -> dict[str, Any]:
    return {"chamfer_before": float(result.chamfer_before), "chamfer_after": float(result.chamfer_after),
            "iterations": int(result.iterations), "converged": bool(result.converged),
            "low_confidence": bool(result.low_confidence), "message": str(result.message or "") or None,
            "profile": getattr(result, "profile", None), "alignment": getattr(result, "alignment", None)}


def registration_result(stored: dict[str, Any], warped: np.ndarray):
    """Rebuild the library's RegistrationResult from a stored registration (skips re-registering)."""
    import dataclasses
    from tpvp.registration import RegistrationResult

    values = {"warped": warped, "seconds": float(stored.get("seconds", {}).get("registration", 0.0)),
              "message": stored.get("message") or "", **{k: v for k, v in stored.items()
                                                        if k in ("chamfer_before", "chamfer_after", "iterations",
                                                                 "converged", "low_confidence", "profile",
                                                                 "alignment") and v is not None}}
    names = {f.name for f in dataclasses.fields(RegistrationResult)}
    values.setdefault("profile", "stored")
    return RegistrationResult(**{k: v for k, v in values.items() if k in names})


@_portable
def register_task(prior: np.ndarray, observation: np.ndarray, overrides: dict[str, Any] | None) -> dict[str, Any]:
    """Register ``prior (N, 3)`` onto ``observation (M, 3)`` and inflate: the approximation P~+."""
    from tpvp.planner import register_and_inflate

    out = register_and_inflate(prior, observation, planner_config(overrides))
    fields = _registration_fields(out.registration)
    fields["seconds"] = dict(out.seconds)
    fields["plant_scale"] = float(out.plant_scale)
    return {"result": fields, "warped": np.asarray(out.registration.warped, dtype=np.float64),
            "approximation": out.points}


# ------------------------------------------------------------------------------------------
# Plan


def _view(v) -> dict[str, Any]:
    return {"id": v.id, "position": [float(x) for x in v.position], "orientation": [float(x) for x in v.orientation]}


@_portable
def plan_task(prior: np.ndarray | None, observation: np.ndarray, view_space, *, visited: list[str],
              current_view: str | None, forbidden: list[str], view_costs: dict[str, float] | None,
              overrides: dict[str, Any] | None, registration: dict[str, Any] | None,
              warped: np.ndarray | None, include_path: bool, camera=None) -> dict[str, Any]:
    """One planning cycle (:func:`tpvp.planner.plan_cycle`) as plain data."""
    from tpvp.path import cost_matrix
    from tpvp.planner import plan_cycle
    from tpvp.viewer import plan_scene

    cfg = planner_config(overrides)
    reg = registration_result(registration, warped) if registration is not None else None
    if reg is not None and cfg.plant_scale == "auto" and registration.get("plant_scale"):
        cfg = cfg.model_copy(update={"plant_scale": float(registration["plant_scale"])})  # the registration's
    plan = plan_cycle(prior, observation, view_space, visited=visited, current_view=current_view,
                      forbidden=forbidden, view_costs=view_costs, config=cfg, registration=reg, camera=camera)
    out: dict[str, Any] = {
        "views": [_view(v) for v in plan.views], "predicted_coverage": float(plan.predicted_coverage),
        "uncovered_voxels": int(plan.uncovered_voxels), "solver_status": str(plan.solver_status),
        "objective": _num(plan.objective), "bound": _num(plan.bound),
        "stage_seconds": {k: float(v) for k, v in plan.stage_seconds.items()}, "flags": list(plan.flags),
        "path": None, "plant_scale": float(plan.plant_scale),
        # what the plan's 3D page draws besides the plan (not part of PlanPublic)
        "scene": plan_scene(view_space, visited=visited, current_view=current_view, path_metric=cfg.path.metric,
                            sphere_radius=cfg.path.sphere_radius),
    }
    if include_path:
        start = current_view or (visited[-1] if visited else None)
        nodes = ([view_space.get(start)] if start else []) + list(plan.views)
        costs = cost_matrix(np.array([v.position for v in nodes]).reshape(-1, 3), metric=cfg.path.metric,
                            center=view_space.center, radius=cfg.path.sphere_radius * plan.plant_scale) if nodes else np.zeros((0, 0))
        legs = [{"source": nodes[i].id, "target": nodes[i + 1].id, "cost": float(costs[i, i + 1])}
                for i in range(len(nodes) - 1)]
        out["path"] = {"order": [v.id for v in nodes], "legs": legs, "total_cost": float(sum(l["cost"] for l in legs)),
                       "metric": cfg.path.metric, "method": plan.path.method if plan.path else "trivial",
                       "optimal": bool(plan.path.optimal) if plan.path else True}
    if registration is None and plan.registration is not None:
        fields = _registration_fields(plan.registration)
        fields["seconds"] = {"registration": float(plan.stage_seconds.get("registration", 0.0)),
                             "inflation": float(plan.stage_seconds.get("inflation", 0.0)),
                             "total": float(plan.stage_seconds.get("registration", 0.0) + plan.stage_seconds.get("inflation", 0.0))}
        fields["plant_scale"] = float(plan.plant_scale)
        out["new_registration"] = {"result": fields, "warped": np.asarray(plan.registration.warped, dtype=np.float64),
                                   "approximation": np.asarray(plan.approximation, dtype=np.float64)}
    return out


def _num(value: Any) -> float | None:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if np.isfinite(value) else None


# ------------------------------------------------------------------------------------------
# Next best view


@_portable
def nbv_task(prior: np.ndarray | None, observation: np.ndarray, view_space, visited: list[str], method: str,
             camera=None, plant_scale: float | str = "auto") -> dict[str, Any]:
    """One next-best view (:mod:`tpvp.nbv`): prior-guided or by information gain."""
    from tpvp import nbv

    if method == "prior_guided":
        choice = nbv.prior_guided(prior, observation, view_space, visited, camera=camera, plant_scale=plant_scale)
    else:
        choice = nbv.information_gain(observation, view_space, visited, camera=camera, plant_scale=plant_scale)
    return {"view": _view(view_space.get(choice.view_id)), "gain": float(choice.gain),
            "gains": {str(k): float(v) for k, v in choice.gains.items()}, "method": method}
