"""The simulated seasons' reports: the cycles as a terminal table and as markdown, the season's
JSON and summary, and the ``--report`` directory's index page and chart, for one plant at a time
(:mod:`tpvp_scanner.simulate` plays the season) and for a crop row
(:mod:`tpvp_scanner.row_simulate`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

if TYPE_CHECKING:
    from tpvp_scanner.row_simulate import RowCycleResult, RowSimulationReport
    from tpvp_scanner.simulate import CycleResult, SimulationReport

__all__ = ["cycle_page_name", "format_row_table", "format_table", "json_ready", "summarise", "to_markdown",
           "write_outputs", "write_report"]


def json_ready(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None, tuples as lists (strict JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    return value


def cycle_page_name(plant_id: str, cycle: int) -> str:
    """File name of a cycle's 3D page in a ``--report`` directory."""
    return f"{plant_id}-cycle{cycle:02d}.html"


def cell(value: float, fmt: str) -> str:
    """A table cell: ``value`` formatted with ``fmt``, ``-`` when it is not finite (not measured)."""
    return "-" if not math.isfinite(value) else format(value, fmt)


def text_table(columns: Sequence[str], rows: Sequence[Sequence[str]], *, right: Sequence[int] = ()) -> list[str]:
    """The lines of a fixed-width table: the ``columns`` header, a rule, then ``rows``; the columns
    at the indices in ``right`` right-aligned, the others left-aligned."""
    cells = [list(columns)] + [list(row) for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(columns))]
    lines = ["  ".join(c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths))).rstrip()
             for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return lines


# -- one plant at a time ----------------------------------------------------------------------


#: Per-cycle figures of the sensing and fusion that :func:`summarise` averages.
_SIGNALS = ("fused_points", "prior_to_truth_mm", "pose_correction_mm", "pose_correction_deg", "fusion_thickness_mm",
            "registration_confidence")


def summarise(rows: Sequence[CycleResult]) -> dict[str, Any]:
    """Mean views / coverage / movement / planner seconds of the ok cycles, per kind."""
    out: dict[str, Any] = {}
    for kind in ("first", "planned"):
        ok = [r for r in rows if r.status == "ok" and r.kind == kind]
        if not ok:
            continue
        out[kind] = {
            "cycles": len(ok),
            "views": float(np.mean([r.views for r in ok])),
            "coverage": float(np.mean([r.coverage for r in ok])),
            "coverage_min": float(np.min([r.coverage for r in ok])),
            "expected_coverage": float(np.mean([r.expected_coverage for r in ok])),
            "coverage_ceiling": float(np.mean([r.coverage_ceiling for r in ok])),
            "movement": float(np.mean([r.movement for r in ok])),
            "planner_seconds_p50": float(np.median([r.planner_seconds for r in ok])),
        }
        if kind == "planned":
            out[kind]["replan_views"] = float(np.mean([r.replan_views for r in ok]))
            out[kind]["coverage_before_replan"] = float(np.mean([r.coverage_before_replan for r in ok]))
            out[kind]["coverage_before_replan_min"] = float(np.min([r.coverage_before_replan for r in ok]))
            oracle = [r for r in ok if math.isfinite(r.oracle_equal_views)]
            if oracle:
                ratios = [r.views / r.oracle_equal_views for r in oracle]
                out[kind]["oracle_equal_views"] = float(np.mean([r.oracle_equal_views for r in oracle]))
                out[kind]["views_ratio_to_oracle_equal"] = float(np.mean(ratios))
                out[kind]["views_ratio_to_oracle_equal_max"] = float(np.max(ratios))
        for name in _SIGNALS:  # means of the sensing and fusion signals, where measured
            values = [getattr(r, name) for r in ok if math.isfinite(getattr(r, name))]
            if values:
                out[kind][name] = float(np.mean(values))
        if any(math.isfinite(r.fusion_seconds) for r in ok):
            out[kind]["fusion_seconds_p50"] = float(np.nanmedian([r.fusion_seconds for r in ok]))
        gaps = [r.coverage - r.predicted_coverage for r in ok if math.isfinite(r.predicted_coverage)]
        if gaps:  # measured - predicted
            out[kind]["gap_mean"] = float(np.mean(gaps))
            out[kind]["gap_min"] = float(np.min(gaps))
    out["failed"] = sum(r.status != "ok" for r in rows)
    if "views_ratio_to_oracle_equal" in out.get("planned", {}):  # the season's distance from the fewest views
        out["views_ratio_to_oracle_equal"] = out["planned"]["views_ratio_to_oracle_equal"]
    return out


_COLUMNS = ("plant", "rot", "cycle", "frame", "kind", "scale", "views", "oracle views", "re-plan +views", "coverage %",
            "before re-plan %",
            "predicted %", "gap pp", "ceiling %",
            "movement m", "planner s", "reg. Chamfer mm", "confidence", "fused points", "fused to truth mm",
            "pose fix mm", "status")
_RIGHT = (1, 2, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20)


def _cells(r: CycleResult) -> list[str]:
    ok = r.status == "ok"
    return [r.series, f"{r.rotation:g}", str(r.cycle), r.frame, r.kind, cell(r.plant_scale, ".3f"),
            str(r.views) if ok else "-", cell(r.oracle_equal_views, ".0f"),
            str(r.replan_views) if ok and r.kind == "planned" else "-", cell(r.coverage * 100, ".2f"),
            cell(r.coverage_before_replan * 100, ".2f"), cell(r.predicted_coverage * 100, ".2f"),
            cell((r.coverage - r.predicted_coverage) * 100, "+.2f"), cell(r.coverage_ceiling * 100, ".2f"),
            cell(r.movement, ".2f"), cell(r.planner_seconds, ".2f"), cell(r.registration_chamfer_mm, ".2f"),
            cell(r.registration_confidence, ".2f"), str(r.fused_points) if ok else "-",
            cell(r.prior_to_truth_mm, ".2f"), cell(r.pose_correction_mm, ".2f"),
            "ok" if ok else f"FAILED: {r.error}"]


def format_table(rows: Sequence[CycleResult]) -> str:
    """A fixed-width text table of the cycles (what the terminal shows)."""
    return "\n".join(text_table(_COLUMNS, [_cells(r) for r in rows], right=_RIGHT))


def to_markdown(report: SimulationReport) -> str:
    """The cycles table and the per-kind means as markdown."""
    lines = ["| " + " | ".join(_COLUMNS) + " |", "|" + "---|" * len(_COLUMNS)]
    lines += ["| " + " | ".join(_cells(r)) + " |" for r in report.cycles]
    summary = summarise(report.cycles)
    lines += ["", "| cycles | n | mean views | views / oracle | mean coverage % | min coverage % | mean gap pp | "
                  "worst gap pp | mean ceiling % | mean movement m | planner s p50 |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind in ("first", "planned"):
        if kind in summary:
            s = summary[kind]
            gap = (f"{s['gap_mean'] * 100:+.2f} | {s['gap_min'] * 100:+.2f}" if "gap_mean" in s else "- | -")
            ratio = f"{s['views_ratio_to_oracle_equal']:.2f}" if "views_ratio_to_oracle_equal" in s else "-"
            lines.append(f"| {kind} | {s['cycles']} | {s['views']:.2f} | {ratio} | {s['coverage'] * 100:.2f} | "
                         f"{s['coverage_min'] * 100:.2f} | {gap} | {s['coverage_ceiling'] * 100:.2f} | {s['movement']:.2f} | {s['planner_seconds_p50']:.2f} |")
    lines.append("")
    lines.append(f"View space: {report.options.view_space}; server: {report.server}; "
                 f"wall time {report.seconds:.0f} s; failed cycles: {summary['failed']}.")
    return "\n".join(lines) + "\n"


def write_outputs(report: SimulationReport, *, json_path: str | Path | None, markdown_path: str | Path | None) -> None:
    """The season as JSON (:meth:`~tpvp_scanner.simulate.SimulationReport.to_json`) and as markdown
    (:func:`to_markdown`), each where a path is given."""
    import json

    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(report.to_json(), indent=2) + "\n")
    if markdown_path:
        Path(markdown_path).parent.mkdir(parents=True, exist_ok=True)
        Path(markdown_path).write_text(to_markdown(report))


def write_report(report: SimulationReport, directory: str | Path) -> list[Path]:
    """The season's index page (``index.html``: the season chart and the cycles table, each cycle
    linked to its 3D page), the chart (:func:`tpvp.charts.season_charts`) and plotly's bundle the
    cycle pages load; returns the files written."""
    from tpvp.charts import season_charts
    from tpvp.viewer import index_page, write_plotly_js

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = [write_plotly_js(directory)]
    season = report.to_json()
    images = []
    if any(r.status == "ok" for r in report.cycles):
        written += season_charts(season, directory)
        images = ["season.png"]
    links = [cycle_page_name(r.plant_id, r.cycle) if (directory / cycle_page_name(r.plant_id, r.cycle)).exists()
             else None for r in report.cycles]
    summary = summarise(report.cycles)
    html = index_page(
        title=f"Simulated season: view space {report.options.view_space}, server {report.server}",
        columns=("plant id", *_COLUMNS), rows=[[r.plant_id, *_cells(r)] for r in report.cycles], links=links,
        images=images, notes=[f"wall time {report.seconds:.0f} s; failed cycles: {summary['failed']}. "
                              "Each plant links to the 3D page of that cycle."])
    index = directory / "index.html"
    index.write_text(html, encoding="utf-8")
    return [*written, index]


# -- a crop row -------------------------------------------------------------------------------


_ROW_COLUMNS = ("cycle", "kind", "views", "re-plan views", "coverage % per plant", "mean %", "min %",
                "mean before re-plan %", "predicted % per plant", "movement m", "planner s", "solver", "status")


def _row_cells(r: RowCycleResult) -> list[str]:
    ok = r.status == "ok"
    planned = ok and r.kind == "planned"
    return [str(r.cycle), r.kind, str(r.views) if ok else "-", str(r.replan_views) if planned else "-",
            " ".join(f"{c * 100:.2f}" for c in r.coverage) or "-",
            cell(float(np.mean(r.coverage)) * 100, ".2f") if r.coverage else "-",
            cell(float(np.min(r.coverage)) * 100, ".2f") if r.coverage else "-",
            cell(float(np.mean(r.coverage_before_replan)) * 100, ".2f") if r.coverage_before_replan else "-",
            " ".join(f"{c * 100:.2f}" for c in r.predicted) or "-",
            cell(r.movement, ".2f"), cell(r.planner_seconds, ".2f"), r.solver_status or "-",
            "ok" if ok else f"FAILED: {r.error}"]


def format_row_table(report: RowSimulationReport) -> str:
    """The cycles of the row as a fixed-width text table, the plants above it."""
    lines = text_table(_ROW_COLUMNS, [_row_cells(r) for r in report.cycles])
    head = [f"row of {len(report.plant_ids)} plants, {report.spacing:.3g} m apart, "
            f"{report.candidates} candidates: " + ", ".join(
                f"{i} ({s})" for i, s in zip(report.plant_ids, report.series))]
    failed = sum(r.status != "ok" for r in report.cycles)
    tail = [f"server {report.server}; wall time {report.seconds:.0f} s; failed cycles {failed}"]
    return "\n".join(head + lines + tail)
