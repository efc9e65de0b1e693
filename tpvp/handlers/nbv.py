"""The next-best view of a plant: prior-guided, or by information gain on a first cycle."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from .backend import Backend
from .candidates import Candidates
from .storage import RecordNotFound

if TYPE_CHECKING:
    from tpvp.nbv import NBVChoice
    from tpvp.viewspace import View

__all__ = ["ChosenView", "NBVRequest", "next_best_view"]


@dataclass(frozen=True, eq=False)
class NBVRequest:
    """The next view of ``plant_id`` among ``candidates`` after the ``visited`` ones, never a
    ``forbidden`` one, by ``method`` (``prior_guided`` needs the plant's prior;
    ``information_gain`` does not), from ``observation`` (N, 3) metres or scan ``scan_id``."""

    plant_id: str
    candidates: Candidates
    observation: np.ndarray | None = None
    scan_id: str | None = None
    visited: Sequence[str] = ()
    forbidden: Sequence[str] = ()
    method: str = "prior_guided"
    camera: Any = None
    plant_scale: float | str = "auto"


@dataclass(frozen=True, eq=False)
class ChosenView:
    """The chosen ``view`` of the candidates and the library's ``choice`` (its gain, every gain)."""

    view: View
    choice: NBVChoice


async def next_best_view(backend: Backend, request: NBVRequest) -> ChosenView:
    """:func:`tpvp.nbv.next_best_view` of the request; ``prior_guided`` on a plant without a
    prior raises :class:`~tpvp.handlers.RecordNotFound` ``plant_not_found``."""
    from tpvp.nbv import next_best_view as choose
    from tpvp.sim.camera import camera_from

    camera = camera_from(request.camera)
    prior = None
    if request.method == "prior_guided":
        stored = await backend.storage.latest_prior(request.plant_id)
        if stored is None:
            raise RecordNotFound("plant", f"plant {request.plant_id!r} not found (prior_guided needs its prior; "
                                 "use method information_gain on a first cycle)")
        prior = stored.points
    observation = await backend.observation(request.plant_id, request.observation, request.scan_id)
    choice = await backend.compute(choose, request.method, prior, observation, request.candidates.space,
                                   list(request.visited), forbidden=request.candidates.forbidden(request.forbidden),
                                   camera=camera, plant_scale=request.plant_scale)
    return ChosenView(request.candidates.space.get(choice.view_id), choice)
