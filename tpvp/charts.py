"""Charts of the planning benchmark and of a simulated season (matplotlib, PNG + SVG).

Every chart is written as ``NAME.png`` and ``NAME.svg`` with the numbers it draws beside it as
``NAME.json`` (taken unchanged from the benchmark's or season's own JSON, so a reader can check
the picture against the run):

* :func:`bench_charts` (``tpvp bench --plots DIR``):
  ``coverage_vs_views``: surface coverage against the number of views; every case's NBV curve
  (information gain, no prior) as a thin line and their mean, TPVP and the oracle as points;
  ``methods``: views and coverage of every method over the cases (box: quartiles, whiskers:
  range); ``stage_seconds``: median seconds of each planner stage per planning method.
* :func:`season_charts` (``tpvp simulate --report DIR``): ``season``: coverage, views and
  movement per cycle, one line per plant.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

__all__ = ["bench_charts", "season_charts"]

#: Methods drawn in the ``methods`` chart, in this order (those present in the run).
CHART_METHODS = ("tpvp", "tpvp_closed_loop", "tpvp_paper", "tpvp_no_inflation", "tpvp_initial_only",
                 "rigid_prior", "nbv_5", "nbv_10", "nbv_15", "nbv_20", "oracle", "all_views")
#: Planner stages of the ``stage_seconds`` chart (``total`` is their sum and is not stacked).
STAGES = ("registration", "inflation", "visibility", "setcover", "path")
_STAGE_COLOURS = ("#1565c0", "#ef6c00", "#2e7d32", "#c62828", "#6a1b9a")


def bench_charts(result: Mapping[str, Any], directory: str | Path) -> list[Path]:
    """Write the benchmark's charts into ``directory``; returns the files written.

    ``result`` is :func:`tpvp.bench.planning.run_benchmark`'s output (or its JSON read back).
    """
    plt = _pyplot()
    directory = _directory(directory)
    cases, summary, meta = result.get("cases"), result.get("summary"), result.get("meta", {})
    if not cases or not summary:
        raise ValueError("result: needs 'cases' and 'summary' (the output of run_benchmark)")
    spaces = list(summary)
    counts = sorted({len({(c["pair"], c["rotation_deg"], c["initial_view"]) for c in cases if c["view_space"] == s})
                     for s in spaces})
    run = (f"{'/'.join(map(str, counts))} cases per view space"
           + (f", profile {meta['profile']}" if meta.get("profile") else ""))
    written = _coverage_vs_views(plt, cases, summary, spaces, run, directory)
    written += _methods(plt, cases, spaces, run, directory)
    written += _stage_seconds(plt, summary, spaces, run, directory)
    return written


def season_charts(report: Mapping[str, Any], directory: str | Path) -> list[Path]:
    """Write the season chart into ``directory``; returns the files written.

    ``report`` is a season's JSON (:meth:`tpvp_scanner.simulate.SimulationReport.to_json`): its
    ``cycles`` rows with ``plant_id``, ``cycle``, ``kind``, ``status``, ``coverage`` (fraction),
    ``views`` and ``movement`` (metres); failed cycles are left out.
    """
    plt = _pyplot()
    directory = _directory(directory)
    rows = [r for r in report.get("cycles", ()) if r.get("status") == "ok"]
    if not rows:
        raise ValueError("report: no successful cycles to chart")
    data: dict[str, dict[str, list]] = {}
    for r in rows:
        entry = data.setdefault(r["plant_id"], {"cycle": [], "kind": [], "coverage": [], "views": [], "movement": []})
        for key in entry:
            entry[key].append(r[key])
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    panels = (("coverage", "surface coverage (%)", 100.0), ("views", "views scanned", 1.0),
              ("movement", "robot movement (m)", 1.0))
    for ax, (key, label, factor) in zip(axes, panels):
        for plant, d in data.items():
            (line,) = ax.plot(d["cycle"], [v * factor for v in d[key]], "-", label=plant)
            first = [i for i, k in enumerate(d["kind"]) if k == "first"]
            planned = [i for i, k in enumerate(d["kind"]) if k != "first"]
            ax.plot([d["cycle"][i] for i in planned], [d[key][i] * factor for i in planned], "o",
                    color=line.get_color())
            ax.plot([d["cycle"][i] for i in first], [d[key][i] * factor for i in first], "o",
                    mfc="white", color=line.get_color())
        ax.set_xlabel("cycle")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.xaxis.get_major_locator().set_params(integer=True)
    axes[0].legend(fontsize=7)
    options = report.get("options", {})
    fig.suptitle(f"Simulated season: {len(data)} plant(s), view space {options.get('view_space', '?')}, "
                 f"{len(rows)} cycles (hollow: first cycle, next-best views only)", fontsize=11)
    fig.tight_layout()
    return _save(plt, fig, {"plants": data}, directory, "season")


# --------------------------------------------------------------------------------------------
# The benchmark's charts


def _coverage_vs_views(plt, cases, summary, spaces, run, directory) -> list[Path]:
    nbv_method = max((m for m in {c["method"] for c in cases} if m.startswith("nbv_")),
                     key=lambda m: int(m.split("_")[1]), default=None)
    fig, axes = plt.subplots(1, len(spaces), figsize=(6.2 * len(spaces), 4.4), squeeze=False)
    data = {}
    for ax, space in zip(axes[0], spaces):
        rows = [c for c in cases if c["view_space"] == space]
        curves = [c["coverage_curve"] for c in rows if c["method"] == nbv_method and c.get("coverage_curve")]
        points = {m: [[c["views"], c["coverage"]] for c in rows if c["method"] == m] for m in ("tpvp", "oracle")}
        mean = summary[space].get("nbv_curve", [])
        data[space] = {"nbv_method": nbv_method, "nbv_curves": curves, "nbv_mean": mean, **points}
        for curve in curves:
            ax.plot(range(1, len(curve) + 1), curve, "-", color="#9e9e9e", lw=0.6, alpha=0.6)
        if mean:
            ax.plot(range(1, len(mean) + 1), mean, "-", color="#424242", lw=2,
                    label=f"NBV, no prior (mean of {len(curves)} cases)")
        for method, style in (("tpvp", dict(color="#d32f2f", marker="o")), ("oracle", dict(color="#1565c0", marker="s"))):
            if points[method]:
                xs, ys = zip(*points[method])
                ax.scatter(xs, ys, s=22, alpha=0.75, label=f"{method} ({len(xs)} cases)", **style)
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.set_xlabel("views captured (initial view included)")
        ax.set_ylabel("surface coverage of the true plant (%)")
        ax.set_title(space)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle(f"Coverage against views: {run}", fontsize=11)
    fig.tight_layout()
    return _save(plt, fig, {"view_spaces": data}, directory, "coverage_vs_views")


def _methods(plt, cases, spaces, run, directory) -> list[Path]:
    fig, axes = plt.subplots(2, len(spaces), figsize=(6.2 * len(spaces), 7.2), squeeze=False)
    data = {}
    for col, space in enumerate(spaces):
        rows = [c for c in cases if c["view_space"] == space]
        methods = [m for m in CHART_METHODS if any(c["method"] == m for c in rows)]
        data[space] = {m: {k: [c[k] for c in rows if c["method"] == m] for k in ("views", "coverage")}
                       for m in methods}
        for row, (key, label) in enumerate((("views", "views captured"), ("coverage", "surface coverage (%)"))):
            ax = axes[row][col]
            ax.boxplot([data[space][m][key] for m in methods], whis=(0, 100), widths=0.6)
            ax.set_xticks(range(1, len(methods) + 1), methods, rotation=40, ha="right", fontsize=8)
            ax.set_ylabel(label)
            ax.grid(axis="y", alpha=0.3)
            if row == 0:
                ax.set_title(space)
    fig.suptitle(f"Views and coverage per method: {run}\n(box: quartiles and median, whiskers: range)",
                 fontsize=11)
    fig.tight_layout()
    return _save(plt, fig, {"view_spaces": data}, directory, "methods")


def _stage_seconds(plt, summary, spaces, run, directory) -> list[Path]:
    data = {space: {m: s["stage_seconds_p50"] for m, s in summary[space].items()
                    if isinstance(s, dict) and "stage_seconds_p50" in s} for space in spaces}
    fig, axes = plt.subplots(1, len(spaces), figsize=(6.2 * len(spaces), 3.8), squeeze=False)
    for ax, space in zip(axes[0], spaces):
        methods = list(data[space])
        left = [0.0] * len(methods)
        for stage, colour in zip(STAGES, _STAGE_COLOURS):
            widths = [data[space][m].get(stage, 0.0) for m in methods]
            ax.barh(methods, widths, left=left, color=colour, label=stage)
            left = [a + b for a, b in zip(left, widths)]
        ax.invert_yaxis()
        ax.set_xlabel("median seconds per stage (s)")
        ax.set_title(space)
        ax.grid(axis="x", alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, ncol=len(STAGES), fontsize=8, loc="lower center")
    fig.suptitle(f"Planner stage times: {run}", fontsize=11)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return _save(plt, fig, {"view_spaces": data}, directory, "stage_seconds")


# --------------------------------------------------------------------------------------------
# Helpers


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _directory(directory: str | Path) -> Path:
    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _save(plt, fig, data: Mapping[str, Any], directory: Path, stem: str,
          formats: Sequence[str] = ("png", "svg")) -> list[Path]:
    paths = []
    for ext in formats:
        path = directory / f"{stem}.{ext}"
        fig.savefig(path, dpi=120, metadata={"Date": None} if ext == "svg" else None)
        paths.append(path)
    plt.close(fig)
    path = directory / f"{stem}.json"
    path.write_text(json.dumps(data, indent=1) + "\n")
    return [*paths, path]
