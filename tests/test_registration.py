"""Embedded-deformation registration: oracles, synthetic ground truth, bad input."""

import numpy as np
import pydantic
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from tpvp.errors import RegistrationError
from tpvp.registration import (LossConfig, OptimiserConfig, RegistrationConfig, apply_warp, build_graph,
                               get_profile, register, rigid_icp, so3_exp, voxel_nodes)
from tpvp.registration.graph import anchor_weights, warp_points
from tpvp.registration.lbfgs import lbfgs, strong_wolfe
from tpvp.registration.loss import EDLoss
from tpvp.registration.so3 import so3_exp_and_left_jacobian, so3_left_jacobian
from tpvp.registration.solver import coarse_start


def strip(n_u=60, n_v=12, length=0.10, width=0.02):
    """A flat leaf strip in the x-y plane, centred at the origin (metres)."""
    u, v = np.meshgrid(np.linspace(-length / 2, length / 2, n_u), np.linspace(-width / 2, width / 2, n_v))
    return np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])


def bend(points, curvature=8.0):
    """Bend the strip about the y axis onto a circle of radius 1/curvature (arc length kept)."""
    r = 1.0 / curvature
    phi = points[:, 0] / r
    return np.column_stack([r * np.sin(phi), points[:, 1], r * (1 - np.cos(phi))])


def chamfer(a, b):
    return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def with_(config, **stages):
    """``config`` with fields of its stages replaced: ``with_(c, loss={"w_arap": 0.0})``."""
    return config.model_copy(update={name: getattr(config, name).model_copy(update=fields)
                                      for name, fields in stages.items()})


# --------------------------------------------------------------------------- rotations


def test_so3_exp_matches_scipy_rotvec():
    rng = np.random.default_rng(3)
    omega = np.vstack([rng.normal(size=(50, 3)), 1e-5 * rng.normal(size=(5, 3)), np.zeros((1, 3)),
                       [[np.pi - 1e-3, 0, 0]]])
    ours = so3_exp(torch.as_tensor(omega, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(ours, Rotation.from_rotvec(omega).as_matrix(), atol=1e-12)


def test_so3_exp_gradients_match_finite_differences():
    rng = np.random.default_rng(4)
    for scale in (1.0, 1e-4):  # regular and Taylor branch
        omega = torch.tensor(scale * rng.normal(size=(4, 3)), dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(so3_exp, (omega,), eps=1e-7, atol=1e-6)
    zero = torch.zeros((1, 3), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(so3_exp, (zero,), eps=1e-7, atol=1e-6)


def test_so3_exp_jacobian_matches_scipy_finite_differences():
    omega = np.array([0.3, -0.7, 0.2])
    jac = torch.autograd.functional.jacobian(so3_exp, torch.tensor(omega, dtype=torch.float64)).numpy()
    h = 1e-6
    for c in range(3):
        step = np.eye(3)[c] * h
        numeric = (Rotation.from_rotvec(omega + step).as_matrix() - Rotation.from_rotvec(omega - step).as_matrix()) / (2 * h)
        np.testing.assert_allclose(jac[..., c], numeric, atol=1e-8)


def test_left_jacobian_matches_finite_differences():
    rng = np.random.default_rng(11)
    h = 1e-6
    for omega in (rng.normal(size=3), 1e-5 * rng.normal(size=3), np.zeros(3)):
        jac = so3_left_jacobian(torch.tensor(omega, dtype=torch.float64)).numpy()
        base = Rotation.from_rotvec(omega)
        for c in range(3):
            # exp(omega + h e_c) = exp([J_l e_c h]_x) exp(omega) to first order
            step = (Rotation.from_rotvec(omega + h * np.eye(3)[c]) * base.inv()).as_rotvec() / h
            np.testing.assert_allclose(jac[:, c], step, atol=1e-6)


def test_joint_exp_and_left_jacobian_equal_the_separate_functions():
    rng = np.random.default_rng(12)
    omega = torch.tensor(np.vstack([rng.normal(size=(20, 3)), 1e-5 * rng.normal(size=(3, 3)), np.zeros((1, 3))]))
    rotation, left = so3_exp_and_left_jacobian(omega)
    torch.testing.assert_close(rotation, so3_exp(omega), atol=1e-12, rtol=0)
    torch.testing.assert_close(left, so3_left_jacobian(omega), atol=1e-12, rtol=0)


# --------------------------------------------------------------------------- warp


def naive_warp(points, nodes, rotations, translations, k, sigma):
    """Eq. (1) point by point."""
    out = np.zeros_like(points)
    for i, p in enumerate(points):
        d = np.linalg.norm(nodes - p, axis=1)
        near = np.argsort(d)[:k]
        w = np.exp(-(d[near] ** 2) / sigma**2)
        w /= w.sum()
        out[i] = sum(wj * (rotations[j] @ (p - nodes[j]) + nodes[j] + translations[j]) for wj, j in zip(w, near))
    return out


def test_apply_warp_matches_naive_eq1():
    rng = np.random.default_rng(5)
    points = rng.uniform(-0.02, 0.02, size=(200, 3))
    nodes = voxel_nodes(points, 0.008)
    rotations = Rotation.from_rotvec(0.3 * rng.normal(size=(len(nodes), 3))).as_matrix()
    translations = 0.005 * rng.normal(size=(len(nodes), 3))
    fast = apply_warp(points, nodes, rotations, translations, anchors=4, sigma=0.006)
    np.testing.assert_allclose(fast, naive_warp(points, nodes, rotations, translations, 4, 0.006), atol=1e-12)
    # the torch warp used in the optimisation agrees too
    index, weight = anchor_weights(points, nodes, 4, 0.006)
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)  # noqa: E731
    torch_warp = warp_points(t(points), t(nodes), torch.as_tensor(index), t(weight), t(rotations), t(translations))
    np.testing.assert_allclose(torch_warp.numpy(), fast, atol=1e-12)


def test_voxel_nodes_are_voxel_centroids():
    points = np.array([[0.001, 0.001, 0.001], [0.003, 0.001, 0.001], [0.009, 0.0, 0.0]])
    nodes = voxel_nodes(points, 0.004)
    np.testing.assert_allclose(sorted(map(tuple, nodes)), [(0.002, 0.001, 0.001), (0.009, 0.0, 0.0)])


# --------------------------------------------------------------------------- loss and its gradient


def loss_problem(config, seed=0):
    """The strip bent onto an arc as observation, a random node state, correspondences fixed."""
    rng = np.random.default_rng(seed)
    prior = strip(40, 8)
    graph = build_graph(prior, prior, config)
    problem = EDLoss(prior, bend(prior, 6.0), graph, config, torch.device("cpu"), np.random.default_rng(seed))
    omega = torch.tensor(0.2 * rng.normal(size=(len(graph.nodes), 3)), dtype=torch.float32)
    tau = torch.tensor(0.5 * rng.normal(size=(len(graph.nodes), 3)), dtype=torch.float32)
    problem.refresh(omega, tau)
    return problem, omega, tau


@pytest.mark.parametrize("loss", [
    {},
    {"laplacian_acts": False},
    {"w_arap": 0.0},
    {"w_laplacian": 0.0, "w_chamfer": 1.0},
])
def test_hand_written_gradient_equals_autograd(loss):
    problem, omega, tau = loss_problem(with_(get_profile("default"), loss=loss))
    leaf_o, leaf_t = omega.clone().requires_grad_(True), tau.clone().requires_grad_(True)
    reference = problem.value(leaf_o, leaf_t)
    reference.backward()
    with torch.no_grad():
        value, g_omega, g_tau = problem.value_and_grad(omega, tau)
    assert float(value) == pytest.approx(float(reference.detach()), rel=1e-5)
    torch.testing.assert_close(g_omega, leaf_o.grad, rtol=0, atol=1e-5 * float(leaf_o.grad.abs().max()))
    torch.testing.assert_close(g_tau, leaf_t.grad, rtol=0, atol=1e-5 * float(leaf_t.grad.abs().max()))


@pytest.mark.parametrize("profile, acts", [("default", True), ("released", False)])
def test_laplacian_has_a_gradient_in_default_and_none_in_released(profile, acts):
    # only the Laplacian weighted: the released code evaluates it without gradient
    config = with_(get_profile(profile), loss={"w_arap": 0.0, "w_chamfer": 0.0, "w_laplacian": 1.0})
    problem, _, _ = loss_problem(config)
    twist = np.random.default_rng(1).normal(scale=0.2, size=(len(problem.nodes), 3))
    omega = torch.tensor(twist, dtype=torch.float32, requires_grad=True)
    tau = torch.zeros_like(omega, requires_grad=True)
    value = problem.value(omega, tau)
    assert float(value.detach()) > 0  # the term is evaluated in both
    value.backward()
    if acts:
        assert float(omega.grad.abs().sum()) > 1e-9  # m^2-scale loss: small but non-zero
    else:
        assert omega.grad is None or float(omega.grad.abs().sum()) == 0.0


def test_coarse_start_lowers_the_loss_and_counts_its_iterations():
    config = get_profile("default")
    prior = strip()
    observation = bend(prior)
    graph = build_graph(prior, prior, config)
    problem = EDLoss(prior, observation, graph, config, torch.device("cpu"), np.random.default_rng(0))
    zeros = torch.zeros((len(graph.nodes), 3))
    omega, tau, iterations = coarse_start(prior, graph, problem)
    assert omega.shape == tau.shape == (len(graph.nodes), 3)
    assert 1 <= iterations <= config.optimiser.coarse_iterations
    problem.refresh(zeros, zeros)
    at_identity = float(problem.value(zeros, zeros))
    problem.refresh(omega, tau)
    assert float(problem.value(omega, tau)) < 0.5 * at_identity


# --------------------------------------------------------------------------- L-BFGS


def test_lbfgs_reaches_the_minimum_of_a_quadratic_and_of_rosenbrock():
    rng = np.random.default_rng(13)
    m = rng.normal(size=(30, 30))
    a = torch.tensor(m @ m.T + 30 * np.eye(30))
    b = torch.tensor(rng.normal(size=30))

    def quadratic(x):
        return float(0.5 * x @ a @ x - b @ x), a @ x - b

    x0 = torch.zeros(30, dtype=torch.float64)
    x = lbfgs(quadratic, x0, *quadratic(x0), steps=200, memory=[])
    torch.testing.assert_close(x, torch.linalg.solve(a, b), atol=1e-7, rtol=0)

    def rosenbrock(x):
        u, v = float(x[0]), float(x[1])
        f = (1 - u) ** 2 + 100 * (v - u * u) ** 2
        g = torch.tensor([-2 * (1 - u) - 400 * u * (v - u * u), 200 * (v - u * u)], dtype=torch.float64)
        return f, g

    start = torch.tensor([-1.2, 1.0], dtype=torch.float64)
    x = lbfgs(rosenbrock, start, *rosenbrock(start), steps=500, memory=[])
    torch.testing.assert_close(x, torch.ones(2, dtype=torch.float64), atol=1e-5, rtol=0)


def test_lbfgs_evaluation_budget_is_respected():
    calls = []

    def counted(x):
        calls.append(1)
        return float((x**4).sum()), 4 * x**3

    x0 = torch.full((5,), 2.0, dtype=torch.float64)
    lbfgs(counted, x0, *counted(x0), steps=50, memory=[], budget=7)
    assert len(calls) - 1 == 7  # the start's evaluation, then exactly the budget


def test_strong_wolfe_step_meets_both_conditions():
    def f(x):
        return float((x - 3.0).pow(2).sum() + (x.pow(4)).sum() * 0.01), 2 * (x - 3.0) + 0.04 * x**3

    x = torch.zeros(4, dtype=torch.float64)
    f0, g0 = f(x)
    d = -g0
    slope0 = float(g0 @ d)
    step = strong_wolfe(f, x, f0, g0, d, slope0, 1e-3)
    assert step.f <= f0 + 1e-4 * step.t * slope0
    assert abs(float(step.g @ d)) <= 0.9 * abs(slope0)


# --------------------------------------------------------------------------- registration


def test_identity_input_gives_identity_warp():
    prior = strip()
    result = register(prior, prior)
    np.testing.assert_allclose(result.warped, prior, atol=1e-6)
    assert result.chamfer_before == 0.0
    assert result.chamfer_after < 1e-6
    assert result.converged and not result.low_confidence
    assert result.profile == "default"


def test_default_recovers_a_known_bend():
    prior = strip()
    truth = bend(prior)
    result = register(prior, truth)
    # tolerance 0.5 mm (an eighth of the 4 mm node spacing), against 3.4 mm before
    assert chamfer(prior, truth) > 0.003
    assert chamfer(result.warped, truth) < 0.0005
    assert np.linalg.norm(result.warped - truth, axis=1).mean() < 0.0005
    assert result.chamfer_after < 0.2 * result.chamfer_before


@pytest.mark.slow
def test_released_profile_recovers_a_known_bend():
    prior = strip()
    truth = bend(prior)
    result = register(prior, truth, config=get_profile("released"))
    assert result.profile == "released" and result.iterations <= 300
    assert chamfer(result.warped, truth) < 0.0005


@pytest.mark.parametrize("s", [0.25, 4.0])
def test_default_registration_is_scale_equivariant(s):
    # a plant s times larger with scale = s: exactly the same warp, s times larger (a power of two
    # scales every float exactly, so every neighbour query and every step is the same)
    prior = strip()
    truth = bend(prior)
    small = register(prior, truth)
    large = register(s * prior, s * truth, config=get_profile("default").model_copy(update={"scale": s}))
    np.testing.assert_array_equal(large.warped / s, small.warped)
    assert large.iterations == small.iterations


def test_default_registration_fits_as_well_at_any_scale():
    # s = 6.25 does not scale floats exactly: on the strip's regular grid and the deformation
    # graph's lattice many neighbours are equidistant, and which of them a k-d tree returns depends
    # on the last bits (on an Intel Xeon 1 to 11 % of the graph's 4- and 9-nearest queries broke
    # such ties another way than at s = 1; on the AMD EPYC this test was first run on, the warps
    # agreed to 1e-6 m mean), so the warp may differ
    # by up to a few tenths of a millimetre at a point; it fits the truth as well
    s = 6.25
    prior = strip()
    truth = bend(prior)
    small = register(prior, truth)
    large = register(s * prior, s * truth, config=get_profile("default").model_copy(update={"scale": s}))
    assert chamfer(large.warped / s, truth) < 0.0005  # the bend test's tolerance
    assert abs(chamfer(large.warped / s, truth) - chamfer(small.warped, truth)) < 5e-5
    assert np.linalg.norm(large.warped / s - small.warped, axis=1).mean() < 1e-4  # 1/40 of the node spacing
    assert large.iterations == small.iterations


def test_profiles_by_name():
    assert get_profile("default") == RegistrationConfig(name="default")
    with pytest.raises(ValueError, match="'fast'"):
        get_profile("fast")


def test_flat_or_unknown_settings_are_refused_naming_them():
    with pytest.raises(pydantic.ValidationError, match="w_arap"):
        RegistrationConfig(w_arap=1.0)
    with pytest.raises(pydantic.ValidationError, match="gradient"):
        OptimiserConfig(gradient="autograd")
    with pytest.raises(pydantic.ValidationError, match="correspondences 'kdtree'"):
        RegistrationConfig(loss=LossConfig(correspondences="sampled"))


# --------------------------------------------------------------------------- bad input


def test_small_empty_or_nan_observation_raises_value_error():
    prior = strip()
    with pytest.raises(ValueError, match="observation"):
        register(prior, prior[:10])
    with pytest.raises(ValueError, match="observation"):
        register(prior, np.zeros((0, 3)))
    bad = prior.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="observation"):
        register(prior, bad)
    with pytest.raises(ValueError, match="prior"):
        register(prior[:, :2], prior)


def test_no_overlap_raises_registration_error():
    prior = strip()
    with pytest.raises(RegistrationError, match="overlap"):
        register(prior, prior + [1.0, 0.0, 0.0])


def test_unexplained_observation_is_low_confidence():
    prior = strip()
    # no Chamfer pull: the prior cannot move onto an observation 3 cm away
    config = RegistrationConfig(loss=LossConfig(w_chamfer=0.0), optimiser=OptimiserConfig(iterations=2))
    result = register(prior, prior + [0.0, 0.0, 0.03], config=config)
    assert result.low_confidence
    assert "only 0% of the observation" in result.message


def test_diverging_optimisation_stops_and_reports():
    prior = strip()
    config = with_(get_profile("released"), optimiser={"learning_rate": 5.0, "lr_decay": 1.0, "iterations": 100})
    result = register(prior, bend(prior), config=config)
    assert not result.converged and result.low_confidence
    assert "diverged" in result.message
    assert np.isfinite(result.warped).all()


@pytest.mark.parametrize("profile", ["default", "released"])
def test_nan_loss_raises(monkeypatch, profile):
    monkeypatch.setattr(EDLoss, "value", lambda self, omega, tau: (omega * np.nan).sum())
    monkeypatch.setattr(EDLoss, "value_and_grad",
                        lambda self, omega, tau: ((omega * np.nan).sum(), omega * np.nan, tau * np.nan))
    with pytest.raises(RegistrationError, match="NaN"):
        register(strip(), bend(strip()), config=get_profile(profile))


def test_cuda_request_without_cuda_is_value_error():
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    with pytest.raises(ValueError, match="cuda"):
        register(strip(), strip(), config=RegistrationConfig(device="cuda"))


# --------------------------------------------------------------------------- rigid ICP


def test_rigid_icp_recovers_a_small_rigid_motion():
    rng = np.random.default_rng(6)
    prior = rng.uniform(-0.05, 0.05, size=(2000, 3))
    rot = Rotation.from_rotvec([0.0, 0.0, 0.05]).as_matrix()
    observation = prior @ rot.T + [0.003, -0.002, 0.001]
    result = rigid_icp(prior, observation)
    np.testing.assert_allclose(result.warped, observation, atol=1e-5)
    assert result.chamfer_after < 1e-5 < result.chamfer_before


def test_scipy_neighbours_give_the_same_registration(monkeypatch):
    # without pykdtree tpvp.neighbours falls back to scipy's cKDTree; both are exact, so on a
    # cloud without equidistant neighbours (the strip's grid jittered) they build the same graph
    from tpvp import neighbours

    jitter = np.random.default_rng(21).normal(scale=2e-5, size=strip().shape)
    prior = strip() + jitter
    observation = bend(prior)
    fast = register(prior, observation)
    monkeypatch.setattr(neighbours, "BACKEND", "scipy")
    fallback = register(prior, observation)
    np.testing.assert_allclose(fallback.warped, fast.warped, atol=1e-6)
    assert fallback.chamfer_after == pytest.approx(fast.chamfer_after, abs=1e-7)


# --------------------------------------------------------------------------- converged


def _budget(iterations: int, tolerance: float = 0.01):
    """The default profile with no early stop: the budget of ``iterations`` outer iterations ends it."""
    return with_(RegistrationConfig(), optimiser={"iterations": iterations, "relative_tolerance": 0.0,
                                                  "loss_tolerance": 0.0, "coarse_iterations": 0},
                 checks={"converged_tolerance": tolerance})


def test_converged_says_whether_the_warp_stopped_improving_when_the_budget_ends():
    prior = strip()
    truth = bend(prior)
    still_moving = register(prior, truth, config=_budget(1))
    assert not still_moving.converged
    assert still_moving.message.startswith("iteration budget used while still improving: the last outer "
                                           "iteration improved the loss by ")
    settled = register(prior, truth, config=_budget(40))
    assert settled.iterations == 40 and settled.converged
    assert settled.message.startswith("iteration budget used; converged: the last outer iteration improved "
                                      "the loss by ")


def test_the_converged_tolerance_changes_the_flag_only():
    prior = strip()
    truth = bend(prior)
    strict, loose = (register(prior, truth, config=_budget(3, t)) for t in (0.0, 1.0))
    assert (strict.converged, loose.converged) == (False, True)
    np.testing.assert_array_equal(strict.warped, loose.warped)
    assert (strict.chamfer_after, strict.iterations) == (loose.chamfer_after, loose.iterations)


def test_budget_end_compares_the_best_loss_before_and_after():
    from tpvp.registration.solver import budget_end

    assert budget_end(1.0, 0.995, 0.01, "x") == (True, "iteration budget used; converged: x improved the loss "
                                                       "by 0.50% (< 1%)")
    assert budget_end(1.0, 0.9, 0.01, "x")[0] is False
    assert budget_end(float("inf"), 0.9, 0.01, "x")[0] is False  # nothing to compare with: not converged
