"""Limits over HTTP: body size (413), queue full (503 + Retry-After), time limit (504),
point and view limits, config bounds, and /healthz staying fast while work runs."""

from __future__ import annotations

import threading
import time

import httpx
import numpy as np
import pytest

from tpvp_service.storage import Store
from tpvp.data.readers import encode_cloud

from service_testlib import start_server, stop_server
from service_testlib import cloud, ready


@pytest.fixture(scope="module")
def limited(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("tpvp-limits")
    url = f"sqlite:///{data_dir / 'tpvp.sqlite3'}"
    store = Store(url)
    store.migrate()
    _, key = store.create_key("limits")
    proc, base = start_server({
        "TPVP_DATA_DIR": str(data_dir), "TPVP_DATABASE_URL": url, "TPVP_COMPUTE_WORKERS": "1",
        "TPVP_QUEUE_SIZE": "0", "TPVP_REQUEST_TIMEOUT_S": "0.25", "TPVP_MAX_BODY_BYTES": "20000",
        "TPVP_MAX_POINTS": "600", "TPVP_MAX_JSON_POINTS": "50", "TPVP_MAX_VIEWS": "40", "TPVP_RETRY_AFTER_S": "7",
        "TPVP_WARM_WORKERS": "false"})
    server = type("S", (), {"url": base})()
    ready(server)
    client = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=60)
    try:
        yield client
    finally:
        client.close()
        stop_server(proc)
        store.close()


def many_views(n: int) -> list[dict]:
    rng = np.random.default_rng(1)
    pos = rng.normal(size=(n, 3))
    pos = 0.4 * pos / np.linalg.norm(pos, axis=1, keepdims=True)
    return [{"id": f"v{i}", "position": p.tolist(), "orientation": [0, 0, 0, 1]} for i, p in enumerate(pos)]


def wait_idle(client: httpx.Client) -> None:
    """Wait until the single planning slot is free again (a timed-out task still holds it)."""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if "tpvp_compute_queue_depth 0.0" in client.get("/metrics").text:
            return
        time.sleep(0.05)
    raise AssertionError("the compute queue never drained")


def test_body_limit_is_413(limited):
    r = limited.put("/v1/plants/big/prior", content=b"\0" * 30000, headers={"Content-Type": "application/x-npy"})
    assert r.status_code == 413 and r.json()["code"] == "body_too_large"


def test_chunked_body_over_limit_is_413(limited):
    def chunks():
        for _ in range(10):
            yield b"\0" * 4000  # 40 kB without a Content-Length

    r = limited.put("/v1/plants/big/prior", content=chunks(), headers={"Content-Type": "application/x-npy"})
    assert r.status_code == 413 and r.json()["code"] == "body_too_large"


def test_point_limits(limited):
    r = limited.put("/v1/plants/p/prior", content=encode_cloud(cloud(700), "npy"), headers={"Content-Type": "application/x-npy"})
    # 700 points of float64 npy are ~17 kB: under the body limit, over the point limit
    assert r.status_code == 422 and r.json()["code"] == "too_many_points"
    r = limited.put("/v1/plants/p/prior", json={"points": cloud(60).tolist()})
    assert r.status_code == 422 and r.json()["code"] == "too_many_points"
    assert "application/x-npy" in r.json()["message"]


def test_view_limit(limited):
    r = limited.post("/v1/path", json={"views": many_views(41)})
    assert r.status_code == 422 and r.json()["code"] == "too_many_views"


def test_time_limit_is_504_and_queue_full_is_503(limited):
    wait_idle(limited)
    # 30 views: OR-Tools routing runs to its 0.5 s limit, beyond the 0.25 s request limit
    body = {"views": many_views(30), "start": "v0"}
    results: list[httpx.Response] = []

    def call() -> None:
        results.append(limited.post("/v1/path", json=body))

    first = threading.Thread(target=call)
    first.start()
    time.sleep(0.1)  # the first request holds the only slot (queue size 0)
    t = time.perf_counter()
    health = limited.get("/healthz")
    health_s = time.perf_counter() - t
    busy = limited.post("/v1/path", json=body)
    first.join()
    assert health.status_code == 200 and health_s < 0.5
    assert busy.status_code == 503 and busy.json()["code"] == "queue_full"
    assert busy.headers["retry-after"] == "7"
    assert results[0].status_code == 504 and results[0].json()["code"] == "compute_timeout"
    wait_idle(limited)
    metrics = limited.get("/metrics").text
    assert "tpvp_compute_rejected_total 1.0" in metrics
    assert 'tpvp_http_request_duration_seconds_count{method="POST",route="/v1/path",status="504"} 1.0' in metrics


def test_config_bounds(limited):
    limited.put("/v1/plants/cfg/prior", content=encode_cloud(cloud(100), "npy"), headers={"Content-Type": "application/x-npy"})
    obs = {"points": cloud(20).tolist()}
    for config in ({"setcover": {"time_limit_s": 100}}, {"registration": {"optimiser": {"iterations": 10**6}}},
                   {"path": {"metric": "sphere", "time_limit_s": -1e9}}):
        r = limited.post("/v1/plants/cfg/register", json={"observation": obs, "config": config})
        assert r.status_code == 422 and r.json()["code"] == "invalid_input", (config, r.text)
