"""The compute pool recovers from a dead planning process and maps library errors portably."""

from __future__ import annotations

import asyncio

import pytest

from tpvp_service import tasks
from tpvp_service.compute import ComputePool
from tpvp_service.errors import APIError, from_library
from tpvp.bounds import check_registration_work, registration_work
from tpvp.cycle import merge_settings
from tpvp.errors import PlanningError
from tpvp.handlers import request_config

import service_testlib
from service_testlib import crash, echo


@pytest.fixture
def pool():
    p = ComputePool(1, 1, retry_after_s=3, warm=False)
    try:
        yield p
    finally:
        p.shutdown()


def test_dead_worker_is_503_and_the_pool_recovers(pool):
    with pytest.raises(APIError) as err:
        asyncio.run(pool.run(crash, timeout_s=60))
    assert err.value.status == 503 and err.value.code == "worker_crashed"
    assert err.value.headers == {"Retry-After": "3"}
    assert asyncio.run(pool.run(echo, 42, timeout_s=60)) == 42
    assert pool.depth == 0


def test_library_errors_cross_the_process_boundary(pool):
    with pytest.raises(ValueError, match="not a known setting"):
        asyncio.run(pool.run(tasks.run_task, request_config, {"no_such_section": 1}, timeout_s=60))
    mapped = from_library(PlanningError("every view is forbidden"))
    assert (mapped.status, mapped.code) == (422, "planning_failed")


def test_overrides_merge_and_bounds():
    assert merge_settings({"a": {"b": 1, "c": 2}}, {"a": {"b": 5}}) == {"a": {"b": 5, "c": 2}}
    with pytest.raises(ValueError, match="config.a.x"):
        merge_settings({"a": {"b": 1}}, {"a": {"x": 1}})
    request_config({"setcover": {"time_limit_s": 5}}, max_seconds=10)
    for bad in ({"setcover": {"time_limit_s": 11}}, {"registration": {"optimiser": {"iterations": 5001}}},
                {"x": float("nan")}, {"x": [1, 2]}, {"setcover": {"num_workers": 64}}):
        with pytest.raises(ValueError):
            request_config(bad, max_seconds=10)


def test_worker_initialiser_shares_the_cores_unless_the_operator_chose(monkeypatch):
    import os

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    monkeypatch.setattr(os, "nice", lambda increment: 0)  # keep the test process's priority
    tasks.init_worker(False, 3)
    assert os.environ["OMP_NUM_THREADS"] == "2"
    monkeypatch.setenv("OMP_NUM_THREADS", "5")
    tasks.init_worker(False, 3)
    assert os.environ["OMP_NUM_THREADS"] == "5"
    monkeypatch.delenv("OMP_NUM_THREADS")
    tasks.init_worker(False, 16)
    assert os.environ["OMP_NUM_THREADS"] == "1"


@pytest.mark.parametrize("overrides, message", [
    ({"registration": {"optimiser": {"coarse_iterations": 10000}}},
     "config.registration.optimiser.coarse_iterations=10000 exceeds 5000"),
    ({"registration": {"optimiser": {"inner_evaluations": 6000}}}, "inner_evaluations=6000 exceeds 5000"),
    ({"registration": {"optimiser": {"iterations": 5001}}}, "iterations=5001 exceeds 5000"),
    ({"setcover": {"time_limit_s": 500}}, "exceeds the request time limit"),
    ({"registration": {"threads": 64}}, "exceeds 16"),
])
def test_override_bounds_name_the_offending_setting(overrides, message):
    with pytest.raises(ValueError, match=message):
        request_config(overrides, max_seconds=120)


def test_override_bounds_accept_ordinary_settings():
    request_config({"registration": {"optimiser": {"coarse_iterations": 20, "inner_evaluations": 9,
                                                   "iterations": 40}},
                    "setcover": {"time_limit_s": 10}}, max_seconds=120)


def _alive(pid: int) -> bool:
    """True while ``pid`` is a running (not zombie) process."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_computation_past_its_limit_is_stopped_and_its_slot_freed(pool):
    first = asyncio.run(pool.run(service_testlib.pid, timeout_s=60))
    with pytest.raises(APIError) as err:
        asyncio.run(pool.run(service_testlib.sleeper, 600, timeout_s=0.5))
    assert (err.value.status, err.value.code) == (504, "compute_timeout")
    # the worker that ran past the limit is gone by the time the 504 is raised, and the slot is free
    assert not _alive(first)
    assert pool.depth == 0
    second = asyncio.run(pool.run(service_testlib.pid, timeout_s=60))
    assert second != first and _alive(second)


def test_time_in_the_queue_is_not_compute_time():
    p = ComputePool(1, 1, retry_after_s=3, warm=False)
    try:
        asyncio.run(p.run(service_testlib.pid, timeout_s=60))  # the worker is up
        p.queue_timeout_s = 0.5

        async def both():
            busy = asyncio.create_task(p.run(service_testlib.sleeper, 3, timeout_s=60))
            await asyncio.sleep(0.2)
            try:
                await p.run(service_testlib.pid, timeout_s=60)
            except APIError as exc:
                return exc, await busy
            raise AssertionError("the queued request was served while the only worker was busy")

        err, busy_pid = asyncio.run(both())
        assert (err.status, err.code, err.headers) == (503, "queue_full", {"Retry-After": "3"})
        assert isinstance(busy_pid, int)
        assert p.depth == 0
    finally:
        p.shutdown()


def test_a_short_limit_does_not_count_the_wait_for_a_worker():
    p = ComputePool(1, 1, retry_after_s=3, warm=False, queue_timeout_s=30)
    try:
        asyncio.run(p.run(service_testlib.pid, timeout_s=60))

        async def both():
            busy = asyncio.create_task(p.run(service_testlib.sleeper, 1.5, timeout_s=60))
            await asyncio.sleep(0.2)
            # waits about 1.3 s for the worker, then computes for 0.3 s: within its own 1 s limit
            quick = await p.run(service_testlib.sleeper, 0.3, timeout_s=1.0)
            return await busy, quick

        busy_pid, quick_pid = asyncio.run(both())
        assert busy_pid == quick_pid
    finally:
        p.shutdown()


def test_override_bounds_bound_the_total_work():
    # each setting within its own bound, together about 2.8e8 point-steps on 5000-point clouds
    heavy = {"registration": {"optimiser": {"iterations": 5000, "inner_iterations": 5000, "loss_tolerance": 0,
                                            "relative_tolerance": 0},
                              "graph": {"node_voxel": 0.002}, "loss": {"chamfer_samples": 5000}}}
    heavy_config = request_config(heavy, max_seconds=120)
    with pytest.raises(ValueError, match="point-steps"):
        check_registration_work(heavy_config, prior_points=5000, observation_points=5000)
    # the default profile on the largest cloud, and the released (Adam) profile, stay accepted
    assert registration_work(request_config(None), 500_000, 500_000) == 140 * 6000
    check_registration_work(request_config(None), prior_points=500_000, observation_points=500_000)
    released = {"registration": {"optimiser": {"method": "adam", "iterations": 300},
                                 "loss": {"correspondences": "sampled", "chamfer_samples": 1000,
                                          "max_prior_points": None}}}
    check_registration_work(request_config(released), prior_points=500_000, observation_points=500_000)
    with pytest.raises(ValueError, match="smallest grid"):
        request_config({"visibility": {"voxel_size": 0.0001}}, max_seconds=120)
