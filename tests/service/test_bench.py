"""``tpvp service-bench`` runs end to end and writes sane figures (not timed: no thresholds)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from service_testlib import ROOT

pytestmark = pytest.mark.slow


def test_service_bench_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "tpvp_service", "service-bench", "--repeats", "1", "--plans", "1",
                        "--clients", "1", "--compute-workers", "1", "--json", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "overhead ratio" in r.stdout and "/healthz while plans run" in r.stdout
    figures = json.loads(out.read_text())
    assert figures["overhead"]["same_views"] is True
    assert figures["overhead"]["ratio"] > 0 and math.isfinite(figures["overhead"]["ratio"])
    assert set(figures["throughput"]) == {"1"}
    assert all(t["plans"] == 1 and t["plans_per_s"] > 0 for t in figures["throughput"].values())
    assert figures["healthz_under_load"]["samples"] > 0
