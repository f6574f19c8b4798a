"""The inverse-dynamics planner end to end on Warp's CPU device."""

import dataclasses
import math

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels.cem import DISCARDED
from pepc_warp.models.mlp import MLP
from pepc_warp.planning import (
    GraphedTorchInversePlanner,
    InverseDynamicsPlanner,
    PlannerConfig,
    PlannerNetworks,
    TorchInversePlanner,
    random_networks,
    warp_networks,
)
from pepc_warp.planning import reference as ref
from pepc_warp.robots import go1

from _host_sync import HostSyncSpy

DEV = "cpu"
TOL = 1e-4


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def states(n, seed=0):
    rng = np.random.default_rng(seed)
    z = np.zeros((n, 36), dtype=np.float32)
    z[:, 2] = 0.3
    z[:, 6:18] = go1.DEFAULT_JOINT_POS + 0.05 * rng.standard_normal((n, 12))
    z[:, 18:] = 0.3 * rng.standard_normal((n, 18))
    return z


# ------------------------------------------------------------------------------------------
# Known quadratic problems, built from exact network weights. The bowl
#     b(x) = -sum_i [softplus(c x_i) + softplus(-c x_i)] = -2 n ln 2 - c^2/4 |x|^2 + O(x^4)
# is maximal at x = 0. Constant diagonal M = m I, no potential, no force, zero policy.

MASS, C = 0.02, 1.0
Q_STAR = np.concatenate([[0.1, -0.1, 0.32, 0.05, -0.05, 0.1], go1.DEFAULT_JOINT_POS + 0.15]).astype(np.float32)


def zero_mlp(i, o, hidden=(4,), act="tanh"):
    net = MLP(i, o, hidden, act)
    with torch.no_grad():
        for lin in net.layers:
            lin.weight.zero_()
            lin.bias.zero_()
    return net


def bowl(n_in, first, count, center=None):
    """MLP n_in -> 1 equal to b(x[first:first + count] - center)."""
    net = zero_mlp(n_in, 1, (2 * count,), "softplus")
    center = np.zeros(count) if center is None else center
    with torch.no_grad():
        for i in range(count):
            net.layers[0].weight[i, first + i] = C
            net.layers[0].weight[count + i, first + i] = -C
            net.layers[0].bias[i] = -C * float(center[i])
            net.layers[0].bias[count + i] = C * float(center[i])
        net.layers[1].weight.fill_(-1.0)
    return net


def quadratic_networks(problem: str) -> PlannerNetworks:
    """``"pose"``: reward b(q_k - q*) and value b(q_H - q*): optimum q_k = q* for k >= 1.
    ``"accel"``: reward b(u) with u = m qddot_joint, squared root-force penalty (m qddot_base)^2:
    optimum zero acceleration, q_k = q_0 + k dt qdot_0 (an ill-conditioned problem for a sampler
    of independent coordinates)."""
    eps = 1e-4
    mass = zero_mlp(18, 18)
    with torch.no_grad():
        mass.layers[-1].bias.fill_(math.log(math.expm1(MASS - eps)))
    if problem == "pose":
        reward, value = bowl(48, 0, 18, Q_STAR), bowl(36, 0, 18, Q_STAR)
    else:
        reward, value = bowl(48, 36, 12), zero_mlp(36, 1)
    return PlannerNetworks(
        mass_net=mass,
        potential_net=zero_mlp(18, 1),
        force_net=zero_mlp(36, 18),
        policy_net=zero_mlp(36, 12),
        reward_net=reward,
        value_net=value,
        mass_kind="diagonal",
        eps=eps,
        dt=0.02,
    )


QUAD_CFG = PlannerConfig(
    horizon=3,
    iterations=25,
    samples=400,
    policy_samples=0,
    elites=60,
    momentum=0.8,
    sigma_rl=0.15,
    sigma_min=1e-6,
    root_force_weight=0.0,
)


def optimum_return(nets, cfg, traj, z):
    zt = torch.as_tensor(z, dtype=torch.float64)
    r, _ = ref.inverse_returns(
        nets.to(torch.float64),
        cfg,
        torch.as_tensor(traj, dtype=torch.float64)[:, None],
        zt[:, :18],
        zt[:, 18:],
    )
    return r[:, 0].detach().numpy()


@pytest.mark.parametrize("weighting", ["elite", "mppi"])
def test_quadratic_problem_improves_and_finds_optimum(weighting):
    nets = quadratic_networks("pose")
    cfg = dataclasses.replace(QUAD_CFG, weighting=weighting, temperature=0.1)
    z = states(2)
    planner = InverseDynamicsPlanner(warp_networks(nets, DEV), cfg, num_robots=2, device=DEV)
    planner.plan(z)
    q_star = np.broadcast_to(Q_STAR, (2, cfg.horizon, 18))
    err0 = np.abs(planner.q_rl.numpy() - q_star).max()
    err = np.abs(planner.mu.numpy() - q_star).max()
    r_star = optimum_return(nets, cfg, q_star, z)
    best = planner.best.numpy()
    assert err0 > 0.1  # the warm start (RL rollout) is far from the optimum ...
    assert err < 0.05 * err0  # ... and the planner finds it
    gap0, gap = r_star - best[:, 0], r_star - best[:, -1]
    assert (gap >= -1e-5 * np.abs(r_star)).all()  # never better than the optimum
    assert (gap < 2e-3 * gap0).all()
    assert (np.diff(best, axis=1) >= -1e-4 * np.abs(best[:, 1:])).all()  # monotone improvement


def test_dynamics_quadratic_improves():
    """The optimum through the inverse dynamics (zero acceleration): returns climb steadily."""
    nets = quadratic_networks("accel")
    cfg = dataclasses.replace(
        QUAD_CFG,
        horizon=2,
        iterations=20,
        elites=40,
        momentum=0.7,
        sigma_rl=0.05,
        root_force_penalty="squared",
        root_force_weight=1.0,
    )
    z = states(2)
    planner = InverseDynamicsPlanner(warp_networks(nets, DEV), cfg, num_robots=2, device=DEV)
    planner.plan(z)
    k = np.arange(1, cfg.horizon + 1)[None, :, None]
    q_star = z[:, None, :18] + k * 0.02 * z[:, None, 18:]
    r_star = optimum_return(nets, cfg, q_star, z)
    best = planner.best.numpy()
    gap0, gap = r_star - best[:, 0], r_star - best[:, -1]
    assert (gap >= -1e-4 * np.abs(r_star)).all()
    assert (gap < 0.25 * gap0).all()
    assert np.abs(planner.mu.numpy() - q_star).max() < np.abs(planner.q_rl.numpy() - q_star).max()


@pytest.mark.parametrize("integrations", [1, 2])
def test_integrated_noise_smooths_the_sampled_accelerations(integrations):
    """``noise_integrations``: the Warp and torch planners' samples keep sigma per step while their
    finite-difference accelerations (second differences) spread far less than white noise's."""
    nets = quadratic_networks("accel")
    cfg = dataclasses.replace(QUAD_CFG, horizon=6, iterations=1, samples=3000, elites=40, momentum=0.0,
                              noise_integrations=integrations)  # fmt: skip
    z = states(2)
    planner = InverseDynamicsPlanner(warp_networks(nets, DEV), cfg, num_robots=2, device=DEV)
    planner.plan(z)
    noise = (planner.samples.numpy()[:, 1:] - planner.q_rl.numpy()[:, None]) / cfg.sigma_rl
    torch.manual_seed(int(np.random.default_rng().integers(1 << 30)))
    torch_planner = TorchInversePlanner(nets.to(torch.float64), dataclasses.replace(cfg, include_means=False), 2)
    zt = torch.as_tensor(z, dtype=torch.float64)
    mu_rl, _ = ref.dreamer_rollout(torch_planner.nets, zt[:, :18], zt[:, 18:], cfg.horizon)
    torch_planner.plan(zt)
    torch_noise = ((torch_planner.samples - mu_rl[:, None]) / cfg.sigma_rl).detach().numpy()
    limit = (0.45 if integrations == 1 else 0.15) * math.sqrt(6.0)  # white noise: sqrt(6)
    for x in (noise, torch_noise):
        assert np.abs(x.std(axis=(0, 1, 3)) - 1).max() < 0.05
        assert np.diff(x, n=2, axis=2).std() < limit
    with pytest.raises(ValueError, match="noise_integrations"):
        dataclasses.replace(cfg, noise_integrations=3)


def test_torch_planner_finds_the_same_optimum():
    nets = quadratic_networks("pose").to(torch.float64)
    z = torch.as_tensor(states(2), dtype=torch.float64)
    torch.manual_seed(0)
    planner = TorchInversePlanner(nets, QUAD_CFG, num_robots=2)
    planner.plan(z)
    assert (planner.mu - torch.as_tensor(Q_STAR, dtype=torch.float64)).abs().max() < 0.05 * 0.17


def test_graphed_torch_planner_needs_cuda_and_steps_eagerly_first():
    """The graph needs CUDA; there, the first step makes the warm start eagerly, as the plain planner's."""
    nets = quadratic_networks("pose").to(torch.float64)
    z = torch.as_tensor(states(2), dtype=torch.float64)
    if not torch.cuda.is_available():
        graphed = GraphedTorchInversePlanner(TorchInversePlanner(nets, QUAD_CFG, num_robots=2))
        with pytest.raises(ValueError, match="CUDA graph: the state is on cpu"):
            graphed.plan(z)
        return
    nets, z = nets.to("cuda"), z.to("cuda")
    torch.manual_seed(0)
    plain = TorchInversePlanner(nets, QUAD_CFG, num_robots=2).plan(z)
    torch.manual_seed(0)
    graphed = GraphedTorchInversePlanner(TorchInversePlanner(nets, QUAD_CFG, num_robots=2))
    torch.testing.assert_close(graphed.plan(z), plain, rtol=0, atol=0)
    for _ in range(3):  # capture, replays
        target = graphed.plan(z)
    assert graphed.graph is not None and bool(torch.isfinite(target).all())
    q_star = torch.as_tensor(Q_STAR, dtype=torch.float64, device="cuda")
    assert (graphed.planner.mu - q_star).abs().max() < 0.05 * 0.17


# ------------------------------------------------------------------------------------------
# Random networks: the Warp evaluation matches the float64 reference on the planner's own samples.

SMALL = PlannerConfig(horizon=3, iterations=2, samples=24, policy_samples=6, elites=6)


def test_torch_planner_step_is_capturable():
    """After its first step, the plain planner's step (warm start, tracking, torque limits) neither
    reads back to the host nor makes a tensor from host data: either aborts the graph's capture."""
    nets = random_networks(hidden=(16, 16), mass_kind="full", seed=5)
    cfg = dataclasses.replace(SMALL, tracking_lin_weight=1.0, tracking_ang_weight=0.5, torque_limit_weight=0.1)
    planner = TorchInversePlanner(nets, cfg, num_robots=2)
    z = torch.as_tensor(states(2), dtype=torch.float32)
    command = torch.tensor([[0.5, 0.0, 0.2], [-0.3, 0.4, 0.0]])
    planner.plan(z, command)  # the warm start and the cached constants
    with HostSyncSpy() as spy:
        target = planner.plan(z, command)
    assert spy.ops == [] and spy.host_data == []
    assert bool(torch.isfinite(target).all())


@pytest.fixture(scope="module")
def rand_nets():
    nets = random_networks(hidden=(16, 16), mass_kind="full", seed=3)
    return nets, warp_networks(nets, DEV)


def test_returns_and_rollout_match_reference(rand_nets):
    nets, wn = rand_nets
    z = states(2, seed=1)
    planner = InverseDynamicsPlanner(wn, SMALL, num_robots=2, device=DEV)
    planner.plan(z)
    n64 = nets.to(torch.float64)
    zt = torch.as_tensor(z, dtype=torch.float64)
    q0, qd0 = zt[:, :18], zt[:, 18:]
    q_rl, a_rl = ref.dreamer_rollout(n64, q0, qd0, SMALL.horizon)
    assert rel_err(planner.q_rl.numpy(), q_rl.detach()) < TOL
    assert rel_err(planner.a_rl.numpy(), a_rl.detach()) < TOL
    samples = torch.as_tensor(planner.samples.numpy(), dtype=torch.float64)
    ret, _ = ref.inverse_returns(n64, SMALL, samples, q0, qd0)
    assert rel_err(planner.returns.numpy(), ret.detach()) < TOL
    # the command: planned torque of the first step of the mean, and its exact PD inversion
    mu = torch.as_tensor(planner.mu.numpy(), dtype=torch.float64)
    shifted = planner.mu_prev.numpy()
    qdd0 = (mu[:, 0] - q0 - 0.02 * qd0) / 0.02**2
    tau0 = ref.inverse_dynamics(n64, q0, qd0, qdd0).detach()
    assert rel_err(planner.u_cmd.numpy(), tau0[:, 6:]) < TOL
    assert rel_err(planner.root_cmd.numpy(), tau0[:, :6]) < TOL
    target = q0[:, 6:] + (tau0[:, 6:] + SMALL.kd * qd0[:, 6:]) / SMALL.kp
    assert rel_err(planner.target.numpy(), target) < TOL
    # receding-horizon shift kept for the next warm start
    np.testing.assert_array_equal(shifted[:, :-1], planner.mu.numpy()[:, 1:])


def test_second_step_warm_starts_from_previous_solution(rand_nets):
    _, wn = rand_nets
    cfg = dataclasses.replace(SMALL, command="joint_position")
    planner = InverseDynamicsPlanner(wn, cfg, num_robots=1, device=DEV)
    z = states(1, seed=2)
    planner.plan(z)
    np.testing.assert_array_equal(planner.target.numpy(), planner.mu.numpy()[:, 0, 6:])
    assert planner.has_prev.numpy()[0] == 1
    prev = planner.mu_prev.numpy().copy()
    planner.plan(z)
    # the first sample of the next step is the warm-start mean alpha * prev + (1 - alpha) * rl
    # (its first iteration), which the last iteration's refit then moved: check the blend
    # through the sample group of the policy instead: it is the RL rollout itself
    np.testing.assert_allclose(planner.samples.numpy()[0, cfg.samples], planner.q_rl.numpy()[0])
    assert not np.allclose(prev, planner.mu_prev.numpy())
    planner.reset()
    assert planner.has_prev.numpy()[0] == 0


def test_reset_forgets_only_the_chosen_robots(rand_nets):
    _, wn = rand_nets
    planner = InverseDynamicsPlanner(wn, SMALL, num_robots=3, device=DEV)
    planner.plan(states(3, seed=5))
    assert planner.has_prev.numpy().tolist() == [1, 1, 1]
    planner.reset(torch.tensor([1]))
    assert planner.has_prev.numpy().tolist() == [1, 0, 1]
    planner.reset([])
    assert planner.has_prev.numpy().tolist() == [1, 0, 1]
    for bad in ([3], [-1], [0.5]):
        with pytest.raises(ValueError, match="robots must be integer indices"):
            planner.reset(bad)


def test_pd_inversion_makes_the_simulated_pd_apply_the_planned_torque(env_fine, rand_nets):
    """One physics step per control step: the Go1 env's PD actuator, handed the PD inversion of the
    planned torque, applies that torque, up to the env's torque and torque-speed limits."""
    _, wn = rand_nets
    env = env_fine
    env.reset()
    planner = InverseDynamicsPlanner(wn, SMALL, num_robots=env.num_envs, device=DEV)
    z = env.get_observations()["state"].clone()
    target = torch.as_tensor(planner.plan(z).numpy())
    default = torch.as_tensor(go1.DEFAULT_JOINT_POS, dtype=torch.float32)
    _, _, _, extras = env.step((target - default) / env.cfg.action_scale)
    u_plan = planner.u_cmd.numpy().astype(np.float64)
    qd = z[:, 24:].numpy().astype(np.float64)
    act = env.cfg.actuator
    limit = np.asarray(act.torque_limits)[None, :] * np.ones_like(qd)
    slowed = u_plan * qd > 0  # the torque-speed line only limits torque along the motion
    limit[slowed] *= np.clip(1.0 - np.abs(qd[slowed]) / act.velocity_limit, 0.0, 1.0)
    expected = np.clip(u_plan, -limit, limit)
    assert (np.abs(u_plan) < limit).sum() >= 4  # some joints unclipped: the inversion itself shows
    np.testing.assert_allclose(extras["torques"].numpy(), expected, rtol=1e-4, atol=1e-3)


def test_root_force_limit_discards(rand_nets):
    nets, wn = rand_nets
    z = states(1, seed=4)
    n64 = nets.to(torch.float64)
    zt = torch.as_tensor(z, dtype=torch.float64)
    planner = InverseDynamicsPlanner(wn, SMALL, num_robots=1, device=DEV)
    planner.plan(z)
    _, tau = ref.inverse_returns(
        n64, SMALL, torch.as_tensor(planner.samples.numpy(), dtype=torch.float64), zt[:, :18], zt[:, 18:]
    )
    limit = float(tau[..., :6].norm(dim=-1).amax(-1).median().detach())
    cfg = dataclasses.replace(SMALL, root_force_limit=limit)
    planner = InverseDynamicsPlanner(wn, cfg, num_robots=1, device=DEV)
    planner.plan(z)
    samples = torch.as_tensor(planner.samples.numpy(), dtype=torch.float64)
    _, tau = ref.inverse_returns(n64, cfg, samples, zt[:, :18], zt[:, 18:])
    worst = tau[..., :6].norm(dim=-1).amax(-1).detach().numpy()
    over = worst > limit
    margin = np.abs(worst - limit) > 1e-3 * limit
    discarded = planner.returns.numpy() <= DISCARDED / 2
    np.testing.assert_array_equal(discarded[margin], over[margin])
    assert discarded.any()


def test_torque_limit_penalty_matches_reference_and_pulls_torques_into_range(rand_nets):
    """With ``torque_limit_weight`` the returns lose the weight times each step's joint-torque
    excess over the motors' limits (as the float64 reference), and the refined plan's torques
    exceed the limits by less than without it."""
    nets, wn = rand_nets
    z = states(4, seed=6)
    zt = torch.as_tensor(z, dtype=torch.float64)
    q0, qd0 = zt[:, :18], zt[:, 18:]
    n64 = nets.to(torch.float64)
    lim = np.asarray(go1.TORQUE_LIMIT)

    def excess(tau):  # (..., H, 18) -> (...)
        return np.maximum(np.abs(tau[..., 6:].detach().numpy()) - lim, 0.0).sum((-1, -2))

    plan_excess = {}
    for weight in (0.0, 1.0):
        cfg = dataclasses.replace(SMALL, torque_limit_weight=weight, iterations=4)
        planner = InverseDynamicsPlanner(wn, cfg, num_robots=4, device=DEV)
        planner.plan(z)
        samples = torch.as_tensor(planner.samples.numpy(), dtype=torch.float64)
        ret, tau = ref.inverse_returns(n64, cfg, samples, q0, qd0)
        assert rel_err(planner.returns.numpy(), ret.detach()) < TOL
        ret0, _ = ref.inverse_returns(n64, dataclasses.replace(cfg, torque_limit_weight=0.0), samples, q0, qd0)
        np.testing.assert_allclose((ret0 - ret).detach().numpy(), weight * excess(tau), rtol=1e-9, atol=1e-9)
        mu = torch.as_tensor(planner.mu.numpy(), dtype=torch.float64)[:, None]
        plan_excess[weight] = excess(ref.inverse_returns(n64, cfg, mu, q0, qd0)[1]).mean()
    assert plan_excess[0.0] > 100.0  # random networks: the plan's torques leave the limits
    assert plan_excess[1.0] < 0.6 * plan_excess[0.0]
    with pytest.raises(ValueError, match="torque_limit_weight"):
        PlannerConfig(torque_limit_weight=-1.0)
    with pytest.raises(ValueError, match="torque_limit_weight"):
        PlannerConfig(torque_limit_weight=float("nan"))


def test_config_validation():
    with pytest.raises(ValueError):
        PlannerConfig(elites=1000)
    with pytest.raises(ValueError):
        PlannerConfig(weighting="softmax")
    with pytest.raises(ValueError):
        PlannerConfig(root_force_penalty="abs")
    with pytest.raises(ValueError):
        InverseDynamicsPlanner(warp_networks(random_networks(hidden=(4,), seed=0), DEV), SMALL, 1, DEV).plan(
            np.zeros((2, 36), np.float32)
        )


def assert_ranks_like_float32(wn, cfg: PlannerConfig, seed: int):
    """The planner at ``cfg``, on the samples of the planner at ``SMALL``, changes the returns by
    far less than their spread, so the same trajectories become elites; returns both planners."""
    z = states(2, seed=seed)
    exact = InverseDynamicsPlanner(wn, SMALL, num_robots=2, device=DEV)
    other = InverseDynamicsPlanner(wn, cfg, num_robots=2, device=DEV)
    exact.plan(z)
    other.plan(z)
    wp.copy(other.samples, exact.samples)
    exact._evaluate()
    other._evaluate()
    r32, r16 = exact.returns.numpy(), other.returns.numpy()
    assert 0.0 < np.abs(r16 - r32).max() < 1e-2 * r32.std()
    k = SMALL.elites
    for a, b in zip(np.argsort(-r32, axis=1)[:, :k], np.argsort(-r16, axis=1)[:, :k], strict=True):
        assert len(set(a) & set(b)) >= 0.8 * k
    return exact, other


def test_float16_gemms_rank_like_float32(rand_nets):
    """Half-precision GEMM operands rank the samples as float32 does."""
    assert_ranks_like_float32(rand_nets[1], dataclasses.replace(SMALL, precision="float16"), seed=4)


def test_fused_networks_rank_like_float32(rand_nets):
    """On the fused kernels (float16 activations in shared memory) the samples rank as in float32;
    a bad tile shape is refused."""
    exact, fused = assert_ranks_like_float32(rand_nets[1], dataclasses.replace(SMALL, fused="16x16/64"), seed=5)
    assert fused._ws.fused is not None and exact._ws.fused is None
    for bad in ("64x64", "12x64/256", "64x64/0"):
        with pytest.raises(ValueError, match="fused tile shape|FusedShape"):
            PlannerConfig(fused=bad)


def test_dense_pass_byte_count_by_hand():
    """The byte floor's model on small nets, counted pass by pass: float32 (4 B everywhere) and
    float16 storage (2 B hidden and network inputs, float32 unit seed and outputs converted)."""
    from pepc_warp.planning import reference as ref

    nets = random_networks(hidden=(8,), mass_kind="full", seed=0)  # mass 18-8-171, V 18-8-1, H 36-8-18, r 48-8-1
    mass_dual = (2 * 18 + 7 * 8) + (2 * 8 + 6 * 171)  # two GEMMs + z,zt -> y,s,t; linear out + copy of zt
    mass_reverse = (171 + 4 * 8) + (8 + 18)  # GEMM + z*s; input layer GEMM only (read by the head)
    potential = (18 + 4 * 8) + (1 + 4 * 8) + (8 + 18)  # hidden forward with s; adjoint from the unit seed
    force = (36 + 3 * 8) + (8 + 18)
    reward = (36 + 8) + 8 + 12 + 8 + 8  # split first layer: state product, torque kernel (pre, u in; y out); features
    assert ref.inverse_point_bytes(nets) == 4 * (mass_dual + mass_reverse + potential + force + reward)
    # float16, in bytes: hidden streams and network inputs 2 B (the input kernels write half), float32
    # outputs 4 B; the float32 unit seed is read, written and read again in half; a float32 output is
    # written in half, read and written; the input layers' adjoints stay half
    mass_dual16 = (2 * 36 + 2 * 7 * 8) + (2 * 2 * 8 + 2 * 4 * 171 + 4 * 2 * 171)
    mass_reverse16 = (2 * 171 + 2 * 4 * 8) + (2 * 8 + 2 * 18)  # the seed is written in half
    potential16 = (2 * 18 + 2 * 4 * 8) + (4 * 1 + 2 * 2 * 1 + 2 * 4 * 8) + (2 * 8 + 2 * 18)
    force16 = (2 * 36 + 2 * 3 * 8) + (2 * 8 + 2 * 2 * 18 + 4 * 18)
    reward16 = (2 * 36 + 2 * 2 * 8 + 4 * 8) + 4 * 8 + 4 * 12 + 2 * 8 + 2 * 8  # the state product in half, then f32
    total16 = mass_dual16 + mass_reverse16 + potential16 + force16 + reward16
    assert ref.inverse_point_bytes(nets, hidden_bytes=2) == total16
    deep = random_networks(hidden=(8, 6), mass_kind="diagonal", seed=0)  # a middle layer in every pass
    m = (2 * 18 + 7 * 8) + (2 * 8 + 7 * 6) + (2 * 6 + 6 * 18) + (18 + 4 * 6) + (6 + 4 * 8) + (8 + 18)
    v = (18 + 4 * 8) + (8 + 4 * 6) + (1 + 4 * 6) + (6 + 4 * 8) + (8 + 18)
    f, r = (36 + 3 * 8) + (8 + 3 * 6) + (6 + 18), (36 + 8) + 8 + 12 + 8 + (8 + 3 * 6) + 6
    assert ref.inverse_point_bytes(deep) == 4 * (m + v + f + r)
    with pytest.raises(ValueError, match="hidden_bytes"):
        ref.inverse_point_bytes(nets, hidden_bytes=1)


@pytest.mark.parametrize("precision", ["tf32", "float16"])
def test_cublas_evaluation_copies_no_operand(rand_nets, precision, monkeypatch):
    """On the cuBLAS path every GEMM operand of an evaluation is read where its kernel wrote it
    (network inputs, seeds and hidden values in 16-byte rows of the GEMM dtype): no rounding or
    padding copy."""
    from pepc_warp.kernels import dense_cublas

    _, wn = rand_nets
    copies = []
    real = dense_cublas._operand

    def spy(a, dtype, kp, role, temps):
        out = real(a, dtype, kp, role, temps)
        if out.data_ptr() != wp.to_torch(a).data_ptr():
            copies.append((role, tuple(a.shape), kp))
        return out

    monkeypatch.setattr(dense_cublas, "_operand", spy)
    cfg = dataclasses.replace(SMALL, precision=precision)
    planner = InverseDynamicsPlanner(wn, cfg, num_robots=2, device=DEV)
    assert planner.points > 64  # the cuBLAS path, not the small-batch SIMT kernels
    planner.plan(states(2, seed=6))
    copies.clear()
    planner._evaluate()
    assert np.isfinite(planner.returns.numpy()).all()
    assert copies == []
    if precision == "float16":  # the input layers' adjoints stay half, written by their GEMMs in place
        for name in ("gk", "gv"):
            assert np.abs(planner._ws._padded_buffers[(name, wp.float16)].numpy()).max() > 0
