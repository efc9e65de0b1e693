"""One planning cycle through every cycle method of the SDK, over HTTP; retries never plan twice."""

from __future__ import annotations

import httpx
import numpy as np
import pytest

import tpvp_client as tc
from tpvp_client import _constants


@pytest.fixture(autouse=True)
def fast_backoff(monkeypatch):
    monkeypatch.setattr(_constants, "INITIAL_RETRY_DELAY", 0.01)
    monkeypatch.setattr(_constants, "MAX_RETRY_DELAY", 0.02)


@pytest.fixture()
def tomato_plant(client, plant_id, tomato_case):
    client.put_prior(plant_id, tomato_case["prior"], label="03-05")
    return plant_id


@pytest.mark.slow
def test_cycle_methods(client, tomato_plant, tomato_case):
    pid, space = tomato_plant, tomato_case["space"]
    obs = tomato_case["observation"]

    nbv = client.nbv(pid, obs, space, visited=["17"], method="prior_guided")
    assert nbv.view.id != "17" and nbv.view.id in space.ids and "17" not in nbv.gains
    assert nbv.gain == max(nbv.gains.values())
    first = client.nbv("no-prior-yet", obs, space, visited=["17", "4"], method="information_gain")
    assert first.view.id not in ("17", "4")
    with pytest.raises(tc.NotFoundError):
        client.nbv("no-prior-yet", obs, space, visited=["17"], method="prior_guided")

    reg = client.register(pid, obs)
    assert reg.prior_version == 1 and reg.observation_points == len(obs)
    assert 0 <= reg.chamfer_after <= reg.chamfer_before
    assert client.get_registration(pid, reg.id) == reg
    assert [r.id for r in client.list_registrations(pid)][:1] == [reg.id]
    approx = client.download_approximation(pid, reg.id)
    assert approx.shape == (reg.approximation_points, 3)

    plan = client.plan(pid, space, registration_id=reg.id, visited=tomato_case["visited"],
                       current_view="4", include_path=True)
    ids = plan.view_ids
    assert ids and not set(ids) & {"17", "4"} and len(set(ids)) == len(ids)
    assert 0.9 <= plan.predicted_coverage <= 1.0
    assert plan.path is not None and plan.path.order == ["4", *ids]
    assert plan.path.total_cost == pytest.approx(sum(leg.cost for leg in plan.path.legs))
    assert plan.path.metric == "sphere"  # the planner's default
    for view in plan.views:
        np.testing.assert_allclose(view.matrix, space.get(view.id).matrix, atol=1e-9)
    assert client.get_plan(pid, plan.id) == plan
    assert client.list_plans(pid).data[0].id == plan.id
    assert client.get_plant(pid).latest_plan_id == plan.id

    # the same cycle from an inline observation (registered by the plan call, and stored)
    inline = client.plan(pid, tc.ViewSpaceSpec.preset("hemisphere"), observation=obs,
                         visited=tomato_case["visited"], path_metric="euclidean", include_path=True,
                         forbidden=[ids[0]])
    assert inline.registration_id and inline.registration_id != reg.id
    assert ids[0] not in inline.view_ids and inline.path.metric == "euclidean"
    client.get_registration(pid, inline.registration_id)

    with pytest.raises(tc.UnprocessableError):
        client.plan(pid, space, registration_id=reg.id, visited=["no-such-view"])
    with pytest.raises(tc.NotFoundError):
        client.plan(pid, space, registration_id="reg_does_not_exist")


class LoseFirstResponse(httpx.BaseTransport):
    """Forwards every request to the real server, but throws away the first answer to
    ``path_part`` and raises a read timeout instead: the server did the work, the client never
    heard. Records every request it forwarded."""

    def __init__(self, path_part: str) -> None:
        self.inner = httpx.HTTPTransport()
        self.path_part = path_part
        self.sent: list[httpx.Request] = []
        self.lost = False

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        response = self.inner.handle_request(request)
        if self.path_part in request.url.path:
            self.sent.append(request)
            if not self.lost:
                self.lost = True
                response.read()
                response.close()
                raise httpx.ReadTimeout("response lost", request=request)
        return response


class RefuseFirstAttempt(httpx.BaseTransport):
    """Answers the first request to ``path_part`` with 503 + Retry-After without forwarding it."""

    def __init__(self, path_part: str) -> None:
        self.inner = httpx.HTTPTransport()
        self.path_part = path_part
        self.refused = 0

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        if self.path_part in request.url.path and not self.refused:
            self.refused += 1
            return httpx.Response(503, json={"code": "queue_full", "message": "busy"}, headers={"Retry-After": "0"})
        return self.inner.handle_request(request)


def _client(service, transport, **kw):
    return tc.Client(service.base_url, api_key=service.api_key, http_client=httpx.Client(transport=transport),
                     timeout=300, **kw)


def test_lost_response_is_retried_and_replayed_not_recomputed(service, client, tomato_plant, tomato_case):
    pid = tomato_plant
    lossy = LoseFirstResponse("/register")
    with _client(service, lossy) as c:
        reg = c.register(pid, tomato_case["observation"])
    assert len(lossy.sent) == 2
    assert lossy.sent[0].headers["Idempotency-Key"] == lossy.sent[1].headers["Idempotency-Key"]
    regs = client.list_registrations(pid)
    assert regs.count == 1 and regs.data[0].id == reg.id  # computed and stored once

    lossy = LoseFirstResponse("/plan")
    with _client(service, lossy) as c:
        plan = c.plan(pid, tomato_case["space"], registration_id=reg.id, visited=tomato_case["visited"])
    assert len(lossy.sent) == 2
    plans = client.list_plans(pid)
    assert plans.count == 1 and plans.data[0].id == plan.id  # never planned twice


def test_no_retries_means_the_loss_surfaces(service, tomato_plant, tomato_case):
    with _client(service, LoseFirstResponse("/register"), max_retries=0) as c:
        with pytest.raises(tc.APITimeoutError):
            c.register(tomato_plant, tomato_case["observation"])


def test_refused_first_attempt_is_retried(service, client, tomato_plant, tomato_case):
    refusing = RefuseFirstAttempt("/register")
    with _client(service, refusing) as c:
        reg = c.register(tomato_plant, tomato_case["observation"])
    assert refusing.refused == 1
    assert client.list_registrations(tomato_plant).data[0].id == reg.id


def test_idempotent_replay_and_key_reuse(client, tomato_plant, tomato_case):
    obs = tomato_case["observation"]
    a = client.register(tomato_plant, obs, idempotency_key="cycle-7-register")
    b = client.register(tomato_plant, obs, idempotency_key="cycle-7-register")
    assert a == b and client.list_registrations(tomato_plant).count == 1
    with pytest.raises(tc.UnprocessableError) as info:
        client.register(tomato_plant, obs[:-10], idempotency_key="cycle-7-register")
    assert info.value.status_code == 422 and "dempotency" in info.value.message
