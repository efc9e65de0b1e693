"""Persistence of the service: metadata in SQL (plants' prior histories, registrations, plans, scans,
keys, idempotency) and the clouds in a content-addressed blob store (filesystem or S3)."""

from .blobs import BlobCorrupt, BlobMissing, BlobStore, BlobUnavailable, FileBlobStore, S3BlobStore, open_blob_store
from .errors import FusionStale, NotFused
from .store import (FrameRecord, GcReport, IdempotentResult, KeyRecord, NotFound, PlanRecord, PlantRecord,
                    PreconditionFailed, PreconditionRequired, PriorVersionRecord, RegistrationRecord, Retention,
                    RowPlanRecord, ScanRecord, Store, StoreError)

__all__ = ["BlobCorrupt", "BlobMissing", "BlobStore", "BlobUnavailable", "FileBlobStore", "FrameRecord", "FusionStale",
           "GcReport", "IdempotentResult", "KeyRecord", "NotFound", "NotFused", "PlanRecord", "PlantRecord",
           "PreconditionFailed", "PreconditionRequired", "PriorVersionRecord", "RegistrationRecord", "Retention",
           "RowPlanRecord", "S3BlobStore", "ScanRecord", "Store", "StoreError", "open_blob_store"]
