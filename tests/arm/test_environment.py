"""Collision checks (tpvp.arm.environment): the table, obstacle clouds and their margin, self
collisions against Pinocchio's own SRDF-filtered pairs, and the line of sight against a naive
reference on the link meshes."""

from __future__ import annotations

import numpy as np
import pytest

from tpvp.arm import arm_available

_REASON = arm_available()
if _REASON:
    pytest.skip(_REASON, allow_module_level=True)

import coal
import pinocchio as pin
from scipy.spatial import ConvexHull

from tpvp.arm.environment import CollisionChecker, Environment, Pot
from tpvp.arm.robot import robot_data_dir

#: The arm straight up: every moving body at least 2 cm above z = 0.
Q_UP = np.array([0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0])
#: Shoulder and elbow bent down: the wrist some 30 cm below the base.
Q_DOWN = np.array([0.0, 0.3, 0.5, 0.0, 1.57, 0.0])
#: A configuration with the camera in free space, looking down and away from the arm.
Q_FREE = np.array([0.3, -1.2, 1.3, -1.6, -1.57, 0.2])


def _srdf_path() -> str:
    return str(robot_data_dir() / "example-robot-data/robots/ur_description/srdf/ur5.srdf")


def _names(geometry, pair) -> frozenset[str]:
    objects = geometry.geometryObjects
    return frozenset((objects[pair.first].name, objects[pair.second].name))


def _world_vertices(robot, q, names) -> np.ndarray:
    """World points (N, 3) of the named collision bodies at ``q``: mesh vertices, box corners."""
    data, gdata = robot.model.createData(), pin.GeometryData(robot.geometry)
    pin.framesForwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, robot.geometry, gdata)
    out = []
    for i, obj in enumerate(robot.geometry.geometryObjects):
        if obj.name in names:
            pts = _local_points(obj)
            out.append(pts @ gdata.oMg[i].rotation.T + gdata.oMg[i].translation)
    return np.vstack(out)


def _local_points(obj) -> np.ndarray:
    """A body's points in its own geometry frame: a mesh's vertices or a box's corners."""
    geom = obj.geometry
    if hasattr(geom, "vertices"):
        return np.asarray(geom.vertices(), dtype=np.float64)
    h = np.asarray(geom.halfSide, dtype=np.float64)
    return np.array([[x, y, z] for x in (-h[0], h[0]) for y in (-h[1], h[1]) for z in (-h[2], h[2])])


def _moving_names(robot) -> list[str]:
    return [g.name for g in robot.geometry.geometryObjects if g.parentJoint != 0]


# ------------------------------------------------------------------------------------------------
# the table


def test_wrist_below_the_table_collides_and_the_arm_above_does_not(load_preset):
    robot = load_preset("ur5_table")
    checker = CollisionChecker(robot, Environment(table_z=0.0))
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, Q_DOWN)
    assert data.oMi[5].translation[2] < -0.25  # the precondition: wrist 2 well under the table top
    assert checker.environment_collides(Q_DOWN)
    assert not checker.valid(Q_DOWN[None])[0]
    assert _world_vertices(robot, Q_UP, _moving_names(robot))[:, 2].min() > 0.02
    assert not checker.environment_collides(Q_UP)
    assert checker.valid(Q_UP[None])[0]
    # with no table the same bent-down arm is free
    assert CollisionChecker(robot, Environment()).valid(Q_DOWN[None])[0]


def test_the_base_link_on_the_table_never_counts(load_preset):
    robot = load_preset("ur5_table")
    base = _world_vertices(robot, Q_UP, ["base_link_0"])
    table_z = 0.015  # through the base link (its mesh spans about -0.003 .. 0.021 m) ...
    assert base[:, 2].min() < table_z < base[:, 2].max()
    assert _world_vertices(robot, Q_UP, _moving_names(robot))[:, 2].min() > table_z  # ... under the rest
    checker = CollisionChecker(robot, Environment(table_z=table_z))
    assert not checker.environment_collides(Q_UP)
    pairs = checker.geometry.collisionPairs
    assert all(not {"base_link_0", "table"} <= set(_names(checker.geometry, p)) for p in pairs)


def test_the_base_link_on_the_table_never_counts_with_a_rail(load_preset):
    robot = load_preset("ur5_rail")
    q = np.concatenate([[0.0], Q_UP])
    arm = [n for n in _moving_names(robot) if n != "base_link_0"]
    assert _world_vertices(robot, q, arm)[:, 2].min() > 0.02
    checker = CollisionChecker(robot, Environment(table_z=0.0))
    assert not checker.environment_collides(q)


# ------------------------------------------------------------------------------------------------
# obstacle clouds and the margin


def _camera(robot, q):
    pose = robot.pin_camera_pose(q)
    return pose[:3, 3], pose[:3, 2]


def test_a_cloud_around_the_camera_makes_the_configuration_invalid(load_preset):
    robot = load_preset("ur5_table")
    position, _ = _camera(robot, Q_FREE)
    rng = np.random.default_rng(41)
    around = position + rng.normal(0.0, 0.01, (60, 3))
    far = around + [3.0, 0.0, 0.0]
    assert CollisionChecker(robot, Environment()).valid(Q_FREE[None])[0]
    near = CollisionChecker(robot, Environment(obstacles=(around,)))
    assert not near.valid(Q_FREE[None])[0] and near.environment_collides(Q_FREE)
    assert not near.self_collides(Q_FREE)  # the cloud is an environment collision
    away = CollisionChecker(robot, Environment(obstacles=(far,)))
    assert away.valid(Q_FREE[None])[0] and not away.environment_collides(Q_FREE)
    # an empty cloud is no obstacle
    assert CollisionChecker(robot, Environment(obstacles=(np.zeros((0, 3)),))).valid(Q_FREE[None])[0]


def _distances_to_cloud(robot, checker, q) -> dict[str, float]:
    """coal's distance of every moving body to the (single) obstacle octree at ``q``."""
    geometry = checker.geometry
    data, gdata = robot.model.createData(), pin.GeometryData(geometry)
    pin.framesForwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, geometry, gdata)
    objects = geometry.geometryObjects
    cloud = next(i for i, g in enumerate(objects) if g.name == "obstacle_0")

    def transform(i):
        return coal.Transform3s(gdata.oMg[i].rotation, gdata.oMg[i].translation)

    out = {}
    for i, obj in enumerate(objects):
        if obj.parentJoint != 0:
            result = coal.DistanceResult()
            out[obj.name] = coal.distance(obj.geometry, transform(i), objects[cloud].geometry, transform(cloud),
                                          coal.DistanceRequest(), result)
    return out


def test_margin_collides_above_the_measured_distance_and_not_below(load_preset):
    robot = load_preset("ur5_table")
    position, forward = _camera(robot, Q_FREE)
    cloud = position + 0.05 * forward + np.random.default_rng(42).normal(0.0, 0.005, (50, 3))
    distances = _distances_to_cloud(robot, CollisionChecker(robot, Environment(obstacles=(cloud,))), Q_FREE)
    d = distances["camera_body"]
    assert min(distances, key=distances.get) == "camera_body"
    assert 0.01 < d < 0.06 and sorted(distances.values())[1] > d + 0.02
    for margin, collides in ((d - 2e-3, False), (d - 5e-4, False), (d + 5e-4, True), (d + 2e-3, True)):
        checker = CollisionChecker(robot, Environment(obstacles=(cloud,), margin=margin))
        assert checker.environment_collides(Q_FREE) is collides, f"margin {margin:.4f} at distance {d:.4f}"
        assert bool(checker.valid(Q_FREE[None])[0]) is not collides


def test_a_pot_around_the_camera_collides(load_preset):
    robot = load_preset("ur5_table")
    position, _ = _camera(robot, Q_FREE)
    pot = Pot(center=(position[0], position[1]), bottom=position[2] - 0.05, height=0.1, radius=0.05)
    assert CollisionChecker(robot, Environment(pot=pot)).environment_collides(Q_FREE)
    pot_far = Pot(center=(position[0] + 1.5, position[1]), bottom=0.0, height=0.1, radius=0.05)
    assert not CollisionChecker(robot, Environment(pot=pot_far)).environment_collides(Q_FREE)


@pytest.mark.parametrize("kwargs, message", [
    ({"margin": -0.01}, r"margin must be >= 0, got -0.01"),
    ({"obstacle_resolution": 0.0}, r"obstacle_resolution must be > 0, got 0.0"),
    ({"obstacles": (np.zeros((4, 2)),)}, r"obstacles\[0\] must be a finite \(N, 3\) array, got shape \(4, 2\)"),
    ({"obstacles": (np.full((2, 3), np.nan),)}, r"obstacles\[0\] must be a finite \(N, 3\) array"),
])
def test_environment_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Environment(**kwargs)


def test_pot_bad_input():
    with pytest.raises(ValueError, match=r"pot height and radius must be > 0, got 0.1, 0.0"):
        Pot(center=(0.0, 0.0), bottom=0.0, height=0.1, radius=0.0)


def test_environment_fingerprint_follows_its_content():
    cloud = np.random.default_rng(43).uniform(-0.1, 0.1, (20, 3))
    same = Environment(table_z=0.0, obstacles=(cloud,)), Environment(table_z=0.0, obstacles=(cloud.copy(),))
    assert same[0].fingerprint == same[1].fingerprint
    assert Environment(table_z=0.0, obstacles=(cloud,), margin=0.03).fingerprint != same[0].fingerprint
    assert Environment(table_z=0.0, obstacles=(cloud + 1e-6,)).fingerprint != same[0].fingerprint


# ------------------------------------------------------------------------------------------------
# self collision against Pinocchio's own pairs less the SRDF's


@pytest.fixture(scope="module")
def self_reference(load_preset):
    """(robot, checker, reference geometry with all pairs less the SRDF's, the checker's self
    pairs by body names)."""
    robot = load_preset("ur5_table")
    checker = CollisionChecker(robot, Environment())
    reference = robot.geometry.copy()
    reference.addAllCollisionPairs()
    pin.removeCollisionPairs(robot.model, reference, _srdf_path())
    mine = {_names(checker.geometry, p) for p in list(checker.geometry.collisionPairs)[:checker.n_self]}
    return robot, checker, reference, mine


def _reference_hits(robot, reference, q) -> set[frozenset[str]]:
    data, gdata = robot.model.createData(), pin.GeometryData(reference)
    pin.computeCollisions(robot.model, data, reference, gdata, q, False)
    return {_names(reference, p) for k, p in enumerate(reference.collisionPairs)
            if gdata.collisionResults[k].isCollision()}


def _adjacent(robot, geometry, pair) -> bool:
    ja, jb = (geometry.geometryObjects[i].parentJoint for i in (pair.first, pair.second))
    return robot.model.parents[ja] == jb or robot.model.parents[jb] == ja


def test_self_pairs_are_reference_pairs(self_reference):
    robot, checker, reference, mine = self_reference
    ref = {_names(reference, p) for p in reference.collisionPairs}
    assert len(mine) == checker.n_self > 0
    assert mine <= ref  # no SRDF-disabled pair, no pair on one joint
    srdf = robot.disabled_pairs
    assert frozenset(("forearm_link", "upper_arm_link")) in srdf
    assert frozenset(("forearm_link_0", "upper_arm_link_0")) not in mine


def test_self_pairs_are_all_reference_pairs_but_the_adjacent(self_reference):
    robot, _, reference, mine = self_reference
    expected = {_names(reference, p) for p in reference.collisionPairs if not _adjacent(robot, reference, p)}
    assert sorted(map(sorted, expected - mine)) == []


def test_self_collides_agrees_with_pinocchio_on_sampled_configurations(self_reference):
    robot, checker, reference, mine = self_reference
    q = np.random.default_rng(44).uniform(-np.pi, np.pi, (200, 6))
    collide = 0
    first = None
    for row in q:
        hits = _reference_hits(robot, reference, row)
        ours = checker.self_collides(row)
        assert ours == bool(hits & mine), f"at {row.tolist()}: reference hits {sorted(map(sorted, hits & mine))}"
        if ours:
            assert hits  # whenever the checker says collide, Pinocchio's reference does too
            collide += 1
            first = row if first is None else first
    # both outcomes occur on this sample, so the comparison can fail either way
    assert 20 <= collide <= 180, collide
    assert not checker.valid(first[None])[0]


def test_the_arm_in_its_own_base_link_is_a_self_collision(self_reference):
    robot, checker, reference, _ = self_reference
    rng = np.random.default_rng(45)
    for row in rng.uniform(-np.pi, np.pi, (3000, 6)):
        hits = _reference_hits(robot, reference, row)
        base = {h for h in hits if "base_link_0" in h and not ({"camera_body", "wrist_2_link_0"} <= h)}
        if base and base == {h for h in hits if not {"camera_body", "wrist_2_link_0"} <= h}:
            break  # every collision there is with the base link
    else:
        pytest.fail("no configuration with only a base-link collision in 3000 samples")
    assert checker.self_collides(row), f"at {row.tolist()} Pinocchio finds {sorted(map(sorted, base))}"


# ------------------------------------------------------------------------------------------------
# line of sight


@pytest.fixture(scope="module")
def sight(load_preset):
    """(robot, checker, bodies): the bodies the line of sight is checked against (moving, not on
    the camera's joint), each with its convex hull and its naive bounding capsule in its own
    geometry frame."""
    robot = load_preset("ur5_table")
    checker = CollisionChecker(robot, Environment())
    camera_joint = robot.model.frames[robot.camera_frame].parentJoint
    bodies = []
    for i, obj in enumerate(robot.geometry.geometryObjects):
        if obj.parentJoint in (0, camera_joint):
            continue
        pts = _local_points(obj)
        bodies.append((i, obj.name, ConvexHull(pts).equations, _naive_capsule(pts)))
    assert [b[1] for b in bodies] == ["shoulder_link_0", "upper_arm_link_0", "forearm_link_0", "wrist_1_link_0",
                                      "wrist_2_link_0"]
    return robot, checker, bodies


def _naive_capsule(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The points' principal axis (eigenvector of their covariance), spanning them, and the
    largest distance of a point to that segment (point-to-segment, one point at a time)."""
    centre = pts.mean(axis=0)
    _, vectors = np.linalg.eigh(np.cov((pts - centre).T))
    u = vectors[:, -1]
    t = (pts - centre) @ u
    a, b = centre + t.min() * u, centre + t.max() * u
    return a, b, max(_point_segment(p, a, b) for p in pts)


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def _naive_sight(robot, bodies, q, target, radius, step=0.002):
    """(hull_hit, gap, cone_gap) of the centre ray from 2 cm in front of the camera to
    ``target``, sampled every ``step`` metres and taken to each body's frame by Pinocchio: whether
    a sample is inside a body's convex hull, and per body the least distance of a sample to the
    capsule less its radius, without (``gap``) and with (``cone_gap``) the cone's widening
    ``s * radius`` at the fraction ``s`` of the way (where the rim rays are that far from it)."""
    data, gdata = robot.model.createData(), pin.GeometryData(robot.geometry)
    pin.framesForwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, robot.geometry, gdata)
    camera = data.oMf[robot.camera_frame].translation
    direction = (target - camera) / np.linalg.norm(target - camera)
    start = camera + 0.02 * direction
    n = int(np.ceil(np.linalg.norm(target - start) / step)) + 1
    ray = start + np.linspace(0.0, 1.0, n)[:, None] * (target - start)
    s = np.linspace(0.0, 1.0, n)
    hull_hit, gaps, cone_gaps = False, [], []
    for i, _, planes, (a, b, r) in bodies:
        local = (ray - gdata.oMg[i].translation) @ gdata.oMg[i].rotation
        ab = b - a
        t = np.clip((local - a) @ ab / (ab @ ab), 0.0, 1.0)
        distance = np.linalg.norm(local - (a + t[:, None] * ab), axis=1)
        gaps.append(distance.min() - r)
        cone_gaps.append((distance - s * radius).min() - r)
        near = local[distance <= r]  # the hull is inside the capsule: only these can be in it
        hull_hit |= bool(((near @ planes[:, :3].T + planes[:, 3]) < 0).all(axis=1).any())
    return hull_hit, np.array(gaps), np.array(cone_gaps)


def test_capsules_bound_the_link_meshes_along_their_principal_axis(sight):
    robot, checker, bodies = sight
    capsules = checker._capsules  # (joint, end, end, radius) in the joint frame, per body
    assert len(capsules) == len(bodies)
    for (joint, a, b, r), (i, name, _, (na, nb, nr)) in zip(capsules, bodies):
        obj = robot.geometry.geometryObjects[i]
        assert joint == obj.parentJoint
        place = obj.placement.homogeneous  # the naive capsule is in the body's own frame
        na, nb = place[:3, :3] @ na + place[:3, 3], place[:3, :3] @ nb + place[:3, 3]
        if np.linalg.norm(a - na) > np.linalg.norm(a - nb):  # the axis' sign is arbitrary
            na, nb = nb, na
        np.testing.assert_allclose(np.concatenate([a, b]), np.concatenate([na, nb]), rtol=0, atol=1e-9,
                                   err_msg=name)
        assert r == pytest.approx(nr, abs=1e-9), name
        pts = _local_points(obj) @ place[:3, :3].T + place[:3, 3]
        assert max(_point_segment(p, a, b) for p in pts) <= r + 1e-12, name


def test_forearm_between_camera_and_target_blocks_the_sight(sight):
    robot, checker, bodies = sight
    q = np.array([0.0, -1.0, 1.9, 0.9, 1.57, 0.0])  # the wrist folded back over the forearm
    forearm = _world_vertices(robot, q, ["forearm_link_0"]).mean(axis=0)
    camera = robot.pin_camera_pose(q)[:3, 3]
    assert np.linalg.norm(forearm - camera) > 0.1
    target = camera + 2.0 * (forearm - camera)  # behind the forearm as seen from the camera
    hull_hit, _, _ = _naive_sight(robot, bodies, q, target, 0.01)
    assert hull_hit  # the ray goes through the forearm mesh's hull
    assert checker.sight_blocked(q[None], target, 0.01)[0]


def test_target_straight_ahead_with_nothing_between_is_seen(sight):
    robot, checker, bodies = sight
    pose = robot.pin_camera_pose(Q_FREE)
    target = pose[:3, 3] + 0.4 * pose[:3, 2]
    radius = 0.03
    hull_hit, _, cone_gaps = _naive_sight(robot, bodies, Q_FREE, target, radius)
    assert not hull_hit and cone_gaps.min() > 0.01  # every ray of the cone clear of every capsule
    assert not checker.sight_blocked(Q_FREE[None], target, radius)[0]


def test_sight_blocked_agrees_with_a_naive_reference_where_they_must(sight):
    robot, checker, bodies = sight
    rng = np.random.default_rng(46)
    q = rng.uniform(-np.pi, np.pi, (150, 6))
    targets = rng.uniform([-1.0, -0.6, -0.2], [0.3, 0.6, 0.9], (150, 3))
    radius, step = 0.02, 0.001
    slack = step  # more than the half step a sampled distance can miss by
    counts = {"hull": 0, "inside": 0, "clear": 0}
    for row, target in zip(q, targets):
        blocked = bool(checker.sight_blocked(row[None], target, radius)[0])
        hull_hit, gaps, cone_gaps = _naive_sight(robot, bodies, row, target, radius, step)
        # the centre ray enters a body's convex hull, which its capsule contains: blocked
        if hull_hit:
            counts["hull"] += 1
            assert blocked, f"q {row.tolist()}, target {target.tolist()}: the ray crosses a link mesh"
        # the centre ray is well inside a capsule (it is one of the 7 rays): blocked
        if gaps.min() < -slack:
            counts["inside"] += 1
            assert blocked, f"q {row.tolist()}, target {target.tolist()}: the ray is inside a capsule"
        # every ray of the cone is within s * radius of the centre ray: all clear of every capsule
        if cone_gaps.min() > slack:
            counts["clear"] += 1
            assert not blocked, f"q {row.tolist()}, target {target.tolist()}: no ray comes near a capsule"
    assert min(counts.values()) >= 15, counts  # each case occurs, so each comparison can fail


def test_sight_blocked_is_vectorised_over_configurations(sight):
    _, checker, _ = sight
    q = np.random.default_rng(47).uniform(-np.pi, np.pi, (40, 6))
    target = np.array([0.0, 0.0, 0.2])
    together = checker.sight_blocked(q, target, 0.05)
    one_by_one = np.array([checker.sight_blocked(row[None], target, 0.05)[0] for row in q])
    np.testing.assert_array_equal(together, one_by_one)
    assert 0 < together.sum() < len(q)
