"""The SDK against a real server process: plants and priors, path, errors, tenants, retries."""

from __future__ import annotations

import numpy as np
import pytest

import tpvp_client as tc
from tpvp.viewspace import hemisphere


def test_health_and_ready(client):
    assert client.health().status == "ok"
    ready = client.ready()
    assert ready.status == "ready" and ready.database and ready.workers


def test_prior_lifecycle(client, plant_id, small_cloud):
    v1 = client.put_prior(plant_id, small_cloud, label="cycle 1", create_only=True)
    assert (v1.version, v1.point_count, v1.label) == (1, len(small_cloud), "cycle 1")
    np.testing.assert_allclose(v1.bbox.min, small_cloud.min(axis=0))
    np.testing.assert_allclose(v1.bbox.max, small_cloud.max(axis=0))
    import hashlib
    assert v1.sha256 == hashlib.sha256(np.ascontiguousarray(small_cloud, dtype="<f8").tobytes()).hexdigest()

    np.testing.assert_array_equal(client.download_prior(plant_id, 1), small_cloud)
    plant = client.get_plant(plant_id)
    assert plant.latest_version == 1 and plant.prior.etag == v1.etag

    # replacing needs If-Match (428); a stale one is 412; create_only on an existing plant is 412
    with pytest.raises(tc.PreconditionFailedError) as info:
        client.put_prior(plant_id, small_cloud[:100])
    assert info.value.status_code == 428 and info.value.code == "precondition_required"
    with pytest.raises(tc.PreconditionFailedError) as info:
        client.put_prior(plant_id, small_cloud[:100], create_only=True)
    assert info.value.status_code == 412
    v2 = client.put_prior(plant_id, small_cloud[:100], if_match=v1.etag, label="cycle 2")
    assert v2.version == 2 and v2.etag != v1.etag
    with pytest.raises(tc.PreconditionFailedError) as info:
        client.put_prior(plant_id, small_cloud, if_match=v1.etag)
    assert info.value.status_code == 412 and info.value.code == "precondition_failed"

    assert client.get_prior(plant_id).version == 2
    assert client.get_prior(plant_id, 1).sha256 == v1.sha256
    versions = client.list_versions(plant_id)
    assert versions.count == 2 and [v.version for v in versions] == [1, 2]
    np.testing.assert_array_equal(client.download_prior(plant_id, 2), small_cloud[:100])
    assert plant_id in {p.plant_id for p in client.list_plants(limit=200)}

    with pytest.raises(tc.PreconditionFailedError):
        client.delete_plant(plant_id, if_match=v1.etag)
    client.delete_plant(plant_id, if_match=v2.etag)
    with pytest.raises(tc.NotFoundError) as info:
        client.get_plant(plant_id)
    assert info.value.code == "plant_not_found"


def test_pagination(client, small_cloud):
    ids = [f"page-{i}" for i in range(3)]
    for pid in ids:
        client.put_prior(pid, small_cloud[:50])
    first = client.list_plants(limit=2, offset=0)
    rest = client.list_plants(limit=200, offset=2)
    assert len(first) == 2 and first.count == rest.count >= 3
    assert len({p.plant_id for p in first} | {p.plant_id for p in rest}) == first.count


def test_server_rejects_millimetres_with_a_hint(client, plant_id, small_cloud):
    with pytest.raises(tc.UnprocessableError) as info:
        client.put_prior(plant_id, small_cloud * 1000.0)
    assert "millimetre" in info.value.message.lower()


def test_missing_resources_are_404(client, small_cloud):
    with pytest.raises(tc.NotFoundError):
        client.get_prior("no-such-plant")
    client.put_prior("has-one-version", small_cloud[:50])
    with pytest.raises(tc.NotFoundError):
        client.download_prior("has-one-version", 7)


@pytest.mark.slow  # a second key is made by the keys CLI (a process start)
def test_auth_and_tenant_isolation(service, client, plant_id, small_cloud):
    client.put_prior(plant_id, small_cloud[:50])
    with tc.Client(service.base_url, api_key="not-a-key", max_retries=0) as bad:
        with pytest.raises(tc.AuthenticationError) as info:
            bad.list_plants()
    assert info.value.status_code == 401
    with tc.Client(service.base_url, api_key=None, max_retries=0) as anonymous:
        with pytest.raises(tc.AuthenticationError):
            anonymous.get_plant(plant_id)
        assert anonymous.health().status == "ok"  # liveness needs no key
    other_key = service.create_key("t2")
    with tc.Client(service.base_url, api_key=other_key) as other:
        with pytest.raises(tc.NotFoundError):
            other.get_plant(plant_id)
        other.put_prior(plant_id, small_cloud[:60])  # same id, another tenant: its own plant
        assert other.get_plant(plant_id).prior.point_count == 60
    assert client.get_plant(plant_id).prior.point_count == 50


def test_path_matches_brute_force(client):
    import itertools

    views = list(hemisphere(32))[:7]
    result = client.path(views, start=views[0].id, metric="euclidean")
    pos = {v.id: v.position for v in views}

    def length(order):
        return sum(float(np.linalg.norm(pos[a] - pos[b])) for a, b in zip(order, order[1:]))

    best = min(length([views[0].id, *p]) for p in itertools.permutations([v.id for v in views[1:]]))
    assert result.order[0] == views[0].id and sorted(result.order) == sorted(pos)
    assert result.total_cost == pytest.approx(best, rel=1e-9)
    assert result.total_cost == pytest.approx(sum(leg.cost for leg in result.legs))
    assert result.optimal and result.metric == "euclidean"
    sphere = client.path(views, start=views[0].id, metric="sphere")
    assert sphere.total_cost >= result.total_cost - 1e-12


def test_connection_refused_is_a_connection_error():
    from tpvp_scanner.server import free_port

    with tc.Client(f"http://127.0.0.1:{free_port()}", max_retries=1) as c:
        with pytest.raises(tc.APIConnectionError) as info:
            c.health()
    assert not isinstance(info.value, tc.APITimeoutError)


def test_timeout_is_a_timeout_error():
    import socket

    # a server that accepts connections (the kernel's backlog) but never answers
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        url = f"http://127.0.0.1:{silent.getsockname()[1]}"
        with tc.Client(url, timeout=0.3, max_retries=1) as c:
            with pytest.raises(tc.APITimeoutError):
                c.health()


def test_async_client_against_the_server(service, small_cloud):
    import asyncio

    views = list(hemisphere(32))[:5]

    async def main():
        async with tc.AsyncClient(service.base_url, api_key=service.api_key) as c:
            await c.put_prior("async-plant", small_cloud[:80], label="a")
            plant, path, versions = await asyncio.gather(
                c.get_plant("async-plant"), c.path(views, start=views[0].id), c.list_versions("async-plant"))
            with pytest.raises(tc.NotFoundError):
                await c.get_plant("async-missing")
            return plant, path, versions

    plant, path, versions = asyncio.run(main())
    assert plant.prior.point_count == 80 and versions.count == 1
    assert path.order[0] == views[0].id and len(path.order) == 5


def test_async_in_process_backend(small_cloud):
    import asyncio

    async def main():
        async with tc.AsyncClient.in_process() as c:
            v = await c.put_prior("p", small_cloud[:20])
            return v, await c.download_prior("p", 1)

    v, cloud = asyncio.run(main())
    assert v.version == 1
    np.testing.assert_array_equal(cloud, small_cloud[:20])
