"""Wire view spaces -> the library's :class:`~tpvp.viewspace.ViewSpace` (built in the server,
so a bad view space is refused before it takes a planning slot)."""

from __future__ import annotations

import functools

import numpy as np

from tpvp.viewspace import PAPER_VIEW_RADIUS, View, ViewSpace, build, by_name, repeated_ids

from ..core.config import Settings
from ..errors import APIError
from ..models import ViewSpaceCreate


@functools.lru_cache(maxsize=64)
def _preset(name: str, n: int | None, radius: float, center: tuple[float, ...]) -> ViewSpace:
    """A preset view space, built once per process (15 ms each for the paper's hemisphere)."""
    return by_name(name, n=n, radius=radius, center=center)


def check_view_ids(ids: list[str], start: str | None = None) -> None:
    """422 ``invalid_views`` unless the view ids are unique and ``start`` (if given) is one of them.

    (Rules a JSON schema cannot state, so they are semantic checks here, not validation errors.)"""
    repeated = repeated_ids(ids)
    if repeated:
        raise APIError(422, "invalid_views", f"view ids must be unique; repeated: {', '.join(repeated[:5])}")
    if start is not None and start not in ids:
        raise APIError(422, "invalid_views", f"start {start!r} is not the id of one of the views")


def build_view_space(spec: ViewSpaceCreate, settings: Settings) -> tuple[ViewSpace, list[str], dict[str, float] | None]:
    """The view space, the ids of unreachable views and the per-view costs (None when none given)."""
    if spec.builder is not None:
        count = spec.builder.n
    else:
        count = spec.n if spec.preset is not None else len(spec.views or ())
    if count is not None and count > settings.max_views:
        raise APIError(422, "too_many_views", f"{count} views exceed the limit of {settings.max_views}")
    if spec.builder is not None:  # a ValueError (e.g. no room left by the clearance) is a 422
        return build(spec.builder.kind, **spec.builder.params()), [], None
    if spec.preset is not None:
        radius = spec.radius if spec.radius is not None else PAPER_VIEW_RADIUS
        space = _preset(spec.preset, spec.n, float(radius), tuple(float(c) for c in spec.center))
        if len(space) > settings.max_views:
            raise APIError(422, "too_many_views", f"{len(space)} views exceed the limit of {settings.max_views}")
        return space, [], None
    check_view_ids([v.id for v in spec.views or ()])
    center = np.asarray(spec.center, dtype=np.float64)
    views = []
    for v in spec.views or ():
        q = np.asarray(v.orientation, dtype=np.float64)
        views.append(View(v.id, np.asarray(v.position, dtype=np.float64), q / np.linalg.norm(q)))
    positions = np.array([v.position for v in views])
    radius = spec.radius if spec.radius is not None else float(np.linalg.norm(positions - center, axis=1).mean()) or PAPER_VIEW_RADIUS
    space = ViewSpace(tuple(views), center, radius, "custom")
    forbidden = [v.id for v in spec.views or () if not v.reachable]
    costs = {v.id: float(v.cost) for v in spec.views or () if v.cost is not None} or None
    return space, forbidden, costs
