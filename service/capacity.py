"""``tpvp capacity-bench``: what the store costs per plant and how it holds up when full.

1. ``bytes``: bytes stored per plant per cycle (one new prior version and one registration) for
   the real tomato and maize of the shared data, in the old layout (schema version 1: every cloud
   zlib float64 in the database, the registration's observation, warped prior and approximation
   each whole) and the current one, for float64 and float32 uploads.
2. ``latency``: ``PUT .../prior``, ``GET .../prior/versions/{v}/cloud`` and ``GET .../plans/{id}``
   p50 / p99 over HTTP on a store filled with ``--plants`` x ``--versions`` synthetic priors
   (and one stored plan each), on SQLite + filesystem and on PostgreSQL + a local S3 server.
3. ``replicas``: three ``tpvp serve`` replicas on one PostgreSQL and one S3 server, ``--clients``
   clients writing prior versions through random replicas; every version is then read back
   through another replica and compared: lost or mixed-up writes are counted.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import random
import subprocess
import tempfile
import threading
import time
import uuid
import zlib
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .process import stop as stop_server

PARTS = ("bytes", "latency", "replicas")
STACKS = ("sqlite+files", "postgres+s3")


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated, of {', '.join(PARTS)}")
    parser.add_argument("--stacks", default=",".join(STACKS), help=f"stacks of the latency part, of {', '.join(STACKS)}")
    parser.add_argument("--plants", type=int, default=10_000, help="plants in the store for the latency part")
    parser.add_argument("--versions", type=int, default=5, help="prior versions per plant for the latency part")
    parser.add_argument("--points", type=int, default=2_000, help="points of each synthetic prior")
    parser.add_argument("--samples", type=int, default=200, help="timed requests per operation")
    parser.add_argument("--clients", type=int, default=8, help="concurrent clients of the replica part")
    parser.add_argument("--writes", type=int, default=10, help="prior versions each client writes (replica part)")
    parser.add_argument("--postgres", default="postgresql+psycopg://postgres@127.0.0.1:5432/test",
                        help="a PostgreSQL URL whose user may create databases (a throw-away one is made and dropped)")
    parser.add_argument("--json", type=Path, default=None, help="write the figures as JSON to this file")
    return parser


def run(args: argparse.Namespace) -> int:
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    stacks = [p.strip() for p in args.stacks.split(",") if p.strip()]
    for option, given, known in (("--parts", parts, PARTS), ("--stacks", stacks, STACKS)):
        unknown = sorted(set(given) - set(known))
        if unknown:
            raise ValueError(f"{option}: unknown {', '.join(unknown)}; use {', '.join(known)}")
    out: dict[str, Any] = {"machine": {"cpus": os.cpu_count(), "loadavg": os.getloadavg()}}
    if "bytes" in parts:
        out["bytes"] = bytes_per_cycle()
        _print_bytes(out["bytes"])
    if "latency" in parts:
        out["latency"] = {}
        for stack in stacks:
            out["latency"][stack] = latency(stack, args)
            _print_latency(stack, out["latency"][stack], args)
    if "replicas" in parts:
        out["replicas"] = replicas(args)
        r = out["replicas"]
        print(f"\nreplicas: 3 servers, {r['clients']} clients, {r['writes']} acknowledged writes in {r['wall_s']:.1f} s "
              f"({r['writes'] / r['wall_s']:.1f} writes/s), read back through another replica: "
              f"{r['lost']} lost, {r['mixed']} mixed up, {r['rejected']} rejected (412/503)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


# ------------------------------------------------------------------------------------------
# 1. bytes per cycle


def _v1_blob(points: np.ndarray) -> int:
    """Bytes of a cloud as schema version 1 stored it: zlib level 6 of a float64 ``.npy``."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(points, dtype="<f8"))
    return len(zlib.compress(buf.getvalue(), 6))


def bytes_per_cycle() -> list[dict[str, Any]]:
    """One cycle of the last tomato and the last maize pair: the next prior (the current plant)
    and the registration of the prior onto an observation from views 17 and 8."""
    from tpvp.data.series import paper_pairs
    from tpvp.cycle import approximate
    from tpvp.sim.scanner import GroundTruth, Scanner
    from tpvp.viewspace import hemisphere

    from .storage.codec import PRIOR_LEVEL, encode_points, registration_cloud, storage_dtype

    pairs = paper_pairs()
    rows = []
    for kind in ("tomato", "maize"):
        pair = [p for p in pairs if p.label.startswith(kind)][-1]
        space = hemisphere()
        scanner = Scanner(GroundTruth.from_points(pair.current), table=True)
        for precision in ("float64", "float32"):
            dtype = np.float64 if precision == "float64" else np.float32
            prior = pair.prior.astype(dtype).astype(np.float64)
            current = pair.current.astype(dtype).astype(np.float64)
            observation = np.vstack([scanner.capture(space.get(v)).points for v in ("17", "8")]).astype(dtype).astype(np.float64)
            out = approximate(prior, observation)
            warped, approx = out.registration.warped, out.points
            before = {"prior": _v1_blob(current), "registration": _v1_blob(observation) + _v1_blob(warped) + _v1_blob(approx)}
            cloud, _ = registration_cloud(observation, warped, approx)
            if storage_dtype(observation) == "<f4":  # as Store.add_registration keeps it
                cloud = cloud.astype(np.float32)
            after = {"prior": len(encode_points(current, level=PRIOR_LEVEL)), "registration": len(encode_points(cloud))}
            rows.append({"plant": pair.label, "upload": precision, "prior_points": len(current),
                         "observation_points": len(observation), "approximation_points": len(approx),
                         "before": before, "after": after,
                         "before_total": sum(before.values()), "after_total": sum(after.values())})
    return rows


def _print_bytes(rows: list[dict[str, Any]]) -> None:
    print("| plant (cycle) | upload | prior pts | before: prior + registration | after: prior + registration | after / before |")
    print("|---|---|---|---|---|---|")
    mb = 1e6
    for r in rows:
        b, a = r["before"], r["after"]
        print(f"| {r['plant']} | {r['upload']} | {r['prior_points']} | {b['prior'] / mb:.2f} + {b['registration'] / mb:.2f} = "
              f"{r['before_total'] / mb:.2f} MB | {a['prior'] / mb:.2f} + {a['registration'] / mb:.2f} = "
              f"{r['after_total'] / mb:.2f} MB | {r['after_total'] / r['before_total']:.2f} |")


# ------------------------------------------------------------------------------------------
# 2. latency on a full store


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) * 1000.0


@contextmanager
def _stack(stack: str, args: argparse.Namespace, work: Path) -> Iterator[tuple[dict[str, str], Any]]:
    """The environment of ``tpvp serve`` for a stack, and a Store on it (filled by the caller)."""
    from .storage import Store, FileBlobStore

    if stack == "sqlite+files":
        url = f"sqlite:///{work / 'tpvp.sqlite3'}"
        store = Store(url, blobs=FileBlobStore(work / "blobs"))
        try:
            yield {"TPVP_DATA_DIR": str(work), "TPVP_DATABASE_URL": url, "TPVP_BLOB_URL": ""}, store
        finally:
            store.close()
        return
    from .storage.seaweed import local_s3

    with ExitStack() as stack_:
        url = stack_.enter_context(_pg_database(args.postgres))
        s3 = stack_.enter_context(local_s3(work / "seaweedfs"))
        blobs = s3.blob_store()
        store = Store(url, blobs=blobs)
        try:
            yield {"TPVP_DATA_DIR": str(work), "TPVP_DATABASE_URL": url, "TPVP_BLOB_URL": s3.endpoint,
                   "TPVP_BLOB_BUCKET": blobs.bucket, **s3.env}, store
        finally:
            store.close()


@contextmanager
def _pg_database(admin_url: str) -> Iterator[str]:
    import psycopg
    from sqlalchemy.engine import make_url

    u = make_url(admin_url)
    dsn = f"host={u.host} port={u.port or 5432} user={u.username} dbname={u.database}"
    name = f"tpvp_capacity_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield u.set(database=name).render_as_string(hide_password=False)
    finally:
        with psycopg.connect(dsn, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


#: A stored plan of realistic size: 12 views with poses and a path over them.
_PLAN = {"prior_version": 1, "registration_id": None, "predicted_coverage": 0.99, "uncovered_voxels": 3,
         "solver_status": "optimal", "objective": 12.0, "bound": 12.0, "flags": [],
         "stage_seconds": {"registration": 0.3, "visibility": 0.05, "setcover": 0.02, "path": 0.01},
         "views": [{"id": str(i), "position": [0.4, 0.01 * i, 0.1], "orientation": [0.0, 0.0, 0.0, 1.0]}
                   for i in range(12)],
         "path": {"order": [str(i) for i in range(12)], "metric": "euclidean", "method": "held_karp", "optimal": True,
                  "total_cost": 1.1, "legs": [{"source": str(i), "target": str(i + 1), "cost": 0.1} for i in range(11)]}}


def _fill(store, plants: int, versions: int, points: int) -> tuple[float, list[tuple[str, str]]]:
    """``plants`` x ``versions`` synthetic priors and one plan per plant; returns seconds and
    (plant id, plan id) pairs."""
    from .api.deps import NO_AUTH_TENANT  # the tenant of `tpvp serve --no-auth`

    rng = np.random.default_rng(0)
    base = (rng.random((points, 3)) * 0.1).astype(np.float32)
    store.migrate()

    def one(i: int) -> tuple[str, str]:
        plant_id = f"plant-{i:05d}"
        etag = None
        for v in range(versions):
            etag = store.put_prior(NO_AUTH_TENANT, plant_id, base + np.float32(1e-4 * (i * versions + v) % 0.05),
                                   if_match=etag)[0].etag
        return plant_id, store.add_plan(NO_AUTH_TENANT, plant_id, _PLAN).id

    t = time.perf_counter()
    with ThreadPoolExecutor(4) as ex:
        ids = list(ex.map(one, range(plants)))
    return time.perf_counter() - t, ids


def latency(stack: str, args: argparse.Namespace) -> dict[str, Any]:
    import httpx

    from tpvp.data.readers import encode_cloud

    with tempfile.TemporaryDirectory(prefix="tpvp-capacity-") as tmp, _stack(stack, args, Path(tmp)) as (env, store):
        fill_s, ids = _fill(store, args.plants, args.versions, args.points)
        proc, url = _serve(env)
        try:
            rng = random.Random(1)
            body = encode_cloud((np.random.default_rng(2).random((args.points, 3)) * 0.1).astype(np.float32), "npy")
            timings: dict[str, list[float]] = {"put_prior": [], "get_cloud": [], "get_plan": []}
            with httpx.Client(base_url=url, timeout=60) as c:
                for _ in range(args.samples):
                    plant_id, plan_id = rng.choice(ids)
                    etag = c.get(f"/v1/plants/{plant_id}").headers["etag"]
                    t = time.perf_counter()
                    r = c.put(f"/v1/plants/{plant_id}/prior", content=body,
                              headers={"Content-Type": "application/x-npy", "If-Match": etag})
                    timings["put_prior"].append(time.perf_counter() - t)
                    r.raise_for_status()
                    version = rng.randint(1, args.versions)
                    t = time.perf_counter()
                    c.get(f"/v1/plants/{plant_id}/prior/versions/{version}/cloud").raise_for_status()
                    timings["get_cloud"].append(time.perf_counter() - t)
                    t = time.perf_counter()
                    c.get(f"/v1/plants/{plant_id}/plans/{plan_id}").raise_for_status()
                    timings["get_plan"].append(time.perf_counter() - t)
        finally:
            stop_server(proc)
    return {"plants": args.plants, "versions": args.versions, "points": args.points, "fill_s": fill_s,
            **{op: {"p50_ms": _pct(v, 50), "p99_ms": _pct(v, 99), "samples": len(v)} for op, v in timings.items()}}


def _print_latency(stack: str, r: dict[str, Any], args: argparse.Namespace) -> None:
    print(f"\n{stack}: {r['plants']} plants x {r['versions']} versions of {r['points']} points "
          f"(filled in {r['fill_s']:.0f} s), {args.samples} requests each")
    print("| operation | p50 ms | p99 ms |")
    print("|---|---|---|")
    for op, name in (("put_prior", "PUT prior (new version)"), ("get_cloud", "GET prior version cloud (npy)"),
                     ("get_plan", "GET plan")):
        print(f"| {name} | {r[op]['p50_ms']:.1f} | {r[op]['p99_ms']:.1f} |")


def _serve(env: dict[str, str]) -> tuple[subprocess.Popen, str]:
    from .bench import start_server

    return start_server({"TPVP_WARM_WORKERS": "false", "TPVP_COMPUTE_WORKERS": "1", **env}, wait_for="/healthz")


# ------------------------------------------------------------------------------------------
# 3. replicas


def replicas(args: argparse.Namespace) -> dict[str, Any]:
    import httpx

    from tpvp.data.readers import encode_cloud

    with tempfile.TemporaryDirectory(prefix="tpvp-replicas-") as tmp, _stack("postgres+s3", args, Path(tmp)) as (env, store):
        store.migrate()
        servers = [_serve(env) for _ in range(3)]
        urls = [u for _, u in servers]
        written: dict[tuple[str, int], int] = {}
        rejected = 0
        lock = threading.Lock()

        def client(k: int) -> None:
            nonlocal rejected
            rng = random.Random(k)
            plant_id, etag, version = f"client-{k}", None, 0
            with httpx.Client(timeout=60) as c:
                for w in range(args.writes):
                    seed = k * 1000 + w
                    body = encode_cloud(np.random.default_rng(seed).random((args.points, 3)) * 0.1, "npy")
                    headers = {"Content-Type": "application/x-npy", **({"If-Match": etag} if etag else {})}
                    r = c.put(f"{rng.choice(urls)}/v1/plants/{plant_id}/prior", content=body, headers=headers)
                    if r.status_code in (412, 503):
                        with lock:
                            rejected += 1
                        continue
                    r.raise_for_status()
                    etag, version = r.headers["etag"], r.json()["version"]
                    with lock:
                        written[(plant_id, version)] = seed

        try:
            t = time.perf_counter()
            with ThreadPoolExecutor(args.clients) as ex:
                list(ex.map(client, range(args.clients)))
            wall = time.perf_counter() - t
            lost = mixed = 0
            with httpx.Client(timeout=60) as c:
                for i, ((plant_id, version), seed) in enumerate(sorted(written.items())):
                    r = c.get(f"{urls[i % 3]}/v1/plants/{plant_id}/prior/versions/{version}/cloud")
                    if r.status_code != 200:
                        lost += 1
                    elif not np.array_equal(np.load(io.BytesIO(r.content)),
                                            np.random.default_rng(seed).random((args.points, 3)) * 0.1):
                        mixed += 1
        finally:
            for proc, _ in servers:
                stop_server(proc)
    return {"clients": args.clients, "writes": len(written), "wall_s": wall, "lost": lost, "mixed": mixed,
            "rejected": rejected}

