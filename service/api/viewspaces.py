"""Wire view spaces -> the library's :class:`~tpvp.viewspace.ViewSpace` (built in the server,
so a bad view space is refused before it takes a planning slot)."""

from __future__ import annotations

from tpvp.viewspace import ViewSpace, requested_view_space

from ..core.config import Settings
from ..models import ViewSpaceCreate


def build_view_space(spec: ViewSpaceCreate, settings: Settings) -> tuple[ViewSpace, list[str], dict[str, float] | None]:
    """The view space, the ids of unreachable views and the per-view costs (None when none given).

    Too many views or repeated ids raise the library's ``InputError`` (422 ``too_many_views`` /
    ``invalid_views``); a builder that cannot place its views raises ``ValueError`` (422)."""
    views = spec.views or ()
    space = requested_view_space(
        preset=spec.preset, n=spec.n, radius=spec.radius, center=spec.center,
        poses=[(v.id, v.position, v.orientation) for v in views] if spec.views is not None else None,
        builder=None if spec.builder is None else spec.builder.kind,
        builder_params=None if spec.builder is None else spec.builder.params(), max_views=settings.max_views)
    forbidden = [v.id for v in views if not v.reachable]
    costs = {v.id: float(v.cost) for v in views if v.cost is not None} or None
    return space, forbidden, costs
