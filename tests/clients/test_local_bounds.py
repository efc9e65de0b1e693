"""The in-process backend bounds `config` overrides as the service does: same status, code and message."""

from __future__ import annotations

import pytest

import tpvp_client as tc
from tpvp.viewspace import hemisphere

#: Each out of its bound on the config models (tpvp.bounds), or their product over the work bound.
OUT_OF_BOUNDS = [
    ({"registration": {"optimiser": {"iterations": 5001}}},
     "config.registration.optimiser.iterations=5001 exceeds 5000"),
    ({"setcover": {"num_workers": 64}}, "config.setcover.num_workers=64 exceeds 16"),
    ({"registration": {"threads": 64}}, "config.registration.threads=64 exceeds 16"),
    ({"visibility": {"voxel_size": 0.0001}},
     "config.visibility.voxel_size=0.0001 is below the smallest grid of 0.001 m"),
    ({"inflation": {"grid": 0}}, "config.inflation.grid=0 is below the smallest grid of 0.001 m"),
    ({"plant_scale": 2e6}, "config.plant_scale=2e+06 is out of range (|value| <= 1e6)"),
    ({"registration": {"loss": {"chamfer_samples": 2_000_000}}},
     "config.registration.loss.chamfer_samples=2e+06 is out of range (|value| <= 1e6)"),
    ({"path": {"sphere_radius": -3e6}}, "config.path.sphere_radius=-3e+06 is out of range (|value| <= 1e6)"),
    ({"registration": {"optimiser": {"iterations": 5000, "coarse_iterations": 5000}}}, "point-steps"),
]


def _refusals(clients: dict, call) -> dict:
    out = {}
    for name, client in clients.items():
        with pytest.raises(tc.APIStatusError) as info:
            call(client)
        out[name] = (type(info.value), info.value.status_code, info.value.code, info.value.message)
    return out


@pytest.fixture()
def both(client, plant_id, small_cloud):
    clients = {"http": client, "local": tc.Client.in_process()}
    for c in clients.values():
        c.put_prior(plant_id, small_cloud)
    return clients


@pytest.mark.parametrize("config, message", OUT_OF_BOUNDS)
def test_an_out_of_bounds_override_is_refused_alike(both, plant_id, small_cloud, config, message):
    for call in (lambda c: c.register(plant_id, small_cloud, config=config),
                 lambda c: c.plan(plant_id, hemisphere(8), observation=small_cloud, visited=["0"], config=config)):
        refused = _refusals(both, call)
        assert refused["http"] == refused["local"], refused
        kind, status, code, text = refused["local"]
        assert (kind, status, code) == (tc.UnprocessableError, 422, "invalid_input") and message in text


def test_only_the_service_bounds_a_time_limit_by_its_request_limit(both, plant_id, small_cloud):
    # the service's request time limit (120 s here) bounds the set cover's; in-process there is none
    slow = {"setcover": {"time_limit_s": 500}, "registration_mode": "none"}
    with pytest.raises(tc.UnprocessableError, match="config.setcover.time_limit_s=500 exceeds the request time "
                                                    "limit of 120 s"):
        both["http"].register(plant_id, small_cloud, config=slow)
    assert both["local"].register(plant_id, small_cloud, config=slow).prior_version == 1
