"""Sub-commands of ``tpvp`` from the service layer: serve, keys, migrate, retention, gc, openapi,
service-bench, capacity-bench.

Loaded by ``tpvp.cli`` through the ``tpvp.commands`` entry point ``service = "tpvp_service.cli:register"``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path

from .core.config import Settings, is_loopback

DEFAULT_OPENAPI = Path("openapi/openapi.json")
DEFAULT_REFERENCE = Path("docs/api.md")


class _DataDir(argparse.Action):
    """``--data-dir``: set as ``TPVP_DATA_DIR`` when parsed (the settings, and uvicorn's workers,
    read it from there)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:  # noqa: ANN001 - argparse's
        os.environ["TPVP_DATA_DIR"] = str(Path(values).expanduser().resolve())
        setattr(namespace, self.dest, Path(values))


def _data_dir_option() -> argparse.ArgumentParser:
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument("--data-dir", action=_DataDir, default=None, metavar="DATA_DIR",
                        help="data directory: SQLite store, file blobs, link secret (TPVP_DATA_DIR, default "
                             "$XDG_DATA_HOME/tpvp, else ~/.local/share/tpvp)")
    return parent


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``serve``, ``keys``, ``migrate``, ``retention``, ``gc``, ``openapi``, ``service-bench`` and
    ``capacity-bench`` to the ``tpvp`` parser."""
    data = _data_dir_option()
    serve = subparsers.add_parser("serve", help="run the planning service (uvicorn)", parents=[data],
                                  description="Run the HTTP planning service. Settings come from TPVP_* variables; "
                                              "these options override them.")
    serve.add_argument("--host", default=None, help="bind address (TPVP_HOST, default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=None, help="TCP port (TPVP_PORT, default 8000)")
    serve.add_argument("--workers", type=int, default=None, help="uvicorn worker processes (TPVP_WORKERS, default 1)")
    serve.add_argument("--no-auth", action="store_true",
                       help="serve /v1 without API keys (local experiments; refused on a non-loopback host)")
    serve.add_argument("--log-level", default="info", help="uvicorn log level")
    serve.set_defaults(func=_serve)

    keys = subparsers.add_parser("keys", help="manage API keys (tenant-bound; only hashes are stored)")
    ksub = keys.add_subparsers(dest="keys_command", metavar="ACTION")
    ksub.required = True
    create = ksub.add_parser("create", help="create a key for a tenant and print it once", parents=[data])
    create.add_argument("--tenant", required=True, help="tenant (greenhouse) the key belongs to")
    create.add_argument("--name", default=None, help="a note on who uses the key")
    create.set_defaults(func=_keys_create)
    lst = ksub.add_parser("list", help="list keys (ids, tenants, prefixes; never the secrets)", parents=[data])
    lst.add_argument("--tenant", default=None, help="only this tenant's keys")
    lst.add_argument("--json", action="store_true", help="print JSON")
    lst.set_defaults(func=_keys_list)
    revoke = ksub.add_parser("revoke", help="revoke a key by id", parents=[data])
    revoke.add_argument("key_id", help="id from `tpvp keys list`")
    revoke.set_defaults(func=_keys_revoke)

    migrate = subparsers.add_parser(
        "migrate", help="create or migrate the store's schema (moves in-database clouds to the blob store)",
        parents=[data],
        description="Bring the database named by TPVP_DATABASE_URL (default: SQLite in TPVP_DATA_DIR) to the current "
                    "schema; clouds still in the database move to the blob store (TPVP_BLOB_URL), each verified by "
                    "its SHA-256. The service does the same at start-up; this runs it on its own.")
    migrate.set_defaults(func=_migrate)

    retention = subparsers.add_parser(
        "retention", help="show or set how much history a tenant's plants keep",
        description="Every tenant's plants keep what the TPVP_KEEP_* and TPVP_*_MAX_AGE_DAYS settings say; a tenant "
                    "may have its own. Counts apply on the next write, ages on the next write and in `tpvp gc`.")
    rsub = retention.add_subparsers(dest="retention_command", metavar="ACTION")
    rsub.required = True
    show = rsub.add_parser("show", help="the default and every tenant's own retention (or one tenant's)",
                           parents=[data])
    show.add_argument("--tenant", default=None, help="only this tenant's effective retention")
    show.set_defaults(func=_retention_show)
    rset = rsub.add_parser("set", help="give a tenant its own retention (options not given keep their current value)",
                           parents=[data])
    rset.add_argument("--tenant", required=True)
    for flag, meaning in (("--keep-prior-versions", "prior versions per plant (0 = all)"),
                          ("--prior-max-age-days", "age limit of prior versions (0 = none)"),
                          ("--keep-registrations", "registrations per plant (0 = all)"),
                          ("--registration-max-age-days", "age limit of registrations (0 = none)"),
                          ("--keep-plans", "plans per plant (0 = all)")):
        rset.add_argument(flag, type=float if "days" in flag else int, default=None, help=meaning)
    rset.set_defaults(func=_retention_set)
    reset = rsub.add_parser("reset", help="return a tenant to the default retention", parents=[data])
    reset.add_argument("--tenant", required=True)
    reset.set_defaults(func=_retention_reset)

    gc = subparsers.add_parser(
        "gc", help="apply the retention settings and delete blobs that no metadata refers to", parents=[data],
        description="Prune prior versions and registrations beyond the retention settings (TPVP_KEEP_*, "
                    "TPVP_*_MAX_AGE_DAYS), then delete blobs no row refers to (left by a crash between the blob "
                    "and the metadata write, or by a blob store that was down when a plant was deleted).")
    gc.add_argument("--grace-s", type=float, default=3600.0,
                    help="only delete unreferenced blobs older than this (writes in flight; default 3600)")
    gc.add_argument("--dry-run", action="store_true", help="count, delete nothing")
    gc.set_defaults(func=_gc)

    openapi = subparsers.add_parser("openapi", help="write the service's OpenAPI document")
    openapi.add_argument("--output", type=Path, default=DEFAULT_OPENAPI, help=f"file to write (default {DEFAULT_OPENAPI}; - for stdout)")
    openapi.add_argument("--reference", type=Path, default=None, metavar="FILE",
                         help=f"also write the markdown API reference rendered from the document (docs: {DEFAULT_REFERENCE})")
    openapi.set_defaults(func=_openapi)

    from .bench import add_arguments
    bench = subparsers.add_parser("service-bench", help="benchmark the service: HTTP overhead, throughput, /healthz under load")
    add_arguments(bench)
    bench.set_defaults(func=_bench)

    from .capacity import add_arguments as add_capacity_arguments
    capacity = subparsers.add_parser("capacity-bench", help="benchmark the store: bytes per plant per cycle, "
                                     "latency on a full store, replicas with concurrent writers")
    add_capacity_arguments(capacity)
    capacity.set_defaults(func=_capacity)


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    # The workers read Settings from the environment: the options become TPVP_* variables.
    for option, var in (("host", "TPVP_HOST"), ("port", "TPVP_PORT"), ("workers", "TPVP_WORKERS")):
        value = getattr(args, option)
        if value is not None:
            os.environ[var] = str(value)
    if args.no_auth:
        os.environ["TPVP_AUTH"] = "false"
    settings = Settings()
    if not settings.auth and not is_loopback(settings.host):
        print(f"tpvp serve: error: refusing to serve without authentication on non-loopback host {settings.host!r}",
              file=sys.stderr)
        return 2
    if not settings.auth:
        print("tpvp serve: WARNING: authentication is off (--no-auth); loopback only", file=sys.stderr)
    print(f"tpvp serve: data directory {Path(settings.data_dir).resolve()}", file=sys.stderr, flush=True)
    uvicorn.run("tpvp_service.main:create_app", factory=True, host=settings.host, port=settings.port,
                workers=settings.workers, log_level=args.log_level)
    return 0


def _store():
    store = Settings().open_store()
    store.migrate()
    return store


@contextlib.contextmanager
def _opened_store():
    store = _store()
    try:
        yield store
    finally:
        store.close()


def _migrate(args: argparse.Namespace) -> int:
    store = Settings().open_store()
    try:
        store.prepare_blobs()
        before = store.schema_version()
        version = store.migrate()
        moved = store.migrated
    finally:
        store.close()
    print(f"schema version {before if before is not None else 'none'} -> {version}")
    if moved:
        print(f"moved to the blob store, each verified by SHA-256: {moved['prior_versions']} prior versions, "
              f"{moved['registrations']} registrations ({moved['bytes']} bytes)")
    return 0


_DAY = 86400.0


def _describe_retention(r) -> str:
    def count(n):
        return "all" if n is None else str(n)

    def age(seconds):
        return "no age limit" if seconds is None else f"at most {seconds / _DAY:g} days old"

    return (f"prior versions: {count(r.prior_versions)}, {age(r.prior_max_age_s)}; registrations: "
            f"{count(r.registrations)}, {age(r.registration_max_age_s)}; plans: {count(r.plans)}")


def _retention_show(args: argparse.Namespace) -> int:
    with _opened_store() as store:
        if args.tenant is not None:
            retention, own = store.retention_for(args.tenant)
            print(f"{args.tenant} ({'own' if own else 'default'}): {_describe_retention(retention)}")
            return 0
        print(f"default: {_describe_retention(store.retention)}")
        for tenant, retention in store.list_retention().items():
            print(f"{tenant}: {_describe_retention(retention)}")
    return 0


def _retention_set(args: argparse.Namespace) -> int:
    import dataclasses

    with _opened_store() as store:
        current, _ = store.retention_for(args.tenant)
        changes = {}
        for option, field, scale in (("keep_prior_versions", "prior_versions", None),
                                     ("prior_max_age_days", "prior_max_age_s", _DAY),
                                     ("keep_registrations", "registrations", None),
                                     ("registration_max_age_days", "registration_max_age_s", _DAY),
                                     ("keep_plans", "plans", None)):
            value = getattr(args, option)
            if value is None:
                continue
            if value < 0:
                raise ValueError(f"--{option.replace('_', '-')} must be >= 0 (0 = no limit), got {value:g}")
            changes[field] = (value * scale if scale else value) or None
        store.set_retention(args.tenant, dataclasses.replace(current, **changes))
        print(f"{args.tenant} (own): {_describe_retention(store.retention_for(args.tenant)[0])}")
    return 0


def _retention_reset(args: argparse.Namespace) -> int:
    with _opened_store() as store:
        store.set_retention(args.tenant, None)
        print(f"{args.tenant} (default): {_describe_retention(store.retention)}")
    return 0


def _gc(args: argparse.Namespace) -> int:
    with _opened_store() as store:
        report = store.gc(grace_s=args.grace_s, dry_run=args.dry_run)
    verb = "would delete" if report.dry_run else "deleted"
    print(f"pruned {report.pruned_versions} prior versions and {report.pruned_registrations} registrations; "
          f"{report.blobs} blobs, {report.referenced} referenced; {verb} {report.deleted} unreferenced "
          f"({report.deleted_bytes} bytes)")
    return 0


def _keys_create(args: argparse.Namespace) -> int:
    from .models import PLANT_ID_PATTERN
    import re

    if not re.match(PLANT_ID_PATTERN, args.tenant):
        raise ValueError(f"tenant must match {PLANT_ID_PATTERN}, got {args.tenant!r}")
    record, secret = _store().create_key(args.tenant, args.name)
    print(f"id:     {record.id}\ntenant: {record.tenant}\nkey:    {secret}\ndata:   {Path(Settings().data_dir).resolve()}")
    print("Store the key now: only its hash is kept.", file=sys.stderr)
    return 0


def _keys_list(args: argparse.Namespace) -> int:
    keys = _store().list_keys(args.tenant)
    if args.json:
        print(json.dumps([{"id": k.id, "tenant": k.tenant, "name": k.name, "prefix": k.prefix,
                           "created_at": k.created_at.isoformat(),
                           "revoked_at": k.revoked_at.isoformat() if k.revoked_at else None} for k in keys], indent=2))
        return 0
    print(f"{'id':<18} {'tenant':<20} {'prefix':<14} {'created':<20} {'status':<8} name")
    for k in keys:
        status = "revoked" if k.revoked_at else "active"
        print(f"{k.id:<18} {k.tenant:<20} {k.prefix:<14} {k.created_at:%Y-%m-%d %H:%M:%S}  {status:<8} {k.name or ''}")
    return 0


def _keys_revoke(args: argparse.Namespace) -> int:
    if not _store().revoke_key(args.key_id):
        print(f"tpvp keys revoke: no active key {args.key_id!r}", file=sys.stderr)
        return 1
    print(f"revoked {args.key_id}")
    return 0


def openapi_document(settings: Settings | None = None) -> dict:
    """The OpenAPI document of an app with ``settings`` (default: the ``TPVP_*`` environment), built
    without starting the store or the workers; its limits are those settings'."""
    from .main import create_app

    return create_app(settings or Settings()).openapi()


def render_openapi() -> str:
    return json.dumps(openapi_document(), indent=2, sort_keys=False) + "\n"


def _openapi(args: argparse.Namespace) -> int:
    text = render_openapi()
    if args.reference is not None:
        from .reference import render_reference

        args.reference.parent.mkdir(parents=True, exist_ok=True)
        args.reference.write_text(render_reference(json.loads(text)))
        print(f"wrote {args.reference}", file=sys.stderr if str(args.output) == "-" else sys.stdout)
    if str(args.output) == "-":
        sys.stdout.write(text)
        return 0
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text)
    print(f"wrote {args.output}")
    return 0


def _capacity(args: argparse.Namespace) -> int:
    from .capacity import run

    return run(args)


def _bench(args: argparse.Namespace) -> int:
    from .bench import run

    return run(args)
