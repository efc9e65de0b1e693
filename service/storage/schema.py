"""The versioned relational schema of the store (SQLAlchemy Core tables).

``SCHEMA_VERSION`` counts schema changes; :data:`MIGRATIONS` holds, for each version above 1, the
statements that bring a store from the previous version. The store applies them at start-up
(``Store.migrate``); a step that has to move data (version 2: the clouds leave the database for
the blob store) is Python code in the store, run between the statements that add the new columns
and the ones that drop the old.

The clouds themselves are not in SQL: a row holds the blob key (``<namespace>/<sha256>``, see
``tpvp_service.storage.blobs``), the stored size and the metadata.
"""

from __future__ import annotations

from sqlalchemy import (BigInteger, Column, DateTime, Float, Integer, MetaData,
                        String, Table, Text, ForeignKeyConstraint, Index)

SCHEMA_VERSION = 4

metadata = MetaData()


# The columns many tables share, defined once: who owns a row, when it was written, blob keys.
def _tenant(**kw) -> Column:
    return Column("tenant", String(64), **kw)


def _plant_id(**kw) -> Column:
    return Column("plant_id", String(64), **kw)


def _id() -> Column:
    return Column("id", String(40), primary_key=True)


def _time(name: str = "created_at", *, nullable: bool = False) -> Column:
    return Column(name, DateTime(timezone=True), nullable=nullable)


def _blob_key(name: str = "blob_key", *, nullable: bool = False) -> Column:
    return Column(name, String(140), nullable=nullable)


def _of_plant() -> ForeignKeyConstraint:
    """A row that goes when its plant's row goes."""
    return ForeignKeyConstraint(["tenant", "plant_id"], ["plants.tenant", "plants.plant_id"], ondelete="CASCADE")


def of_plant(table: Table, tenant: str, plant_id: str) -> tuple:
    """The conditions that select one plant's rows of ``table``."""
    return table.c.tenant == tenant, table.c.plant_id == plant_id


schema_version = Table(
    "tpvp_schema", metadata,
    Column("version", Integer, primary_key=True),
    _time("applied_at"),
)

api_keys = Table(
    "api_keys", metadata,
    Column("id", String(32), primary_key=True),
    _tenant(nullable=False),
    Column("name", String(128), nullable=True),
    Column("prefix", String(16), nullable=False),
    Column("key_hash", String(64), nullable=False, unique=True),
    _time(),
    _time("revoked_at", nullable=True),
)

plants = Table(
    "plants", metadata,
    _tenant(primary_key=True),
    _plant_id(primary_key=True),
    _time(),
    _time("updated_at"),
    Column("latest_version", Integer, nullable=False),
    Column("latest_registration_id", String(40), nullable=True),
    Column("latest_plan_id", String(40), nullable=True),
)

prior_versions = Table(
    "prior_versions", metadata,
    _tenant(primary_key=True),
    _plant_id(primary_key=True),
    Column("version", Integer, primary_key=True),
    _time(),
    Column("label", String(128), nullable=True),
    Column("point_count", BigInteger, nullable=False),
    Column("min_x", Float, nullable=False), Column("min_y", Float, nullable=False), Column("min_z", Float, nullable=False),
    Column("max_x", Float, nullable=False), Column("max_y", Float, nullable=False), Column("max_z", Float, nullable=False),
    Column("sha256", String(64), nullable=False),  # of the points as little-endian float64
    _blob_key(),  # zlib-compressed .npy, float32 when lossless
    Column("stored_bytes", BigInteger, nullable=False),
    _of_plant(),
)

registrations = Table(
    "registrations", metadata,
    _id(),
    _tenant(nullable=False),
    _plant_id(nullable=False),
    Column("prior_version", Integer, nullable=False),
    _time(),
    Column("result", Text, nullable=False),  # JSON of the public fields
    _blob_key(),  # one cloud holding warped, observation, inflation
    Column("layout", Text, nullable=False),  # JSON {"warped": [start, stop], "observation": ..., "approximation": ...}
    Column("stored_bytes", BigInteger, nullable=False),
    _of_plant(),
    Index("ix_registrations_plant", "tenant", "plant_id", "created_at"),
)

plans = Table(
    "plans", metadata,
    _id(),
    _tenant(nullable=False),
    _plant_id(nullable=False),
    _time(),
    Column("result", Text, nullable=False),  # JSON of PlanPublic
    _of_plant(),
    Index("ix_plans_plant", "tenant", "plant_id", "created_at"),
)

# Plans of a crop-row segment (several plants at once): a tenant's record of a pass, kept when a
# plant it names is deleted (the plants are listed in the result).
row_plans = Table(
    "row_plans", metadata,
    _id(),
    _tenant(nullable=False),
    _time(),
    Column("result", Text, nullable=False),  # JSON of RowPlanPublic
    Index("ix_row_plans_tenant", "tenant", "created_at"),
)

# Scans: one cycle's depth frames of one plant and their fusion. A scan belongs to (tenant,
# plant_id) without needing the plant's row (a first cycle has no prior yet); deleting the plant
# deletes its scans. ``fusion`` is the JSON of the last fusion (the frames it covered are
# ``fused_frames``, the first ones: frames are only ever appended), its points and mesh blobs.
scans = Table(
    "scans", metadata,
    _id(),
    _tenant(nullable=False),
    _plant_id(nullable=False),
    _time(),
    Column("label", String(128), nullable=True),
    Column("camera", Text, nullable=False),  # JSON of the scan's camera (tpvp Camera.to_dict)
    Column("depth_scale", Float, nullable=False),  # metres per unit of 16-bit images
    Column("fusion_config", Text, nullable=False),  # JSON of the partial FusionConfig overrides
    Column("frame_count", Integer, nullable=False),
    Column("fused_frames", Integer, nullable=True),  # frames the stored fusion covers (NULL: never fused)
    Column("fusion", Text, nullable=True),  # JSON of the fusion's summary
    _blob_key("points_key", nullable=True),  # the fused points (a cloud blob)
    _blob_key("mesh_key", nullable=True),  # the fused mesh (binary PLY)
    Column("fused_bytes", BigInteger, nullable=True),
    Index("ix_scans_plant", "tenant", "plant_id", "created_at"),
)

# One depth frame of a scan: its depth in metres (zlib float32 .npy blob) and what was sent with it.
scan_frames = Table(
    "scan_frames", metadata,
    Column("scan_id", String(40), primary_key=True),
    Column("frame_index", Integer, primary_key=True),  # 0, 1, ... in upload order
    _tenant(nullable=False),
    _plant_id(nullable=False),
    _time(),
    Column("meta", Text, nullable=False),  # JSON: view_id, camera, position and orientation as sent, pose, sizes
    _blob_key(),
    Column("stored_bytes", BigInteger, nullable=False),
    ForeignKeyConstraint(["scan_id"], ["scans.id"], ondelete="CASCADE"),
)

#: Every column that holds a blob key: a blob one of them names is never collected.
BLOB_REFERENCES = ((prior_versions, "blob_key"), (registrations, "blob_key"), (scan_frames, "blob_key"),
                   (scans, "points_key"), (scans, "mesh_key"))

# A tenant's own retention (NULL: keep all of that kind / no age limit); tenants without a row
# get the service's default (the TPVP_KEEP_* settings).
tenant_retention = Table(
    "tenant_retention", metadata,
    _tenant(primary_key=True),
    Column("prior_versions", Integer, nullable=True),
    Column("prior_max_age_s", Float, nullable=True),
    Column("registrations", Integer, nullable=True),
    Column("registration_max_age_s", Float, nullable=True),
    Column("plans", Integer, nullable=True),
    _time("updated_at"),
)

idempotency = Table(
    "idempotency", metadata,
    _tenant(primary_key=True),
    Column("scope", String(160), primary_key=True),
    Column("key", String(128), primary_key=True),
    Column("body_hash", String(64), nullable=False),
    Column("status", Integer, nullable=False),
    Column("response", Text, nullable=False),
    _time(),
)

# version -> (statements before the data step, statements after it) that migrate a store from
# version - 1. Version 2 moves the clouds to the blob store (``migration.move_clouds_to_blobs``);
# version 3 adds the row plans, version 4 the scans.
MIGRATIONS: dict[int, tuple[tuple[str, ...], tuple[str, ...]]] = {
    2: (("ALTER TABLE prior_versions ADD COLUMN blob_key VARCHAR(140)",
         "ALTER TABLE prior_versions ADD COLUMN stored_bytes BIGINT",
         "ALTER TABLE registrations ADD COLUMN blob_key VARCHAR(140)",
         "ALTER TABLE registrations ADD COLUMN layout TEXT",
         "ALTER TABLE registrations ADD COLUMN stored_bytes BIGINT"),
        ("ALTER TABLE prior_versions DROP COLUMN cloud",
         "ALTER TABLE registrations DROP COLUMN observation",
         "ALTER TABLE registrations DROP COLUMN warped",
         "ALTER TABLE registrations DROP COLUMN approximation")),
    # Version 3 adds the table ``row_plans``; ``metadata.create_all`` creates it before the steps
    # run, so the step itself has no statement.
    3: ((), ()),
    # Version 4 adds the tables ``scans`` and ``scan_frames`` (created the same way).
    4: ((), ()),
}

#: The version-1 columns that held the clouds in the database (read once by the migration).
V1_PRIOR_CLOUD = "cloud"
V1_REGISTRATION_CLOUDS = ("observation", "warped", "approximation")
