"""A request's candidate views: its view space, the views it may not use and their costs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from tpvp.viewspace import ViewSpace, requested_view_space

__all__ = ["Candidates", "request_candidates"]


@dataclass(frozen=True, eq=False)
class Candidates:
    """The ``space`` of a request, the ids of its ``unreachable`` views (forbidden, besides the
    request's own ``forbidden``) and per-view ``costs`` (None when none is given)."""

    space: ViewSpace
    unreachable: tuple[str, ...] = ()
    costs: Mapping[str, float] | None = None

    def forbidden(self, also: Sequence[str] = ()) -> list[str]:
        """The unreachable views, then ``also``: every view a plan or next-best view may not use."""
        return [*self.unreachable, *also]


def request_candidates(*, preset: str | None = None, n: int | None = None, radius: float | None = None,
                       center: Sequence[float] = (0.0, 0.0, 0.0), views: Sequence[Mapping[str, Any]] | None = None,
                       builder: str | None = None, builder_params: Mapping[str, Any] | None = None,
                       max_views: int | None = None) -> Candidates:
    """The candidates of a request's ``view_space``: :func:`tpvp.viewspace.requested_view_space` of
    a preset, a builder or explicit ``views`` (mappings of ``id``, ``position``, ``orientation``
    and optionally ``reachable`` (default true) and ``cost``), which name the unreachable views
    and the costs."""
    space = requested_view_space(
        preset=preset, n=n, radius=radius, center=center, builder=builder,
        builder_params=None if builder_params is None else dict(builder_params), max_views=max_views,
        poses=None if views is None else [(v["id"], v["position"], v["orientation"]) for v in views])
    unreachable = tuple(v["id"] for v in views or () if v.get("reachable", True) is False)
    costs = {v["id"]: float(v["cost"]) for v in views or () if v.get("cost") is not None}
    return Candidates(space, unreachable, costs or None)
