"""Order views into a short open path (no plant needed)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .backend import Backend

__all__ = ["PathRequest", "path"]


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


async def path(backend: Backend, request: PathRequest):
    """Check the views (count, ids, unit orientations) before the work, then
    :func:`tpvp.path.route_views`: a :class:`~tpvp.path.Route`."""
    from tpvp.path import check_route_request, route_views
    from tpvp.viewspace import views_of_poses

    ids = [str(v[0]) for v in request.views]
    check_route_request(ids, request.start, backend.limits.max_views)
    # the path uses no orientation, but a non-unit one is the caller's mistake all the same
    views_of_poses(list(request.views))
    positions = np.array([v[1] for v in request.views], dtype=np.float64).reshape(-1, 3)
    return await backend.compute(route_views, ids, positions, start=request.start, metric=request.metric,
                                 center=list(request.center), radius=request.radius,
                                 max_views=backend.limits.max_views)
