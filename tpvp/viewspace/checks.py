"""A request's view space and view ids, checked: unit quaternions from outside, unique ids, the
visited / forbidden / current views and per-view costs of a planning cycle, and the view space a
request describes (a preset, explicit poses or a builder).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from tpvp.viewspace.samplers import build, by_name
from tpvp.viewspace.types import PAPER_VIEW_RADIUS, View, ViewSpace, as_vector, repeated_ids

#: A quaternion that arrives from outside (a request's view, a frame's pose) whose norm is within
#: this of 1 (relative: float noise, rounding in a file) is normalised; any other is refused.
QUATERNION_TOLERANCE = 1e-3


def unit_quaternion(value, name: str) -> np.ndarray:
    """``value`` as a unit quaternion (x, y, z, w), float64 ``(4,)``.

    A norm within :data:`QUATERNION_TOLERANCE` of 1 is float noise and is divided out; any other
    norm (a zero quaternion, an unnormalised one such as (0, 0, 0, 2)) is a mistake in the input:
    :class:`~tpvp.errors.InputError` ``invalid_orientation`` naming ``name`` and the norm (in
    ``details``). A malformed value (not 4 finite numbers) raises ValueError naming ``name``.
    """
    from tpvp.errors import InputError

    quat = as_vector(value, name, 4)
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        what = "it is the zero quaternion" if norm == 0.0 else f"its norm is {norm:.6g}"
        raise InputError(f"{name} must be a unit quaternion (x, y, z, w); {what} (accepted: within "
                         f"{QUATERNION_TOLERANCE:g} of 1, then normalised)", "invalid_orientation", {"norm": norm})
    return quat / norm


def check_view_ids(ids: Sequence[str], start: str | None = None) -> None:
    """:class:`~tpvp.errors.InputError` ``invalid_views`` unless the ids are unique and ``start``
    (if given) is one of them."""
    from tpvp.errors import InputError

    repeated = repeated_ids(ids)
    if repeated:
        raise InputError(f"view ids must be unique; repeated: {', '.join(repeated[:5])}", "invalid_views")
    if start is not None and start not in ids:
        raise InputError(f"start {start!r} is not the id of one of the views", "invalid_views")


# --------------------------------------------------------------------------------------------
# A planning request's view ids


def view_indices(view_space: ViewSpace, ids: Sequence[str], name: str) -> list[int]:
    """Indices of ``ids`` in ``view_space``; ValueError naming ``name`` for an id not in it."""
    if isinstance(ids, str):
        raise ValueError(f"{name} must be a sequence of view ids, not a single string")
    out = []
    for view_id in ids:
        try:
            out.append(view_space.index(str(view_id)))
        except ValueError:
            raise ValueError(f"{name}: view id {view_id!r} is not in view space "
                             f"{view_space.name!r}") from None
    return out


def view_cost_array(view_space: ViewSpace, view_costs: Mapping[str, float] | None) -> np.ndarray | None:
    """Per-view costs (id -> finite cost > 0; missing ids cost 1) as a ``(V,)`` array, or None."""
    if view_costs is None:
        return None
    costs = np.ones(len(view_space))
    for view_id, value in view_costs.items():
        idx = view_indices(view_space, [view_id], "view_costs")[0]
        value = float(value)
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"view_costs[{view_id!r}] must be finite and > 0, got {value!r}")
        costs[idx] = value
    return costs


@dataclass(frozen=True)
class PlanRequest:
    """A planning cycle's view ids as indices into its view space: the visited and forbidden
    views, the path's start (``current_view``, default the last visited; None: a free start)
    and the per-view costs (None: all 1)."""

    visited: list[int]
    forbidden: list[int]
    start: int | None
    costs: np.ndarray | None


def check_plan_request(view_space: ViewSpace, *, visited: Sequence[str] = (), current_view: str | None = None,
                       forbidden: Sequence[str] = (), view_costs: Mapping[str, float] | None = None) -> PlanRequest:
    """The ids and costs of a planning cycle checked against ``view_space`` (ValueError naming
    what is wrong), so a caller can refuse a bad request before any registration's work."""
    visited_idx = view_indices(view_space, visited, "visited")
    forbidden_idx = view_indices(view_space, forbidden, "forbidden")
    costs = view_cost_array(view_space, view_costs)
    if current_view is None and visited:
        current_view = visited[-1]
    start = None if current_view is None else view_indices(view_space, [current_view], "current_view")[0]
    return PlanRequest(visited_idx, forbidden_idx, start, costs)


# --------------------------------------------------------------------------------------------
# A view space as a request describes it


@functools.lru_cache(maxsize=64)
def _preset(name: str, n: int | None, radius: float, center: tuple[float, ...]) -> ViewSpace:
    """A preset view space, built once per process (15 ms each for the paper's hemisphere)."""
    return by_name(name, n=n, radius=radius, center=center)


def requested_view_space(
    *,
    preset: str | None = None,
    n: int | None = None,
    radius: float | None = None,
    center: Sequence[float] = (0.0, 0.0, 0.0),
    poses: Sequence[tuple[str, Sequence[float], Sequence[float]]] | None = None,
    builder: str | None = None,
    builder_params: dict | None = None,
    max_views: int | None = None,
) -> ViewSpace:
    """The view space of a request: exactly one of a ``preset`` (:func:`by_name` with ``n``,
    ``radius`` (default :data:`PAPER_VIEW_RADIUS`) and ``center``), explicit ``poses`` (``(id,
    position (3,) metres, orientation (4,) x y z w)``, each a unit quaternion within
    :data:`QUATERNION_TOLERANCE` (:func:`unit_quaternion`, then normalised); ``radius``
    default their mean distance from ``center``) or a ``builder`` (:func:`build` with
    ``builder_params``).

    Raises:
        InputError: ``too_many_views`` beyond ``max_views`` (default :data:`tpvp.limits.MAX_VIEWS`),
            ``invalid_views`` on repeated ids, ``invalid_orientation`` on a pose that is not a unit
            quaternion.
        ValueError: On a bad preset, pose or builder parameter.
    """
    from tpvp.limits import MAX_VIEWS, check_view_count

    max_views = MAX_VIEWS if max_views is None else max_views
    if sum(x is not None for x in (preset, poses, builder)) != 1:
        raise ValueError("give exactly one of preset, poses or builder")
    params = dict(builder_params or {})
    wanted = params.get("n") if builder is not None else n if preset is not None else len(poses)
    if wanted is not None:  # before the work of building it
        check_view_count(int(wanted), max_views)
    if builder is not None:
        space = build(builder, **params)
    elif preset is not None:
        space = _preset(preset, n, float(PAPER_VIEW_RADIUS if radius is None else radius),
                        tuple(float(c) for c in center))
    else:
        space = _from_poses(poses, np.asarray(center, dtype=np.float64), radius)
    check_view_count(len(space), max_views)
    return space


def views_of_poses(poses: Sequence[tuple[str, Sequence[float], Sequence[float]]]) -> tuple[View, ...]:
    """The :class:`View` of every request pose ``(id, position (3,) metres, orientation (4,) x y z
    w)``: ids unique (``invalid_views``), each orientation a unit quaternion within
    :data:`QUATERNION_TOLERANCE` (:func:`unit_quaternion`; the error names the pose's index and id)."""
    check_view_ids([str(p[0]) for p in poses])
    views = []
    for index, (view_id, position, orientation) in enumerate(poses):
        name = f"views[{index}] (id {str(view_id)!r})"
        views.append(View(str(view_id), as_vector(position, f"{name} position", 3),
                          unit_quaternion(orientation, f"{name} orientation")))
    return tuple(views)


def _from_poses(poses, center: np.ndarray, radius: float | None) -> ViewSpace:
    views = views_of_poses(poses)
    if radius is None:
        positions = np.array([v.position for v in views])
        radius = float(np.linalg.norm(positions - center, axis=1).mean()) or PAPER_VIEW_RADIUS
    return ViewSpace(views, center, radius, "custom")
