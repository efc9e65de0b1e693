"""Crop rows: one plan, or one next-best view, for every plant of a row segment."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from tpvp.bounds import check_registration_work

from .backend import Backend
from .candidates import Candidates
from .storage import Record, StoredPrior

if TYPE_CHECKING:  # the planner (torch) loads on first use
    from tpvp.nbv import NBVChoice
    from tpvp.rows import RowPlan, RowPlant
    from tpvp.viewspace import View, ViewSpace

__all__ = ["RowChosenView", "RowMember", "RowNBVRequest", "RowPlanRequest", "RowPlanned", "plan_row",
           "row_next_best_view"]

#: Views of a row view space that does not say (:func:`tpvp.rows.row_view_space`'s default).
ROW_SPACE_VIEWS = 1000


@dataclass(frozen=True)
class RowMember:
    """A plant of a row: its id and where it stands (3,) metres (None: from its prior,
    :func:`tpvp.row_inputs.plant_position`)."""

    id: str
    position: Sequence[float] | None = None


@dataclass(frozen=True, eq=False)
class RowNBVRequest:
    """A row's ``plants`` (their latest priors), the row ``observation`` (N, 3) metres, and the
    candidates: exactly one of ``candidates`` or ``row_space``, the parameters of
    :func:`tpvp.row_inputs.row_space`; ``visited`` and ``forbidden`` view ids, the ``camera``."""

    plants: Sequence[RowMember]
    observation: np.ndarray
    candidates: Candidates | None = None
    row_space: Mapping[str, Any] | None = None
    visited: Sequence[str] = ()
    forbidden: Sequence[str] = ()
    camera: Any = None


@dataclass(frozen=True, eq=False)
class RowPlanRequest(RowNBVRequest):
    """A row's plan: as :class:`RowNBVRequest`, with the ``current_view``, the planner ``config``
    overrides and the :class:`~tpvp.rows.RowConfig` fields the request sets."""

    current_view: str | None = None
    config: Mapping[str, Any] | None = None
    target_coverage: float | None = None
    split_distance: float | None = None
    overlap_distance: float | None = None
    monotone: bool = False


@dataclass(frozen=True, eq=False)
class RowPlanned:
    """The stored row plan (the storage's record) and the library's :class:`~tpvp.rows.RowPlan`."""

    record: Record
    plan: RowPlan


@dataclass(frozen=True, eq=False)
class RowChosenView:
    """The row's chosen ``view``, the library's ``choice`` and each plant's prior version."""

    view: View
    choice: NBVChoice
    prior_versions: dict[str, int]


@dataclass(frozen=True, eq=False)
class _Row:
    """A row request's inputs, checked: ``(id, prior, position)`` per plant, the candidates,
    every forbidden id and the camera."""

    plants: list[tuple[str, StoredPrior, Any]]
    space: ViewSpace
    forbidden: list[str]
    costs: Mapping[str, float] | None
    camera: Any

    def members(self) -> list[RowPlant]:
        from tpvp.rows import RowPlant

        return [RowPlant(i, prior.points, position) for i, prior, position in self.plants]

    def versions(self) -> dict[str, int]:
        return {i: prior.version for i, prior, _ in self.plants}


async def plan_row(backend: Backend, request: RowPlanRequest) -> RowPlanned:
    """One cycle of a row segment (:func:`tpvp.rows.plan_row`), every plant from its latest
    prior; nothing is stored when the row is refused."""
    from tpvp.row_inputs import ROW_FIELDS, row_settings
    from tpvp.rows import RowConfig, plan_row as plan

    config = backend.config(request.config)
    row = await _row(backend, request, config)
    settings = row_settings({name: getattr(request, name) for name in ROW_FIELDS}, request.config)
    result = await backend.compute(
        plan, row.members(), request.observation, row.space, visited=list(request.visited),
        current_view=request.current_view, forbidden=row.forbidden, view_costs=row.costs,
        config=RowConfig(planner=config, monotone=request.monotone, **settings), camera=row.camera)
    summary = {**result.summary({i: position for i, _, position in row.plants}), "monotone": request.monotone}
    versions = row.versions()
    summary["plants"] = [{**p, "prior_version": versions[p["plant_id"]]} for p in summary["plants"]]
    return RowPlanned(await backend.storage.add_row_plan(summary), result)


async def row_next_best_view(backend: Backend, request: RowNBVRequest) -> RowChosenView:
    """The row's next-best view (:func:`tpvp.rows.row_next_best_view`) from every plant's latest prior."""
    from tpvp.rows import row_next_best_view as choose

    row = await _row(backend, request, None)
    choice = await backend.compute(choose, row.members(), request.observation, row.space, list(request.visited),
                                   forbidden=row.forbidden, camera=row.camera)
    return RowChosenView(row.space.get(choice.view_id), choice, row.versions())


async def _row(backend: Backend, request: RowNBVRequest, config: Any) -> _Row:
    """The checked inputs of a row request, refused before any planning: too many plants or
    views, a bad camera, a plant without a prior, a prior over the registration's work bound of
    ``config`` (None: no registration)."""
    from tpvp.limits import check_row_plants, check_view_count
    from tpvp.row_inputs import plant_position, row_space
    from tpvp.sim.camera import camera_from

    check_row_plants([p.id for p in request.plants], backend.limits.max_row_plants)
    if request.candidates is None:
        check_view_count(int(request.row_space.get("n", ROW_SPACE_VIEWS)), backend.limits.max_views)
    camera = camera_from(request.camera)
    plants = []
    for member in request.plants:
        prior = await backend.storage.load_prior(member.id, None)
        plants.append((member.id, prior, plant_position(prior.points) if member.position is None else member.position))
    if config is not None:  # the registration bound holds for each plant
        for _, prior, _ in plants:
            check_registration_work(config, prior_points=len(prior.points),
                                    observation_points=len(request.observation))
    if request.candidates is not None:
        candidates = request.candidates
        return _Row(plants, candidates.space, candidates.forbidden(request.forbidden), candidates.costs, camera)
    space = row_space(request.row_space, [p[2] for p in plants], [p[1].points for p in plants])
    return _Row(plants, space, list(request.forbidden), None, camera)
