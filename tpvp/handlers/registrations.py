"""Register a plant's prior onto an observation: the approximation P~+ a plan is made on."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from tpvp.bounds import check_registration_work

from .backend import Backend
from .storage import Record

if TYPE_CHECKING:  # the planner (torch) loads on first use
    from tpvp.cycle import Approximation

__all__ = ["RegisterRequest", "Registered", "register", "store_registration"]


@dataclass(frozen=True, eq=False)
class RegisterRequest:
    """Register prior ``prior_version`` (None: the latest) of ``plant_id`` onto ``observation``
    (N, 3) metres, checked as an uploaded cloud, or onto the fused frames of scan ``scan_id``,
    with the planner ``config`` overrides."""

    plant_id: str
    observation: np.ndarray | None = None
    scan_id: str | None = None
    prior_version: int | None = None
    config: Mapping[str, Any] | None = None


@dataclass(frozen=True, eq=False)
class Registered:
    """The stored registration (the storage's record) and the approximation it keeps."""

    record: Record
    approximation: Approximation


async def register(backend: Backend, request: RegisterRequest) -> Registered:
    """Bound the config, load the prior (before a scan is fused), bound the registration's work,
    register and inflate (:func:`tpvp.cycle.approximate`), store the registration."""
    from tpvp.cycle import approximate

    config = backend.config(request.config)
    prior = await backend.storage.load_prior(request.plant_id, request.prior_version)
    observation = await backend.observation(request.plant_id, request.observation, request.scan_id)
    check_registration_work(config, prior_points=len(prior.points), observation_points=len(observation))
    approximation = await backend.compute(approximate, prior.points, observation, config)
    record = await store_registration(backend, request.plant_id, prior.version, approximation, observation,
                                      scan_id=request.scan_id)
    return Registered(record, approximation)


async def store_registration(backend: Backend, plant_id: str, prior_version: int, approximation: Approximation,
                             observation: np.ndarray, *, scan_id: str | None = None) -> Record:
    """Store an approximation's registration: its figures and its three clouds."""
    summary = {**approximation.summary(), "observation_points": int(len(observation)),
               "approximation_points": int(len(approximation.points)), "scan_id": scan_id}
    return await backend.storage.add_registration(
        plant_id, prior_version, summary, observation=observation,
        warped=np.asarray(approximation.registration.warped, dtype=np.float64), approximation=approximation.points)
