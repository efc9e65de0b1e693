"""The row benchmark's table (``tpvp bench rows``; :mod:`tpvp.bench.rows` runs the cases): per
row size and method the mean and lowest plant coverage, views, movement and seconds, then each
row plan's stages and per-plant coverage and the run's settings and machine."""

from __future__ import annotations


def format_table(result: dict) -> str:
    """The table of a :func:`tpvp.bench.rows.run_benchmark` result, fixed-width text."""
    lines = [f"{'plants':>6} {'method':<10} {'cov mean %':>10} {'cov min %':>9} {'views':>6} "
             f"{'movement m':>10} {'plan s p50':>10} {'CPU s p50':>9}"]
    for n, methods in result["summary"].items():
        for method, s in methods.items():
            lines.append(f"{n:>6} {method:<10} {s['coverage_mean']:>10.2f} {s['coverage_min']:>9.2f} "
                         f"{s['views']:>6.1f} {s['movement']:>10.2f} {s['plan_seconds_p50']:>10.2f} "
                         f"{s['cpu_seconds_p50']:>9.2f}")
    for case in (c for c in result["cases"] if "row" in c["methods"]):
        stages = case["methods"]["row"]["stage_seconds"]
        lines.append(f"row of {case['plants']}: stages " + ", ".join(
            f"{k} {v:.2f} s" for k, v in stages.items()) + "; per-plant coverage % " + ", ".join(
            f"{c:.1f}" for c in case["methods"]["row"]["coverage"]))
    for case in (c for c in result["cases"] if "row_equal" in c["methods"]):
        equal = case["methods"]["row_equal"]
        lines.append(f"row of {case['plants']}: row_equal took per-plant target {equal['target']:g} "
                     f"({equal['plans']} row plans tried) to reach per_plant's coverage")
    meta = result["meta"]
    spacing = ", ".join(sorted({f"{c['spacing']:.3f}" for c in result["cases"] if "spacing" in c}))
    target = f", row target {meta['row_target']}" if meta.get("row_target") else ""
    target += f", per-plant target {meta['plant_target']}" if meta.get("plant_target") else ""
    target += f", candidates seed {meta['seed']}" if meta.get("seed") else ""
    lines.append(f"{meta['candidates']} candidates, profile {meta['profile']}{target}, spacing {spacing or '?'} m; "
                 f"wall {meta['wall_seconds']:.0f} s, CPU {meta.get('cpu_seconds', 0.0):.0f} s on {meta['machine']}")
    return "\n".join(lines)
