"""``tpvp bench fusion``: one cycle's depth frames fused into one surface, how fast and how true.

Protocol. Every frame (date) of a plant series, mapped by the one similarity that puts the last
frame's farthest point at 0.12 m from its centroid (as ``tpvp simulate`` does), is one cycle. The
simulated robot (:class:`tpvp.sim.world.World`, ``--sensor``, ``--pose-error``,
``--hand-eye-error``; the hemisphere's table) captures ``--views`` views of the paper's
32-view hemisphere, spread evenly over it, as depth images at the camera's resolution. The
frames are fused by :func:`tpvp.fusion.fuse_frames` (plant scale measured on the frames) and,
for comparison, their reported points are voxelised into one union at the ground truth's voxel
(the simulator's earlier fusion).

Figures per cycle: fusion wall seconds (each stage and the total; one warm-up fusion before the
first cycle absorbs the one-time imports), fused points, mean distance of the fused points to the
true plant (mm), the reported poses' error against the true camera poses before and after the
refinement (camera centre mm, rotation deg; the refined poses are compared after removing the
motion common to all of them, which moves the whole model and no view against another), the
plant scale measured against the true plant's, and the sensor's depth noise at the mean view
distance, and the completeness: the percent of the ground-truth voxels the true cameras saw
that have a fused point within reach (the ground-truth voxel edge, three depth noise deviations
or two pixel footprints at the mean view distance, whichever is largest). The union's points,
distance to the truth and completeness are printed beside.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np

from tpvp.bench import cpu_count
from tpvp.data.series import PlantSeries, bundled_series, load_series, normalising_similarity
from tpvp.frames import pose_from_matrix
from tpvp.fusion import FusionConfig, fuse_frames, pose_difference
from tpvp.neighbours import Neighbours
from tpvp.raycast import voxelize
from tpvp.scale import PAPER_PLANT_RADIUS, plant_radius
from tpvp.sim.scanner import GROUND_TRUTH_VOXEL
from tpvp.sim.sensor import realistic_noise
from tpvp.sim.world import Sensing, World, add_sensing_arguments, sensing_from_arguments
from tpvp.viewspace import PAPER_VIEW_RADIUS, View, hemisphere

#: Views captured per cycle by default: about what a planned cycle of the seasons scans.
DEFAULT_VIEWS = 24


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, default=None, metavar="DIR",
                        help="a plant series directory (default: the bundled tomato)")
    parser.add_argument("--cycles", type=int, default=None, help="only the first N frames of the series")
    parser.add_argument("--views", type=int, default=DEFAULT_VIEWS,
                        help=f"views captured per cycle, of the 32 (default {DEFAULT_VIEWS})")
    parser.add_argument("--camera", default="realsense_d435", help="camera preset (default realsense_d435)")
    add_sensing_arguments(parser, default="realistic")
    parser.add_argument("--seed", type=int, default=0, help="seed of the noise and the pose errors")
    parser.add_argument("--json", metavar="FILE", help="write the cycles and the summary as JSON")
    parser.add_argument("--markdown", metavar="FILE", help="write the report as markdown")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark, print its figures, optionally write JSON and markdown."""
    if not 1 <= args.views <= 32:
        raise ValueError(f"--views must be in 1..32, got {args.views}")
    if args.cycles is not None and args.cycles < 1:
        raise ValueError(f"--cycles must be >= 1, got {args.cycles}")
    sensing = sensing_from_arguments(args, default="realistic", camera=args.camera, seed=args.seed)
    if not sensing.images:
        raise ValueError("the fusion benchmark needs depth images: --sensor ideal or realistic")
    series = _series(args.dataset)
    frames = series.frames[: args.cycles] if args.cycles else series.frames
    similarity = normalising_similarity(series.frames[-1].load(), radius=PAPER_PLANT_RADIUS)
    space = hemisphere(n=32, radius=PAPER_VIEW_RADIUS)
    pick = np.unique(np.round(np.linspace(0, len(space) - 1, args.views)).astype(int))
    views = [space[int(i)] for i in pick]
    poses = sensing.pose_model(args.seed)  # one hand-eye offset for the season
    config = FusionConfig()
    cycles = []
    for index, frame in enumerate(frames):
        truth = similarity.apply(frame.load())
        voxel = GROUND_TRUTH_VOXEL * plant_radius(truth) / PAPER_PLANT_RADIUS
        world = World(truth, sensing, voxel_size=voxel, table=True, poses=poses, seed=args.seed + 1000 * index)
        captures = [world.capture(v) for v in views]
        if index == 0:
            fuse_frames([c.frame for c in captures[:2]], config)  # warm-up: imports, first calls
        model = fuse_frames([c.frame for c in captures], config)
        union = voxelize(np.vstack([c.points for c in captures if len(c.points)]), voxel)
        seen = world.ground_truth.centers[np.unique(np.concatenate([c.voxel_ids for c in captures]))]
        cycles.append(_cycle(frame.name, truth, seen, views, captures, model, union, sensing))
        print(_line(cycles[-1]), flush=True)
    summary = _summary(cycles)
    setup = {"series": series.name, "views": len(views), "camera": sensing.camera, "sensor": sensing.sensor,
             "pose_error": [sensing.pose_error.translation, sensing.pose_error.rotation],
             "hand_eye_error": [sensing.hand_eye_error.translation, sensing.hand_eye_error.rotation],
             "seed": args.seed, "machine": f"{platform.machine()} {cpu_count()} cpu"}
    print(_table(summary, setup))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"setup": setup, "summary": summary, "cycles": cycles}, indent=1) + "\n")
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(_markdown(summary, setup, cycles))
    return 0


def _series(directory: Path | None) -> PlantSeries:
    if directory is not None:
        if not Path(directory).is_dir():
            raise ValueError(f"--dataset {directory} is not a directory")
        return load_series(directory)
    return next(s for s in bundled_series() if s.name == "tomato")


def _cycle(name: str, truth: np.ndarray, seen: np.ndarray, views: list[View], captures, model, union: np.ndarray,
           sensing: Sensing) -> dict:
    tree = Neighbours(truth)
    before = [_pose_error(c.frame.pose, v) for c, v in zip(captures, views)]
    refined = [f.pose for f in model.frames]
    common = _common_motion(refined, views)
    after = [_pose_error(_moved(p, common), v) for p, v in zip(refined, views)]
    distance = float(np.mean([np.linalg.norm(v.position - truth.mean(axis=0)) for v in views]))
    fx = captures[0].frame.camera.fx
    sigma = realistic_noise(sensing.camera).sigma(distance, fx) if sensing.sensor == "realistic" else 0.0
    reach = max(GROUND_TRUTH_VOXEL * plant_radius(truth) / PAPER_PLANT_RADIUS, 3.0 * float(sigma), 2.0 * distance / fx)
    return {
        "frame": name, "frames": len(captures), "seconds": {k: round(v, 4) for k, v in model.seconds.items()},
        "points": len(model.points), "to_truth_mm": 1e3 * float(tree.query(model.points)[0].mean()),
        "union_points": len(union), "union_to_truth_mm": 1e3 * float(tree.query(union)[0].mean()),
        "completeness": _held(seen, model.points, reach), "union_completeness": _held(seen, union, reach),
        "pose_error_before_mm": float(np.mean([b[0] for b in before])),
        "pose_error_before_deg": float(np.mean([b[1] for b in before])),
        "pose_error_after_mm": float(np.mean([a[0] for a in after])),
        "pose_error_after_deg": float(np.mean([a[1] for a in after])),
        "thickness_mm": 1e3 * float(model.thickness),
        "plant_scale": float(model.plant_scale), "true_plant_scale": plant_radius(truth) / PAPER_PLANT_RADIUS,
        "noise_mm_at_mean_distance": 1e3 * float(sigma), "mean_view_distance_m": distance,
    }


def _held(seen: np.ndarray, points: np.ndarray, reach: float) -> float:
    """Percent of the seen ground-truth voxel centres with one of ``points`` within ``reach``."""
    if len(seen) == 0 or len(points) == 0:
        return 0.0
    return 100.0 * float(np.mean(Neighbours(points).query(seen)[0].reshape(-1) <= reach))


def _pose_error(believed: View, true: View) -> tuple[float, float]:
    """Camera-centre distance (mm) and rotation angle (deg) between two poses."""
    translation, degrees = pose_difference(believed.matrix, true.matrix)
    return 1e3 * translation, degrees


def _common_motion(poses: list[View], truth: list[View]) -> np.ndarray:
    """The rigid motion (4x4) that best maps the refined camera centres onto the true ones (a
    motion of the whole model, invisible to the fusion)."""
    a = np.array([p.position for p in poses])
    b = np.array([t.position for t in truth])
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    rotation = vt.T @ d @ u.T
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rotation, cb - rotation @ ca
    return out


def _moved(pose: View, motion: np.ndarray) -> View:
    return pose_from_matrix(motion @ pose.matrix, view_id=pose.id)


def _summary(cycles: list[dict]) -> dict:
    def mean(key: str) -> float:
        return float(np.mean([c[key] for c in cycles]))

    total = [c["seconds"]["total"] for c in cycles]
    out = {"cycles": len(cycles), "seconds_p50": float(np.median(total)), "seconds_max": float(np.max(total))}
    for stage in ("clean", "refine", "integrate", "extract"):
        out[f"{stage}_seconds_p50"] = float(np.median([c["seconds"][stage] for c in cycles]))
    for key in ("points", "to_truth_mm", "union_points", "union_to_truth_mm", "completeness", "union_completeness",
                "pose_error_before_mm",
                "pose_error_before_deg", "pose_error_after_mm", "pose_error_after_deg", "thickness_mm",
                "noise_mm_at_mean_distance"):
        out[key] = mean(key)
    out["plant_scale_ratio"] = float(np.mean([c["plant_scale"] / c["true_plant_scale"] for c in cycles]))
    return out


def _line(c: dict) -> str:
    return (f"{c['frame']}: {c['frames']} frames fused in {c['seconds']['total']:.2f} s "
            f"(refine {c['seconds']['refine']:.2f}, integrate {c['seconds']['integrate']:.2f}); {c['points']} points "
            f"{c['to_truth_mm']:.2f} mm from the plant, holding {c['completeness']:.1f} % of it (union {c['union_points']} "
            f"points, {c['union_to_truth_mm']:.2f} mm, {c['union_completeness']:.1f} %); "
            f"pose error {c['pose_error_before_mm']:.2f} mm / {c['pose_error_before_deg']:.3f} deg -> "
            f"{c['pose_error_after_mm']:.2f} mm / {c['pose_error_after_deg']:.3f} deg; "
            f"scale {c['plant_scale']:.3f} (true {c['true_plant_scale']:.3f})")


def _rows(s: dict) -> list[tuple[str, str]]:
    return [
        ("fusion seconds p50 / max", f"{s['seconds_p50']:.2f} / {s['seconds_max']:.2f}"),
        ("of which clean / refine / integrate / extract (p50)",
         f"{s['clean_seconds_p50']:.2f} / {s['refine_seconds_p50']:.2f} / {s['integrate_seconds_p50']:.2f} / "
         f"{s['extract_seconds_p50']:.2f}"),
        ("fused points (union)", f"{s['points']:.0f} ({s['union_points']:.0f})"),
        ("mean distance to the true plant, mm (union)", f"{s['to_truth_mm']:.3f} ({s['union_to_truth_mm']:.3f})"),
        ("seen true plant within reach of the model, % (union)",
         f"{s['completeness']:.1f} ({s['union_completeness']:.1f})"),
        ("depth noise at the mean view distance, mm", f"{s['noise_mm_at_mean_distance']:.3f}"),
        ("pose error before -> after, mm", f"{s['pose_error_before_mm']:.3f} -> {s['pose_error_after_mm']:.3f}"),
        ("pose error before -> after, deg", f"{s['pose_error_before_deg']:.3f} -> {s['pose_error_after_deg']:.3f}"),
        ("residual thickness, mm", f"{s['thickness_mm']:.3f}"),
        ("measured / true plant scale", f"{s['plant_scale_ratio']:.3f}"),
    ]


def _table(summary: dict, setup: dict) -> str:
    head = (f"{setup['series']}: {summary['cycles']} cycles of {setup['views']} frames, {setup['sensor']} "
            f"{setup['camera']}, pose error {setup['pose_error'][0] * 1e3:g} mm / {setup['pose_error'][1]:g} deg, "
            f"hand-eye {setup['hand_eye_error'][0] * 1e3:g} mm / {setup['hand_eye_error'][1]:g} deg "
            f"({setup['machine']})")
    width = max(len(k) for k, _ in _rows(summary))
    return "\n".join([head] + [f"  {k.ljust(width)}  {v}" for k, v in _rows(summary)])


def _markdown(summary: dict, setup: dict, cycles: list[dict]) -> str:
    lines = ["# Fusion benchmark", "", "Generated by `tpvp bench fusion` (see `tpvp.bench.fusion` for the protocol).", "",
             f"Series `{setup['series']}`, {summary['cycles']} cycles of {setup['views']} frames; {setup['sensor']} "
             f"`{setup['camera']}`; pose error {setup['pose_error'][0] * 1e3:g} mm / {setup['pose_error'][1]:g} deg "
             f"per capture, hand-eye {setup['hand_eye_error'][0] * 1e3:g} mm / {setup['hand_eye_error'][1]:g} deg; "
             f"seed {setup['seed']}; {setup['machine']}.", "", "| figure | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in _rows(summary)]
    lines += ["", "| frame | seconds | points | to truth mm | complete % | union points | union to truth mm | "
                  "union complete % | pose mm before -> after | pose deg before -> after | scale (true) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {c['frame']} | {c['seconds']['total']:.2f} | {c['points']} | {c['to_truth_mm']:.3f} | "
              f"{c['completeness']:.1f} | {c['union_points']} | {c['union_to_truth_mm']:.3f} | "
              f"{c['union_completeness']:.1f} | {c['pose_error_before_mm']:.2f} -> "
              f"{c['pose_error_after_mm']:.2f} | {c['pose_error_before_deg']:.3f} -> {c['pose_error_after_deg']:.3f} | "
              f"{c['plant_scale']:.3f} ({c['true_plant_scale']:.3f}) |" for c in cycles]
    return "\n".join(lines) + "\n"
