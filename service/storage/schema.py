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

SCHEMA_VERSION = 3

metadata = MetaData()

schema_version = Table(
    "tpvp_schema", metadata,
    Column("version", Integer, primary_key=True),
    Column("applied_at", DateTime(timezone=True), nullable=False),
)

api_keys = Table(
    "api_keys", metadata,
    Column("id", String(32), primary_key=True),
    Column("tenant", String(64), nullable=False),
    Column("name", String(128), nullable=True),
    Column("prefix", String(16), nullable=False),
    Column("key_hash", String(64), nullable=False, unique=True),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("revoked_at", DateTime(timezone=True), nullable=True),
)

plants = Table(
    "plants", metadata,
    Column("tenant", String(64), primary_key=True),
    Column("plant_id", String(64), primary_key=True),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("updated_at", DateTime(timezone=True), nullable=False),
    Column("latest_version", Integer, nullable=False),
    Column("latest_registration_id", String(40), nullable=True),
    Column("latest_plan_id", String(40), nullable=True),
)

prior_versions = Table(
    "prior_versions", metadata,
    Column("tenant", String(64), primary_key=True),
    Column("plant_id", String(64), primary_key=True),
    Column("version", Integer, primary_key=True),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("label", String(128), nullable=True),
    Column("point_count", BigInteger, nullable=False),
    Column("min_x", Float, nullable=False), Column("min_y", Float, nullable=False), Column("min_z", Float, nullable=False),
    Column("max_x", Float, nullable=False), Column("max_y", Float, nullable=False), Column("max_z", Float, nullable=False),
    Column("sha256", String(64), nullable=False),  # of the points as little-endian float64
    Column("blob_key", String(140), nullable=False),  # zlib-compressed .npy, float32 when lossless
    Column("stored_bytes", BigInteger, nullable=False),
    ForeignKeyConstraint(["tenant", "plant_id"], ["plants.tenant", "plants.plant_id"], ondelete="CASCADE"),
)

registrations = Table(
    "registrations", metadata,
    Column("id", String(40), primary_key=True),
    Column("tenant", String(64), nullable=False),
    Column("plant_id", String(64), nullable=False),
    Column("prior_version", Integer, nullable=False),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("result", Text, nullable=False),  # JSON of the public fields
    Column("blob_key", String(140), nullable=False),  # one cloud holding warped, observation, inflation
    Column("layout", Text, nullable=False),  # JSON {"warped": [start, stop], "observation": ..., "approximation": ...}
    Column("stored_bytes", BigInteger, nullable=False),
    ForeignKeyConstraint(["tenant", "plant_id"], ["plants.tenant", "plants.plant_id"], ondelete="CASCADE"),
    Index("ix_registrations_plant", "tenant", "plant_id", "created_at"),
)

plans = Table(
    "plans", metadata,
    Column("id", String(40), primary_key=True),
    Column("tenant", String(64), nullable=False),
    Column("plant_id", String(64), nullable=False),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("result", Text, nullable=False),  # JSON of PlanPublic
    ForeignKeyConstraint(["tenant", "plant_id"], ["plants.tenant", "plants.plant_id"], ondelete="CASCADE"),
    Index("ix_plans_plant", "tenant", "plant_id", "created_at"),
)

# Plans of a crop-row segment (several plants at once): a tenant's record of a pass, kept when a
# plant it names is deleted (the plants are listed in the result).
row_plans = Table(
    "row_plans", metadata,
    Column("id", String(40), primary_key=True),
    Column("tenant", String(64), nullable=False),
    Column("created_at", DateTime(timezone=True), nullable=False),
    Column("result", Text, nullable=False),  # JSON of RowPlanPublic
    Index("ix_row_plans_tenant", "tenant", "created_at"),
)

# A tenant's own retention (NULL: keep all of that kind / no age limit); tenants without a row
# get the service's default (the TPVP_KEEP_* settings).
tenant_retention = Table(
    "tenant_retention", metadata,
    Column("tenant", String(64), primary_key=True),
    Column("prior_versions", Integer, nullable=True),
    Column("prior_max_age_s", Float, nullable=True),
    Column("registrations", Integer, nullable=True),
    Column("registration_max_age_s", Float, nullable=True),
    Column("plans", Integer, nullable=True),
    Column("updated_at", DateTime(timezone=True), nullable=False),
)

idempotency = Table(
    "idempotency", metadata,
    Column("tenant", String(64), primary_key=True),
    Column("scope", String(160), primary_key=True),
    Column("key", String(128), primary_key=True),
    Column("body_hash", String(64), nullable=False),
    Column("status", Integer, nullable=False),
    Column("response", Text, nullable=False),
    Column("created_at", DateTime(timezone=True), nullable=False),
)

# version -> (statements before the data step, statements after it) that migrate a store from
# version - 1. Version 2 moves the clouds to the blob store (``Store._move_clouds_to_blobs``);
# version 3 adds the row plans.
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
}

#: The version-1 columns that held the clouds in the database (read once by the migration).
V1_PRIOR_CLOUD = "cloud"
V1_REGISTRATION_CLOUDS = ("observation", "warped", "approximation")
