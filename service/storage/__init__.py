"""Persistence of the service: metadata in SQL (plants' prior histories, registrations, plans, keys,
idempotency) and the clouds in a content-addressed blob store (filesystem or S3)."""

from .blobs import BlobCorrupt, BlobMissing, BlobStore, BlobUnavailable, FileBlobStore, S3BlobStore, open_blob_store
from .store import (GcReport, IdempotentResult, KeyRecord, NotFound, PlanRecord, PlantRecord, PreconditionFailed,
                    PreconditionRequired, PriorVersionRecord, RegistrationRecord, Retention, RowPlanRecord, Store, StoreError)

__all__ = ["BlobCorrupt", "BlobMissing", "BlobStore", "BlobUnavailable", "FileBlobStore", "GcReport",
           "IdempotentResult", "KeyRecord", "NotFound", "PlanRecord", "PlantRecord", "PreconditionFailed",
           "PreconditionRequired", "PriorVersionRecord", "RegistrationRecord", "Retention", "RowPlanRecord", "S3BlobStore", "Store",
           "StoreError", "open_blob_store"]
