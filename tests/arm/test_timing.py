"""Joint-space move times against closed forms, a grid search over the peak rate and the sampled
profile's own velocities and accelerations."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tpvp.arm.timing import JointLimits, joint_time, move_time, move_times, sample_move, via_time


def _limits(n: int, seed: int) -> JointLimits:
    rng = np.random.default_rng(seed)
    return JointLimits(-np.pi * np.ones(n), np.pi * np.ones(n), rng.uniform(0.3, 3.0, n), rng.uniform(0.5, 8.0, n))


def _grid_time(d: np.ndarray, limits: JointLimits) -> float:
    """Naive reference: the fastest trapezoid for s in [0, 1] by a search over its peak rate W,
    time 1/W + W/A for W <= min(V, sqrt(A)) (a triangle when W = sqrt(A))."""
    moving = np.abs(d) > 0
    if not moving.any():
        return 0.0
    rate = np.min(limits.velocity[moving] / np.abs(d[moving]))
    accel = np.min(limits.acceleration[moving] / np.abs(d[moving]))
    w = np.linspace(1e-6, min(rate, np.sqrt(accel)), 200001)
    return float(np.min(1.0 / w + w / accel))


def test_limits_reject_bad_fields_naming_field_and_joint():
    good = {"lower": [-1, -1], "upper": [1, 1], "velocity": [1, 1], "acceleration": [2, 2]}
    with pytest.raises(ValueError, match=r"JointLimits.upper has shape \(3,\)"):
        JointLimits(**{**good, "upper": [1, 1, 1]})
    with pytest.raises(ValueError, match=r"JointLimits.lower\[1\] must be < upper"):
        JointLimits(**{**good, "lower": [-1, 1]})
    with pytest.raises(ValueError, match=r"JointLimits.velocity\[0\] \(joint 'shoulder'\) must be > 0"):
        JointLimits(**{**good, "velocity": [0, 1]}, names=("shoulder", "elbow"))
    with pytest.raises(ValueError, match=r"JointLimits.acceleration\[1\] must be > 0"):
        JointLimits(**{**good, "acceleration": [1, -2]})
    with pytest.raises(ValueError, match=r"JointLimits.upper\[0\] must be finite"):
        JointLimits(**{**good, "upper": [np.inf, 1]})
    with pytest.raises(ValueError, match="names must name all 2 joints"):
        JointLimits(**good, names=("a",))
    with pytest.raises(ValueError, match=r"JointLimits.lower must have shape \(n,\)"):
        JointLimits(**{**good, "lower": [[-1, -1]]})


def test_limits_are_read_only_float64_and_contain_within_tolerance():
    limits = JointLimits([-1, 0], [1, 2], [1, 1], [1, 1])
    assert limits.lower.dtype == np.float64 and limits.dof == 2
    with pytest.raises(ValueError):
        limits.lower[0] = 5.0
    q = np.array([[[-1 - 1e-10, 2 + 1e-10], [-1 - 1e-6, 1.0]], [[0.0, np.nan], [0.5, 0.5]]])
    np.testing.assert_array_equal(limits.contains(q), [[True, False], [False, True]])
    assert limits.contains(np.array([0.0, 1.0])).shape == ()
    with pytest.raises(ValueError, match="q must have shape"):
        limits.contains(np.zeros((4, 3)))


def test_joint_time_closed_forms():
    assert joint_time(1.0, 1.0, 1.0) == pytest.approx(2.0)  # reaches v: 1/1 + 1/1
    assert joint_time(-0.25, 1.0, 1.0) == pytest.approx(1.0)  # a triangle: 2 sqrt(0.25)
    assert joint_time(0.0, 1.0, 1.0) == 0.0
    with pytest.raises(ValueError, match="v > 0"):
        joint_time(1.0, 0.0, 1.0)


def test_move_time_matches_the_grid_search_and_is_zero_for_no_motion():
    rng = np.random.default_rng(3)
    for n in (1, 2, 6):
        limits = _limits(n, n)
        assert move_time(np.zeros(n), np.zeros(n), limits) == 0.0
        for _ in range(20):
            qa, qb = rng.uniform(-np.pi, np.pi, (2, n)) * rng.choice([0.01, 1.0])
            still = rng.random(n) < 0.3
            qb[still] = qa[still]
            assert move_time(qa, qb, limits) == pytest.approx(_grid_time(qb - qa, limits), rel=1e-6)


def test_synchronised_time_bounds_every_joint_and_equals_the_limiting_one():
    rng = np.random.default_rng(4)
    limits = _limits(5, 7)
    for _ in range(200):
        d = rng.uniform(-2, 2, 5) * (rng.random(5) < 0.8)
        own = max(joint_time(dj, vj, aj) for dj, vj, aj in zip(d, limits.velocity, limits.acceleration))
        assert move_time(np.zeros(5), d, limits) >= own - 1e-12
    # joint 0 limits both the rate and the acceleration: its own time is the move's
    limits = JointLimits(-5 * np.ones(3), 5 * np.ones(3), [1.0, 4.0, 4.0], [2.0, 9.0, 9.0])
    for d in ([2.0, 1.0, -0.5], [0.3, 0.2, 0.1]):
        assert move_time(np.zeros(3), np.array(d), limits) == pytest.approx(joint_time(d[0], 1.0, 2.0))


def test_move_times_equals_the_scalar_loop():
    rng = np.random.default_rng(5)
    for n in (1, 3, 6):
        limits = _limits(n, 10 + n)
        A = rng.uniform(-np.pi, np.pi, (7, n))
        B = np.concatenate([rng.uniform(-np.pi, np.pi, (4, n)), A[:2], A[:1] + 1e-3])
        B[0, 0] = A[0, 0]  # a joint that does not move
        loop = np.array([[move_time(a, b, limits) for b in B] for a in A])
        np.testing.assert_allclose(move_times(A, B, limits), loop, rtol=1e-12, atol=0)
        assert move_times(A, A, limits).diagonal().tolist() == [0.0] * len(A)
    with pytest.raises(ValueError, match=r"B must have shape \(..., 3\)"):
        move_times(np.zeros((2, 3)), np.zeros((2, 4)), _limits(3, 0))
    with pytest.raises(ValueError, match="A must be finite"):
        move_times(np.full((1, 3), np.nan), np.zeros((2, 3)), _limits(3, 0))


def test_sample_move_stays_on_the_line_within_every_joint_limit():
    limits = _limits(4, 21)
    rng = np.random.default_rng(6)
    for scale in (0.05, 3.0):  # a triangle and a trapezoid
        qa, qb = rng.uniform(-1, 1, (2, 4)) * scale
        dt = 1e-3
        t, q = sample_move(qa, qb, limits, dt)
        assert t[0] == 0.0 and t[-1] == pytest.approx(move_time(qa, qb, limits))
        assert np.all(np.diff(t) > 0) and np.all(np.diff(t) <= dt + 1e-12)
        np.testing.assert_allclose(q[0], qa, atol=1e-12)
        np.testing.assert_allclose(q[-1], qb, atol=1e-12)
        s = (q - qa) @ (qb - qa) / np.dot(qb - qa, qb - qa)
        np.testing.assert_allclose(q, qa + s[:, None] * (qb - qa), atol=1e-12)  # the straight line
        assert np.all(np.diff(s) >= -1e-15)
        vel = np.diff(q, axis=0) / np.diff(t)[:, None]
        assert np.all(np.abs(vel) <= limits.velocity * (1 + 1e-6))
        inner = slice(1, -1)  # the last step may be short; central differences on the even grid
        acc = np.diff(vel[:-1], axis=0)[inner] / dt
        assert np.all(np.abs(acc) <= limits.acceleration * (1 + 1e-3) + 1e-9)
    t, q = sample_move(qa, qa, limits, 0.01)
    assert t.tolist() == [0.0] and q.shape == (1, 4)
    with pytest.raises(ValueError, match="dt must be"):
        sample_move(qa, qb, limits, 0.0)


def test_the_straight_move_is_never_slower_than_stopping_on_the_way():
    """Subadditivity, on which collision_free_route's optimality claim rests."""
    rng = np.random.default_rng(8)
    for trial in range(300):
        limits = _limits(int(rng.integers(1, 5)), trial)
        a, b, c = rng.uniform(-1, 1, (3, limits.dof)) * rng.choice([0.02, 1.0, 3.0], size=(3, 1))
        assert move_time(a, c, limits) <= move_time(a, b, limits) + move_time(b, c, limits) + 1e-12


def test_via_time_is_the_sum_of_its_moves():
    limits = _limits(3, 30)
    w = np.random.default_rng(7).uniform(-2, 2, (6, 3))
    w[3] = w[2]  # a repeated waypoint adds nothing
    total = sum(move_time(a, b, limits) for a, b in itertools.pairwise(w))
    assert via_time(w, limits) == pytest.approx(total, rel=1e-12)
    assert via_time(w[:1], limits) == 0.0
    # stopping on the way is never faster than the straight move
    assert via_time(w[[0, 1, 5]], limits) >= move_time(w[0], w[5], limits)
    with pytest.raises(ValueError, match="waypoints"):
        via_time(np.zeros((0, 3)), limits)
