"""Sub-commands of ``tpvp`` from the clients layer: ``simulate`` and ``demo``.

Loaded by ``tpvp.cli`` through the entry point ``clients = "tpvp_scanner.cli:register"``.

- ``tpvp simulate``: play the periodic cycles of plant series against a running service
  (``--server``) or in-process (``--in-process``), print the per-cycle table, write JSON/markdown;
  ``--row N``: a crop row of N plants scanned together, planned by the row endpoint.
- ``tpvp demo``: start a real service on a free loopback port with SQLite in a temporary
  directory, simulate the bundled tomato season over HTTP, print the table, stop the service.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from tpvp.cycle import PROFILES
from tpvp.viewspace import PAPER_INITIAL_VIEWS, PAPER_VIEW_RADIUS


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``simulate`` and ``demo`` to the ``tpvp`` parser."""
    sim = subparsers.add_parser(
        "simulate", help="simulate periodic scans of plant series against a TPVP service",
        description="For each plant series, run every cycle against the service: the first by next-best "
        "views, later ones by initial view + NBV + register + plan + path; the fused scans become the next "
        "prior. Prints a per-cycle table (views, coverage, movement, planner time, registration Chamfer).",
    )
    target = sim.add_mutually_exclusive_group()
    target.add_argument("--server", default=None, metavar="URL",
                        help="service base URL (default $TPVP_BASE_URL, else http://127.0.0.1:8000)")
    target.add_argument("--in-process", action="store_true",
                        help="no server: run the library in this process behind the same SDK facade")
    sim.add_argument("--api-key", default=None, help="API key (default $TPVP_API_KEY)")
    sim.add_argument("--row", type=int, default=None, metavar="N",
                     help="a crop row of N plants side by side (the series in turn), scanned together: first cycle "
                     "by next-best views over the row, later ones by initial views + one row plan; prints per-plant "
                     "coverage per cycle (--view-space, --radius, --rotations, --initial-view, --path-metric, "
                     "--markdown and --report do not apply)")
    sim.add_argument("--spacing", type=float, default=None, metavar="METRES",
                     help="with --row: distance between neighbouring plants (default: twice the widest "
                          "plant's half-width along the row over the season plus 0.02 m)")
    sim.add_argument("--monotone", action="store_true",
                     help="with --row: views in order along the row (a rail robot) instead of the shortest path")
    sim.add_argument("--quick", action="store_true",
                     help="with --row: a small run (2 cycles, 150 candidates, 2 first-cycle views per plant, "
                     "profile paper unless --profile)")
    _add_scan_options(sim, default_series="all bundled series")
    sim.set_defaults(func=_simulate)

    demo = subparsers.add_parser(
        "demo", help="start a local service and simulate a season of the bundled tomato over HTTP",
        description="Start `tpvp serve` on a free loopback port with SQLite in a temporary directory, run the "
        "simulated scanner over HTTP for every cycle of the bundled tomato series, print the table and stop the "
        "service.",
    )
    demo.add_argument("--keep-data", metavar="DIR", type=Path, default=None,
                      help="use (and keep) this data directory instead of a temporary one")
    _add_scan_options(demo, default_series="the bundled tomato series")
    demo.set_defaults(func=_demo)


def _add_scan_options(parser: argparse.ArgumentParser, *, default_series: str) -> None:
    parser.add_argument("--dataset", action="append", type=Path, default=None, metavar="DIR",
                        help=f"plant series directory (cloud files of one plant, one frame, ordered by name), or a "
                        f"directory of such directories; repeatable (default: {default_series})")
    parser.add_argument("--view-space", choices=("hemisphere", "sphere"), default="hemisphere",
                        help="hemisphere (with the occluding table) or sphere (default hemisphere)")
    parser.add_argument("--views", type=int, default=None, help="views of the view space (paper: 32 / 63)")
    parser.add_argument("--radius", type=float, default=PAPER_VIEW_RADIUS, help="view-sphere radius, metres (0.4)")
    parser.add_argument("--rotations", default="0", metavar="DEG[,DEG...]",
                        help="plant rotations about z, degrees; each is a separate plant (default 0; paper 0,45)")
    parser.add_argument("--initial-view", default="near_horizontal",
                        help=f"{' / '.join(PAPER_INITIAL_VIEWS)} or a view id (default near_horizontal)")
    parser.add_argument("--camera", default="paper", metavar="PRESET",
                        help="camera of the simulated scanner and of the plans: paper (default), realsense_d435, "
                        "realsense_d405 or azure_kinect_nfov")
    parser.add_argument("--profile", choices=sorted(PROFILES), default=None,
                        help="planner profile of every registration and plan (default fine, as tpvp bench)")
    from tpvp.sim.world import add_sensing_arguments

    add_sensing_arguments(parser, default="ideal")
    parser.add_argument("--fusion", choices=("tsdf", "union"), default=None,
                        help="how a cycle's captures become its observation and the next prior: tsdf (depth frames "
                        "sent as a scan and fused by the service: pose refinement and one surface; the default) or "
                        "union (the captures' points voxelised, the earlier way, kept to compare; the default with "
                        "--sensor points)")
    parser.add_argument("--noise", type=float, default=0.0, metavar="METRES",
                        help="constant depth noise std along the ray (the points and ideal sensors; the realistic "
                        "sensor models its camera's own)")
    parser.add_argument("--dropout", type=float, default=0.0, help="probability a seen point is lost")
    parser.add_argument("--seed", type=int, default=0, help="seed of noise and dropout")
    parser.add_argument("--cycles", type=int, default=None, help="only the first N frames of each series")
    parser.add_argument("--start", type=int, default=1, metavar="K",
                        help="the season starts at frame K of each series (default 1); the series' one frame is "
                        "still set by its last scan")
    parser.add_argument("--first-cycle-views", type=int, default=None,
                        help="view budget of the first (no prior) cycle (default: the planner's first_cycle.max_views)")
    parser.add_argument("--gain-stop", type=float, default=None,
                        help="stop the first cycle below this fraction of the first NBV gain "
                        "(default: the planner's first_cycle.gain_threshold)")
    parser.add_argument("--redundancy", type=int, default=None, metavar="R",
                        help="views each surface voxel must be seen by (planner setcover.redundancy; "
                        "default the profile's, 1; 2 against scanner dropout)")
    parser.add_argument("--replans", type=int, default=None, metavar="K",
                        help="closed-loop re-plans of each planned cycle: plan again from all of the cycle's scans "
                        "and scan the views added, at most K times, fewer when one adds none (default 2, with --row 1, "
                        "inflation off in a row's re-plans; 0: one plan per cycle)")
    parser.add_argument("--deterministic", action=argparse.BooleanOptionalAction, default=None,
                        help="plan reproducibly: one CP-SAT worker limited by its deterministic time, the local search "
                        "and the path without the clock, so two runs print the same table under any load (default: on "
                        "for demo, off for simulate; single plants only)")
    parser.add_argument("--no-oracle", dest="oracle", action="store_false",
                        help="skip the equal-coverage oracle of each planned cycle (the set cover on the cycle's true "
                        "plant from the same initial view at the coverage the cycle reached: oracle_equal_views, and "
                        "the summary's views_ratio_to_oracle_equal)")
    parser.add_argument("--path-metric", choices=("sphere", "euclidean"), default="sphere",
                        help="metric the service orders planned views by (default sphere, the paper's)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the results as JSON")
    parser.add_argument("--markdown", type=Path, default=None, metavar="FILE", help="write the table as markdown")
    parser.add_argument("--report", type=Path, default=None, metavar="DIR",
                        help="write one 3D page per cycle (HTML), the season chart (PNG, SVG) and an index page "
                        "(index.html) into DIR")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def _options(args: argparse.Namespace):
    from tpvp.sim.world import sensing_from_arguments
    from tpvp_scanner.simulate import SimulationOptions

    sensing = sensing_from_arguments(args, default="ideal")
    if args.start < 1:
        raise ValueError(f"--start must be a frame number >= 1, got {args.start}")
    try:
        rotations = tuple(float(r) for r in str(args.rotations).split(",") if r.strip())
    except ValueError:
        raise ValueError(f"--rotations must be comma-separated degrees, got {args.rotations!r}") from None
    return SimulationOptions(
        view_space=args.view_space, n_views=args.views, radius=args.radius, rotations=rotations or (0.0,),
        initial_view=args.initial_view, noise_std=args.noise, dropout=args.dropout, seed=args.seed,
        first_cycle_views=args.first_cycle_views, gain_stop=args.gain_stop,
        max_cycles=args.cycles, start_frame=args.start - 1, path_metric=args.path_metric, camera=args.camera,
        profile=args.profile or "fine", redundancy=args.redundancy, sensor=sensing.sensor,
        pose_error=sensing.pose_error, hand_eye_error=sensing.hand_eye_error,
        fusion=args.fusion or ("union" if sensing.sensor == "points" else "tsdf"), oracle=args.oracle,
        deterministic=bool(args.deterministic if args.deterministic is not None else args.command == "demo"),
        **({} if args.replans is None else {"replans": args.replans}),
    )


def _series(dirs: list[Path] | None, *, default: str | None = None):
    from tpvp.data.readers import _SUFFIX_FORMAT
    from tpvp.data.series import bundled_series, load_series

    if not dirs:
        series = bundled_series()
        return [s for s in series if s.name == default] if default else series
    out = []
    for d in dirs:
        if not d.is_dir():
            raise ValueError(f"--dataset {d} is not a directory")
        has_clouds = any(p.is_file() and p.suffix.lower() in _SUFFIX_FORMAT for p in d.iterdir())
        if has_clouds:
            out.append(load_series(d))
        else:
            subdirs = sorted(p for p in d.iterdir() if p.is_dir())
            if not subdirs:
                raise ValueError(f"--dataset {d} holds neither point-cloud files nor series directories")
            out += [load_series(p) for p in subdirs]
    return out


def _progress(args: argparse.Namespace):
    if args.quiet:
        return None
    return lambda message: print(message, file=sys.stderr, flush=True)


def _run(client, args: argparse.Namespace, series) -> int:
    from tpvp_scanner.season_report import format_table, summarise, write_outputs, write_report
    from tpvp_scanner.simulate import simulate

    if args.report:
        args.report.mkdir(parents=True, exist_ok=True)
    report = simulate(client, series, _options(args), progress=_progress(args), report=args.report)
    print(format_table(report.cycles))
    summary = summarise(report.cycles)
    for kind in ("first", "planned"):
        if kind in summary:
            s = summary[kind]
            gap = f", gap mean {s['gap_mean'] * 100:+.2f} pp" if "gap_mean" in s else ""
            oracle = (f" ({s['views_ratio_to_oracle_equal']:.2f} x the oracle at equal coverage, "
                      f"{s['oracle_equal_views']:.2f})" if "views_ratio_to_oracle_equal" in s else "")
            print(f"{kind:>8} cycles: {s['cycles']}, mean views {s['views']:.2f}{oracle}, mean coverage "
                  f"{s['coverage'] * 100:.2f} % (min {s['coverage_min'] * 100:.2f} %){gap}, mean movement "
                  f"{s['movement']:.2f} m, planner p50 {s['planner_seconds_p50']:.2f} s")
            if report.options.dropout > 0:
                print(f"{'':>8} under dropout {report.options.dropout:g}: expected {s['expected_coverage'] * 100:.2f} % "
                      f"of these views, ceiling {s['coverage_ceiling'] * 100:.2f} % (every view captured once)")
    print(f"server {report.server}; wall time {report.seconds:.0f} s; failed cycles {summary['failed']}")
    write_outputs(report, json_path=args.json, markdown_path=args.markdown)
    if args.report:
        print(f"report: {len(write_report(report, args.report))} files and the cycle pages in {args.report} "
              f"(open {args.report / 'index.html'})")
    return 1 if summary["failed"] else 0


def _simulate(args: argparse.Namespace) -> int:
    from tpvp_client.client import Client

    if args.row is None:
        for flag, given in (("--spacing", args.spacing is not None), ("--monotone", args.monotone),
                            ("--quick", args.quick)):
            if given:
                raise ValueError(f"{flag} applies to a row only: add --row N")
    series = _series(args.dataset)
    row_options = _row_options(args) if args.row is not None else None
    client = Client.in_process() if args.in_process else Client(args.server, args.api_key)
    with client:
        if row_options is not None:
            return _run_row(client, args, series, row_options)
        return _run(client, args, series)


def _row_options(args: argparse.Namespace):
    """The :class:`~tpvp_scanner.row_simulate.RowSimulationOptions` of ``tpvp simulate --row``."""
    from tpvp.sim.world import sensing_given
    from tpvp_scanner.row_simulate import QUICK, RowSimulationOptions

    if args.start != 1:
        raise ValueError("--start applies to single plants; a row's season starts at every series' first frame")
    if sensing_given(args) or args.fusion is not None:
        raise ValueError("--sensor, --pose-error, --hand-eye-error and --fusion apply to single plants; a row's "
                         "season is scanned with the points sensor")
    for flag, given in (("--markdown", args.markdown), ("--report", args.report)):
        if given:
            raise ValueError(f"{flag} does not apply to --row (use --json)")
    if not args.oracle:
        raise ValueError("--no-oracle applies to single plants; a row's season has no equal-coverage oracle")
    if args.deterministic:
        raise ValueError("--deterministic applies to single plants")
    quick = args.quick
    first = args.first_cycle_views
    if first is None and quick:
        first = QUICK["first_cycle_views_per_plant"] * args.row
    return RowSimulationOptions(
        plants=args.row, spacing=args.spacing,
        n_views=args.views or (QUICK["n_views"] if quick else 1000),
        max_cycles=args.cycles or (QUICK["max_cycles"] if quick else None), first_cycle_views=first,
        gain_stop=args.gain_stop, camera=args.camera,
        profile=args.profile or (QUICK["profile"] if quick else "fine"), monotone=args.monotone,
        noise_std=args.noise, dropout=args.dropout, seed=args.seed, redundancy=args.redundancy,
        **({} if args.replans is None else {"replans": args.replans}),
    )


def _run_row(client, args: argparse.Namespace, series, options) -> int:
    import json

    from tpvp_scanner.row_simulate import simulate_row
    from tpvp_scanner.season_report import format_row_table

    report = simulate_row(client, series, options, progress=_progress(args))
    print(format_row_table(report))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report.to_json(), indent=2) + "\n")
    return 1 if any(r.status != "ok" for r in report.cycles) else 0


def _demo(args: argparse.Namespace) -> int:
    from tpvp_client.client import Client
    from tpvp_scanner.server import ServiceProcess

    series = _series(args.dataset, default="tomato")
    if not series:
        raise ValueError("the bundled tomato series was not found")
    with tempfile.TemporaryDirectory(prefix="tpvp-demo-") as tmp:
        data_dir = args.keep_data or Path(tmp)
        say = _progress(args) or (lambda message: None)
        say(f"starting the TPVP service (SQLite in {data_dir}) ...")
        t0 = time.perf_counter()
        service = ServiceProcess(data_dir, tenant="demo")
        try:
            service.start()
        except RuntimeError as exc:
            print(f"tpvp demo: error: {exc}", file=sys.stderr)
            return 2
        try:
            say(f"service ready at {service.base_url} in {time.perf_counter() - t0:.1f} s "
                f"(tenant 'demo', key {service.api_key[:10]}...)")
            with Client(service.base_url, service.api_key) as client:
                code = _run(client, args, series)
            say("stopping the service ...")
        finally:
            service.stop()
        say(f"service stopped; demo done in {time.perf_counter() - t0:.0f} s")
    return code
