"""Order views into a short open path (no plant needed)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .backend import Backend

__all__ = ["ArmPath", "PathRequest", "arm_path", "path"]


@dataclass(frozen=True)
class PathRequest:
    """The path through ``views`` ``(id, position (3,) metres, orientation (4,) x y z w)`` from
    ``start`` (an id; None: free) by ``metric``, the sphere of ``radius`` (None: the path
    config's) around ``center`` for 'sphere'."""

    views: Sequence[tuple[str, Sequence[float], Sequence[float]]]
    start: str | None = None
    metric: str = "euclidean"
    center: Sequence[float] = (0.0, 0.0, 0.0)
    radius: float | None = None
    arm: Any = None  # a tpvp.arm.plan.ArmRequest (or its fields): order the views for that robot


async def path(backend: Backend, request: PathRequest):
    """Check the views (count, ids, unit orientations) before the work, then
    :func:`tpvp.path.route_views`: a :class:`~tpvp.path.Route`; with ``arm``, an
    :class:`ArmPath` (:func:`arm_path`)."""
    from tpvp.path import check_route_request, route_views
    from tpvp.viewspace import views_of_poses

    ids = [str(v[0]) for v in request.views]
    check_route_request(ids, request.start, backend.limits.max_views)
    # the path uses no orientation, but a non-unit one is the caller's mistake all the same
    views = views_of_poses(list(request.views))
    if request.arm is not None:
        from tpvp.arm.plan import arm_request

        return await backend.compute(arm_path, views, arm_request(request.arm), start=request.start,
                                     center=list(request.center))
    positions = np.array([v[1] for v in request.views], dtype=np.float64).reshape(-1, 3)
    return await backend.compute(route_views, ids, positions, start=request.start, metric=request.metric,
                                 center=list(request.center), radius=request.radius,
                                 max_views=backend.limits.max_views)


@dataclass(frozen=True)
class ArmPath:
    """A path ordered for an arm (:func:`arm_path`): the route, its answer, solve ``seconds``."""

    route: Any
    answer: dict
    start: str | None
    seconds: float

    def summary(self) -> dict:
        """As :meth:`tpvp.path.Route.summary`, the legs' costs in seconds (metric
        ``joint_time``), with the arm's answer under ``arm``."""
        route = self.route
        order = ([self.start] if self.start is not None else []) + list(route.view_ids)
        legs = [{"source": leg.source if leg.source is not None else self.start, "target": leg.target,
                 "cost": float(leg.seconds)} for leg in route.legs if leg.source is not None or self.start is not None]
        return {"order": order, "legs": legs, "total_cost": float(route.total_seconds), "metric": "joint_time",
                "method": route.method, "optimal": False, "arm": self.answer}


def arm_path(views, arm, *, start: str | None, center: Sequence[float]) -> ArmPath:
    """The arm's route through every one of ``views`` (its line of sight aimed at ``center``):
    from the ``start`` view (at its first configuration, or the arm's start configuration) through
    the others, or from the arm's start configuration, or free.

    Raises:
        InputError: ``unreachable_views`` naming each view the arm cannot take and why.
    """
    from tpvp.arm.plan import arm_answer, request_reach, request_start, route_on_arm
    from tpvp.errors import InputError, PlanningError

    try:
        robot, checker, reach = request_reach(arm, views, None, target=np.asarray(center, dtype=np.float64),
                                              radius=0.0)
    except PlanningError as exc:
        raise InputError(f"the robot reaches none of the views: {exc}", code="unreachable_views") from None
    if reach.unreachable:
        raise InputError(f"the robot cannot reach views {sorted(reach.unreachable)}: {reach.unreachable}",
                         code="unreachable_views", details=reach.unreachable)
    others = [v.id for v in views if v.id != start]
    route = route_on_arm(robot, checker, reach, others, start=request_start(arm, reach, start), config=arm.options)
    return ArmPath(route, arm_answer(route, reach), start, route.seconds)
