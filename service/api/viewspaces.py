"""Wire view spaces -> the library's :class:`~tpvp.handlers.Candidates` (built in the server,
so a bad view space is refused before it takes a planning slot)."""

from __future__ import annotations

from tpvp.handlers import Candidates, request_candidates

from ..core.config import Settings
from ..models import ViewSpaceCreate


def build_view_space(spec: ViewSpaceCreate, settings: Settings) -> Candidates:
    """The view space, the ids of its unreachable views and the per-view costs.

    Too many views or repeated ids raise the library's ``InputError`` (422 ``too_many_views`` /
    ``invalid_views``); a builder that cannot place its views raises ``ValueError`` (422)."""
    return request_candidates(
        preset=spec.preset, n=spec.n, radius=spec.radius, center=spec.center,
        views=None if spec.views is None else [v.model_dump() for v in spec.views],
        builder=None if spec.builder is None else spec.builder.kind,
        builder_params=None if spec.builder is None else spec.builder.params(), max_views=settings.max_views)
