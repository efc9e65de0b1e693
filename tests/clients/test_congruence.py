"""Congruence: the same calls through the HTTP backend and the in-process backend agree.

Server-owned fields (ids, timestamps, links) differ by nature and are left out of the comparison;
everything computed (versions, hashes, boxes, ETags, paths, plans, registrations) must agree.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import tpvp_client as tc
from tpvp.viewspace import hemisphere

_SERVER_OWNED = {"id", "created_at", "updated_at", "cloud_url", "approximation_url", "registration_id",
                 "latest_registration_id", "latest_plan_id", "seconds", "stage_seconds", "page_url"}


def _strip(value):
    if hasattr(value, "model_dump"):
        value = value.model_dump()
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k not in _SERVER_OWNED}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def _close(a, b, *, rel=1e-6, abs_=1e-9, path="") -> None:
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], rel=rel, abs_=abs_, path=f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, rel=rel, abs_=abs_, path=f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, (float, int)):
        assert math.isclose(a, b, rel_tol=rel, abs_tol=abs_), f"{path}: {a} != {b}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


@pytest.fixture()
def both(client):
    local = tc.Client.in_process()
    return {"http": client, "local": local}


def _both(both, fn):
    return {name: fn(c) for name, c in both.items()}


def _errors(both, fn):
    out = {}
    for name, c in both.items():
        with pytest.raises(tc.APIStatusError) as info:
            fn(c)
        out[name] = (type(info.value), info.value.status_code, info.value.code)
    return out


def test_priors_agree(both, plant_id, small_cloud):
    v1 = _both(both, lambda c: c.put_prior(plant_id, small_cloud, label="a"))
    _close(_strip(v1["http"]), _strip(v1["local"]))
    etags = {k: v.etag for k, v in v1.items()}
    assert etags["http"] == etags["local"]
    v2 = _both(both, lambda c: c.put_prior(plant_id, small_cloud[:10], if_match=etags["http"]))
    _close(_strip(v2["http"]), _strip(v2["local"]))
    plants = _both(both, lambda c: c.get_plant(plant_id))
    _close(_strip(plants["http"]), _strip(plants["local"]))
    versions = _both(both, lambda c: c.list_versions(plant_id))
    _close(_strip(versions["http"]), _strip(versions["local"]))
    clouds = _both(both, lambda c: c.download_prior(plant_id, 1))
    np.testing.assert_array_equal(clouds["http"], clouds["local"])

    # the same failures, the same classes and codes
    for call in (
        lambda c: c.put_prior(plant_id, small_cloud),                            # 428
        lambda c: c.put_prior(plant_id, small_cloud, if_match=etags["http"]),    # 412 stale
        lambda c: c.put_prior(plant_id, small_cloud, create_only=True),          # 412 exists
        lambda c: c.get_plant("missing-plant"),                                  # 404
        lambda c: c.get_prior(plant_id, 9),                                      # 404 version
        lambda c: c.put_prior("mm-plant", small_cloud * 1000),                   # 422 units
        lambda c: c.delete_plant(plant_id, if_match=etags["http"]),              # 412
    ):
        errs = _errors(both, call)
        assert errs["http"] == errs["local"], errs
    _both(both, lambda c: c.delete_plant(plant_id))
    errs = _errors(both, lambda c: c.get_plant(plant_id))
    assert errs["http"] == errs["local"]


def test_paths_agree(both):
    views = list(hemisphere(32))[:9]
    for kwargs in ({"start": views[3].id, "metric": "sphere"}, {"metric": "euclidean"}):
        paths = _both(both, lambda c: c.path(views, **kwargs))
        _close(_strip(paths["http"]), _strip(paths["local"]))
    errs = _errors(both, lambda c: c.path(views + views[:1]))
    assert errs["http"][1] == errs["local"][1] == 422


@pytest.mark.slow
def test_cycle_agrees(both, plant_id, tomato_case):
    """Register, plan (with path) and NBV from the same inputs: the same answers both ways."""
    obs, space, visited = tomato_case["observation"], tomato_case["space"], tomato_case["visited"]
    _both(both, lambda c: c.put_prior(plant_id, tomato_case["prior"]))

    nbvs = _both(both, lambda c: c.nbv(plant_id, obs, space, visited=visited[:1]))
    _close(_strip(nbvs["http"]), _strip(nbvs["local"]))
    gains = _both(both, lambda c: c.nbv("first-cycle", obs, space, visited=visited, method="information_gain"))
    _close(_strip(gains["http"]), _strip(gains["local"]))
    barred = _both(both, lambda c: c.nbv(plant_id, obs, space, visited=visited[:1], forbidden=[nbvs["http"].view.id]))
    _close(_strip(barred["http"]), _strip(barred["local"]))
    assert barred["http"].view.id != nbvs["http"].view.id and nbvs["http"].view.id not in barred["http"].gains

    regs = _both(both, lambda c: c.register(plant_id, obs))
    # the registration is seeded: the same warp in the server's worker and here
    _close(_strip(regs["http"]), _strip(regs["local"]), rel=1e-6, abs_=1e-9)
    approx = _both(both, lambda c: c.download_approximation(plant_id, regs[_name(c, both)].id))
    np.testing.assert_allclose(approx["http"], approx["local"], atol=1e-9)

    # CP-SAT's parallel workers may return another cover of the same size from run to run: the
    # deterministic settings make the answer a function of the input, so both ways must agree
    exact = {"setcover": {"deterministic": True}, "path": {"deterministic": True}}
    plans = _both(both, lambda c: c.plan(plant_id, space, registration_id=regs[_name(c, both)].id,
                                         visited=visited, include_path=True, config=exact))
    _close(_strip(plans["http"]), _strip(plans["local"]))

    # bad input fails the same way
    errs = _errors(both, lambda c: c.plan(plant_id, space, registration_id=regs[_name(c, both)].id,
                                          visited=["no-such-view"]))
    assert errs["http"] == errs["local"]
    errs = _errors(both, lambda c: c.plan(plant_id, space, registration_id=regs[_name(c, both)].id,
                                          config={"setcover": {"no_such_knob": 1}}))
    assert errs["http"] == errs["local"]
    errs = _errors(both, lambda c: c.nbv("never-created", obs, space, visited=visited))
    assert errs["http"] == errs["local"]


def _name(c, both):
    return next(k for k, v in both.items() if v is c)


@pytest.mark.slow
def test_row_plans_agree(both, plant_id, row_inputs):
    """A row plan from the same inputs: the same views in the same order and the same per-plant
    coverage over HTTP and in-process, with the server's row view space and with explicit views."""
    from tpvp.bench.rows import ROW_CLEARANCE, ROW_HEIGHT, ROW_MARGIN, ROW_WIDTH

    plants, obs, initial = row_inputs["plants"], row_inputs["observation"], row_inputs["initial"]
    ids = [f"{plant_id}-{k}"[-64:] for k in range(len(plants))]
    for i, plant in zip(ids, plants):
        _both(both, lambda c: c.put_prior(i, plant.prior))
    every = np.vstack([p.prior for p in plants])
    row_space = tc.ViewSpaceSpec.row(width=ROW_WIDTH, height=ROW_HEIGHT, margin=ROW_MARGIN, n=200,
                                     clearance=ROW_CLEARANCE, aim_z=(every[:, 2].min(), every[:, 2].max()))
    config = {"profile": "paper", "setcover": {"deterministic": True}}
    for space, members, target in ((row_space, [(i, p.position) for i, p in zip(ids, plants)], None),
                                   (row_inputs["space"], ids, 0.95)):
        plans = _both(both, lambda c: c.plan_row(members, obs, space, visited=initial, config=config, monotone=True,
                                                 target_coverage=target))
        _close(_strip(plans["http"]), _strip(plans["local"]))
        assert plans["http"].view_ids and plans["http"].monotone
        assert min(plans["http"].plant_coverage.values()) >= (target or 0.998)
        stored = _both(both, lambda c: c.get_row_plan(plans[_name(c, both)].id))
        _close(_strip(stored["http"]), _strip(plans["http"]))

    # bad input fails the same way
    for call in (
        lambda c: c.plan_row([ids[0], ids[0]], obs, row_space, visited=initial),               # repeated
        lambda c: c.plan_row([ids[0], "never-created"], obs, row_space, visited=initial),      # unknown
        lambda c: c.plan_row([ids[0], ids[1]], obs + 1.0, row_space, visited=initial),         # touches none
        lambda c: c.plan_row([f"p{k}" for k in range(17)], obs, row_space),                    # too many
        lambda c: c.get_row_plan("rowplan_missing"),
    ):
        errs = _errors(both, call)
        assert errs["http"] == errs["local"], errs


@pytest.mark.slow
def test_row_next_best_views_agree(both, plant_id, row_inputs):
    """The row's next-best view from the same inputs: the library's view and gains over HTTP and
    in-process; a forbidden view is never chosen; bad input fails the same way."""
    from tpvp.rows import RowPlant, row_next_best_view

    plants, obs, space = row_inputs["plants"], row_inputs["observation"], row_inputs["space"]
    visited = row_inputs["initial"][:-1]  # the initial views; the NBV is what is asked for
    ids = [f"{plant_id}-nbv-{k}"[-64:] for k in range(len(plants))]
    for i, plant in zip(ids, plants):
        _both(both, lambda c: c.put_prior(i, plant.prior))
    members = [(i, p.position) for i, p in zip(ids, plants)]
    library = row_next_best_view([RowPlant(i, p.prior, p.position) for i, p in zip(ids, plants)], obs, space,
                                 visited)
    got = _both(both, lambda c: c.row_nbv(members, obs, space, visited=visited))
    _close(_strip(got["http"]), _strip(got["local"]))
    assert got["http"].view.id == library.view_id and got["http"].gain == pytest.approx(library.gain)
    assert got["http"].gains == pytest.approx(library.gains)
    assert got["http"].plant_ids == ids and got["http"].prior_versions == dict.fromkeys(ids, 1)
    assert not set(visited) & set(got["http"].gains)

    barred = _both(both, lambda c: c.row_nbv(members, obs, space, visited=visited, forbidden=[library.view_id]))
    _close(_strip(barred["http"]), _strip(barred["local"]))
    rest = {k: v for k, v in library.gains.items() if k != library.view_id}
    assert barred["http"].view.id == max(rest, key=rest.get) and library.view_id not in barred["http"].gains

    for call in (
        lambda c: c.row_nbv([ids[0], "never-created"], obs, space, visited=visited),   # unknown plant
        lambda c: c.row_nbv(members, obs, space, forbidden=["no-such-view"]),           # unknown view
        lambda c: c.row_nbv(members, obs, space, visited=space.ids),                    # nothing left
        lambda c: c.row_nbv([ids[0], ids[0]], obs, space),                              # repeated
    ):
        errs = _errors(both, call)
        assert errs["http"] == errs["local"], errs


@pytest.mark.slow
def test_return_to_start_keeps_the_return_leg_everywhere(both, plant_id, tomato_case):
    """With ``path.return_to_start`` the library's plan, the in-process SDK and HTTP give the same
    legs, the last one back to the start view, and a total cost that includes it."""
    from tpvp.cycle import config_with_overrides, plan_cycle

    obs, space, visited = tomato_case["observation"], tomato_case["space"], tomato_case["visited"]
    config = {"registration_mode": "none", "setcover": {"deterministic": True},
              "path": {"return_to_start": True, "deterministic": True}}
    library = plan_cycle(tomato_case["prior"], obs, space, visited=visited, config=config_with_overrides(config))
    _both(both, lambda c: c.put_prior(plant_id, tomato_case["prior"]))
    plans = _both(both, lambda c: c.plan(plant_id, space, observation=obs, visited=visited, config=config,
                                         include_path=True))
    expected = [(leg.source, leg.target) for leg in library.legs]
    assert expected[0][0] == expected[-1][1] == visited[-1] and len(expected) == len(library.views) + 1
    for name, plan in plans.items():
        assert [(leg.source, leg.target) for leg in plan.path.legs] == expected, name
        assert plan.path.order == [visited[-1], *library.view_ids, visited[-1]], name
        for leg, lib_leg in zip(plan.path.legs, library.legs):
            assert leg.cost == pytest.approx(lib_leg.cost, rel=1e-9), name
        assert plan.path.total_cost == pytest.approx(library.path_cost, rel=1e-9), name
    assert library.path_cost == pytest.approx(sum(leg.cost for leg in library.legs), rel=1e-12)
    assert library.legs[-1].cost > 0  # the return leg is a real move, not a zero-cost stub


@pytest.mark.slow
def test_closed_loop_profile_reports_replan_after_everywhere(both, plant_id, tomato_case):
    """Profile ``closed_loop``: the library's plan, the in-process SDK and HTTP return the same
    views and the same ``replan_after`` (half of them, rounded up); ``fine`` returns None."""
    import math as _math

    from tpvp.cycle import config_with_overrides, plan_cycle

    obs, space, visited = tomato_case["observation"], tomato_case["space"], tomato_case["visited"]
    config = {"profile": "closed_loop", "registration_mode": "none", "setcover": {"deterministic": True},
              "path": {"deterministic": True}}
    library = plan_cycle(tomato_case["prior"], obs, space, visited=visited, config=config_with_overrides(config))
    assert len(library.views) > 2 and library.replan_after == _math.ceil(len(library.views) / 2)
    _both(both, lambda c: c.put_prior(plant_id, tomato_case["prior"]))
    plans = _both(both, lambda c: c.plan(plant_id, space, observation=obs, visited=visited, config=config,
                                         include_path=True))
    for name, plan in plans.items():
        assert plan.view_ids == list(library.view_ids), name
        assert plan.replan_after == library.replan_after, name
    fine = _both(both, lambda c: c.plan(plant_id, space, observation=obs, visited=visited,
                                        config={"registration_mode": "none"}))
    assert fine["http"].replan_after is None and fine["local"].replan_after is None


def test_scans_agree(both, plant_id):
    """The same frames through HTTP and in process: the same fused observation (points within
    1e-9), the same fusion figures, the same registration on it and the same refusals."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
    from scan_testlib import CAMERA, frames, look_away, png, scene_points

    items = frames(5)
    ins = [tc.FrameIn(f["depth"], f["position"], f["orientation"], view_id=f["view_id"]) for f in items[1:]]
    scans = _both(both, lambda c: c.create_scan(plant_id, camera=CAMERA, label="c"))
    for name, c in both.items():
        c.add_frame(plant_id, scans[name].id, png(items[0]["depth"]), position=items[0]["position"],
                    orientation=items[0]["orientation"])
        c.add_frames(plant_id, scans[name].id, ins)
    fusions = _both(both, lambda c: c.fuse_scan(plant_id, scans[_name(c, both)].id))
    owned = {"scan_id", "model_url", "mesh_url"}
    _close(*[{k: v for k, v in _strip(f).items() if k not in owned} for f in fusions.values()], rel=1e-9)
    points = _both(both, lambda c: c.download_scan_model(plant_id, scans[_name(c, both)].id))
    np.testing.assert_allclose(points["http"], points["local"], rtol=0, atol=1e-9)
    stored = _both(both, lambda c: c.get_scan(plant_id, scans[_name(c, both)].id))
    _close(*[{k: v for k, v in _strip(s).items() if k != "fusion"} for s in stored.values()])

    _both(both, lambda c: c.put_prior(plant_id, scene_points(3000, seed=2)))
    regs = _both(both, lambda c: c.register(plant_id, scan_id=scans[_name(c, both)].id))
    _close(*[{k: v for k, v in _strip(r).items() if k != "scan_id"} for r in regs.values()], rel=1e-6, abs_=1e-9)
    assert regs["http"].scan_id == scans["http"].id and regs["local"].scan_id == scans["local"].id

    bad = items[0]
    for call in (
        lambda c: c.add_frame(plant_id, scans[_name(c, both)].id, bad["depth"][:, :100], position=bad["position"],
                              orientation=bad["orientation"]),
        lambda c: c.add_frame(plant_id, scans[_name(c, both)].id, np.full_like(bad["depth"], np.nan),
                              position=bad["position"], orientation=bad["orientation"]),
        lambda c: c.add_frame(plant_id, scans[_name(c, both)].id, png(bad["depth"]), position=bad["position"],
                              orientation=[0.0, 0.0, 0.0, 0.5]),
        lambda c: c.add_frame(plant_id, "scan_missing", bad["depth"], position=bad["position"],
                              orientation=bad["orientation"]),
        lambda c: c.add_frame(plant_id, scans[_name(c, both)].id, bad["depth"], position=bad["position"],
                              orientation=look_away(bad["position"])),                   # misses the plant
        lambda c: c.download_scan_mesh(plant_id, scans[_name(c, both)].id) if c.add_frames(
            plant_id, scans[_name(c, both)].id, ins[:1]) else None,                      # stale: 409
        lambda c: c.create_scan(plant_id, camera={**CAMERA, "width": 9000}),
    ):
        errs = _errors(both, call)
        assert errs["http"] == errs["local"], errs


def test_a_view_that_is_not_a_unit_quaternion_is_refused_alike_everywhere(both, plant_id, small_cloud):
    views = [tc.ViewPose(id="a", position=[0.4, 0, 0], orientation=[0, 0, 0, 1]),
             tc.ViewPose(id="b", position=[0, 0.4, 0], orientation=[0, 0, 0, 2])]
    _both(both, lambda c: c.put_prior(plant_id, small_cloud))
    for call in (lambda c: c.path(views),
                 lambda c: c.plan(plant_id, tc.ViewSpaceSpec.from_views(views), observation=small_cloud)):
        errs = _errors(both, call)
        assert errs["http"] == errs["local"] == (tc.UnprocessableError, 422, "invalid_orientation"), errs


def test_arm_paths_agree_and_bad_robots_are_refused_alike(both):
    from tpvp.arm import arm_available

    if arm_available():
        pytest.skip(arm_available())
    from tpvp.viewspace import look_at

    aim = np.array([0.0, 0.0, 0.2])
    views = []
    for k, angle in enumerate(np.linspace(-0.8, 0.8, 5)):
        p = aim + 0.3 * np.array([-np.cos(angle), np.sin(angle), 0.3])
        views.append(tc.ViewPose(id=f"a{k}", position=p.tolist(), orientation=look_at(p, aim).tolist()))
    robot = {"robot": {"preset": "ur5_table"}, "table": False, "options": {"deterministic": True}}
    paths = _both(both, lambda c: c.path(views, start="a0", center=aim.tolist(), robot=robot))
    assert paths["http"].metric == "joint_time" and paths["http"].arm is not None
    stripped = {k: _strip(v) for k, v in paths.items()}
    reach = {k: v["arm"].pop("reachability") for k, v in stripped.items()}  # its seconds and cache differ
    assert reach["http"]["counts"] == reach["local"]["counts"] == {"reachable": 5, "no_ik": 0, "joint_limits": 0,
                                                                    "self_collision": 0, "environment_collision": 0,
                                                                    "line_of_sight": 0}
    _close(stripped["http"], stripped["local"])
    bad = {**robot, "robot": {"preset": "ur5_table", "mount": {"orientation": [0, 0, 0, 2]}}}
    errs = _errors(both, lambda c: c.path(views, center=aim.tolist(), robot=bad))
    assert errs["http"][1:] == errs["local"][1:] == (422, "invalid_robot"), errs
