"""The planning benchmark's reports: the markdown tables of a run (:func:`markdown_report`), the
normalised and true-size runs side by side (:func:`true_size_report`), the ``--json`` and
``--markdown`` files and the ``--plots`` pictures of ``tpvp bench planning``
(:mod:`tpvp.bench.planning` runs the cases)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tpvp.bench.planning import EQUAL_COVERAGE_METHODS, METHODS, BenchSettings, json_default, target_entry
from tpvp.viewspace import by_name, rotate_z


def write_outputs(args: argparse.Namespace, result: dict, text: str) -> None:
    """``--json`` and ``--markdown`` files of a run."""
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, default=json_default))
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(text)


#: ``--true-size`` targets: the true-size run within this of the normalised one.
TRUE_SIZE_COVERAGE_PP = 0.3
TRUE_SIZE_VIEWS = 1.0


def true_size_report(normalised: dict, true_size: dict) -> str:
    """The normalised and true-size runs side by side (markdown), with the agreement targets.

    One table row per view space and size; further sections (another view space, a large
    candidate space) are separate tables after it.
    """
    lines = [f"Planning benchmark at true size: {true_size['meta']['n_cases']} cases per run, wall time "
             f"{normalised['meta']['wall_seconds'] + true_size['meta']['wall_seconds']:.0f} s, "
             f"{true_size['meta']['machine']}.", "",
             "| view space | plants | views | coverage % | min coverage % | plan s p50 | plant scale (range) |",
             "|---|---|---|---|---|---|---|"]
    targets = []
    for space in true_size["summary"]:
        rows = {}
        for size, result in (("normalised (0.12 m)", normalised), ("true size (m)", true_size)):
            m = result["summary"][space]["tpvp"]
            scales = [r["plant_scale"] for r in result["cases"] if r["view_space"] == space and r["method"] == "tpvp"]
            rows[size] = m
            lines.append(f"| {space} | {size} | {m['views']:.2f} ± {m['views_std']:.2f} | "
                         f"{m['coverage']:.2f} ± {m['coverage_std']:.2f} | {m['coverage_min']:.2f} | "
                         f"{m['plan_seconds_p50']:.2f} | {min(scales):.3g}-{max(scales):.3g} |")
        a, b = rows.values()
        d_cov, d_views = b["coverage"] - a["coverage"], b["views"] - a["views"]
        targets.append(target_entry(f"coverage within {TRUE_SIZE_COVERAGE_PP} pp", space, d_cov,
                                    TRUE_SIZE_COVERAGE_PP, abs(d_cov) <= TRUE_SIZE_COVERAGE_PP))
        targets.append(target_entry(f"views within {TRUE_SIZE_VIEWS}", space, d_views, TRUE_SIZE_VIEWS,
                                    abs(d_views) <= TRUE_SIZE_VIEWS))
    lines += ["", "| target | view space | true size - normalised | threshold | met |", "|---|---|---|---|---|"]
    lines += [f"| {t['name']} | {t['view_space']} | {t['value']:+.2f} | {t['threshold']:.2f} | "
              f"{'yes' if t['met'] else 'no'} |" for t in targets]
    return "\n".join(lines)


def markdown_report(result: dict) -> str:
    """The benchmark's tables (one per view space, then the targets) as markdown."""
    lines = []
    meta = result["meta"]
    lines.append(f"Planning benchmark: {meta['n_cases']} cases, wall time {meta['wall_seconds']:.0f} s, "
                 f"{meta['machine']}.")
    for space, methods in result["summary"].items():
        n = max((m.get("n", 0) for k, m in methods.items() if isinstance(m, dict)), default=0)
        lines += ["", f"### {space} ({n} cases)", "",
                  "| method | views | coverage % | movement m (sphere) | movement m (euclid.) | plan s p50 |",
                  "|---|---|---|---|---|---|"]
        for method in METHODS:
            m = methods.get(method)
            if m is None:
                continue
            p50 = m.get("plan_seconds_p50")
            lines.append(
                f"| {method} | {m['views']:.2f} ± {m['views_std']:.2f} | "
                f"{m['coverage']:.2f} ± {m['coverage_std']:.2f} | "
                f"{m['movement_sphere']:.2f} ± {m['movement_sphere_std']:.2f} | "
                f"{m['movement_euclidean']:.2f} ± {m['movement_euclidean_std']:.2f} | "
                f"{'-' if p50 is None else f'{p50:.2f}'} |")
        tp = methods.get("tpvp", {})
        for method in EQUAL_COVERAGE_METHODS:
            m = methods.get(method, {})
            if "views_ratio_to_oracle_equal" in m:
                lines += ["", f"{method} views / oracle_equal views (same coverage per case): mean "
                          f"{m['views_ratio_to_oracle_equal']:.3f}, max {m['views_ratio_to_oracle_equal_max']:.3f}"]
        cl = methods.get("tpvp_closed_loop", {})
        if "plans_per_cycle" in cl:
            lines += ["", f"tpvp_closed_loop: {cl['plans_per_cycle']:.2f} plans per cycle, plan s p50 per plan "
                      f"{cl.get('plan_seconds_p50', 0):.2f}, per cycle {cl['cycle_plan_seconds_p50']:.2f}"]
        if "stage_seconds_p50" in tp:
            st = tp["stage_seconds_p50"]
            lines += ["", "tpvp stage seconds (p50): " + ", ".join(f"{k} {v:.3f}" for k, v in st.items())
                      + f"; NBV choice p50 {tp.get('nbv_seconds_p50', 0):.3f} s"]
    by_kind = result.get("by_kind", {})
    if by_kind:
        lines += ["", "### by plant type (tpvp / tpvp_closed_loop / tpvp_no_inflation / oracle_equal)", "",
                  "| view space | plant | method | views | coverage % | views / oracle_equal |",
                  "|---|---|---|---|---|---|"]
        for space, kinds in by_kind.items():
            for kind, methods in kinds.items():
                for method in ("tpvp", "tpvp_closed_loop", "tpvp_no_inflation", "oracle_equal"):
                    m = methods.get(method)
                    if m:
                        ratio = m.get("views_ratio_to_oracle_equal")
                        lines.append(f"| {space} | {kind} | {method} | {m['views']:.2f} ± {m['views_std']:.2f}"
                                     f" | {m['coverage']:.2f} ± {m['coverage_std']:.2f} | "
                                     f"{'-' if ratio is None else f'{ratio:.3f}'} |")
    if result.get("targets"):
        lines += ["", "### targets", "", "| target | view space | value | threshold | met |",
                  "|---|---|---|---|---|"]
        for t in result["targets"]:
            thr = "-" if t["threshold"] is None else f"{t['threshold']:.2f}"
            note = f" ({t['note']})" if t.get("note") else ""
            lines.append(f"| {t['name']}{note} | {t['view_space']} | {t['value']:.2f} | {thr} | "
                         f"{'yes' if t['met'] else 'no'} |")
    return "\n".join(lines)


def write_plots(result: dict, pairs, settings: BenchSettings, directory: Path, *,
                pages: dict[str, tuple[str, float]] | None = None) -> list[str]:
    """Write the charts (:func:`tpvp.charts.bench_charts`), the SVG plans and the plan pages
    (``pages``: view space -> (HTML, seconds it took to build)) into ``directory``; returns lines
    saying what was written."""
    from tpvp.charts import bench_charts

    directory.mkdir(parents=True, exist_ok=True)
    notes = [f"plots: wrote {path}" for path in bench_charts(result, directory)]
    notes += _plan_pictures(result, pairs, directory)
    for space_name, (html, seconds) in (pages or {}).items():
        path = directory / f"plan_{space_name}.html"
        path.write_text(html, encoding="utf-8")
        notes.append(f"plots: wrote {path} ({len(html.encode()):,} bytes, built in {seconds:.2f} s)")
    return notes


def _plan_pictures(result: dict, pairs, directory: Path) -> list[str]:
    from tpvp.plot import plan_svg, route_polyline

    notes = []
    for space_name in result["summary"]:
        rec = next((r for r in result["cases"] if r["view_space"] == space_name and r["method"] == "tpvp"), None)
        pair = next((p for p in pairs if rec and p.label == rec["pair"]), None)
        if rec is None or pair is None:
            continue
        space = by_name(space_name)
        idx = [space.index(i) for i in rec["view_ids"]]
        positions = space.positions[idx]
        svg = plan_svg(rotate_z(pair.current, rec["rotation_deg"]), space.positions,
                       visited=idx[:2], planned=idx[2:], path=route_polyline(positions),
                       title=f"tpvp {space_name} {rec['pair']}: {rec['views']} views, "
                             f"{rec['coverage']:.1f}%")
        path = directory / f"plan_{space_name}.svg"
        path.write_text(svg)
        notes.append(f"plots: wrote {path}")
    return notes
