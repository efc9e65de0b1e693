"""The planning cycle (tpvp.cycle) on synthetic scenes whose answer is known."""

import dataclasses
import itertools

import numpy as np
import pytest

import tpvp.cycle as cycle
import tpvp.cycle.approximation as approximation_module
import tpvp.cycle.plan as plan_module
from tpvp.cycle import PlannerConfig, config_with_overrides, first_cycle, get_profile, plan_cycle
from tpvp.cycle.plan import MIN_VISIBLE_FRACTION
from tpvp.errors import InputError, PlanningError
from tpvp.metrics import movement_cost
from tpvp.setcover import SetCoverConfig
from tpvp.viewspace import View, ViewSpace, from_positions, hemisphere, look_at, sphere
from tpvp.visibility import compute_visibility

VOXEL = 0.004


def _plate(n=9, z=0.0):
    """A flat square plate one voxel thick, (n*n, 3) points at voxel centres, metres."""
    g = (np.arange(n) - n // 2) * VOXEL + VOXEL / 2
    return np.array([[x, y, z + VOXEL / 2] for x in g for y in g])


def _box(n=9):
    """Five faces of a closed box (open at neither side): needs views from several sides."""
    g = (np.arange(n) - n // 2) * VOXEL + VOXEL / 2
    lo, hi = g[0], g[-1]
    pts = set()
    for a in g:
        for b in g:
            for face in [(a, b, lo), (a, b, hi), (a, lo, b), (a, hi, b), (lo, a, b), (hi, a, b)]:
                pts.add(face)
    return np.array(sorted(pts))


def _no_registration_config(**kw):
    """The paper's settings (surface voxels of VOXEL, every visible one covered) on the cloud as
    it is, with ``kw`` merged in."""
    return config_with_overrides({"profile": "paper", "registration_mode": "none", "inflate": False,
                                  "plant_scale": 1.0, **kw})


def test_one_view_sees_everything_gives_one_view():
    plate = _plate()
    space = hemisphere(32)
    plan = plan_cycle(None, plate, space, config=_no_registration_config())
    assert len(plan.views) == 1
    assert plan.solver_status == "optimal" and plan.objective == 1 and plan.bound == 1
    assert plan.predicted_coverage == 1.0 and plan.uncovered_voxels == 0
    assert "no_prior" in plan.flags
    assert set(plan.stage_seconds) == set(plan_module.STAGES)


def test_visited_view_that_sees_everything_leaves_nothing_to_plan():
    plate = _plate()
    space = hemisphere(32)
    first = plan_cycle(None, plate, space, config=_no_registration_config())
    again = plan_cycle(None, plate, space, visited=[first.views[0].id], config=_no_registration_config())
    assert again.views == () and again.solver_status == "trivial" and "nothing_to_plan" in again.flags


def _fewest_views(matrix, visited, allowed):
    """Brute force: the smallest subsets of ``allowed`` rows of the boolean (V, S) ``matrix`` that,
    with the ``visited`` rows, see every voxel any of them sees; returns (size, their union)."""
    base = matrix[visited].any(0) if visited else np.zeros(matrix.shape[1], bool)
    reachable = base | matrix[allowed].any(0)
    for k in range(len(allowed) + 1):
        for subset in itertools.combinations(allowed, k):
            seen = base | matrix[list(subset)].any(0) if subset else base
            if seen[reachable].all():
                return k, reachable
    raise AssertionError("unreachable: all allowed views together cover the reachable voxels")


@pytest.mark.parametrize("visited, forbidden", [([], []), ([0], [4]), ([0], [4, 9])])
def test_box_plan_takes_the_brute_force_minimum_of_views(visited, forbidden):
    # 10 views: every one of the 2^10 subsets can be tried; the box needs one view per face
    box = _box()
    space = sphere(10)
    matrix = compute_visibility(box, space).matrix.toarray().astype(bool)
    allowed = [i for i in range(len(space)) if i not in visited + forbidden]
    fewest, reachable = _fewest_views(matrix, visited, allowed)
    plan = plan_cycle(None, box, space, visited=[space.ids[i] for i in visited],
                      forbidden=[space.ids[i] for i in forbidden], config=_no_registration_config())
    chosen = [space.index(v.id) for v in plan.views]
    assert len(chosen) == fewest
    assert set(chosen) <= set(allowed)
    seen = matrix[visited + chosen].any(0)
    assert seen[reachable].all()
    # what no allowed or visited view sees is reported as unseeable, the rest is covered in full
    assert plan.surface_voxels == matrix.shape[1]
    assert plan.unseeable_voxels == int((~reachable).sum())
    assert plan.uncovered_voxels == 0 and plan.predicted_coverage == 1.0


def test_box_brute_force_cases_are_what_they_claim():
    # the cases above: the box takes 6 views; forbidding view 4 costs nothing (another view
    # sees that face), forbidding 4 and 9 leaves a face no allowed view sees
    matrix = compute_visibility(_box(), sphere(10)).matrix.toarray().astype(bool)
    every = list(range(10))
    assert matrix.any(0).all()  # every surface voxel is seen by some view
    assert _fewest_views(matrix, [], every)[0] == 6
    assert _fewest_views(matrix, [0], [i for i in every if i not in (0, 4)])[1].all()
    assert not _fewest_views(matrix, [0], [i for i in every if i not in (0, 4, 9)])[1].all()


def test_path_order_starts_at_current_view_and_matches_movement_cost():
    box = _box()
    space = sphere(26)
    current = space.ids[3]
    plan = plan_cycle(None, box, space, visited=[current], config=_no_registration_config())
    positions = np.array([space.get(current).position] + [v.position for v in plan.views])
    assert plan.path_cost == pytest.approx(movement_cost(positions, metric="sphere"), rel=1e-9)
    # exact path: no permutation of the planned views is shorter
    import itertools
    best = min(movement_cost(np.array([space.get(current).position] + [v.position for v in perm]),
                             metric="sphere") for perm in itertools.permutations(plan.views))
    assert plan.path_cost == pytest.approx(best, rel=1e-9)


def test_view_costs_steer_the_choice():
    plate = _plate()
    space = hemisphere(32)
    cheap = plan_cycle(None, plate, space, config=_no_registration_config())
    chosen = cheap.views[0].id
    costly = plan_cycle(None, plate, space, view_costs={chosen: 50.0}, config=_no_registration_config())
    assert len(costly.views) == 1 and costly.views[0].id != chosen


def test_given_registration_is_used_not_recomputed():
    from tpvp.registration import RegistrationResult

    plate = _plate()
    reg = RegistrationResult(warped=plate, chamfer_before=0.0, chamfer_after=0.0, iterations=0,
                             seconds=0.0, converged=True, low_confidence=False, message="given",
                             profile="test")
    plan = plan_cycle(plate + 5.0, plate, hemisphere(32), registration=reg,
                      config=config_with_overrides({"profile": "paper", "inflate": False}))
    assert plan.registration is reg and len(plan.views) == 1


def test_solver_timeout_is_flagged(monkeypatch):
    real = plan_module.solve_set_cover

    def slow(*args, **kwargs):
        return dataclasses.replace(real(*args, **kwargs), status="feasible", timed_out=True)

    monkeypatch.setattr(plan_module, "solve_set_cover", slow)
    plan = plan_cycle(None, _box(), sphere(26), config=_no_registration_config())
    assert "solver_timeout" in plan.flags and plan.views


def test_a_view_space_that_cannot_see_the_plant_is_refused_naming_why():
    plate = _plate()
    away = from_positions(np.array([[0.4, 0, 0.0], [0, 0.4, 0]]), center=(1.0, 1.0, 0.0))
    surface = compute_visibility(plate, away).matrix.shape[1]
    assert surface == len(plate)  # one voxel per plate point, none of them seen
    with pytest.raises(InputError) as info:
        plan_cycle(None, plate, away, config=_no_registration_config())
    assert info.value.code == "invalid_input"
    assert str(info.value).startswith(f"the view space cannot see the plant: no view sees any of the plant's "
                                      f"{surface} surface voxels; the view space's centre is "
                                      f"{np.linalg.norm(plate.mean(0) - [1.0, 1.0, 0.0]):.3f} m from")
    assert info.value.details["visible_voxels"] == 0 and info.value.details["surface_voxels"] == surface


def test_a_view_space_that_sees_a_sliver_of_the_plant_is_refused_with_the_share(monkeypatch):
    plate = _plate()
    space = sphere(26)
    seen = compute_visibility(plate, space).matrix.toarray().astype(bool)
    # keep the one view that sees the fewest voxels, forbid the rest; the plate's 81 voxels
    # are too few for a share under 1 %, so the bound is raised above that view's share
    weakest = int(np.argmin(np.where(seen.any(1), seen.sum(1), len(plate))))
    share = seen[weakest].sum() / seen.shape[1]
    assert 0 < share < 0.1 and MIN_VISIBLE_FRACTION == 0.01
    monkeypatch.setattr(plan_module, "MIN_VISIBLE_FRACTION", 0.1)
    forbidden = [space.ids[i] for i in range(len(space)) if i != weakest]
    with pytest.raises(InputError, match=rf"its views see {seen[weakest].sum()} of the plant's {seen.shape[1]} "
                                         rf"surface voxels \({100 * share:.1f}%; at least 10% needed\); the "
                                         rf"forbidden views would see {seen.any(0).sum()}"):
        plan_cycle(None, plate, space, forbidden=forbidden, config=_no_registration_config())
    monkeypatch.setattr(plan_module, "MIN_VISIBLE_FRACTION", share)  # exactly the share: planned
    assert plan_cycle(None, plate, space, forbidden=forbidden, config=_no_registration_config()).views


def test_nothing_to_plan_reports_full_coverage_and_no_uncovered_voxels():
    box = _box()
    space = hemisphere(32)  # every view visited; none of them sees the box's bottom face
    matrix = compute_visibility(box, space).matrix.toarray().astype(bool)
    plan = plan_cycle(None, box, space, visited=space.ids, config=_no_registration_config())
    assert plan.views == () and "nothing_to_plan" in plan.flags
    assert (plan.predicted_coverage, plan.uncovered_voxels) == (1.0, 0)
    assert plan.surface_voxels == matrix.shape[1]
    assert plan.unseeable_voxels == int((~matrix.any(0)).sum()) > 0
    summary = plan.summary()
    assert (summary["uncovered_voxels"], summary["surface_voxels"], summary["unseeable_voxels"]) == (
        0, plan.surface_voxels, plan.unseeable_voxels)


def test_a_partial_cover_counts_what_it_leaves_out_among_the_visible_voxels():
    box = _box()
    config = _no_registration_config().model_copy(update={"setcover": SetCoverConfig(target_coverage=0.8)})
    plan = plan_cycle(None, box, sphere(26), config=config)
    visible = plan.surface_voxels - plan.unseeable_voxels
    assert plan.uncovered_voxels > 0
    assert plan.predicted_coverage == pytest.approx(1 - plan.uncovered_voxels / visible, abs=1e-12)


@pytest.mark.parametrize("kwargs", [dict(visited=["nope"]), dict(current_view="nope"),
                                    dict(forbidden=["nope"]), dict(view_costs={"0": -1.0}),
                                    dict(view_costs={"nope": 1.0}), dict(visited="0")])
def test_bad_ids_and_costs_raise_value_error(kwargs):
    with pytest.raises(ValueError):
        plan_cycle(None, _plate(), hemisphere(32), config=_no_registration_config(), **kwargs)


def test_every_view_forbidden_raises_planning_error():
    space = hemisphere(32)
    with pytest.raises(PlanningError):
        plan_cycle(None, _plate(), space, forbidden=list(space.ids), config=_no_registration_config())


def test_view_inside_the_plant_raises_value_error():
    inside = ViewSpace((View("in", np.array([0, 0, 0.002]), look_at([0, 0, 0.002], [1, 0, 0])),))
    with pytest.raises(ValueError, match="inside"):
        plan_cycle(None, _plate(), inside, config=_no_registration_config())


def test_bad_observation_raises_value_error():
    with pytest.raises(ValueError):
        plan_cycle(None, np.full((4, 3), np.nan), hemisphere(32), config=_no_registration_config())


def _first_cycle(space, **config):
    """The first cycle on the box, scans = the voxels each view sees, from the space's first view."""
    vis = compute_visibility(_box(), space)

    def capture(view):
        return vis.centers[vis.matrix[space.index(view.id)].indices]

    return first_cycle(capture, space, initial_view=space.ids[0], config=cycle.FirstCycleConfig(**config))


def test_first_cycle_stops_at_the_view_budget():
    # the first next-best view always reveals something, so a budget of 2 is what stops it
    result = _first_cycle(sphere(26), max_views=2)
    assert result.stop_reason == "max_views"
    assert len(result.views) == 2 and result.views[0].id == sphere(26).ids[0]
    assert result.gains[1] > 0
    assert result.observation.shape[1] == 3


def test_first_cycle_stops_when_the_gain_falls_below_the_threshold():
    # with no threshold and a budget of 4: the greedy choices and their gains g_1 > g_2 > g_3;
    # threshold t then keeps exactly the views whose gain exceeds t * g_1
    free = _first_cycle(sphere(26), gain_threshold=0.0, max_views=4)
    assert free.stop_reason == "max_views" and len(free.views) == 4
    gains = free.gains[1:]
    assert gains[0] > gains[1] > gains[2] > 0
    t = (gains[1] + gains[2]) / 2 / gains[0]  # between the second and the third gain
    result = _first_cycle(sphere(26), gain_threshold=t, max_views=4)
    assert result.stop_reason == "gain_threshold"
    assert [v.id for v in result.views] == [v.id for v in free.views[:3]]
    # t = 1: no next-best view gains more than the first one does, so it stops at the first
    only = _first_cycle(sphere(26), gain_threshold=1.0)
    assert only.stop_reason == "gain_threshold" and [v.id for v in only.views] == [sphere(26).ids[0]]


def test_first_cycle_stops_when_every_view_is_visited():
    # two views facing opposite faces: the second always reveals the far side, then none is left
    centre = (0.002, 0.002, 0.002)
    space = from_positions(np.array([[0.3, 0.0, 0.002], [-0.3, 0.0, 0.002]]), center=centre)
    result = _first_cycle(space, gain_threshold=0.0, max_views=20)
    assert result.stop_reason == "all_visited"
    assert [v.id for v in result.views] == list(space.ids)


def test_plan_cycle_is_approximate_then_plan_on_approximation():
    box = _box()
    space = sphere(26)
    config = _no_registration_config()
    whole = plan_cycle(box[::2], box, space, visited=[space.ids[0]], config=config)
    approximation = cycle.approximate(box[::2], box, config)
    steps = cycle.plan_on_approximation(approximation, space, visited=[space.ids[0]], config=config)
    assert whole.view_ids == steps.view_ids and whole.path_cost == steps.path_cost
    assert [dataclasses.astuple(leg) for leg in whole.legs] == [dataclasses.astuple(leg) for leg in steps.legs]
    assert whole.legs[0].source == space.ids[0] and len(whole.legs) == len(whole.views)
    assert whole.registration is not None and whole.registration.profile == "none"


def test_bad_ids_fail_before_the_registration(monkeypatch):
    calls = []
    monkeypatch.setattr(approximation_module, "register_prior", lambda *a, **k: calls.append(a))
    with pytest.raises(ValueError, match="no-such-view"):
        plan_cycle(_box(), _box(), sphere(26), visited=["no-such-view"], config=PlannerConfig(plant_scale=1.0))
    assert calls == []


@pytest.mark.parametrize("n, fraction, expected", [
    (1, 0.5, None), (2, 0.5, None), (3, 0.5, 2), (4, 0.5, 2), (5, 0.5, 3), (10, 0.25, 3), (9, None, None)])
def test_replan_after_is_the_rounded_up_fraction_beyond_two_views(n, fraction, expected):
    assert cycle.replan_after(n, fraction) == expected


@pytest.mark.parametrize("fraction", [0.0, 1.0, -0.5])
def test_replan_fraction_outside_the_open_unit_interval_is_refused(fraction):
    with pytest.raises(ValueError, match="replan_fraction"):
        PlannerConfig(replan_fraction=fraction)


def test_closed_loop_cycle_captures_part_of_each_plan_then_plans_again():
    # The box as its own prior (registration 'none', no inflation): the first plan's first
    # ceil(n/2) views are captured, the second plan (on every scan, those views visited) is
    # captured whole; together they see every voxel, with the fewest views at each plan.
    box = _box()
    space = sphere(10)
    matrix = compute_visibility(box, space).matrix.toarray().astype(bool)
    centers = compute_visibility(box, space).centers

    def capture(view):
        return centers[matrix[space.index(view.id)]]

    config = _no_registration_config(replan_fraction=0.5)
    loop = cycle.closed_loop_cycle(box, capture(space[0]), space, capture, visited=[space.ids[0]], config=config)
    first, second = loop.plans
    every = list(range(1, 10))
    assert len(first.views) == _fewest_views(matrix, [0], every)[0] == 5
    assert first.replan_after == 3 and first.summary()["replan_after"] == 3
    taken = [space.index(v.id) for v in first.views[:3]]
    rest = [i for i in every if i not in taken]
    assert len(second.views) == _fewest_views(matrix, [0, *taken], rest)[0]
    assert second.replan_after is None and second.summary()["replan_after"] is None
    assert list(loop.captured) == [v.id for v in first.views[:3]] + [v.id for v in second.views]
    seen = matrix[[0] + [space.index(i) for i in loop.captured]].any(0)
    assert seen.all()
    assert len(loop.observation) == len(capture(space[0])) + sum(len(capture(space.get(i))) for i in loop.captured)


def test_closed_loop_profile_and_single_plan_without_a_fraction():
    cfg = get_profile("closed_loop")
    assert cfg.replan_fraction == 0.5 and cfg.setcover.target_coverage == 0.99
    assert cfg.visibility.voxel_size == get_profile("fine").visibility.voxel_size
    assert PlannerConfig().replan_fraction is None
    box = _box()
    space = sphere(10)
    vis = compute_visibility(box, space)
    loop = cycle.closed_loop_cycle(box, box, space, lambda v: vis.centers[:1], visited=[space.ids[0]],
                                     config=_no_registration_config())
    assert len(loop.plans) == 1 and loop.plans[0].replan_after is None
    assert list(loop.captured) == list(loop.plans[0].view_ids)


def test_grid_shifts_cover_every_grid_up_to_the_view_limit():
    box = _box()
    space = sphere(24)
    one = plan_cycle(None, box, space, config=_no_registration_config())
    config = _no_registration_config(visibility={"grid_shifts": 4})
    four = plan_cycle(None, box, space, config=config)
    n_one, n_four = one.cover.n_voxels, four.cover.n_voxels
    expected = compute_visibility(box, space, voxel_size=VOXEL, grid_shifts=4)
    assert n_four == expected.matrix.shape[1] and n_four > 3 * n_one
    assert four.predicted_coverage == 1.0
    # above the view limit only the first grid is used
    capped = plan_cycle(None, box, space, config=_no_registration_config(
        visibility={"grid_shifts": 4, "grid_shifts_max_views": len(space) - 1}))
    assert capped.cover.n_voxels == n_one and len(capped.views) == len(one.views)


def test_an_observation_too_small_to_register_keeps_the_prior_as_it_is():
    rng = np.random.default_rng(4)
    prior = rng.normal(scale=0.02, size=(500, 3))
    observation = prior[:20] + 0.0005
    approx = cycle.approximate(prior, observation, PlannerConfig())
    reg = approx.registration
    assert reg.alignment == "none" and reg.low_confidence and reg.iterations == 0
    np.testing.assert_array_equal(reg.warped, prior)
    assert "the observation has 20 points, fewer than the 30 a registration needs" in reg.message
    assert "registration_low_confidence" in approx.flags
