"""kill -9 of the server's process group during concurrent uploads, then a restart: every
acknowledged upload is there with the acknowledged SHA-256 (SQLite and PostgreSQL)."""

from __future__ import annotations

import pytest

from reliability_testlib import crash_during_uploads
from service_testlib import fresh_database

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("backend", ["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def test_no_acknowledged_upload_is_lost_or_corrupt(backend, tmp_path, live_pids_with):
    with fresh_database(backend, tmp_path, "tpvp_crash") as url:
        result = crash_during_uploads(url, tmp_path, uploads=100, threads=8, kill_after=30)
    assert result.acknowledged >= 30
    assert (result.lost, result.corrupt) == (0, 0)
    assert live_pids_with(f"TPVP_DATA_DIR={tmp_path}\0") == []
