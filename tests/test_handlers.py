"""The request handlers (tpvp.handlers) over a fake storage: what they check first, read, compute and store."""

from __future__ import annotations

import asyncio
import pickle
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from tpvp import handlers
from tpvp.errors import InputError
from tpvp.handlers import (Backend, Candidates, Limits, NBVRequest, PathRequest, PlanRequest, RecordNotFound,
                           RegisterRequest, RowMember, RowNBVRequest, StoredPrior, StoredRegistration, StoredResult,
                           request_candidates, request_config, run_now)
from tpvp.viewspace import hemisphere

VOXEL = 0.004
#: The prior as it is, not inflated, at plant scale 1: a cycle of a few seconds.
AS_IS = {"registration_mode": "none", "inflate": False, "plant_scale": 1.0}


def _plate(n: int = 9) -> np.ndarray:
    """A flat square plate one voxel thick, (n*n, 3) points at voxel centres, metres."""
    g = (np.arange(n) - n // 2) * VOXEL + VOXEL / 2
    return np.array([[x, y, VOXEL / 2] for x in g for y in g])


@dataclass(frozen=True)
class Stored:
    id: str
    summary: dict


class FakeStorage:
    """Priors per plant, scans, and what the handlers store, in memory; every read recorded."""

    def __init__(self, priors: dict[str, list[np.ndarray]] | None = None) -> None:
        self.priors = priors or {}
        self.scans: dict[str, np.ndarray] = {}
        self.registrations: dict[str, StoredRegistration] = {}
        self.plans: list[tuple[dict, dict]] = []
        self.row_plans: list[dict] = []
        self.kept: dict[tuple[str, str], StoredResult] = {}
        self.reads: list[tuple] = []

    async def load_prior(self, plant_id: str, version: int | None) -> StoredPrior:
        self.reads.append(("prior", plant_id, version))
        versions = self.priors[plant_id]  # a KeyError is this storage's own "not found"
        number = len(versions) if version is None else version
        return StoredPrior(number, versions[number - 1])

    async def latest_prior(self, plant_id: str) -> StoredPrior | None:
        return await self.load_prior(plant_id, None) if plant_id in self.priors else None

    async def scan_observation(self, plant_id: str, scan_id: str) -> np.ndarray:
        self.reads.append(("scan", plant_id, scan_id))
        return self.scans[scan_id]

    async def load_registration(self, plant_id: str, registration_id: str) -> StoredRegistration:
        self.reads.append(("registration", plant_id, registration_id))
        return self.registrations[registration_id]

    async def add_registration(self, plant_id: str, prior_version: int, summary: dict, *, observation: np.ndarray,
                               warped: np.ndarray, approximation: np.ndarray) -> Stored:
        reg_id = f"reg{len(self.registrations) + 1}"
        self.registrations[reg_id] = StoredRegistration(reg_id, prior_version, dict(summary), observation, warped)
        return Stored(reg_id, dict(summary))

    async def add_plan(self, plant_id: str, summary: dict, scene: dict) -> Stored:
        self.plans.append((dict(summary), dict(scene)))
        return Stored(f"plan{len(self.plans)}", dict(summary))

    async def add_row_plan(self, summary: dict) -> Stored:
        self.row_plans.append(dict(summary))
        return Stored(f"rowplan{len(self.row_plans)}", dict(summary))

    async def get_idempotent(self, scope: str, key: str) -> StoredResult | None:
        return self.kept.get((scope, key))

    async def put_idempotent(self, scope: str, key: str, digest: str, result: Any) -> StoredResult:
        return self.kept.setdefault((scope, key), StoredResult(digest, result))


class Portable:
    """A compute that sends each function and its arguments through pickle first, as the
    service's planning processes receive them, and counts what it ran."""

    def __init__(self) -> None:
        self.ran: list[str] = []

    async def __call__(self, fn, *args, **kwargs):
        fn, args, kwargs = pickle.loads(pickle.dumps((fn, args, kwargs)))
        self.ran.append(fn.__name__)
        return fn(*args, **kwargs)


@pytest.fixture
def storage() -> FakeStorage:
    return FakeStorage({"p": [_plate()]})


def test_register_stores_the_registration_and_a_plan_reuses_it(storage):
    compute = Portable()
    backend = Backend(storage, compute=compute)
    registered = run_now(handlers.register(backend, RegisterRequest("p", observation=_plate(), config=AS_IS)))
    assert compute.ran == ["approximate"] and list(storage.registrations) == [registered.record.id]
    kept = storage.registrations[registered.record.id]
    assert kept.prior_version == 1 and kept.summary["observation_points"] == 81 and kept.summary["scan_id"] is None

    request = PlanRequest("p", Candidates(hemisphere(32)), registration_id=registered.record.id, config=AS_IS,
                          include_path=True)
    planned = run_now(handlers.plan(backend, request))
    assert compute.ran == ["approximate", "approximate_and_plan"]
    assert list(storage.registrations) == [registered.record.id]  # planned on it, nothing registered anew
    summary, scene = storage.plans[0]
    assert summary["registration_id"] == registered.record.id and summary["prior_version"] == 1
    assert [v["id"] for v in summary["views"]] == list(planned.plan.view_ids) and "path" in summary
    assert scene["path_metric"] == request_config(AS_IS).path.metric


def test_a_plan_from_an_observation_stores_its_registration_first(storage):
    planned = run_now(handlers.plan(Backend(storage), PlanRequest("p", Candidates(hemisphere(32)),
                                                                  observation=_plate(), config=AS_IS)))
    (reg_id,) = storage.registrations
    assert storage.plans[0][0]["registration_id"] == reg_id and planned.approximation.registration is not None
    assert storage.reads == [("prior", "p", None)]


def test_a_scan_is_the_observation_and_the_prior_is_read_before_it(storage):
    storage.scans["s1"] = _plate()
    run_now(handlers.register(Backend(storage), RegisterRequest("p", scan_id="s1", prior_version=1, config=AS_IS)))
    assert storage.reads == [("prior", "p", 1), ("scan", "p", "s1")]
    assert next(iter(storage.registrations.values())).summary["scan_id"] == "s1"


@pytest.mark.parametrize("request_, error", [
    (PlanRequest("p", Candidates(hemisphere(8)), visited=["no-such-view"], observation=_plate()), "no-such-view"),
    (PlanRequest("p", Candidates(hemisphere(8)), observation=_plate(), config={"setcover": {"num_workers": 64}}),
     "config.setcover.num_workers=64 exceeds 16"),
    (PlanRequest("p", Candidates(hemisphere(8)), observation=_plate(), camera={"fx": -1.0}), "camera"),
    (PlanRequest("p", Candidates(hemisphere(8), costs={"nope": 2.0}), observation=_plate()), "nope"),
])
def test_a_bad_request_is_refused_before_any_read_or_work(storage, request_, error):
    compute = Portable()
    with pytest.raises(ValueError, match=error):
        run_now(handlers.plan(Backend(storage, compute=compute), request_))
    assert storage.reads == [] and compute.ran == [] and storage.plans == []


def test_the_registration_work_is_bounded_before_the_registration(storage):
    compute = Portable()
    heavy = {"registration": {"optimiser": {"iterations": 5000, "coarse_iterations": 5000}}}
    storage.priors["big"] = [np.random.default_rng(0).uniform(-0.05, 0.05, (5000, 3))]
    with pytest.raises(ValueError, match="point-steps"):
        run_now(handlers.register(Backend(storage, compute=compute),
                                  RegisterRequest("big", observation=storage.priors["big"][0], config=heavy)))
    assert storage.reads == [("prior", "big", None)] and compute.ran == [] and storage.registrations == {}


def test_a_time_limit_is_bounded_by_the_request_only_where_the_request_sets_it():
    # the default profile's own 10 s set cover limit stands under a 1 s request limit
    assert request_config({"setcover": {"num_workers": 2}}, max_seconds=1).setcover.time_limit_s == 10
    with pytest.raises(ValueError, match=r"config.path.time_limit_s=2 exceeds the request time limit of 1 s"):
        request_config({"path": {"time_limit_s": 2}}, max_seconds=1)
    with pytest.raises(ValueError, match="config.setcover.time_limit_s=5 exceeds the request time limit of 1 s"):
        Backend(FakeStorage(), limits=Limits(max_seconds=1)).config({"setcover": {"time_limit_s": 5}})
    assert request_config({"setcover": {"time_limit_s": 500}}).setcover.time_limit_s == 500  # no request limit


@pytest.mark.parametrize("overrides, message", [
    ({"setcover": {"time_limit_s": float("nan")}}, "config.setcover.time_limit_s must be finite"),
    ({"visibility": {"table_z": float("inf")}}, "config.visibility.table_z must be finite"),
    ({"setcover": {"seed": 10**7}}, r"config.setcover.seed=1e\+07 is out of range \(\|value\| <= 1e6\)"),
    ({"first_cycle": {"voxel_size": 0.0005}}, "config.first_cycle.voxel_size=0.0005 is below the smallest grid"),
    ({"registration": {"graph": {"node_voxel": 0}}}, "config.registration.graph.node_voxel=0 is below the smallest"),
    ({"setcover": {"target_coverage": 2}}, "config: 1 validation error for PlannerConfig"),
    ({"setcover": {"no_such_knob": 1}}, "config.setcover.no_such_knob is not a known setting"),
])
def test_config_errors_name_the_setting(overrides, message):
    with pytest.raises(ValueError, match=message):
        request_config(overrides)


def test_prior_guided_needs_the_plants_prior_information_gain_does_not(storage):
    space = hemisphere(8)
    request = NBVRequest("first-cycle", Candidates(space), observation=_plate(), visited=["0"])
    with pytest.raises(RecordNotFound, match="prior_guided needs its prior") as refused:
        run_now(handlers.next_best_view(Backend(storage), request))
    assert refused.value.code == "plant_not_found"
    gain = NBVRequest("first-cycle", Candidates(space, unreachable=("1", "2")), observation=_plate(),
                      visited=["0"], forbidden=["3"], method="information_gain")
    chosen = run_now(handlers.next_best_view(Backend(storage, compute=Portable()), gain))
    assert chosen.view.id == chosen.choice.view_id and not {"0", "1", "2", "3"} & set(chosen.choice.gains)


def test_candidates_name_the_unreachable_views_and_their_costs():
    views = [{"id": "a", "position": [0.3, 0, 0.1], "orientation": [0, 0, 0, 1], "reachable": False},
             {"id": "b", "position": [0, 0.3, 0.1], "orientation": [0, 0, 0, 1], "cost": 2},
             {"id": "c", "position": [0, -0.3, 0.1], "orientation": [0, 0, 0, 1]}]
    candidates = request_candidates(views=views)
    assert candidates.space.ids == ("a", "b", "c") and candidates.unreachable == ("a",)
    assert candidates.costs == {"b": 2.0} and candidates.forbidden(["c"]) == ["a", "c"]
    assert request_candidates(preset="hemisphere", n=8).costs is None


def test_a_path_is_checked_before_it_is_routed():
    views = [(v.id, v.position.tolist(), v.orientation.tolist()) for v in hemisphere(8)]
    compute = Portable()
    route = run_now(handlers.path(Backend(FakeStorage(), compute=compute), PathRequest(views, start="3")))
    assert route.order[0] == "3" and sorted(route.order) == sorted(v[0] for v in views)
    with pytest.raises(InputError, match="exceed the limit of 4") as refused:
        run_now(handlers.path(Backend(FakeStorage(), compute=compute, limits=Limits(max_views=4)), PathRequest(views)))
    assert refused.value.code == "too_many_views" and compute.ran == ["route_views"]


def test_a_row_is_refused_before_its_priors_are_read(storage):
    request = RowNBVRequest([RowMember("p"), RowMember("q")], _plate(), candidates=Candidates(hemisphere(8)))
    with pytest.raises(InputError, match="plants exceed the limit of 1") as refused:
        run_now(handlers.row_next_best_view(Backend(storage, limits=Limits(max_row_plants=1)), request))
    assert refused.value.code == "too_many_plants" and storage.reads == []


def test_an_idempotency_key_replays_its_result_and_refuses_another_request():
    storage, made = FakeStorage(), []

    async def compute():
        made.append(object())
        return made[-1]

    first = run_now(handlers.idempotent(storage, "plan:p", "k1", "digest-a", compute))
    again = run_now(handlers.idempotent(storage, "plan:p", "k1", "digest-a", compute))
    assert first == (made[0], False) and again == (made[0], True) and len(made) == 1
    with pytest.raises(InputError, match="different request body") as refused:
        run_now(handlers.idempotent(storage, "plan:p", "k1", "digest-b", compute))
    assert refused.value.code == "idempotency_key_reused"
    assert run_now(handlers.idempotent(storage, "plan:p", None, "digest-b", compute)) == (made[1], False)


def test_a_handler_that_waits_is_not_run_now():
    async def waits():
        await asyncio.sleep(0)

    with pytest.raises(RuntimeError, match="event loop"):
        run_now(waits())
