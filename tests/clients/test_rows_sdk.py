"""The SDK's row-plan requests: what ``plan_row`` sends, and bad arguments refused before sending."""

from __future__ import annotations

import numpy as np
import pytest

import tpvp_client as tc
from tpvp_client import _ops

OBS = np.random.default_rng(0).random((20, 3)) * 0.1
ROW = tc.ViewSpaceSpec.row(width=0.8, height=(0.0, 0.5), margin=0.12, n=300, clearance=0.05)


def test_a_row_view_space_goes_as_row_view_space_and_a_preset_as_view_space():
    body = _ops.plan_row(["a", ("b", (0.24, 0.0, 0.0)), {"id": "c", "position": [0.48, 0, 0]}], OBS, ROW,
                         visited=["v1"], monotone=True, target_coverage=0.99).spec.json
    assert body["plants"] == [{"id": "a"}, {"id": "b", "position": [0.24, 0.0, 0.0]},
                              {"id": "c", "position": [0.48, 0.0, 0.0]}]
    assert body["row_view_space"] == {"width": 0.8, "height": [0.0, 0.5], "margin": 0.12, "n": 300,
                                      "clearance": 0.05}
    assert "view_space" not in body and body["visited"] == ["v1"] and body["monotone"] is True
    assert body["target_coverage"] == 0.99 and "split_distance" not in body
    preset = _ops.plan_row(["a"], OBS, tc.ViewSpaceSpec.preset("hemisphere")).spec.json
    assert preset["view_space"] == {"preset": "hemisphere", "center": [0.0, 0.0, 0.0]}
    assert "row_view_space" not in preset


@pytest.mark.parametrize("plants, message", [
    ([], "plants must hold at least one plant"),
    (["bad id"], "plant_id must be 1-64 characters"),
    ([("a", (0.0, 0.0))], "position of plant 'a' must be 3 finite numbers"),
    ([("a", (0.0, np.nan, 0.0))], "position of plant 'a' must be 3 finite numbers"),
    ([3], "each plant must be an id, an \\(id, position\\) pair or a mapping"),
])
def test_bad_plants_are_refused_before_sending(plants, message):
    with pytest.raises(ValueError, match=message):
        _ops.plan_row(plants, OBS, ROW)


def test_a_row_view_space_is_refused_for_one_plant():
    with pytest.raises(ValueError, match=r"ViewSpaceSpec.row\(...\) is the view space of plan_row"):
        _ops.plan("a", ROW, observation=OBS)
    with pytest.raises(ValueError, match=r"ViewSpaceSpec.row\(...\) is the view space of plan_row"):
        _ops.nbv("a", OBS, ROW)


ROW_PLAN = {"id": "rowplan_1", "created_at": "2026-12-16T12:00:00Z",
            "plants": [{"plant_id": "a", "prior_version": 2, "position": [0, 0, 0], "coverage": 0.99, "voxels": 10,
                        "plant_scale": 1.0}],
            "views": [{"id": "v7", "position": [0, -0.3, 0.2], "orientation": [0, 0, 0, 1]}],
            "predicted_coverage": 0.99, "solver_status": "optimal", "path_cost": 0.5, "monotone": False,
            "ignored_points": 0, "stage_seconds": {"total": 1.0}, "flags": []}


def test_a_retried_row_plan_resends_one_idempotency_key_async():
    import asyncio

    import httpx

    seen = []

    def handler(request):
        seen.append(request)
        if len(seen) == 1:
            return httpx.Response(503, json={"code": "queue_full", "message": "busy"}, headers={"Retry-After": "0"})
        return httpx.Response(201, json=ROW_PLAN)

    async def call():
        http = httpx.AsyncClient(transport=httpx.MockTransport(handler))
        async with tc.AsyncClient("http://tpvp.test", api_key="k1", http_client=http) as client:
            return await client.plan_row(["a"], OBS, ROW)

    plan = asyncio.run(call())
    assert [r.url.path for r in seen] == ["/v1/rows/plan", "/v1/rows/plan"]
    assert seen[0].headers["Idempotency-Key"] == seen[1].headers["Idempotency-Key"]
    assert plan.view_ids == ["v7"] and plan.plant_coverage == {"a": 0.99} and plan.plants[0].prior_version == 2


def test_the_in_process_backend_refuses_a_repeated_plant_like_the_service():
    client = tc.Client.in_process()
    client.put_prior("a", OBS)
    with pytest.raises(tc.UnprocessableError) as info:
        client.plan_row(["a", "a"], OBS, ROW)
    assert info.value.code == "invalid_plants" and "repeated plant id(s) 'a'" in info.value.message
    with pytest.raises(tc.NotFoundError) as info:
        client.get_row_plan("rowplan_missing")
    assert info.value.code == "row_plan_not_found"
