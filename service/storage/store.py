"""The store: metadata in SQL (SQLite embedded default, or PostgreSQL), clouds in a blob store.

:class:`Store` is the one object the service holds. Each of its operations is written once, in
the module of its concern, as a function of the :class:`~.backend.Backend` it works through; the
class below binds them as its methods, so this file is the index of what the store does.

Every write is "blob first, then the metadata row in one transaction", so a crash never leaves
a half-written record: at most an unreferenced blob, which :meth:`Store.gc` removes. Blobs that
pruning or a deleted plant leaves unreferenced are deleted after the metadata commits.
"""

from __future__ import annotations

from . import garbage, idempotency, keys, migration, plans, priors, registrations, retention, scans
from .backend import Backend


class Store(Backend):
    """The service's persistence; thread-safe (one SQLAlchemy engine, a connection per call).

    ``blobs`` holds the clouds; without it, a SQLite file store keeps them in ``blobs/`` next to
    the database file (any other URL needs one for every cloud operation). ``retention`` bounds
    each plant's history.
    """

    # schema (migration.py)
    migrate = migration.migrate
    schema_version = migration.schema_version

    # API keys and their tenants (keys.py)
    create_key = keys.create_key
    list_keys = keys.list_keys
    revoke_key = keys.revoke_key
    tenant_of = keys.tenant_of
    key_of = keys.key_of
    key_active = keys.key_active

    # plants and their prior versions (priors.py)
    put_prior = priors.put_prior
    check_prior_write = priors.check_prior_write
    get_plant = priors.get_plant
    list_plants = priors.list_plants
    list_versions = priors.list_versions
    get_version = priors.get_version
    load_prior = priors.load_prior
    delete_plant = priors.delete_plant

    # registrations (registrations.py)
    add_registration = registrations.add_registration
    get_registration = registrations.get_registration
    load_registration = registrations.load_registration
    list_registrations = registrations.list_registrations

    # plans and row plans (plans.py)
    add_plan = plans.add_plan
    get_plan = plans.get_plan
    list_plans = plans.list_plans
    add_row_plan = plans.add_row_plan
    get_row_plan = plans.get_row_plan
    list_row_plans = plans.list_row_plans

    # scans, their frames and fusion (scans.py)
    add_scan = scans.add_scan
    get_scan = scans.get_scan
    list_scans = scans.list_scans
    add_frames = scans.add_frames
    load_frames = scans.load_frames
    store_fusion = scans.store_fusion
    load_scan_points = scans.load_scan_points
    load_scan_mesh = scans.load_scan_mesh

    # a tenant's own retention (retention.py) and garbage collection (garbage.py)
    set_retention = retention.set_retention
    retention_for = retention.retention_for
    list_retention = retention.list_retention
    gc = garbage.gc

    # idempotent requests (idempotency.py)
    get_idempotent = idempotency.get_idempotent
    put_idempotent = idempotency.put_idempotent
