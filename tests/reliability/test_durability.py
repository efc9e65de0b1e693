"""kill -9 of the server's process group during concurrent uploads, then a restart: every
acknowledged upload is there with the acknowledged SHA-256 (SQLite and PostgreSQL)."""

from __future__ import annotations

import dataclasses
import json
import os

import pytest

from reliability_testlib import crash_during_uploads
from service_testlib import fresh_database

pytestmark = pytest.mark.slow

#: Runs per store: 1 in CI; ``tpvp bench reliability --crash-runs N`` repeats it and collects the
#: results in ``TPVP_CRASH_LOG``.
RUNS = int(os.environ.get("TPVP_CRASH_RUNS", "1"))
LOG = os.environ.get("TPVP_CRASH_LOG")


@pytest.mark.parametrize("backend", ["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def test_no_acknowledged_upload_is_lost_or_corrupt(backend, tmp_path, live_pids_with):
    for run in range(RUNS):
        data_dir = tmp_path / f"run-{run}"
        data_dir.mkdir()
        with fresh_database(backend, data_dir, "tpvp_crash") as url:
            result = crash_during_uploads(url, data_dir, uploads=100, threads=8, kill_after=30)
        if LOG:
            with open(LOG, "a") as f:
                f.write(json.dumps({"backend": backend, **dataclasses.asdict(result)}) + "\n")
        assert result.acknowledged >= 30
        assert (result.lost, result.corrupt) == (0, 0)
        assert live_pids_with(f"TPVP_DATA_DIR={data_dir}\0") == []
