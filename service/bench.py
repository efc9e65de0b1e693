"""``tpvp service-bench``: what the HTTP service costs on top of the library, and what it sustains.

1. Overhead: ``POST /v1/plants/{id}/plan`` (inline observation as base64 ``.npy``, so the cycle
   registers, inflates, ray-casts, solves and orders) against :func:`tpvp.cycle.plan_cycle`
   timed inside a process like the server's planning processes, on the same prior, observation
   and view space, the two interleaved: median seconds each, and their ratio. Because that ratio
   compares two processes, it moves with the machine's other load; each response's own
   ``stage_seconds.total`` gives a per-request figure as well: the round trip minus the server's
   plan_cycle time (what HTTP, the store and the process hop add), and the ratio of the two.
2. Throughput: plans per second with 1, 2 and 8 concurrent clients against one server.
3. Liveness under load: ``/healthz`` latency (p50, p99, max) sampled while the 8 clients plan.

The case is the bundled real tomato pair (``tpvp.data.series.paper_pairs(quick=True)``) with an
observation simulated from the paper's near-horizontal and oblique initial views. The server is
``tpvp serve`` in a subprocess on a free loopback port with its own temporary SQLite store.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import statistics
import subprocess
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from .process import free_port, serve_command, spawn, wait_until_up
from .process import stop as stop_server

VISITED = ["17", "8"]


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--repeats", type=int, default=3, help="plans per measurement of the overhead (median)")
    parser.add_argument("--plans", type=int, default=8, help="plans per concurrency level of the throughput test")
    parser.add_argument("--clients", default="1,2,8", help="concurrency levels (comma-separated)")
    parser.add_argument("--compute-workers", type=int, default=2, help="planning processes of the server")
    parser.add_argument("--view-space", choices=("hemisphere", "sphere"), default="hemisphere")
    parser.add_argument("--json", type=Path, default=None, help="write the figures as JSON to this file")
    return parser


def _case(view_space: str):
    from tpvp.data.series import paper_pairs
    from tpvp.sim.scanner import GroundTruth, Scanner
    from tpvp.viewspace import by_name

    pair = paper_pairs(quick=True)[0]
    space = by_name(view_space)
    scanner = Scanner(GroundTruth.from_points(pair.current), table=view_space == "hemisphere")
    observation = np.vstack([scanner.capture(space.get(v)).points for v in VISITED])
    return pair, space, observation


def start_server(env: dict[str, str], *, wait_for: str = "/readyz", timeout_s: float = 180) -> tuple[subprocess.Popen, str]:
    """``tpvp serve --no-auth`` on a free loopback port with ``env`` over this process's
    environment (in a process group of its own: :func:`tpvp_service.process.stop` ends it); returns
    once ``wait_for`` answers 200."""
    port = free_port()
    proc = spawn(serve_command(port, args=("--no-auth",)), env=env, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    wait_until_up(proc, url, path=wait_for, timeout_s=timeout_s)
    return proc, url


def time_plan_cycle(prior: np.ndarray, observation: np.ndarray, space, visited: list[str]) -> tuple[float, list[str]]:
    """Seconds of one :func:`tpvp.cycle.plan_cycle` call, and its view ids (run in a child)."""
    from tpvp.cycle import PlannerConfig, plan_cycle

    t = time.perf_counter()
    plan = plan_cycle(prior, observation, space, visited=visited, config=PlannerConfig())  # as the service
    return time.perf_counter() - t, list(plan.view_ids)


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux ``/proc``; NaN elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def run(args: argparse.Namespace) -> int:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import httpx

    from tpvp.data.readers import encode_cloud

    from . import tasks

    pair, space, observation = _case(args.view_space)
    preset = {"preset": args.view_space}
    levels = [int(c) for c in str(args.clients).split(",") if c.strip()]
    # The library runs in a process set up like the server's planning processes (same priority),
    # so the two sides compete for the CPU on equal terms; it is timed inside that process.
    library = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                  initializer=tasks.init_worker, initargs=(True,))
    library.submit(time_plan_cycle, pair.prior, observation, space, VISITED).result()  # warm-up
    inproc: list[float] = []

    body = {"view_space": preset, "visited": VISITED, "include_path": True,
            "observation": {"data": base64.b64encode(encode_cloud(observation, "npy")).decode(), "format": "npy"}}
    with tempfile.TemporaryDirectory(prefix="tpvp-bench-") as data_dir:
        proc, url = start_server({"TPVP_DATA_DIR": data_dir, "TPVP_DATABASE_URL": "", "TPVP_BLOB_URL": "",
                                  "TPVP_COMPUTE_WORKERS": str(args.compute_workers),
                                  "TPVP_QUEUE_SIZE": str(max(levels) + 2), "TPVP_REQUEST_TIMEOUT_S": "600"})
        try:
            with httpx.Client(base_url=url, timeout=600) as c:
                r = c.put("/v1/plants/bench-plant/prior", content=encode_cloud(pair.prior, "npy"),
                          headers={"Content-Type": "application/x-npy"})
                r.raise_for_status()
                path = "/v1/plants/bench-plant/plan"
                # warm-up: every planning process plans once (imports, torch threads, CP-SAT start-up)
                with ThreadPoolExecutor(args.compute_workers) as ex:
                    for r in ex.map(lambda _: httpx.post(url + path, json=body, timeout=600),
                                    range(args.compute_workers)):
                        r.raise_for_status()
                # 1. the same plan in the library and over HTTP, one at a time, interleaved
                http, http_cycle = [], []
                cpu_start = _cpu_seconds(proc.pid)
                for _ in range(args.repeats):
                    seconds, lib_views = library.submit(time_plan_cycle, pair.prior, observation, space, VISITED).result()
                    inproc.append(seconds)
                    t = time.perf_counter()
                    r = c.post(path, json=body)
                    http.append(time.perf_counter() - t)
                    r.raise_for_status()
                    http_cycle.append(r.json()["stage_seconds"]["total"])
                server_cpu = (_cpu_seconds(proc.pid) - cpu_start) / args.repeats
                http_plan = r.json()
                library.shutdown()

            # 2./3. throughput per concurrency level; /healthz sampled during the highest level
            throughput: dict[int, dict[str, float]] = {}
            health: list[float] = []
            for level in levels:
                stop = threading.Event()
                sampler = None
                if level == max(levels):
                    def sample() -> None:
                        with httpx.Client(base_url=url, timeout=30) as hc:
                            while not stop.is_set():
                                t = time.perf_counter()
                                hc.get("/healthz").raise_for_status()
                                health.append(time.perf_counter() - t)
                                time.sleep(0.05)
                    sampler = threading.Thread(target=sample, daemon=True)
                latencies: list[float] = []
                rejected = 0

                def one(_: int) -> None:
                    nonlocal rejected
                    with httpx.Client(base_url=url, timeout=600) as pc:
                        while True:
                            t = time.perf_counter()
                            r = pc.post(path, json=body)
                            if r.status_code == 503:
                                rejected += 1
                                time.sleep(float(r.headers.get("retry-after", "1")))
                                continue
                            r.raise_for_status()
                            latencies.append(time.perf_counter() - t)
                            return

                t0 = time.perf_counter()
                if sampler:
                    sampler.start()
                with ThreadPoolExecutor(level) as ex:
                    list(ex.map(one, range(args.plans)))
                wall = time.perf_counter() - t0
                stop.set()
                if sampler:
                    sampler.join()
                throughput[level] = {"plans": args.plans, "wall_s": wall, "plans_per_s": args.plans / wall,
                                     "latency_p50_s": _pct(latencies, 50), "latency_max_s": max(latencies),
                                     "rejected_503": rejected}
        finally:
            stop_server(proc)

    same_views = [v["id"] for v in http_plan["views"]] == lib_views
    out: dict[str, Any] = {
        "case": {"pair": pair.label, "view_space": args.view_space, "visited": VISITED,
                 "observation_points": int(len(observation)), "prior_points": int(len(pair.prior))},
        "machine": {"cpus": os.cpu_count(), "compute_workers": args.compute_workers},
        "overhead": {"inprocess_median_s": statistics.median(inproc), "http_median_s": statistics.median(http),
                     "ratio": statistics.median(http) / statistics.median(inproc),
                     "inprocess_s": inproc, "http_s": http, "same_views": same_views,
                     # per request: the round trip minus the server's own plan_cycle time, so the
                     # figure does not depend on how fast the separate library process ran
                     "server_cycle_median_s": statistics.median(http_cycle),
                     "http_added_median_s": statistics.median(h - c for h, c in zip(http, http_cycle)),
                     "http_added_ratio": statistics.median(h / c for h, c in zip(http, http_cycle)),
                     # CPU seconds of the server process (not its planning processes) per plan:
                     # what the HTTP layer and the store cost, nearly independent of other load
                     "server_cpu_per_plan_s": server_cpu,
                     "views": len(lib_views)},
        "throughput": {str(k): v for k, v in throughput.items()},
        "healthz_under_load": {"samples": len(health), "p50_ms": 1000 * _pct(health, 50),
                               "p99_ms": 1000 * _pct(health, 99), "max_ms": 1000 * max(health) if health else float("nan")},
    }
    _print(out)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


def _print(out: dict[str, Any]) -> None:
    o, h, c = out["overhead"], out["healthz_under_load"], out["case"]
    print(f"case: {c['pair']}, {c['view_space']}, visited {'+'.join(c['visited'])}, "
          f"{c['prior_points']} prior / {c['observation_points']} observed points; "
          f"{out['machine']['cpus']} CPUs, {out['machine']['compute_workers']} planning processes")
    print()
    print("| measurement | value |")
    print("|---|---|")
    print(f"| plan_cycle in a planning process (no HTTP), median | {o['inprocess_median_s']:.3f} s |")
    print(f"| POST /plan over HTTP, median | {o['http_median_s']:.3f} s |")
    print(f"| overhead ratio HTTP / in process | {o['ratio']:.2f} |")
    print(f"| HTTP round trip minus the server's plan_cycle, median | {1000 * o['http_added_median_s']:.1f} ms |")
    print(f"| ratio HTTP / the same request's plan_cycle, median | {o['http_added_ratio']:.2f} |")
    print(f"| server process CPU per plan (HTTP, JSON, store; not the planning processes) | {1000 * o['server_cpu_per_plan_s']:.1f} ms |")
    print(f"| same views chosen | {'yes' if o['same_views'] else 'no'} ({o['views']} views) |")
    for level, t in out["throughput"].items():
        print(f"| throughput, {level} client(s) | {t['plans_per_s']:.2f} plans/s "
              f"(p50 {t['latency_p50_s']:.2f} s, max {t['latency_max_s']:.2f} s, 503s {t['rejected_503']}) |")
    print(f"| /healthz while plans run (p50 / p99 / max) | {h['p50_ms']:.1f} / {h['p99_ms']:.1f} / {h['max_ms']:.1f} ms "
          f"({h['samples']} samples) |")
