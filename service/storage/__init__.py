"""Persistence of the service: plants' prior histories, registrations, plans, keys, idempotency."""

from .store import (IdempotentResult, KeyRecord, NotFound, PlanRecord, PlantRecord, PreconditionFailed,
                    PreconditionRequired, PriorVersionRecord, RegistrationRecord, Store, StoreError)

__all__ = ["IdempotentResult", "KeyRecord", "NotFound", "PlanRecord", "PlantRecord", "PreconditionFailed",
           "PreconditionRequired", "PriorVersionRecord", "RegistrationRecord", "Store", "StoreError"]
