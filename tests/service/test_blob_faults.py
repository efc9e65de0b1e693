"""Faults of the blob store over real HTTP: an unreachable object store (503 with Retry-After,
nothing half-written, /readyz says why), a corrupt blob (500 blob_corrupt, never served), and a
kill -9 during uploads (no acknowledged write lost)."""

from __future__ import annotations

import io
import os
import signal
import threading
import time

import httpx
import numpy as np
import pytest

from tpvp.data.readers import encode_cloud

from service_testlib import cloud, free_port, start_server, stop_server

NPY = {"Content-Type": "application/x-npy"}


def _serve(tmp_path, **env):
    return start_server({"TPVP_DATA_DIR": str(tmp_path), "TPVP_DATABASE_URL": "", "TPVP_WARM_WORKERS": "false", **env},
                        args=("--no-auth",))


def test_unreachable_object_store_is_503_with_retry_after_and_nothing_written(tmp_path):
    proc, url = _serve(tmp_path, TPVP_BLOB_URL=f"http://127.0.0.1:{free_port()}", AWS_ACCESS_KEY_ID="k",
                       AWS_SECRET_ACCESS_KEY="s")
    try:
        r = httpx.put(f"{url}/v1/plants/p1/prior", content=encode_cloud(cloud(50), "npy"), headers=NPY, timeout=60)
        assert r.status_code == 503 and r.json()["code"] == "blob_store_unavailable"
        assert r.headers["retry-after"] == "5"
        assert httpx.get(f"{url}/v1/plants/p1", timeout=30).status_code == 404  # no metadata without its blob
        ready = httpx.get(f"{url}/readyz", timeout=60)
        assert ready.status_code == 503
        assert ready.json()["blob_store"] is False and "object store" in ready.json()["reason"]
    finally:
        stop_server(proc)


def test_a_corrupt_blob_is_500_blob_corrupt(tmp_path):
    proc, url = _serve(tmp_path)
    try:
        assert httpx.put(f"{url}/v1/plants/p1/prior", content=encode_cloud(cloud(50), "npy"), headers=NPY,
                         timeout=30).status_code == 201
        (path,) = [p for p in (tmp_path / "blobs").rglob("*") if p.is_file()]
        data = bytearray(path.read_bytes())
        data[-3] ^= 0x01
        path.write_bytes(bytes(data))
        r = httpx.get(f"{url}/v1/plants/p1/prior/versions/1/cloud", timeout=30)
        assert r.status_code == 500 and r.json()["code"] == "blob_corrupt"
        assert httpx.get(f"{url}/v1/plants/p1", timeout=30).status_code == 200  # the metadata is still served
    finally:
        stop_server(proc)


@pytest.mark.slow
def test_kill_9_during_uploads_loses_no_acknowledged_write(tmp_path):
    env = {"TPVP_DATA_DIR": str(tmp_path), "TPVP_DATABASE_URL": "", "TPVP_WARM_WORKERS": "false"}
    proc, url = start_server(env, args=("--no-auth",), new_session=True)
    acknowledged: dict[str, int] = {}
    stop = threading.Event()

    def upload(worker: int) -> None:
        i = 0
        with httpx.Client(base_url=url, timeout=10) as client:
            while not stop.is_set():
                seed = worker * 10_000 + i
                try:
                    r = client.put(f"/v1/plants/w{worker}-{i}/prior", content=encode_cloud(cloud(20_000, seed=seed), "npy"),
                                   headers=NPY)
                except httpx.HTTPError:
                    return  # the server died under this request: not acknowledged
                if r.status_code == 201:
                    acknowledged[f"w{worker}-{i}"] = seed
                i += 1

    threads = [threading.Thread(target=upload, args=(w,)) for w in range(4)]
    for t in threads:
        t.start()
    deadline = time.monotonic() + 30
    while len(acknowledged) < 40 and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the server and its planning processes die mid-request
    proc.wait()
    stop.set()
    for t in threads:
        t.join()
    assert len(acknowledged) >= 40
    proc, url = start_server(env, port=free_port(), args=("--no-auth",))
    try:
        for plant_id, seed in acknowledged.items():
            r = httpx.get(f"{url}/v1/plants/{plant_id}/prior/versions/1/cloud", timeout=30)
            assert r.status_code == 200, plant_id
            assert np.array_equal(np.load(io.BytesIO(r.content)), cloud(20_000, seed=seed)), plant_id
    finally:
        stop_server(proc)
