"""The work done in the compute pool's processes (top-level functions, picklable arguments).

Each task takes plain arrays, library objects and dicts, and returns the library's own result
(a :class:`~tpvp.path.Route`, an :class:`~tpvp.planner.Approximation`, a
:class:`~tpvp.planner.Plan`, an :class:`~tpvp.nbv.NBVChoice`, a :class:`~tpvp.fusion.FusedModel`). Exceptions are re-raised as simple
instances of the same library class, so they survive pickling back to the server, where
:mod:`tpvp_service.errors` maps them to HTTP.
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
        for name in ("tpvp.planner", "tpvp.registration", "tpvp.inflation", "tpvp.nbv", "tpvp.path", "tpvp.fusion"):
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
    if isinstance(exc, InputError):
        return type(exc)(str(exc), exc.code, exc.details)
    try:
        clone = type(exc)(str(exc))
        return clone if type(clone) is type(exc) else ValueError(str(exc))
    except Exception:  # noqa: BLE001 - a constructor with other arguments
        return TPVPError(str(exc)) if isinstance(exc, TPVPError) else ValueError(str(exc))


# ------------------------------------------------------------------------------------------
# Path


@_portable
def path_task(ids: list[str], positions: np.ndarray, start: str | None, metric: str,
              center: list[float], radius: float | None, max_views: int):
    """Shortest open path over ``positions (V, 3)`` metres (:func:`tpvp.path.route_views`)."""
    from tpvp.path import route_views

    return route_views(ids, positions, start=start, metric=metric, center=center, radius=radius,
                       max_views=max_views)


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
    if cfg.registration_mode != "nonrigid":
        return 0.0
    optimiser, loss = cfg.registration.optimiser, cfg.registration.loss
    steps = optimiser.iterations
    if optimiser.method == "lbfgs":
        steps = (steps + optimiser.coarse_iterations) * (optimiser.inner_evaluations or optimiser.inner_iterations)
    moving = min(loss.max_prior_points or prior_points, prior_points)
    return float(steps) * (moving + min(loss.chamfer_samples, observation_points))


def check_work(overrides: dict[str, Any] | None, *, prior_points: int, observation_points: int) -> None:
    """Bound the total work of a registration: steps x points <= :data:`MAX_REGISTRATION_WORK`
    (each override may be within its own bound and their product still far too much)."""
    work = registration_work(planner_config(overrides), prior_points, observation_points)
    if work > MAX_REGISTRATION_WORK:
        raise ValueError(f"config: the registration would take {work:.3g} point-steps (optimisation steps x "
                         f"points per step, {prior_points} prior and {observation_points} observation points); "
                         f"the limit is {MAX_REGISTRATION_WORK:.0e}: lower the iterations or the samples")


# ------------------------------------------------------------------------------------------
# Registration and plan


@_portable
def register_task(prior: np.ndarray, observation: np.ndarray, overrides: dict[str, Any] | None):
    """Register ``prior (N, 3)`` onto ``observation (M, 3)`` and inflate: the approximation P~+
    (:func:`tpvp.planner.approximate`)."""
    from tpvp.planner import approximate

    return approximate(prior, observation, planner_config(overrides))


@_portable
def plan_task(prior: np.ndarray | None, observation: np.ndarray, view_space, *, visited: list[str],
              current_view: str | None, forbidden: list[str], view_costs: dict[str, float] | None,
              overrides: dict[str, Any] | None, registration=None, registration_scale: float | None = None,
              camera=None):
    """One planning cycle: ``(approximation, plan)``, :func:`tpvp.planner.approximate` (skipping
    the registration when ``registration`` is given) then :func:`~tpvp.planner.plan_on_approximation`.

    A stored ``registration`` comes without its prior: an 'auto' plant scale is then the one it
    was made at (``registration_scale``), not one measured anew on the warped prior."""
    from tpvp.planner import approximate, plan_on_approximation

    cfg = planner_config(overrides)
    if registration is not None and registration_scale and cfg.plant_scale == "auto":
        cfg = cfg.model_copy(update={"plant_scale": float(registration_scale)})
    approximation = approximate(prior, observation, cfg, registration=registration)
    plan = plan_on_approximation(approximation, view_space, visited=visited, current_view=current_view,
                                 forbidden=forbidden, view_costs=view_costs, config=cfg, camera=camera)
    return approximation, plan


# ------------------------------------------------------------------------------------------
# Next best view


@_portable
def nbv_task(prior: np.ndarray | None, observation: np.ndarray, view_space, visited: list[str], method: str,
             camera=None, plant_scale: float | str = "auto", forbidden: list[str] = ()):
    """One next-best view (:func:`tpvp.nbv.next_best_view`): prior-guided or by information gain;
    ``forbidden`` views are never chosen."""
    from tpvp.nbv import next_best_view

    return next_best_view(method, prior, observation, view_space, visited, forbidden=forbidden, camera=camera,
                          plant_scale=plant_scale)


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


# ------------------------------------------------------------------------------------------
# Crop rows


@_portable
def row_plan_task(plants: list[tuple[str, np.ndarray, np.ndarray]], observation: np.ndarray, view_space, *,
                  visited: list[str], current_view: str | None, forbidden: list[str],
                  view_costs: dict[str, float] | None, overrides: dict[str, Any] | None, row: dict[str, Any],
                  camera=None):
    """One row cycle (:func:`tpvp.rows.plan_row`) of ``plants`` ``(id, prior (N, 3), position (3,))``;
    ``row`` holds the :class:`~tpvp.rows.RowConfig` fields besides the planner's."""
    from tpvp.rows import RowConfig, RowPlant, plan_row

    config = RowConfig(planner=planner_config(overrides), **row)
    plan = plan_row([RowPlant(i, prior, position) for i, prior, position in plants], observation, view_space,
                    visited=visited, current_view=current_view, forbidden=forbidden, view_costs=view_costs,
                    config=config, camera=camera)
    return plan


@_portable
def row_nbv_task(plants: list[tuple[str, np.ndarray, np.ndarray]], observation: np.ndarray, view_space, *,
                 visited: list[str], forbidden: list[str], camera=None):
    """The row's next-best view (:func:`tpvp.rows.row_next_best_view`) of ``plants``
    ``(id, prior (N, 3), position (3,))``."""
    from tpvp.rows import RowPlant, row_next_best_view

    return row_next_best_view([RowPlant(i, prior, position) for i, prior, position in plants], observation,
                              view_space, visited, forbidden=forbidden, camera=camera)
