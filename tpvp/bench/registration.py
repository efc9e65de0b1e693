"""``tpvp bench registration``: how good is the bent prior? (paper Table IV).

Protocol. Each plant pair (prior = previous day, current = this day, one common similarity that
puts the current plant at radius 0.12 m) is turned about z by 0 and 45 degrees (prior and current
alike) and scanned by the noise-free simulated scanner (:class:`tpvp.sim.scanner.Scanner`, the
current plant as 0.002 m ground-truth voxels) on the 63-view sphere (no table) from each of the
paper's initial views (near-horizontal "17", oblique "8", near-top "21"). The observation is the
initial scan plus one next-best-view scan.

Registration methods, all on the observation of the prior-guided next-best view:

``none``         the prior as it is;
``rigid_icp``    open3d point-to-point ICP, 0.02 m correspondence cut-off;
``ed``           embedded deformation, profile ``default``;
``ed_choice``    ``ed`` followed by the planner's choice (``registration_choice``) between the
                 warp, the rigid ICP alignment and the prior as it is, by how close each lies to
                 the observation (no ground truth); the case records which was kept;
``ed_released``  embedded deformation, profile ``released`` (the authors' settings);
``cpd``          Coherent Point Drift (``pycpd`` DeformableRegistration, alpha 2, beta 2, w 0.1,
                 at most 50 iterations, tolerance 1e-3) on 1000 random points of each cloud,
                 both normalised by one similarity (observation centroid at 0, unit RMS radius)
                 as CPD's kernel width expects; the fitted field is applied to every prior point.

Next-best-view choices, each followed by ``ed``: ``prior_guided``, ``information_gain``,
``initial_only`` (no second scan).

Metric: symmetric Chamfer distance (mean of the two mean nearest-neighbour distances) between the
aligned prior, voxelised at 0.002 m, and the ground-truth voxels of the full current plant, in mm
at the 0.12 m scale; registration seconds p50 / p90 (the one-time torch / open3d import and
optimiser set-up are excluded by a warm-up registration), as wall-clock seconds and as process
CPU seconds (``cpu_seconds``: close to the wall time of an unloaded machine, since the methods
run on one thread; wall time on a shared machine counts the other processes' turns too).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

from tpvp.bench import cpu_count
from tpvp.cycle.approximation import ALIGNMENT_FACTOR, RIGID_ICP_MAX_DISTANCE
from tpvp.data.series import paper_pairs
from tpvp.metrics import chamfer_distance
from tpvp.raycast import voxelize
from tpvp.registration import get_profile, register, rigid_icp, select_alignment
from tpvp.sim.scanner import GroundTruth, Scanner
from tpvp.viewspace import PAPER_INITIAL_VIEWS, rotate_z, sphere

METHODS = ("none", "rigid_icp", "ed", "ed_choice", "ed_released", "cpd")
DEFAULT_METHODS = METHODS
#: A method "ends worse than no registration" when its Chamfer exceeds ``none``'s by more than
#: this, mm (the spread of one method over the rotations of the same case is of this order).
WORSE_THAN_NONE_MM = 0.05
NBV_CHOICES = ("prior_guided", "information_gain", "initial_only")
CPD_POINTS = 1000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The benchmark's flags."""
    parser.add_argument("--quick", action="store_true",
                        help="bundled sample only, rotation 0, oblique initial view (about a minute)")
    parser.add_argument("--json", metavar="FILE", help="write the cases and the summary as JSON")
    parser.add_argument("--rotations", default="0,45", metavar="DEG,...",
                        help="rotations about z in degrees (default 0,45)")
    parser.add_argument("--initial-views", default=",".join(PAPER_INITIAL_VIEWS), metavar="NAME,...",
                        help="initial views by name (default: all three of the paper)")
    parser.add_argument("--methods", default=",".join(DEFAULT_METHODS), metavar="NAME,...",
                        help=f"registration methods to run, of {','.join(METHODS)} (default: "
                             f"{','.join(DEFAULT_METHODS)}; 'none' and 'ed' always run)")
    parser.add_argument("--dataset", metavar="DIR",
                        help="plants directory holding prbonn_4d_tomato and phenotrack3d_maize_2022 "
                             "(default: $TPVP_PLANTS_DIR or ../shared/data/plants)")


def _cpd(prior: np.ndarray, observation: np.ndarray, rng: np.random.Generator):
    """pycpd deformable registration on subsamples; returns (warped prior, seconds) or None."""
    try:
        from pycpd import DeformableRegistration
    except ImportError:
        return None
    start = time.perf_counter()
    centre = observation.mean(axis=0)
    unit = float(np.sqrt(((observation - centre) ** 2).sum(axis=1).mean()))
    src = prior[rng.choice(len(prior), min(CPD_POINTS, len(prior)), replace=False)]
    dst = observation[rng.choice(len(observation), min(CPD_POINTS, len(observation)), replace=False)]
    reg = DeformableRegistration(X=(dst - centre) / unit, Y=(src - centre) / unit,
                                 alpha=2.0, beta=2.0, w=0.1, max_iterations=50, tolerance=1e-3)
    reg.register()
    # CPD's displacement field v(y) = sum_j exp(-|y - y_j|^2 / (2 beta^2)) W_j, at every point
    # (pycpd 2.0 only moves the points it was fitted on)
    normalised = (prior - centre) / unit
    anchors = (src - centre) / unit
    warped = np.empty_like(normalised)
    for i in range(0, len(normalised), 20000):
        part = normalised[i : i + 20000]
        d2 = ((part[:, None, :] - anchors[None, :, :]) ** 2).sum(-1)
        warped[i : i + 20000] = part + np.exp(-d2 / (2 * reg.beta**2)) @ reg.W
    return warped * unit + centre, time.perf_counter() - start


def _score(aligned: np.ndarray, truth: np.ndarray) -> float:
    """Chamfer of the aligned prior (0.002 m voxels) to the ground-truth voxels, mm."""
    return 1000.0 * chamfer_distance(voxelize(aligned, 0.002), truth)


def _case(prior, current, view_space, initial, rng, methods):
    """One (pair, rotation, initial view) case: per-method and per-NBV figures."""
    from tpvp import nbv

    truth = GroundTruth.from_points(current)
    scanner = Scanner(truth)
    first = scanner.capture(view_space.get(initial)).points
    chosen = {
        "prior_guided": nbv.prior_guided(prior, first, view_space, [initial]).view_id,
        "information_gain": nbv.information_gain(first, view_space, [initial]).view_id,
    }
    observations = {name: np.vstack([first, scanner.capture(view_space.get(v)).points])
                    for name, v in chosen.items()}
    observations["initial_only"] = first
    obs = observations["prior_guided"]
    out = {"methods": {}, "nbv": {}, "observation_points": int(len(obs))}

    def record(name, warped, seconds, cpu, **extra):
        out["methods"][name] = {"chamfer_mm": _score(warped, truth.centers), "seconds": seconds,
                                "cpu_seconds": cpu, **extra}

    def timed(fn, *a, **k):
        cpu = time.process_time()
        result = fn(*a, **k)
        return result, time.process_time() - cpu

    record("none", prior, 0.0, 0.0)
    if "rigid_icp" in methods:
        r, cpu = timed(rigid_icp, prior, obs)
        record("rigid_icp", r.warped, r.seconds, cpu)
    ed, cpu = timed(register, prior, obs, config=get_profile("default"))
    record("ed", ed.warped, ed.seconds, cpu, iterations=ed.iterations, converged=ed.converged,
           low_confidence=ed.low_confidence)
    if "ed_choice" in methods:
        t, cpu0 = time.perf_counter(), time.process_time()
        rigid = rigid_icp(prior, obs, max_distance=RIGID_ICP_MAX_DISTANCE)
        picked = select_alignment(ed, prior, obs, rigid=rigid.warped, factor=ALIGNMENT_FACTOR)
        record("ed_choice", picked.warped, ed.seconds + time.perf_counter() - t,
               cpu + time.process_time() - cpu0, alignment=picked.alignment,
               alignment_scores_mm={k: 1000 * v for k, v in picked.alignment_scores.items()})
    if "ed_released" in methods:
        r, cpu = timed(register, prior, obs, config=get_profile("released"))
        record("ed_released", r.warped, r.seconds, cpu, iterations=r.iterations)
    if "cpd" in methods:
        fitted, cpu = timed(_cpd, prior, obs, rng)
        if fitted is not None:
            record("cpd", fitted[0], fitted[1], cpu)
    for name, observation in observations.items():
        if name == "prior_guided":
            score = out["methods"]["ed"]["chamfer_mm"]
        else:
            score = _score(register(prior, observation).warped, truth.centers)
        out["nbv"][name] = {"view": chosen.get(name), "chamfer_mm": score}
    return out


def _summary(cases: list[dict]) -> tuple[dict, dict]:
    summary = {}
    for m in METHODS:
        rows = [c["methods"][m] for c in cases if m in c["methods"]]
        if rows:
            secs = [r["seconds"] for r in rows]
            cpu = [r.get("cpu_seconds", math.nan) for r in rows]
            summary[m] = {"chamfer_mm": float(np.mean([r["chamfer_mm"] for r in rows])),
                          "chamfer_std": float(np.std([r["chamfer_mm"] for r in rows])),
                          "seconds_p50": float(np.percentile(secs, 50)),
                          "seconds_p90": float(np.percentile(secs, 90)),
                          "cpu_seconds_p50": float(np.percentile(cpu, 50)),
                          "cpu_seconds_p90": float(np.percentile(cpu, 90)), "cases": len(rows),
                          "worse_than_none": sum(
                              r["chamfer_mm"] > c["methods"]["none"]["chamfer_mm"] + WORSE_THAN_NONE_MM
                              for c in cases for r in [c["methods"].get(m)] if r is not None)}
            kept = [r["alignment"] for r in rows if "alignment" in r]
            if kept:
                summary[m]["alignment"] = {a: kept.count(a) for a in sorted(set(kept))}
    nbv = {n: {"chamfer_mm": float(np.mean([c["nbv"][n]["chamfer_mm"] for c in cases])),
               "chamfer_std": float(np.std([c["nbv"][n]["chamfer_mm"] for c in cases]))}
           for n in NBV_CHOICES if cases}
    return summary, nbv


def run(args: argparse.Namespace) -> int:
    """Run the benchmark, print its table, optionally write JSON. Returns the exit status."""
    pairs = paper_pairs(args.dataset, quick=bool(args.quick))
    view_space = sphere()
    rotations, initials = _grid(args)
    missing_cpd = False
    try:
        import pycpd  # noqa: F401
    except ImportError:
        missing_cpd = True
    methods = [m for m in _methods(args) if not (m == "cpd" and missing_cpd)]
    rng = np.random.default_rng(0)
    register(pairs[0].prior, pairs[0].current[:2000])  # warm-up: imports and optimiser set-up
    rigid_icp(pairs[0].prior[:2000], pairs[0].current[:2000])
    cases = []
    for pair in pairs:
        for degrees in rotations:
            prior, current = rotate_z(pair.prior, degrees), rotate_z(pair.current, degrees)
            for initial_name, initial in initials.items():
                case = _case(prior, current, view_space, initial, rng, methods)
                case.update(pair=pair.label, rotation_deg=degrees, initial_view=initial_name)
                cases.append(case)
                print(_case_line(case), flush=True)
    summary, nbv = _summary(cases)
    print(_table(summary, nbv, len(cases), missing_cpd))
    by_kind = {}
    for kind in sorted({c["pair"].split("/")[0] for c in cases}):
        part = [c for c in cases if c["pair"].split("/")[0] == kind]
        kind_summary, kind_nbv = _summary(part)
        by_kind[kind] = {"cases": len(part), "summary": kind_summary, "nbv": kind_nbv}
        figures = " ".join(f"{m} {v['chamfer_mm']:.3f}" for m, v in kind_summary.items())
        choices = " ".join(f"{n} {v['chamfer_mm']:.3f}" for n, v in kind_nbv.items())
        print(f"{kind} ({len(part)} cases), chamfer mm: {figures} | {choices}")
    if args.json:
        report = {"cases": cases, "summary": summary, "nbv": nbv, "by_kind": by_kind,
                  "setup": {"view_space": "sphere63", "quick": bool(args.quick),
                            "rotations_deg": list(rotations), "initial_views": dict(initials),
                            "methods": methods,
                            "cpd": None if missing_cpd else {"points": CPD_POINTS, "alpha": 2.0, "beta": 2.0,
                                                             "w": 0.1, "max_iterations": 50},
                            "machine": f"{platform.machine()} {platform.processor() or ''} "
                                       f"{cpu_count()} cpu".strip()}}
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0


def _grid(args: argparse.Namespace) -> tuple[tuple[float, ...], dict[str, str]]:
    """Rotations and initial views of the run (``--quick``: rotation 0, oblique view)."""
    if args.quick:
        return (0.0,), {"oblique": PAPER_INITIAL_VIEWS["oblique"]}
    try:
        rotations = tuple(float(r) for r in str(getattr(args, "rotations", "0,45")).split(","))
    except ValueError:
        raise ValueError(f"--rotations must be comma-separated degrees, got {args.rotations!r}") from None
    names = str(getattr(args, "initial_views", ",".join(PAPER_INITIAL_VIEWS))).split(",")
    unknown = [n for n in names if n not in PAPER_INITIAL_VIEWS]
    if unknown:
        raise ValueError(f"--initial-views must name {sorted(PAPER_INITIAL_VIEWS)}, got {unknown}")
    return rotations, {n: PAPER_INITIAL_VIEWS[n] for n in names}


def _methods(args: argparse.Namespace) -> list[str]:
    """The registration methods named by ``--methods`` ('none' and 'ed' always), in METHODS order."""
    names = set(str(getattr(args, "methods", ",".join(DEFAULT_METHODS))).split(",")) | {"none", "ed"}
    unknown = sorted(names - set(METHODS))
    if unknown:
        raise ValueError(f"--methods must name {list(METHODS)}, got {unknown}")
    return [m for m in METHODS if m in names]


def _case_line(case: dict) -> str:
    figures = " ".join(f"{m}={v['chamfer_mm']:.2f}" for m, v in case["methods"].items())
    nbv = " ".join(f"{n}={v['chamfer_mm']:.2f}" for n, v in case["nbv"].items())
    return f"{case['pair']:36s} rot={case['rotation_deg']:>4.0f} {case['initial_view']:15s} {figures} | {nbv}"


def _table(summary: dict, nbv: dict, n: int, missing_cpd: bool) -> str:
    lines = [f"\nregistration benchmark, {n} cases (sphere 63 views; Chamfer to the full current plant, mm)",
             f"{'method':14s} {'chamfer mm':>16s} {'p50 s':>8s} {'p90 s':>8s} {'cpu p50':>8s} {'cpu p90':>8s} "
             f"worse than none (> {WORSE_THAN_NONE_MM} mm)"]
    for m, s in summary.items():
        kept = s.get("alignment")
        lines.append(f"{m:14s} {s['chamfer_mm']:8.3f} +- {s['chamfer_std']:5.3f} "
                     f"{s['seconds_p50']:8.3f} {s['seconds_p90']:8.3f} "
                     f"{s['cpu_seconds_p50']:8.3f} {s['cpu_seconds_p90']:8.3f} {s['worse_than_none']:3d}"
                     + ("" if not kept else "   kept: " + ", ".join(f"{a} {n}" for a, n in kept.items())))
    if missing_cpd:
        lines.append("cpd            skipped: pycpd is not installed (pip install pycpd)")
    lines.append(f"\n{'nbv (then ed)':18s} {'chamfer mm':>16s}")
    for name, s in nbv.items():
        lines.append(f"{name:18s} {s['chamfer_mm']:8.3f} +- {s['chamfer_std']:5.3f}")
    return "\n".join(lines)
