"""``tpvp bench reliability`` is registered through the ``tpvp.bench`` entry points and runs."""

from __future__ import annotations

import argparse
import json
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

from tpvp_service import reliability_bench
from tpvp.bench import cli as bench_cli


def test_the_service_registers_its_bench_suite(monkeypatch):
    # the entry points as pyproject.toml declares them (the installed metadata may predate them)
    project = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())["project"]
    declared = [metadata.EntryPoint(name=name, value=value, group="tpvp.bench")
                for name, value in project["entry-points"]["tpvp.bench"].items()]
    monkeypatch.setattr(metadata, "entry_points", lambda group: declared if group == "tpvp.bench" else [])
    parser = argparse.ArgumentParser()
    bench_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["bench", "reliability", "--soak-seconds", "5", "--fuzz-examples", "0"])
    assert args.func is reliability_bench.run
    assert (args.soak_seconds, args.clients, args.compute_workers, args.crash_runs) == (5.0, 8, 2, 10)


@pytest.mark.slow
def test_the_timeout_probe_and_a_short_soak(tmp_path, capsys):
    parser = reliability_bench.add_arguments(argparse.ArgumentParser())
    out = tmp_path / "rel.json"
    args = parser.parse_args(["--soak-seconds", "4", "--clients", "2", "--compute-workers", "1",
                              "--fuzz-examples", "0", "--crash-runs", "0", "--json", str(out)])
    assert reliability_bench.run(args) == 0
    figures = json.loads(out.read_text())
    probe, soak = figures["timeout"], figures["soak"]
    assert (probe["status"], probe["code"], probe["queue_depth_at_504"], probe["next_path_status"]) == \
        (504, "compute_timeout", 0.0, 200)
    assert len(probe["planning_pids_after"]) == 1 and probe["planning_pids_after"] != probe["planning_pids_before"]
    assert set(soak["statuses"]) <= {"200", "201", "503"} and soak["requests"] == sum(soak["statuses"].values())
    assert "POST /v1/plants/{plant_id}/register" in soak["routes"]
    roles = sorted(p["role"] for p in soak["rss_end"].values())
    assert roles.count("server") == 1 and roles.count("planning") == 1
    assert "requests" in capsys.readouterr().out
