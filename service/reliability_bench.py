"""``tpvp bench reliability``: the reliability runs too long for CI.

1. Time limit: a registration past its 2 s limit on the only planning process: the 504, the
   queue depth when it comes, and how soon the next small ``/v1/path`` is served (its process
   was killed and replaced).
2. Soak: ``--clients`` robot clients for ``--soak-seconds`` against one ``tpvp serve`` (with
   ``--compute-workers`` planning processes, on ``--database-url``, PostgreSQL for the figures
   in docs/reliability.md). Each client runs whole cycles on its own plant, the bundled real
   tomato: register an observation, plan from the registration (hemisphere, 32 views), order
   the planned views (``/v1/path``), read the plant, its registrations and its prior cloud, and
   every third cycle upload a new prior version with ``If-Match``. A 503 is retried after its
   ``Retry-After``. Printed: totals by status, p50 / p99 latency per route, RSS of every server
   process (server and planning processes) at the start and the end.
3. Fuzz: the reliability suite's schemathesis test (``tests/reliability/test_fuzz.py``, SQLite
   and PostgreSQL) with ``--fuzz-examples`` examples per operation: cases, statuses, 5xx.
4. Crash: the suite's kill -9 test repeated ``--crash-runs`` times per store: acknowledged,
   lost and corrupt uploads.

Parts 3 and 4 run the test suite of a source checkout (``pytest``); they are skipped, with a
message, where there is none.
"""

from __future__ import annotations

import argparse
import base64
import collections
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from .bench import _case, _free_port, _pct

SUITE = Path(__file__).resolve().parents[1] / "tests" / "reliability"


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--soak-seconds", type=float, default=600.0, help="length of the soak (default 600; 0 skips it)")
    parser.add_argument("--clients", type=int, default=8, help="concurrent robot clients of the soak (default 8)")
    parser.add_argument("--compute-workers", type=int, default=2, help="planning processes of the server (default 2)")
    parser.add_argument("--database-url", default=None,
                        help="SQLAlchemy URL of an empty database for the soak (default: SQLite in a temporary directory)")
    parser.add_argument("--fuzz-examples", type=int, default=200,
                        help="schemathesis examples per operation and store (0 skips the fuzz run)")
    parser.add_argument("--crash-runs", type=int, default=10, help="kill -9 runs per store (0 skips them)")
    parser.add_argument("--json", type=Path, default=None, help="write the figures as JSON to this file")
    return parser


# ------------------------------------------------------------------------------------------
# Processes


def _rss_kib(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def process_tree(root: int) -> dict[int, dict[str, Any]]:
    """``root`` and its descendants: pid -> role (server or planning process) and RSS in MiB."""
    parents: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    parents[int(entry)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
    tree, frontier = [root], [root]
    while frontier:
        frontier = [pid for pid, ppid in parents.items() if ppid in frontier]
        tree += frontier
    out = {}
    for pid in tree:
        rss = _rss_kib(pid)
        if rss is None:
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            cmd = ""
        role = "server" if pid == root else "planning" if "spawn_main" in cmd else "helper"
        out[pid] = {"role": role, "rss_mib": round(rss / 1024, 1)}
    return out


def _serve(data_dir: str, url: str, workers: int, queue: int, *, timeout_s: float) -> tuple[subprocess.Popen, str]:
    """``tpvp serve`` (own process group) on ``url``; returns once ``/readyz`` answers 200."""
    import httpx

    port = _free_port()
    env = {**os.environ, "TPVP_DATA_DIR": data_dir, "TPVP_DATABASE_URL": url, "TPVP_COMPUTE_WORKERS": str(workers),
           "TPVP_QUEUE_SIZE": str(queue), "TPVP_REQUEST_TIMEOUT_S": str(timeout_s)}
    proc = subprocess.Popen([sys.executable, "-m", "tpvp_service", "serve", "--port", str(port), "--log-level", "warning"],
                            env=env, stderr=subprocess.DEVNULL, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 180
    while True:
        try:
            if httpx.get(base + "/readyz", timeout=2).status_code == 200:
                return proc, base
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline or proc.poll() is not None:
            _stop(proc)
            raise RuntimeError("the server did not become ready")
        time.sleep(0.2)


def _stop(proc: subprocess.Popen) -> None:
    from tpvp_service.bench import stop_server

    stop_server(proc, grace_s=30)


def _key(url: str) -> str:
    from .storage import Store

    store = Store(url)
    store.migrate()
    _, key = store.create_key("bench")
    store.close()
    return key


#: A registration inside every override bound (about 8e7 point-steps on the tomato) that computes
#: far longer than the probe's 2 s time limit.
SLOW_REGISTRATION = {"registration": {"iterations": 2000, "coarse_iterations": 0, "relative_tolerance": 0,
                                      "loss_tolerance": 0}}


def timeout_probe(say) -> dict[str, Any]:  # noqa: ANN001 - a print function
    """A computation past its 2 s limit on the only planning process: when the 504 comes, how
    full the queue is then, and how soon the next small ``/v1/path`` is served."""
    import httpx

    from tpvp.data.readers import encode_cloud

    pair, _, observation = _case("hemisphere")
    obs = {"data": base64.b64encode(encode_cloud(observation, "npy")).decode(), "format": "npy"}
    path = {"views": [{"id": f"v{i}", "position": [0.4 * np.cos(i), 0.4 * np.sin(i), 0.1], "orientation": [0, 0, 0, 1]}
                      for i in range(4)]}
    with tempfile.TemporaryDirectory(prefix="tpvp-probe-") as tmp:
        url = f"sqlite:///{Path(tmp) / 'tpvp.sqlite3'}"
        key = _key(url)
        proc, base = _serve(tmp, url, 1, 2, timeout_s=2.0)
        try:
            with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=120) as http:
                http.put("/v1/plants/probe/prior", content=encode_cloud(pair.prior, "npy"),
                         headers={"Content-Type": "application/x-npy"})
                before = [pid for pid, p in process_tree(proc.pid).items() if p["role"] == "planning"]
                t0 = time.perf_counter()
                slow = http.post("/v1/plants/probe/register", json={"observation": obs, "config": SLOW_REGISTRATION})
                t504 = time.perf_counter()
                depth = next(float(line.split()[-1]) for line in http.get("/metrics").text.splitlines()
                             if line.startswith("tpvp_compute_queue_depth"))
                fast = http.post("/v1/path", json=path)
                served = time.perf_counter()
                after = [pid for pid, p in process_tree(proc.pid).items() if p["role"] == "planning"]
        finally:
            _stop(proc)
    out = {"status": slow.status_code, "code": slow.json().get("code"), "answer_s": round(t504 - t0, 2),
           "queue_depth_at_504": depth, "next_path_status": fast.status_code,
           "next_path_served_after_s": round(served - t504, 2), "planning_pids_before": before, "planning_pids_after": after}
    say(f"timeout probe: {out}")
    return out


# ------------------------------------------------------------------------------------------
# Soak


class _Recorder:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.statuses: collections.Counter = collections.Counter()
        self.latency: dict[str, list[float]] = collections.defaultdict(list)

    def call(self, http, route: str, method: str, url: str, **kw):  # noqa: ANN001, ANN201 - httpx
        while True:
            t = time.perf_counter()
            try:
                r = http.request(method, url, **kw)
                status = r.status_code
            except Exception as exc:  # noqa: BLE001 - a transport failure is a figure too
                r, status = None, type(exc).__name__
            with self.lock:
                self.statuses[status] += 1
                self.latency[f"{method} {route}"].append(time.perf_counter() - t)
            if status == 503 and r is not None and r.headers.get("retry-after"):
                time.sleep(min(float(r.headers["retry-after"]), 2.0))
                return r
            return r


def _client_loop(base: str, key: str, index: int, stop: float, rec: _Recorder, prior: np.ndarray,
                 observation: np.ndarray) -> None:
    import httpx

    from tpvp.data.readers import encode_cloud

    plant = f"soak-{index}"
    obs = {"data": base64.b64encode(encode_cloud(observation, "npy")).decode(), "format": "npy"}
    npy = {"Content-Type": "application/x-npy"}
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=300) as http:
        rec.call(http, "/v1/plants/{plant_id}/prior", "PUT", f"/v1/plants/{plant}/prior",
                 content=encode_cloud(prior, "npy"), headers=npy)
        cycle = 0
        while time.monotonic() < stop:
            cycle += 1
            reg = rec.call(http, "/v1/plants/{plant_id}/register", "POST", f"/v1/plants/{plant}/register",
                           json={"observation": obs})
            if reg is not None and reg.status_code == 201:
                plan = rec.call(http, "/v1/plants/{plant_id}/plan", "POST", f"/v1/plants/{plant}/plan",
                                json={"view_space": {"preset": "hemisphere"}, "registration_id": reg.json()["id"],
                                      "visited": ["17", "8"]})
                if plan is not None and plan.status_code == 201 and plan.json()["views"]:
                    rec.call(http, "/v1/path", "POST", "/v1/path", json={"views": plan.json()["views"], "start": None})
            got = rec.call(http, "/v1/plants/{plant_id}", "GET", f"/v1/plants/{plant}")
            rec.call(http, "/v1/plants/{plant_id}/registrations", "GET", f"/v1/plants/{plant}/registrations")
            rec.call(http, "/v1/plants/{plant_id}/prior/versions/{version}/cloud", "GET",
                     f"/v1/plants/{plant}/prior/versions/1/cloud")
            if cycle % 3 == 0 and got is not None and got.status_code == 200:
                rec.call(http, "/v1/plants/{plant_id}/prior", "PUT", f"/v1/plants/{plant}/prior",
                         content=encode_cloud(prior, "npy"), headers={**npy, "If-Match": got.headers["etag"]})


def soak(args: argparse.Namespace, say) -> dict[str, Any]:  # noqa: ANN001 - a print function
    pair, _, observation = _case("hemisphere")
    with tempfile.TemporaryDirectory(prefix="tpvp-soak-") as tmp:
        url = args.database_url or f"sqlite:///{Path(tmp) / 'tpvp.sqlite3'}"
        key = _key(url)
        proc, base = _serve(tmp, url, args.compute_workers, args.clients, timeout_s=120)
        try:
            start_rss = process_tree(proc.pid)
            say(f"soak: {args.clients} clients x {args.soak_seconds:g} s, {args.compute_workers} planning processes, "
                f"{'PostgreSQL' if url.startswith('postgresql') else 'SQLite'}")
            rec = _Recorder()
            stop = time.monotonic() + args.soak_seconds
            threads = [threading.Thread(target=_client_loop, args=(base, key, i, stop, rec, pair.prior, observation))
                       for i in range(args.clients)]
            t0 = time.perf_counter()
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            seconds = time.perf_counter() - t0
            end_rss = process_tree(proc.pid)
        finally:
            _stop(proc)
    routes = {route: {"count": len(v), "p50_s": round(_pct(v, 50), 3), "p99_s": round(_pct(v, 99), 3)}
              for route, v in sorted(rec.latency.items())}
    return {"clients": args.clients, "seconds": round(seconds, 1), "compute_workers": args.compute_workers,
            "database": "postgresql" if url.startswith("postgresql") else "sqlite",
            "requests": sum(rec.statuses.values()), "statuses": {str(k): v for k, v in sorted(rec.statuses.items(), key=str)},
            "routes": routes, "rss_start": start_rss, "rss_end": end_rss}


# ------------------------------------------------------------------------------------------
# Fuzz and crash runs (the suite's tests, with bigger numbers)


def _suite(test: str, env: dict[str, str], log: Path, say) -> tuple[int, list[dict[str, Any]]]:  # noqa: ANN001
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(SUITE / test)]
    say("running " + " ".join(command[2:]))
    done = subprocess.run(command, env={**os.environ, **env}, cwd=SUITE.parents[1], capture_output=True, text=True)
    rows = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    return done.returncode, rows


def fuzz(args: argparse.Namespace, say) -> dict[str, Any]:  # noqa: ANN001
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "cases.jsonl"
        code, rows = _suite("test_fuzz.py", {"TPVP_FUZZ_EXAMPLES": str(args.fuzz_examples), "TPVP_FUZZ_LOG": str(log)},
                            log, say)
    statuses = collections.Counter(str(r["status"]) for r in rows)
    return {"examples_per_operation": args.fuzz_examples, "cases": len(rows), "passed": code == 0,
            "server_errors": sum(v for k, v in statuses.items() if k.startswith("5") and k not in ("503", "504")),
            "statuses": dict(sorted(statuses.items()))}


def crash(args: argparse.Namespace, say) -> dict[str, Any]:  # noqa: ANN001
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "crash.jsonl"
        code, rows = _suite("test_durability.py", {"TPVP_CRASH_RUNS": str(args.crash_runs), "TPVP_CRASH_LOG": str(log)},
                            log, say)
    out: dict[str, Any] = {"passed": code == 0}
    for backend in sorted({r["backend"] for r in rows}):
        mine = [r for r in rows if r["backend"] == backend]
        out[backend] = {k: sum(r[k] for r in mine) for k in ("attempted", "acknowledged", "lost", "corrupt")}
        out[backend]["runs"] = len(mine)
    return out


def run(args: argparse.Namespace) -> int:
    say = lambda message: print(message, file=sys.stderr, flush=True)  # noqa: E731
    out: dict[str, Any] = {"timeout": timeout_probe(say)}
    if args.soak_seconds > 0:
        out["soak"] = soak(args, say)
    if args.fuzz_examples or args.crash_runs:
        if not SUITE.is_dir():
            say(f"no test suite at {SUITE}: the fuzz and crash runs need a source checkout")
        else:
            if args.fuzz_examples:
                out["fuzz"] = fuzz(args, say)
            if args.crash_runs:
                out["crash"] = crash(args, say)
    _print(out)
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    probe = out["timeout"]
    ok = all(part.get("passed", True) for part in out.values()) and probe["status"] == 504 \
        and probe["next_path_status"] == 200
    return 0 if ok else 1


def _print(out: dict[str, Any]) -> None:
    t = out["timeout"]
    print(f"timeout: {t['status']} {t['code']} after {t['answer_s']} s (limit 2 s); queue depth at the 504 "
          f"{t['queue_depth_at_504']:g}; next /v1/path {t['next_path_status']} after {t['next_path_served_after_s']} s; "
          f"planning process {t['planning_pids_before']} -> {t['planning_pids_after']}")
    if "soak" in out:
        _print_soak(out["soak"])
    _print_suite(out)


def _print_soak(s: dict[str, Any]) -> None:
    print(f"soak: {s['clients']} clients, {s['seconds']:g} s, {s['compute_workers']} planning processes, {s['database']}")
    print(f"  requests {s['requests']}; by status: " + ", ".join(f"{k}: {v}" for k, v in s["statuses"].items()))
    print(f"  {'route':<58} {'count':>6} {'p50 s':>7} {'p99 s':>7}")
    for route, r in s["routes"].items():
        print(f"  {route:<58} {r['count']:>6} {r['p50_s']:>7.3f} {r['p99_s']:>7.3f}")
    for when in ("rss_start", "rss_end"):
        print(f"  RSS {when[4:]:<5}: " + ", ".join(f"{p['role']} {pid} {p['rss_mib']} MiB" for pid, p in s[when].items()))


def _print_suite(out: dict[str, Any]) -> None:
    if "fuzz" in out:
        f = out["fuzz"]
        print(f"fuzz: {f['cases']} cases ({f['examples_per_operation']} examples per operation and store), "
              f"server errors {f['server_errors']}, passed {f['passed']}; statuses "
              + ", ".join(f"{k}: {v}" for k, v in f["statuses"].items()))
    if "crash" in out:
        c = out["crash"]
        for backend in ("sqlite", "postgres"):
            if backend in c:
                r = c[backend]
                print(f"crash ({backend}): {r['runs']} runs, {r['attempted']} uploads attempted, {r['acknowledged']} "
                      f"acknowledged, {r['lost']} lost, {r['corrupt']} corrupt")
        print(f"crash: passed {c['passed']}")
