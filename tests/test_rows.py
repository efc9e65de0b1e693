"""Crop rows (tpvp.rows): a synthetic row of three plants whose answer is known."""

import numpy as np
import pytest

from tpvp.cycle import config_with_overrides
from tpvp.neighbours import Neighbours
from tpvp.rows import RowConfig, RowPlant, nearest_plant, plan_row, row_axis, row_view_space, split_observation
from tpvp.sim.scanner import GroundTruth, Scanner
from tpvp.viewspace import HeightBand, View, ViewSpace, look_at
from tpvp.visibility import compute_visibility

POSITIONS = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.4, 0.0, 0.0]])
INITIAL = list(range(0, 200, 20))  # ten initial views spread over the row's candidates


def _paper(**overrides):
    """The paper's planner settings (surface voxels of 0.004 m) with no registration."""
    return config_with_overrides({"profile": "paper", "registration_mode": "none", **overrides})


def _plant(center, seed):
    """A closed shell (two 2 mm voxels thick) of an upright ellipsoid, 0.06 x 0.06 x 0.09 m."""
    axes = np.array([0.06, 0.06, 0.09])
    g = np.arange(-0.1, 0.1, 0.002)
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    r = np.linalg.norm(grid / axes, axis=1)
    shell = grid[(r <= 1.0) & (r >= 1.0 - 0.004 / 0.06)]
    jitter = np.random.default_rng(seed).uniform(-2e-4, 2e-4, size=shell.shape)
    return center + shell + jitter


@pytest.fixture(scope="module")
def row():
    truth = [_plant(p + [0.0, 0.0, 0.1], i) for i, p in enumerate(POSITIONS)]
    space = row_view_space(POSITIONS, width=0.8, height=(0.0, 0.35), margin=0.1, n=200, clearance=0.15,
                           points=np.vstack(truth), seed=3)
    scanner = Scanner(GroundTruth.from_points(np.vstack(truth), voxel_size=0.004))  # the planner's grid
    observation, _ = scanner.capture_many([space[i] for i in INITIAL])
    plants = [RowPlant(f"p{i}", t, p) for i, (t, p) in enumerate(zip(truth, POSITIONS))]
    config = RowConfig(planner=_paper(), target_coverage=None)  # full cover
    plan = plan_row(plants, observation, space, visited=[space[i].id for i in INITIAL], config=config)
    return truth, space, scanner, observation, plants, plan


def test_row_axis_runs_from_first_to_last_plant():
    center, axis = row_axis(np.array([[1.0, 1.0, 0.0], [1.0, 0.0, 0.0], [1.0, -1.0, 0.0]]))
    np.testing.assert_allclose(center, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(axis, [0.0, -1.0, 0.0], atol=1e-12)


def test_split_goes_to_the_nearest_prior_and_ignores_points_near_none():
    a, b = np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]])
    observation = np.array([[0.1, 0, 0], [0.45, 0, 0], [0.55, 0, 0], [0.9, 0, 0], [0.5, 0.5, 0], [3.0, 0, 0]])
    (share_a, share_b), ignored = split_observation(observation, [a, b], 0.5)
    np.testing.assert_array_equal(share_a, observation[[0, 1]])
    np.testing.assert_array_equal(share_b, observation[[2, 3]])
    assert ignored == 2  # (0.5, 0.5, 0) is 0.707 m from both, (3, 0, 0) 2 m from b


def test_nearest_plant_is_the_cloud_of_the_nearest_point():
    rng = np.random.default_rng(2)
    clouds = [rng.normal(loc=[0.1 * k, 0.0, 0.0], scale=0.04, size=(300 + 50 * k, 3)) for k in range(4)]
    points = rng.uniform(-0.1, 0.4, (2000, 3))
    index, distance = nearest_plant(clouds, points)
    each = np.column_stack([Neighbours(c).query(points)[0] for c in clouds])
    np.testing.assert_array_equal(index, np.argmin(each, axis=1))
    np.testing.assert_array_equal(distance, each.min(axis=1))


def test_row_view_space_looks_across_the_row():
    space = row_view_space(POSITIONS, width=0.6, height=(0.05, 0.3), margin=0.05, n=120, side="left",
                           bands=[HeightBand("low", 0.05, 0.15), HeightBand("high", 0.15, 0.3)], seed=1)
    assert len(space) == 120 and space.name == "row"
    p = space.positions
    assert p[:, 0].min() >= -0.05 - 1e-9 and p[:, 0].max() <= 0.45 + 1e-9
    assert (p[:, 1] >= 0).all() and (p[:, 1] <= 0.3 + 1e-9).all()
    assert {v.band for v in space} == {"low", "high"}
    forward = np.array([v.forward for v in space])
    np.testing.assert_allclose(forward[:, 0], 0.0, atol=1e-9)  # perpendicular to the row (x)
    assert (forward[:, 1] < 0).all()  # from the left side towards the row


def test_every_plant_reaches_its_target(row):
    truth, space, scanner, _, plants, plan = row
    assert plan.solver_status == "optimal"
    assert plan.plant_coverage == {"p0": 1.0, "p1": 1.0, "p2": 1.0}
    assert plan.ignored_points == 0
    # Ground truth: what the visited and planned views really see of each plant, against what
    # the whole view space could see of it (the neighbours occlude in both).
    truth_vis = scanner.visibility(space)
    rows = INITIAL + [space.index(v.id) for v in plan.views]
    seen = np.zeros(truth_vis.shape[1], dtype=bool)
    seen[truth_vis[rows].indices] = True
    seeable = np.asarray(truth_vis.sum(axis=0)).ravel() > 0
    owner = np.argmin(np.column_stack([Neighbours(t).query(scanner.ground_truth.centers)[0] for t in truth]), axis=1)
    for i in range(3):
        assert (seen & (owner == i)).sum() / (seeable & (owner == i)).sum() >= 0.99


def test_joint_visibility_lets_neighbours_occlude(row):
    truth, space, _, _, plants, plan = row
    # A view on the row axis beyond plant p0, looking along the row: p1 and p2 are behind p0.
    end = View("end", [-0.3, 0.0, 0.1], look_at([-0.3, 0.0, 0.1], [0.4, 0.0, 0.1]))
    union = np.vstack([plan.approximations[p.id] for p in plants])
    joint = compute_visibility(union, [end], voxel_size=0.004)
    alone = compute_visibility(plan.approximations["p2"], [end], voxel_size=0.004)
    seen = joint.centers[joint.matrix[0].indices]
    assert alone.matrix[0].nnz > 0 and seen[:, 0].max() < 0.1  # only p0's near side


def test_fewer_views_than_planning_each_plant_alone(row):
    truth, space, _, observation, plants, plan = row
    single = RowConfig(planner=_paper(), target_coverage=None)
    alone = 0
    for plant in plants:
        one = plan_row([plant], observation, space, visited=[space[i].id for i in INITIAL], config=single)
        alone += len(one.views)
    assert len(plan.views) < alone


def test_the_row_path_is_a_route_by_view_id_from_the_current_view(row):
    truth, space, _, observation, plants, plan = row
    assert plan.path.order == (space[INITIAL[-1]].id, *plan.view_ids) and plan.path.metric == "euclidean"
    assert [(leg.source, leg.target) for leg in plan.path.legs] == list(zip(plan.path.order, plan.path.order[1:]))
    assert plan.path_cost == pytest.approx(sum(leg.cost for leg in plan.path.legs), rel=1e-12)


def test_monotone_path_runs_along_the_row(row):
    truth, space, _, observation, plants, plan = row
    config = RowConfig(planner=_paper(), target_coverage=None, monotone=True)
    mono = plan_row(plants, observation, space, visited=[space[i].id for i in INITIAL], config=config)
    along = [v.position[0] for v in mono.views]
    assert along == sorted(along) or along == sorted(along, reverse=True)
    points = np.array([space[INITIAL[-1]].position] + [v.position for v in mono.views])
    assert mono.path_cost == pytest.approx(np.linalg.norm(np.diff(points, axis=0), axis=1).sum(), rel=1e-12)
    assert mono.path_cost >= plan.path_cost - 1e-9  # the free path is the shortest


def test_overlapping_priors_are_refused(row):
    truth, space, _, observation, plants, _ = row
    twin = RowPlant("twin", plants[0].prior + [0.001, 0.0, 0.0], plants[0].position)
    with pytest.raises(ValueError, match="priors of plants 'p0' and 'twin' overlap"):
        plan_row([plants[0], twin], observation, space)


@pytest.mark.parametrize("apart, refused", [(0.003, True), (0.005, False)])
def test_priors_are_refused_exactly_when_their_closest_points_are_within_the_gap(apart, refused):
    from tpvp.rows import _check_overlap

    rng = np.random.default_rng(5)
    a = rng.uniform(0.0, 0.1, size=(2000, 3))
    far = rng.uniform(0.0, 0.1, size=(500, 3)) + [0.3, 0.0, 0.0]
    closest = a[np.argmax(a[:, 0])]
    b = np.vstack([far, closest + [apart, 0.0, 0.0]])  # one point `apart` beyond a's rightmost
    plants = [RowPlant("a", a, [0.05, 0, 0]), RowPlant("far", far + [0.3, 0, 0], [0.65, 0, 0]),
              RowPlant("b", b, [0.35, 0, 0])]
    naive = min(np.linalg.norm(a - q, axis=1).min() for q in b)
    assert bool(naive < 0.004) == refused
    if refused:
        with pytest.raises(ValueError, match=r"priors of plants 'a' and 'b' overlap \(0.0030 m apart"):
            _check_overlap(plants, [0.004] * 3)
    else:
        _check_overlap(plants, [0.004] * 3)


def test_observation_touching_no_plant_is_refused(row):
    _, space, _, _, plants, _ = row
    with pytest.raises(ValueError, match="observation touches no plant"):
        plan_row(plants, np.full((50, 3), 5.0), space)


def test_observation_missing_a_plant_names_it(row):
    _, space, _, observation, plants, _ = row
    near_p0 = observation[observation[:, 0] < 0.1]
    with pytest.raises(ValueError, match=r"touches no point of plant\(s\) 'p1', 'p2'"):
        plan_row(plants, near_p0, space)


def test_row_wider_than_the_view_space_is_refused(row):
    _, space, _, observation, plants, _ = row
    far = RowPlant("far", plants[2].prior + [0.6, 0.0, 0.0], plants[2].position + [0.6, 0.0, 0.0])
    short = ViewSpace(tuple(v for v in space if v.position[0] < 0.45), space.center, space.radius, "row")
    with pytest.raises(ValueError, match="the row is wider than the view space: plant 'far'"):
        plan_row(plants + [far], observation, short)


def test_duplicate_plant_ids_are_refused(row):
    _, space, _, observation, plants, _ = row
    with pytest.raises(ValueError, match="duplicate plant id"):
        plan_row([plants[0], RowPlant("p0", plants[1].prior, plants[1].position)], observation, space)


def test_the_set_cover_gets_what_the_row_budget_leaves_within_its_bounds():
    from tpvp.rows import _setcover_limit

    config = RowConfig(time_budget_s=10.0, min_setcover_s=1.0)  # set cover's own limit: 10 s
    assert _setcover_limit(config, 3.0) == pytest.approx(0.95 * 10.0 - 3.0)
    assert _setcover_limit(config, 9.0) == 1.0  # never below min_setcover_s
    assert _setcover_limit(RowConfig(time_budget_s=100.0), 1.0) == 10.0  # never above the set cover's limit
    assert _setcover_limit(RowConfig(time_budget_s=None), 9.0) == 10.0


def test_row_next_best_view_goes_to_the_plant_least_observed(row):
    from tpvp.rows import row_next_best_view

    truth, space, _, _, plants, _ = row
    observation = np.vstack(truth[:2])  # plants p0 and p1 fully observed, p2 not at all
    choice = row_next_best_view(plants, observation, space, visited=[])
    best = space.get(choice.view_id)
    assert best.position[0] > 0.3  # in front of p2 (x = 0.4), not of p0 (0.0) or p1 (0.2)
    assert 0.0 < choice.gain < 1.0  # a fraction of p2's prior voxels; p0's and p1's weigh nothing
    assert choice.gain == max(choice.gains.values())


def test_row_next_best_view_weighs_every_plant_alike(row):
    from tpvp.rows import row_next_best_view

    truth, space, _, _, plants, _ = row
    far = np.array([[5.0, 5.0, 5.0]])  # an observation touching no plant
    choice = row_next_best_view(plants, far, space, visited=[space[0].id])
    assert space[0].id not in choice.gains
    # Each plant adds at most 1 (all of its voxels); a view sees one side of about one plant.
    assert 0.2 < choice.gain < 1.5


def test_row_next_best_view_refuses_unknown_visited_ids_and_a_fully_visited_space(row):
    from tpvp.errors import PlanningError
    from tpvp.rows import row_next_best_view

    truth, space, _, _, plants, _ = row
    with pytest.raises(ValueError, match="visited: view id 'nope' is not in view space 'row'"):
        row_next_best_view(plants, truth[0], space, visited=["nope"])
    with pytest.raises(PlanningError, match="every view of the view space is visited or forbidden"):
        row_next_best_view(plants, truth[0], space, visited=space.ids)
    with pytest.raises(PlanningError, match="every view of the view space is visited or forbidden"):
        row_next_best_view(plants, truth[0], space, visited=space.ids[:5], forbidden=space.ids[5:])
    with pytest.raises(ValueError, match="forbidden: view id 'nope' is not in view space 'row'"):
        row_next_best_view(plants, truth[0], space, visited=[], forbidden=["nope"])


def test_row_next_best_view_never_chooses_a_forbidden_view(row):
    from tpvp.rows import row_next_best_view

    truth, space, _, _, plants, _ = row
    observation = np.vstack(truth[:2])
    first = row_next_best_view(plants, observation, space, visited=[])
    second = row_next_best_view(plants, observation, space, visited=[], forbidden=[first.view_id])
    assert first.view_id not in second.gains
    # the forbidden view's gain gone, the others unchanged: the best of the rest
    rest = {k: v for k, v in first.gains.items() if k != first.view_id}
    assert second.gains == pytest.approx(rest)
    assert second.view_id == max(rest, key=rest.get)


def test_the_row_target_overrides_the_planners_for_every_plant(row):
    truth, space, scanner, observation, plants, plan = row
    visited = [space[i].id for i in INITIAL]
    config = RowConfig(planner=_paper(), target_coverage=0.9)
    lower = plan_row(plants, observation, space, visited=visited, config=config)
    assert min(lower.plant_coverage.values()) >= 0.9
    assert min(lower.plant_coverage.values()) < 1.0  # 0.9 is short of the full cover's 1.0
    assert len(lower.views) < len(plan.views)
    with pytest.raises(ValueError, match="target_coverage"):
        RowConfig(target_coverage=0.0)


def test_each_plant_gets_the_rows_own_target_unless_it_defers_to_the_planners(row):
    from tpvp.rows import ROW_TARGET_COVERAGE

    truth, space, scanner, observation, plants, plan = row
    visited = [space[i].id for i in INITIAL]
    planner = _paper(setcover={"target_coverage": 0.8})
    default = plan_row(plants, observation, space, visited=visited, config=RowConfig(planner=planner))
    deferred = plan_row(plants, observation, space, visited=visited,
                        config=RowConfig(planner=planner, target_coverage=None))
    assert RowConfig().target_coverage == ROW_TARGET_COVERAGE == 0.998
    assert min(default.plant_coverage.values()) >= ROW_TARGET_COVERAGE
    assert min(deferred.plant_coverage.values()) >= 0.8 and min(deferred.plant_coverage.values()) < ROW_TARGET_COVERAGE
    assert len(deferred.views) < len(default.views)


def test_row_settings_say_whose_target_a_request_asked_for():
    from tpvp.row_inputs import row_settings

    assert row_settings({"split_distance": 0.02, "overlap_distance": None, "monotone": True}, None) == {
        "split_distance": 0.02}  # only the row's named fields, and only those given
    assert row_settings({"target_coverage": 0.97}, {"setcover": {"target_coverage": 0.9}}) == {
        "target_coverage": 0.97}  # the request's own target wins
    assert row_settings({}, {"setcover": {"target_coverage": 0.9}}) == {"target_coverage": None}  # the planner's
    assert row_settings({}, {"setcover": {"time_limit_s": 2.0}, "profile": "paper"}) == {}  # the row's default


def test_a_row_plan_says_how_many_views_to_capture_before_planning_again(row):
    truth, space, _, observation, plants, plan = row
    assert plan.replan_after is None and plan.summary({p.id: p.position for p in plants})["replan_after"] is None
    config = RowConfig(planner=_paper(replan_fraction=0.5), target_coverage=None)
    looped = plan_row(plants, observation, space, visited=[space[i].id for i in INITIAL], config=config)
    assert looped.solver_status == plan.solver_status == "optimal"
    assert len(looped.views) == len(plan.views)  # the same cover problem, solved to optimality
    assert len(looped.views) > 2 and looped.replan_after == -(-len(looped.views) // 2)
    assert looped.summary({p.id: p.position for p in plants})["replan_after"] == looped.replan_after


def test_overlap_check_builds_each_prior_tree_once(monkeypatch):
    import tpvp.rows as rows

    built = []

    class Counting(Neighbours):
        def __init__(self, points, *a, **kw):
            built.append(len(points))
            super().__init__(points, *a, **kw)

    rng = np.random.default_rng(8)
    flat = np.column_stack([rng.uniform(0, 0.1, (400, 2)), rng.uniform(0, 0.01, 400)])
    a = np.vstack([flat, [[0.0, 0.0, 0.1]]])  # a's box reaches z = 0.1, its points do not
    b = np.column_stack([rng.uniform(0, 0.1, (300, 2)), rng.uniform(0.05, 0.06, 300)])
    c = np.column_stack([rng.uniform(0, 0.1, (300, 2)), rng.uniform(0.08, 0.085, 300)])
    plants = [RowPlant("a", a, [0.05, 0.05, 0]), RowPlant("b", b, [0.05, 0.05, 0.05]),
              RowPlant("c", c, [0.05, 0.05, 0.08])]
    monkeypatch.setattr(rows, "Neighbours", Counting)
    rows._check_overlap(plants, [0.004] * 3)  # b and c lie in a's box, apart from its points
    assert built == [len(a)]  # a's tree serves both; b's box does not reach c
