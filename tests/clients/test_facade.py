"""The two facades: AsyncClient has Client's operations as coroutines with the same signatures."""

from __future__ import annotations

import asyncio
import inspect

import httpx
import numpy as np

import tpvp_client as tc
from tpvp_client.local import LocalBackend

_NOT_OPERATIONS = {"close", "in_process"}


def _operations(cls: type) -> dict[str, object]:
    return {name: fn for name, fn in vars(cls).items()
            if inspect.isfunction(fn) and not name.startswith("_") and name not in _NOT_OPERATIONS}


def test_async_client_has_every_operation_as_a_coroutine():
    sync, async_ = _operations(tc.Client), _operations(tc.AsyncClient)
    # every operation the in-process backend offers, in both facades
    assert set(sync) == set(async_) == set(_operations(LocalBackend))
    for name in sync:
        assert not inspect.iscoroutinefunction(sync[name]), name
        assert inspect.iscoroutinefunction(async_[name]), name
        # the same parameters and the same (not awaitable-wrapped) return annotation
        assert inspect.signature(async_[name]) == inspect.signature(sync[name]), name


def test_async_result_is_the_sync_model():
    views = [tc.ViewPose(id=str(i), position=[float(i), 0.0, 1.0], orientation=[0, 0, 0, 1]) for i in range(3)]
    body = {"order": ["0", "1", "2"], "legs": [{"source": "0", "target": "1", "cost": 1.0}, {"source": "1", "target": "2", "cost": 1.0}],
            "total_cost": 2.0, "metric": "euclidean", "method": "exact", "optimal": True}

    def handler(request: httpx.Request) -> httpx.Response:
        assert request.url.path == "/v1/path"
        return httpx.Response(200, json=body)

    async def run() -> tuple[tc.PathPlan, tc.PathPlan]:
        async with httpx.AsyncClient(transport=httpx.MockTransport(handler), base_url="http://tpvp.test") as http:
            async with tc.AsyncClient("http://tpvp.test", http_client=http) as client:
                over_http = await client.path(views, start="0")
        async with tc.AsyncClient.in_process() as client:
            local = await client.path(views, start="0")
        return over_http, local

    over_http, local = asyncio.run(run())
    with tc.Client("http://tpvp.test", http_client=httpx.Client(transport=httpx.MockTransport(handler))) as client:
        sync = client.path(views, start="0")
    assert type(over_http) is type(sync) is type(local) is tc.PathPlan
    assert over_http == sync and local.order == ["0", "1", "2"]
    np.testing.assert_allclose(local.total_cost, 2.0, atol=1e-12)
