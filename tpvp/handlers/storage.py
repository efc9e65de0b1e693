"""What the request handlers read and write: the storage protocol, and idempotency over it.

The service implements :class:`PlanningStorage` over its database and blob store, the SDK's
in-process backend over its dictionaries. Reads raise the storage's own not-found errors (each
adapter reports them as it always has), except :meth:`PlanningStorage.latest_prior`, which
answers None for a plant without a prior. Methods are coroutines so that a server awaits its
storage without blocking; the in-process storage never waits (:func:`tpvp.handlers.run_now`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Awaitable, Callable, Mapping, Protocol, TypeVar

import numpy as np

from tpvp.errors import InputError, TPVPError

__all__ = ["IdempotencyStorage", "PlanningStorage", "Record", "RecordNotFound",
           "StoredPrior", "StoredRegistration", "StoredResult", "idempotent"]

T = TypeVar("T")


@dataclass(frozen=True)
class StoredPrior:
    """One prior version of a plant: its number and points (N, 3) float64, metres."""

    version: int
    points: np.ndarray


@dataclass(frozen=True, eq=False)
class StoredRegistration:
    """A stored registration: the prior version it warped, its ``summary`` (what
    :meth:`tpvp.cycle.Approximation.summary` gives, plus ``observation_points``,
    ``approximation_points`` and ``scan_id``), its observation and warped prior (N, 3), metres."""

    id: str
    prior_version: int
    summary: Mapping[str, Any]
    observation: np.ndarray
    warped: np.ndarray


@dataclass(frozen=True)
class StoredResult:
    """The result kept for an idempotency key, and the digest of the request that made it."""

    digest: str
    result: Any


class Record(Protocol):
    """A stored registration, plan or row plan, as the storage returns it (the handlers read
    only its id)."""

    @property
    def id(self) -> str: ...


class PlanningStorage(Protocol):
    """The priors, scans and registrations a planning request reads, and where its results go."""

    async def load_prior(self, plant_id: str, version: int | None) -> StoredPrior:
        """Prior ``version`` of the plant (None: its latest)."""

    async def latest_prior(self, plant_id: str) -> StoredPrior | None:
        """The plant's latest prior, None when the plant has none."""

    async def scan_observation(self, plant_id: str, scan_id: str) -> np.ndarray:
        """The fused points (N, 3) of a scan of the plant as an observation (fused now when its
        fusion is missing or stale), checked as an uploaded cloud is."""

    async def load_registration(self, plant_id: str, registration_id: str) -> StoredRegistration: ...

    async def add_registration(self, plant_id: str, prior_version: int, summary: Mapping[str, Any], *,
                               observation: np.ndarray, warped: np.ndarray, approximation: np.ndarray) -> Record:
        """Store a registration (``summary`` as :class:`StoredRegistration` has it) and its clouds."""

    async def add_plan(self, plant_id: str, summary: Mapping[str, Any], scene: Mapping[str, Any]) -> Record:
        """Store a plan: ``summary`` is :meth:`tpvp.cycle.Plan.summary` plus ``prior_version`` and
        ``registration_id``; ``scene`` what its 3D page draws (:func:`tpvp.viewer.plan_scene`)."""

    async def add_row_plan(self, summary: Mapping[str, Any]) -> Record:
        """Store a row plan (:meth:`tpvp.rows.RowPlan.summary`, each plant with its
        ``prior_version``, and ``monotone``)."""


class IdempotencyStorage(Protocol):
    """Results kept per ``(scope, key)`` for a while."""

    async def get_idempotent(self, scope: str, key: str) -> StoredResult | None: ...

    async def put_idempotent(self, scope: str, key: str, digest: str, result: Any) -> StoredResult:
        """Keep ``result`` unless a result is kept already (a concurrent request stored first):
        the kept one, either way."""


class RecordNotFound(TPVPError):
    """A record a request needs is not stored (``code``: ``<what>_not_found``)."""

    def __init__(self, what: str, message: str) -> None:
        super().__init__(message)
        self.what = what
        self.code = f"{what}_not_found"

    def __reduce__(self):
        return (type(self), (self.what, str(self)))


async def idempotent(storage: IdempotencyStorage, scope: str, key: str | None, digest: str,
                     compute: Callable[[], Awaitable[T]]) -> tuple[T, bool]:
    """``(result, replayed)``: ``compute()`` once per ``(scope, key)``, later requests with the
    same key get its kept result (``replayed``). The same key with another request (``digest``)
    raises :class:`~tpvp.errors.InputError` ``idempotency_key_reused``; no key computes every time."""
    if key is None:
        return await compute(), False
    kept = await storage.get_idempotent(scope, key)
    if kept is not None:
        return _same_request(kept, digest), True
    result = await compute()
    kept = await storage.put_idempotent(scope, key, digest, result)
    return _same_request(kept, digest), kept.result is not result


def _same_request(kept: StoredResult, digest: str) -> Any:
    if kept.digest != digest:
        raise InputError("this Idempotency-Key was used with a different request body", "idempotency_key_reused")
    return kept.result
