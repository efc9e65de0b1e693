"""Transport: retries, idempotency keys, error mapping, env resolution (httpx MockTransport)."""

import json

import httpx
import numpy as np
import pytest

import tpvp_client as tc
from tpvp_client import _constants


@pytest.fixture(autouse=True)
def fast_backoff(monkeypatch):
    monkeypatch.setattr(_constants, "INITIAL_RETRY_DELAY", 0.001)
    monkeypatch.setattr(_constants, "MAX_RETRY_DELAY", 0.002)


def _client(handler, **kw):
    http = httpx.Client(transport=httpx.MockTransport(handler))
    return tc.Client("http://tpvp.test", api_key="k1", http_client=http, **kw)


PATH_OK = {"order": ["a", "b"], "legs": [{"source": "a", "target": "b", "cost": 1.0}], "total_cost": 1.0,
           "metric": "euclidean", "method": "held_karp", "optimal": True}
VIEWS = [tc.ViewPose(id="a", position=[0, 0, 1], orientation=[0, 0, 0, 1]),
         tc.ViewPose(id="b", position=[1, 0, 1], orientation=[0, 0, 0, 1])]


def test_retry_reuses_one_idempotency_key_then_succeeds():
    seen = []

    def handler(request):
        seen.append(request)
        if len(seen) == 1:
            return httpx.Response(503, json={"code": "queue_full", "message": "busy"}, headers={"Retry-After": "0"})
        return httpx.Response(201, json={**PLAN_OK})

    client = _client(handler)
    plan = client.plan("p1", VIEWS, registration_id="reg_1")
    assert plan.id == "plan_1" and len(seen) == 2
    keys = {r.headers["Idempotency-Key"] for r in seen}
    assert len(keys) == 1 and next(iter(keys)).startswith("tpvp-")
    assert seen[0].headers["Authorization"] == "Bearer k1"
    # a second logical call gets a new key
    client.plan("p1", VIEWS, registration_id="reg_1")
    assert seen[-1].headers["Idempotency-Key"] not in keys


def test_retries_are_bounded():
    calls = []

    def handler(request):
        calls.append(1)
        return httpx.Response(503, json={"code": "queue_full", "message": "all slots busy"})

    with pytest.raises(tc.UnavailableError) as info:
        _client(handler, max_retries=3).path(VIEWS)
    assert len(calls) == 4
    assert info.value.status_code == 503 and info.value.code == "queue_full"
    assert info.value.message == "all slots busy"


def test_non_idempotent_upload_is_not_retried_on_server_error():
    calls = []

    def handler(request):
        calls.append(request)
        return httpx.Response(500, json={"code": "internal_error", "message": "boom"})

    with pytest.raises(tc.InternalServerError):
        _client(handler).put_prior("p1", np.zeros((5, 3)))
    assert len(calls) == 1
    assert calls[0].headers["Content-Type"] == "application/x-npy"
    assert np.load(__import__("io").BytesIO(calls[0].content)).shape == (5, 3)


def test_connect_error_is_retried_even_for_uploads_then_mapped():
    calls = []

    def handler(request):
        calls.append(1)
        raise httpx.ConnectError("refused", request=request)

    with pytest.raises(tc.APIConnectionError) as info:
        _client(handler, max_retries=2).put_prior("p1", np.zeros((5, 3)))
    assert not isinstance(info.value, tc.APITimeoutError)
    assert len(calls) == 3


def test_timeout_is_a_distinct_error():
    def handler(request):
        raise httpx.ReadTimeout("slow", request=request)

    with pytest.raises(tc.APITimeoutError):
        _client(handler, max_retries=0).health()


@pytest.mark.parametrize("status,cls", [
    (400, tc.BadRequestError), (401, tc.AuthenticationError), (404, tc.NotFoundError),
    (409, tc.ConflictError), (412, tc.PreconditionFailedError), (428, tc.PreconditionFailedError),
    (413, tc.PayloadTooLargeError), (422, tc.UnprocessableError), (429, tc.RateLimitedError),
    (500, tc.InternalServerError), (504, tc.ComputeTimeoutError), (418, tc.APIStatusError),
])
def test_status_mapping_carries_code_message_and_request_id(status, cls):
    def handler(request):
        return httpx.Response(status, json={"code": f"c{status}", "message": f"m{status}"},
                              headers={"X-Request-ID": "rid-7"})

    with pytest.raises(cls) as info:
        _client(handler, max_retries=0).get_plant("p1")
    err = info.value
    assert type(err) is cls
    assert (err.status_code, err.code, err.message, err.request_id) == (status, f"c{status}", f"m{status}", "rid-7")


def test_non_json_error_body():
    def handler(request):
        return httpx.Response(502, text="Bad gateway from proxy")

    with pytest.raises(tc.InternalServerError) as info:
        _client(handler, max_retries=0).get_plant("p1")
    assert info.value.code == "http_502" and "proxy" in info.value.message


def test_base_url_and_key_from_environment(monkeypatch):
    monkeypatch.setenv("TPVP_BASE_URL", "http://env.test:9/")
    monkeypatch.setenv("TPVP_API_KEY", "env-key")
    seen = []

    def handler(request):
        seen.append(request)
        return httpx.Response(200, json={"status": "ok"})

    client = tc.Client(http_client=httpx.Client(transport=httpx.MockTransport(handler)))
    assert client.base_url == "http://env.test:9"
    assert client.health().status == "ok"
    assert str(seen[0].url) == "http://env.test:9/healthz"
    assert seen[0].headers["Authorization"] == "Bearer env-key"
    # the argument wins over the environment
    assert tc.Client("http://arg.test").base_url == "http://arg.test"


def test_bad_arguments_raise_value_error_before_sending():
    def handler(request):  # pragma: no cover - must not be reached
        raise AssertionError("sent")

    client = _client(handler)
    with pytest.raises(ValueError, match="plant_id"):
        client.get_plant("../etc")
    with pytest.raises(ValueError, match="observation"):
        client.register("p1", np.full((4, 3), np.nan))
    with pytest.raises(ValueError, match="exactly one"):
        client.plan("p1", VIEWS)
    with pytest.raises(ValueError, match="base_url"):
        tc.Client("ftp://x")


def test_async_client_retries_with_one_key():
    import asyncio

    seen = []

    def handler(request):
        seen.append(request)
        if len(seen) == 1:
            raise httpx.ReadTimeout("slow", request=request)
        return httpx.Response(201, json={**PLAN_OK})

    async def main():
        http = httpx.AsyncClient(transport=httpx.MockTransport(handler))
        async with tc.AsyncClient("http://tpvp.test", http_client=http) as client:
            return await client.plan("p1", VIEWS, registration_id="reg_1", include_path=True)

    plan = asyncio.run(main())
    assert plan.views[0].id == "a" and len(seen) == 2
    assert seen[0].headers["Idempotency-Key"] == seen[1].headers["Idempotency-Key"]
    body = json.loads(seen[0].content)
    assert body["include_path"] is True and body["registration_id"] == "reg_1"
    assert [v["id"] for v in body["view_space"]["views"]] == ["a", "b"]


PLAN_OK = {
    "id": "plan_1", "plant_id": "p1", "prior_version": 1, "registration_id": "reg_1",
    "created_at": "2026-01-01T00:00:00Z",
    "views": [{"id": "a", "position": [0, 0, 1], "orientation": [0, 0, 0, 1]}],
    "predicted_coverage": 1.0, "uncovered_voxels": 0, "solver_status": "optimal",
    "stage_seconds": {"total": 0.1}, "flags": [], "some_future_field": 1,
}
