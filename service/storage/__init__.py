"""Persistence of the service: metadata in SQL (plants' prior histories, registrations, plans, scans,
keys, idempotency) and the clouds in a content-addressed blob store (filesystem or S3).

:class:`Store` is the facade; each concern lives in a module of its own (``priors``,
``registrations``, ``plans``, ``scans``, ``keys``, ``retention``, ``garbage``, ``idempotency``,
``migration``) over the shared ``backend`` (engine, transactions, blob store).
"""

from .blobs import BlobCorrupt, BlobMissing, BlobStore, BlobUnavailable, FileBlobStore, S3BlobStore, open_blob_store
from .errors import FusionStale, NotFound, NotFused, PreconditionFailed, PreconditionRequired, StoreError
from .garbage import GcReport
from .idempotency import IdempotentResult
from .keys import KeyRecord
from .plans import PlanRecord, RowPlanRecord
from .priors import PlantRecord, PriorVersionRecord
from .registrations import RegistrationRecord
from .retention import Retention
from .scans import FrameRecord, ScanRecord
from .store import Store

__all__ = ["BlobCorrupt", "BlobMissing", "BlobStore", "BlobUnavailable", "FileBlobStore", "FrameRecord", "FusionStale",
           "GcReport", "IdempotentResult", "KeyRecord", "NotFound", "NotFused", "PlanRecord", "PlantRecord",
           "PreconditionFailed", "PreconditionRequired", "PriorVersionRecord", "RegistrationRecord", "Retention",
           "RowPlanRecord", "S3BlobStore", "ScanRecord", "Store", "StoreError", "open_blob_store"]
