"""Bounds on the settings of one planning request, and on the work of its registration.

The config models carry the bounds as pydantic constraints (``le`` / ``ge`` on each field, from
the constants here), so a config is bounded wherever it is built: by the service, by the SDK's
in-process backend, by a script. Two bounds depend on the request, not the setting alone:

- a time limit (a field marked :data:`REQUEST_TIME_LIMIT`) that a request sets may not exceed
  the request's own compute-time limit (:func:`tpvp.handlers.request_config` checks it);
- a registration's optimisation steps x points per step may not exceed
  :data:`MAX_REGISTRATION_WORK` (:func:`check_registration_work`): each setting may be within
  its bound and their product still far too much.

:func:`bound_message` words a violated bound with the setting's path
(``config.setcover.num_workers=64 exceeds 16``), as the service has always answered.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

__all__ = ["MAX_COUNT", "MAX_ITERATIONS", "MAX_MAGNITUDE", "MAX_REGISTRATION_WORK", "MAX_WORKERS", "MIN_GRID_M",
           "REQUEST_TIME_LIMIT", "bound_message", "check_registration_work", "registration_work"]

#: Most optimisation iterations, or loss evaluations per iteration, a setting may ask for.
MAX_ITERATIONS = 5000
#: Most samples, points or views a setting may ask for.
MAX_COUNT = 1_000_000
#: Most worker threads of one stage.
MAX_WORKERS = 16
#: Finest grid or node spacing a setting may ask for, metres.
MIN_GRID_M = 0.001
#: Largest magnitude of any numeric setting (counts included).
MAX_MAGNITUDE = 1e6

#: Most registration work one request may ask for: optimisation steps x points per step (the
#: `released` profile on a 500 000-point prior fits; the default profile needs 840 000).
MAX_REGISTRATION_WORK = 1.6e8


class RequestTimeLimit:
    """Field metadata of a time limit, seconds, that a request may not set above its own
    compute-time limit: ``time_limit_s: Annotated[float, REQUEST_TIME_LIMIT] = Field(...)``."""

    def __repr__(self) -> str:
        return "REQUEST_TIME_LIMIT"


REQUEST_TIME_LIMIT = RequestTimeLimit()

_BOUND_ERRORS = frozenset({"greater_than", "greater_than_equal", "less_than", "less_than_equal", "finite_number"})


def bound_message(path: str, error: Mapping[str, Any]) -> str | None:
    """The wording of a bound of this module that ``error`` (one of pydantic's validation errors,
    for the setting at ``path``) violates, or None when it is another error.

    As before the bounds lived on the models: a value that is not finite, or beyond
    :data:`MAX_MAGNITUDE`, is named so whatever constraint caught it; then the iteration and
    worker caps and the finest grid.
    """
    value = error.get("input")
    if error.get("type") not in _BOUND_ERRORS or isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    bound = next(iter((error.get("ctx") or {}).values()), None)
    if not math.isfinite(value):
        return f"{path} must be finite"
    if abs(value) > MAX_MAGNITUDE:
        largest = f"{MAX_MAGNITUDE:.0e}".replace("e+0", "e")
        return f"{path}={value:g} is out of range (|value| <= {largest})"
    if error["type"] == "less_than_equal" and bound in (MAX_ITERATIONS, MAX_WORKERS):
        return f"{path}={value:g} exceeds {bound}"
    if error["type"] == "greater_than_equal" and bound == MIN_GRID_M:
        return f"{path}={value:g} is below the smallest grid of {MIN_GRID_M:g} m"
    return None


def registration_work(config: Any, prior_points: int, observation_points: int) -> float:
    """Optimisation steps x points per step of one registration with ``config`` (a
    :class:`~tpvp.cycle.PlannerConfig`): the count :data:`MAX_REGISTRATION_WORK` bounds."""
    if config.registration_mode != "nonrigid":
        return 0.0
    optimiser, loss = config.registration.optimiser, config.registration.loss
    steps = optimiser.iterations
    if optimiser.method == "lbfgs":
        steps = (steps + optimiser.coarse_iterations) * (optimiser.inner_evaluations or optimiser.inner_iterations)
    moving = min(loss.max_prior_points or prior_points, prior_points)
    return float(steps) * (moving + min(loss.chamfer_samples, observation_points))


def check_registration_work(config: Any, *, prior_points: int, observation_points: int) -> None:
    """ValueError when registering ``prior_points`` onto ``observation_points`` with ``config``
    would exceed :data:`MAX_REGISTRATION_WORK`."""
    work = registration_work(config, prior_points, observation_points)
    if work > MAX_REGISTRATION_WORK:
        raise ValueError(f"config: the registration would take {work:.3g} point-steps (optimisation steps x "
                         f"points per step, {prior_points} prior and {observation_points} observation points); "
                         f"the limit is {MAX_REGISTRATION_WORK:.0e}: lower the iterations or the samples")
