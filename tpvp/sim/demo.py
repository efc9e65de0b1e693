"""``tpvp scan``: simulate scanning real plants from a whole view space and print what was seen."""

from __future__ import annotations

import argparse
import time

import numpy as np

from tpvp.data.series import bundled_series, load_series, normalising_similarity
from tpvp.metrics import surface_coverage
from tpvp.sim.scanner import GroundTruth, Scanner
from tpvp.viewspace import by_name


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "scan", help="simulate a depth scan of a plant from every view of a view space",
        description=__doc__,
    )
    parser.add_argument("--dataset", action="append", metavar="DIR",
                        help="plant-series directory (repeatable); default: the bundled sample")
    parser.add_argument("--view-space", choices=("sphere", "hemisphere", "both"), default="both")
    parser.add_argument("--frames", choices=("last", "all"), default="last",
                        help="scan the last frame of each series (default) or every frame")
    parser.add_argument("--noise", type=float, default=0.0, help="depth noise std, metres")
    parser.add_argument("--per-view", action="store_true", help="print one line per view")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    series = [load_series(d) for d in args.dataset] if args.dataset else bundled_series()
    spaces = ["sphere", "hemisphere"] if args.view_space == "both" else [args.view_space]
    print(f"{'plant':<24} {'space':<10} {'views':>5} {'gt voxels':>9} {'visible':>8} "
          f"{'1st view %':>10} {'capture s':>9}")
    for s in series:
        frames = s.frames if args.frames == "all" else s.frames[-1:]
        for frame in frames:
            points = frame.load()
            gt = GroundTruth.from_points(normalising_similarity(points).apply(points))
            for name in spaces:
                _scan_one(f"{s.name}/{frame.name}", gt, name, args)
    return 0


def _scan_one(label: str, gt: GroundTruth, space_name: str, args: argparse.Namespace) -> None:
    space = by_name(space_name)
    start = time.perf_counter()
    scanner = Scanner(gt, table=space_name == "hemisphere", noise_std=args.noise)
    scans = [scanner.capture(view) for view in space]
    seconds = time.perf_counter() - start
    visibility = scanner.visibility(space)
    visible = int(np.asarray(visibility.sum(axis=0) > 0).sum())
    first = surface_coverage(scans[0].voxel_ids, visibility)
    if args.per_view:
        seen: set[int] = set()
        for view, scan in zip(space, scans):
            new = len(set(scan.voxel_ids.tolist()) - seen)
            seen |= set(scan.voxel_ids.tolist())
            elevation = np.degrees(np.arcsin((view.position[2] - space.center[2]) / space.radius))
            print(f"  view {view.id:>3} elev {elevation:6.1f} deg: {len(scan.points):6d} points, "
                  f"{new:5d} new voxels, coverage {100 * len(seen) / visible:6.2f} %")
    print(f"{label:<24} {space_name:<10} {len(space):>5} {len(gt):>9} {visible:>8} "
          f"{100 * first:>10.2f} {seconds:>9.3f}")
