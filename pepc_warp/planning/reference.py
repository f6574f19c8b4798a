"""Plain PyTorch versions: Lagrangian dynamics by autodiff, and the inverse-dynamics planner.

This is the independent reference the Warp kernels are tested against (it runs in float64 as
well as float32) and the "obvious" batched PyTorch implementation the benchmark compares with:
``C qdot`` by ``torch.func.jvp`` (Mdot qdot) and ``torch.autograd.grad`` (d/dq of
1/2 qdot^T M qdot), ``G`` by ``torch.autograd.grad`` of V, top-k elites by ``torch.topk``.
"""

from __future__ import annotations

import functools

import torch
from torch import nn

from pepc_warp.kernels.cem import INTEGRATIONS
from pepc_warp.kernels.returns import COMMAND_DIM
from pepc_warp.models.frames import rotate_xy
from pepc_warp.models.lagrangian import spd_solve
from pepc_warp.robots import go1

from .config import PlannerConfig
from .networks import PlannerNetworks

NQ, NU = go1.NQ, go1.NU
NROOT = NQ - NU
YAW = 5
"""Index of yaw in q (and of its rate in qdot)."""


def integrated_noise(white: torch.Tensor, integrations: int) -> torch.Tensor:
    """Noise (..., H, D) of the sampler (:data:`~pepc_warp.kernels.cem.INTEGRATIONS`): the white
    ``white`` summed ``integrations`` times along the horizon (dim -2), each step normalised to unit
    variance."""
    if integrations not in INTEGRATIONS:
        raise ValueError(f"integrations must be one of {INTEGRATIONS}, got {integrations!r}")
    if integrations == 0:
        return white
    steps = torch.arange(1, white.shape[-2] + 1, dtype=white.dtype, device=white.device)[:, None]
    if integrations == 1:
        return white.cumsum(-2) / steps.sqrt()
    return white.cumsum(-2).cumsum(-2) / (steps * (steps + 1) * (2 * steps + 1) / 6).sqrt()


def mass_matrix(nets: PlannerNetworks, q: torch.Tensor) -> torch.Tensor:
    """``M(q)``, (N, 18, 18)."""
    out = nets.mass_net(q)
    if nets.mass_kind == "diagonal":
        return torch.diag_embed(nn.functional.softplus(out) + nets.eps)
    n = q.shape[0]
    L = q.new_zeros(n, NQ, NQ)
    idx = torch.arange(NQ, device=q.device)
    L[:, idx, idx] = nn.functional.softplus(out[:, :NQ])
    rows, cols = torch.tril_indices(NQ, NQ, offset=-1, device=q.device)
    L[:, rows, cols] = out[:, NQ:]
    return L @ L.transpose(1, 2) + nets.eps * torch.eye(NQ, dtype=q.dtype, device=q.device)


def dynamics_terms(nets: PlannerNetworks, q: torch.Tensor, qdot: torch.Tensor):
    """``(M, c, G, H)`` with ``c = Mdot qdot - d/dq (1/2 qdot^T M qdot)`` and ``G = dV/dq``."""
    with torch.enable_grad():
        qd = qdot.detach()

        def m_times_v(x):
            return (mass_matrix(nets, x) @ qd[:, :, None])[:, :, 0]

        _, mdot_v = torch.func.jvp(m_times_v, (q.detach(),), (qd,))
        x = q.detach().requires_grad_(True)
        M = mass_matrix(nets, x)
        kinetic = 0.5 * torch.einsum("ni,nij,nj->", qd, M, qd)
        dk_dq = torch.autograd.grad(kinetic, x)[0]
        x2 = q.detach().requires_grad_(True)
        G = torch.autograd.grad(nets.potential_net(x2).sum(), x2)[0]
    H = nets.force_net(torch.cat([q, qdot], dim=-1))
    return M.detach(), mdot_v - dk_dq, G, H


def inverse_dynamics(nets: PlannerNetworks, q, qdot, qddot) -> torch.Tensor:
    """``tau = M qddot + c + G - H``, (N, 18)."""
    M, c, G, H = dynamics_terms(nets, q, qdot)
    return (M @ qddot[:, :, None])[:, :, 0] + c + G - H


def forward_accel(nets: PlannerNetworks, q, qdot, u) -> torch.Tensor:
    """``qddot = M^-1 (B u + H - c - G)`` by a Cholesky solve (one that a CUDA graph can capture)."""
    M, c, G, H = dynamics_terms(nets, q, qdot)
    return spd_solve(M, nn.functional.pad(u, (NROOT, 0)) + H - c - G)


def forward_step(nets: PlannerNetworks, q, qdot, u):
    """Paper eq. 3: ``q + qdot dt + qddot dt^2``, ``qdot + qddot dt``."""
    qdd = forward_accel(nets, q, qdot, u)
    dt = nets.dt
    return q + qdot * dt + qdd * dt * dt, qdot + qdd * dt


@functools.cache
def _go1_constant(name: str, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``go1.<name>`` as a tensor, made once per dtype and device: a host-to-device copy inside the
    planner's step would abort its CUDA-graph capture (:class:`GraphedTorchInversePlanner`)."""
    return torch.as_tensor(getattr(go1, name), dtype=dtype, device=device)


def actuator(a, q, qdot, kp: float = go1.DEFAULT_KP, kd: float = go1.DEFAULT_KD):
    """``u = clip(Kp (q_default + 0.25 a - q_j) - Kd qdot_j, +-limit)`` on joint slices."""
    qd = _go1_constant("DEFAULT_JOINT_POS", a.dtype, a.device)
    lim = _go1_constant("TORQUE_LIMIT", a.dtype, a.device)
    u = kp * (qd + go1.ACTION_SCALE * a - q[:, NROOT:]) - kd * qdot[:, NROOT:]
    return torch.maximum(torch.minimum(u, lim), -lim)


def dreamer_rollout(nets: PlannerNetworks, q, qdot, horizon: int, kp=go1.DEFAULT_KP, kd=go1.DEFAULT_KD):
    """Algorithm 1: the policy's joint-space trajectory (B, H, 18) and its actions (B, H, 12)."""
    qs, acts = [], []
    for _ in range(horizon):
        a = nets.policy_net(torch.cat([q, qdot], dim=-1))
        q, qdot = forward_step(nets, q, qdot, actuator(a, q, qdot, kp, kd))
        qs.append(q)
        acts.append(a)
    return torch.stack(qs, 1), torch.stack(acts, 1)


def tracking_reward(q: torch.Tensor, qdot: torch.Tensor, command: torch.Tensor, cfg: PlannerConfig) -> torch.Tensor:
    """The command-tracking reward (:attr:`PlannerConfig.tracking_lin_weight`) of states (q, qdot)
    (..., 18) for heading-frame commands ``[v_x, v_y, yaw rate]`` (..., 3) (broadcast against the
    states' leading dimensions), shape (...): the env's legged_gym terms
    (:mod:`pepc_warp.envs.rewards`) on the world xy velocity rotated by minus the yaw and on the
    yaw Euler rate (the heading-frame approximation of the body frame's)."""
    from pepc_warp.envs import rewards as env_rewards  # here: pepc_warp.envs imports newton (seconds)

    lead = torch.broadcast_shapes(q.shape[:-1], qdot.shape[:-1], command.shape[:-1])
    v_xy = rotate_xy(qdot[..., 0:2], -q[..., YAW])
    vel = torch.cat([v_xy, qdot[..., YAW : YAW + 1]], dim=-1)  # [v_x, v_y, yaw rate], as the command
    vel, cmd = (x.expand(*lead, COMMAND_DIM).reshape(-1, COMMAND_DIM) for x in (vel, command))
    sigma = cfg.tracking_sigma
    lin = env_rewards.tracking_lin_vel(cmd, vel, sigma)  # reads vel[:, :2]
    ang = env_rewards.tracking_ang_vel(cmd, vel, sigma)  # reads vel[:, 2]
    return (cfg.tracking_lin_weight * lin + cfg.tracking_ang_weight * ang).reshape(lead)


def inverse_returns(nets: PlannerNetworks, cfg: PlannerConfig, traj, q0, qdot0, command=None):
    """Returns (B, S) of joint-space trajectories ``traj`` (B, S, H, 18) from (q0, qdot0) (B, 18);
    with ``cfg.tracks`` plus ``sum_k gamma^k`` :func:`tracking_reward` of the state each step ends
    in, ``z_{k+1} = (q_{k+1}, (q_{k+1} - q_k) / dt)``, for the robots' commands (B, 3)."""
    b, s, h, _ = traj.shape
    dt = nets.dt
    q0e = q0[:, None, None, :].expand(b, s, 1, NQ)
    qm1 = (q0 - dt * qdot0)[:, None, None, :].expand(b, s, 1, NQ)
    full = torch.cat([qm1, q0e, traj], dim=2)  # q_{-1}, q_0, ..., q_H
    q = full[:, :, 1:-1]
    qdot = (full[:, :, 1:-1] - full[:, :, :-2]) / dt
    qddot = (full[:, :, 2:] - 2.0 * full[:, :, 1:-1] + full[:, :, :-2]) / (dt * dt)
    flat = (-1, NQ)
    tau = inverse_dynamics(nets, q.reshape(flat), qdot.reshape(flat), qddot.reshape(flat)).reshape(b, s, h, NQ)
    r = nets.reward_net(torch.cat([q, qdot, tau[..., NROOT:]], dim=-1))[..., 0]
    root = tau[..., :NROOT].norm(dim=-1)
    pen = root * root if cfg.root_force_penalty == "squared" else root
    disc = cfg.gamma ** torch.arange(h, dtype=traj.dtype, device=traj.device)
    z_h = torch.cat([full[:, :, -1], (full[:, :, -1] - full[:, :, -2]) / dt], dim=-1)
    ret = (r * disc).sum(-1) - cfg.root_force_weight * pen.sum(-1) + cfg.gamma**h * nets.value_net(z_h)[..., 0]
    if cfg.tracks:
        if command is None or tuple(command.shape) != (b, COMMAND_DIM):
            raise ValueError(f"inverse_returns: tracking needs the commands ({b}, {COMMAND_DIM})")
        q_end, qdot_end = full[:, :, 2:], (full[:, :, 2:] - full[:, :, 1:-1]) / dt  # z_1 .. z_H
        track = tracking_reward(q_end, qdot_end, command[:, None, None, :].to(traj.dtype), cfg)
        ret = ret + (track * disc).sum(-1)
    if cfg.torque_limit_weight:
        limit = _go1_constant("TORQUE_LIMIT", tau.dtype, tau.device)
        excess = (tau[..., NROOT:].abs() - limit).clamp(min=0.0).sum((-1, -2))
        ret = ret - cfg.torque_limit_weight * excess
    if cfg.root_force_limit is not None:
        ret = torch.where(root.amax(-1) > cfg.root_force_limit, torch.full_like(ret, -1e30), ret)
    return ret, tau


class TorchInversePlanner:
    """Algorithm 2 written plainly in batched PyTorch (the benchmark's comparison point)."""

    def __init__(self, nets: PlannerNetworks, config: PlannerConfig | None = None, num_robots: int = 1):
        self.nets, self.config, self.num_robots = nets, config or PlannerConfig(), num_robots
        self.mu_prev = None
        self.sigma_prev = None
        self.generator = None
        self.samples = None
        """The last CEM iteration's samples (B, S, H, 18)."""

    def reset(self) -> None:
        self.mu_prev = self.sigma_prev = None

    @torch.no_grad()
    def plan(self, z: torch.Tensor, command: torch.Tensor | None = None) -> torch.Tensor:
        """Joint targets (B, 12) for states z (B, 36); ``command`` (B, 3): the robots' commands
        where ``config.tracks``."""
        cfg, nets = self.config, self.nets
        q0, qdot0 = z[:, :NQ], z[:, NQ:]
        b, h = z.shape[0], cfg.horizon
        mu_rl, _ = dreamer_rollout(nets, q0, qdot0, h, cfg.kp, cfg.kd)
        sig_rl = torch.full_like(mu_rl, cfg.sigma_rl)
        if self.mu_prev is None:
            mu, sigma = mu_rl, sig_rl
        else:
            a = cfg.warm_start_alpha
            mu, sigma = a * self.mu_prev + (1 - a) * mu_rl, a * self.sigma_prev + (1 - a) * sig_rl
        for _ in range(cfg.iterations):
            noise = integrated_noise(torch.randn(b, cfg.total_samples, h, NQ, dtype=z.dtype, device=z.device),
                                     cfg.noise_integrations)  # fmt: skip
            main = mu[:, None] + sigma[:, None] * noise[:, : cfg.samples]
            pol = mu_rl[:, None] + cfg.sigma_rl * noise[:, cfg.samples :]
            if cfg.include_means:
                main[:, 0] = mu
                if cfg.policy_samples:
                    pol[:, 0] = mu_rl
            traj = self.samples = torch.cat([main, pol], dim=1)
            ret, _ = inverse_returns(nets, cfg, traj, q0, qdot0, command)
            top_r, top_i = ret.topk(cfg.elites, dim=1)
            elites = torch.gather(traj, 1, top_i[:, :, None, None].expand(-1, -1, h, NQ))
            if cfg.weighting == "mppi":
                w = torch.softmax((top_r - top_r[:, :1]) / cfg.temperature, dim=1)[:, :, None, None]
            else:
                w = torch.full_like(top_r, 1.0 / cfg.elites)[:, :, None, None]
            m = (w * elites).sum(1)
            std = (w * (elites - m[:, None]) ** 2).sum(1).sqrt()
            beta = cfg.momentum
            mu = beta * m + (1 - beta) * mu
            sigma = (beta * std + (1 - beta) * sigma).clamp(cfg.sigma_min, cfg.sigma_max)
        # command from the first planned step
        qdd0 = (mu[:, 0] - q0 - nets.dt * qdot0) / nets.dt**2
        tau0 = inverse_dynamics(nets, q0, qdot0, qdd0)
        u0 = tau0[:, NROOT:]
        if cfg.command == "pd_inversion":
            target = q0[:, NROOT:] + (u0 + cfg.kd * qdot0[:, NROOT:]) / cfg.kp
        else:
            target = mu[:, 0, NROOT:]
        last = 2 * mu[:, -1:] - mu[:, -2:-1] if h > 1 else mu[:, -1:]
        self.mu_prev = torch.cat([mu[:, 1:], last], dim=1)
        self.sigma_prev = torch.cat([sigma[:, 1:], sigma[:, -1:]], dim=1)
        self.mu, self.sigma = mu, sigma
        return target


class GraphedTorchInversePlanner:
    """A :class:`TorchInversePlanner` whose control step replays one CUDA graph: what a PyTorch user
    would do for speed, and so the fair baseline of the Warp planner (the benchmark's).

    The first :meth:`plan` runs eagerly (it creates the warm start), the next captures the step with
    the warm start in static tensors that every replay advances; later calls copy the state in and
    replay. Needs CUDA tensors.
    """

    WARMUP_STEPS = 3
    """Eager steps on a side stream before the capture (cuBLAS and allocator set-up)."""

    def __init__(self, planner: TorchInversePlanner):
        self.planner = planner
        self.graph = None
        self._static: dict[str, torch.Tensor | None] = {}

    def reset(self) -> None:
        self.planner.reset()
        self.graph = None
        self._static = {}

    def plan(self, z: torch.Tensor, command: torch.Tensor | None = None) -> torch.Tensor:
        if not z.is_cuda:
            raise ValueError(f"GraphedTorchInversePlanner replays a CUDA graph: the state is on {z.device}, not CUDA")
        p = self.planner
        if p.mu_prev is None:
            return p.plan(z, command)  # the first step has no warm start yet
        if self.graph is None:
            self._capture(z, command)
        s = self._static  # made by the capture
        s["z"].copy_(z)
        if command is not None:
            s["command"].copy_(command)
        self.graph.replay()
        return s["target"]

    def _step(self) -> torch.Tensor:
        """One step on the static tensors, the warm start written back into them."""
        p, s = self.planner, self._static
        p.mu_prev, p.sigma_prev = s["mu_prev"], s["sigma_prev"]
        target = p.plan(s["z"], s["command"])
        s["mu_prev"].copy_(p.mu_prev)
        s["sigma_prev"].copy_(p.sigma_prev)
        return target

    def _capture(self, z: torch.Tensor, command: torch.Tensor | None) -> None:
        p = self.planner
        self._static = {"z": z.clone(), "command": None if command is None else command.clone(),
                        "mu_prev": p.mu_prev.clone(), "sigma_prev": p.sigma_prev.clone()}  # fmt: skip
        side = torch.cuda.Stream(device=z.device)
        side.wait_stream(torch.cuda.current_stream(z.device))
        with torch.cuda.stream(side):
            for _ in range(self.WARMUP_STEPS):
                self._step()
        torch.cuda.current_stream(z.device).wait_stream(side)
        self.graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(self.graph):
            self._static["target"] = self._step()


def mlp_flops(dims) -> int:
    """Multiply-adds x 2 of one MLP forward pass."""
    return 2 * sum(a * b for a, b in zip(dims[:-1], dims[1:], strict=True))


def inverse_point_flops(nets: PlannerNetworks) -> int:
    """FLOPs per trajectory point of the inverse evaluation: mass net x3 (primal, tangent,
    adjoint), potential x2 (primal, adjoint), force and reward forward."""

    def dims(m):
        return [m.layers[0].in_features] + [lin.out_features for lin in m.layers]

    return (
        3 * mlp_flops(dims(nets.mass_net))
        + 2 * mlp_flops(dims(nets.potential_net))
        + mlp_flops(dims(nets.force_net))
        + mlp_flops(dims(nets.reward_net))
    )


def inverse_point_bytes(nets: PlannerNetworks, hidden_bytes: int = 4) -> int:
    """Bytes per trajectory point that the inverse evaluation's dense layers move through memory as
    implemented on the cuBLAS path (:mod:`pepc_warp.kernels.dense_cublas`): every GEMM reads its
    input and writes its product, every epilogue reads and writes its operands once (weights,
    L2-resident, and the small Lagrangian kernels left out: a lower bound of this layer-by-layer
    design, not of the problem).

    ``hidden_bytes`` is the storage of hidden activations, tangents, adjoints and products: 4
    (float32, tf32) or 2 (float16, whose network inputs their kernels write in half and whose
    float32 outputs are written from half products). Widths are counted unpadded (the cuBLAS
    path's rows padded to 16 bytes add at most 7 zero columns to a narrow operand)."""
    hb, fb = int(hidden_bytes), 4
    if hb not in (2, 4):
        raise ValueError(f"hidden_bytes must be 4 (float32) or 2 (float16), got {hidden_bytes}")

    def dims(m):
        return [m.layers[0].in_features] + [lin.out_features for lin in m.layers]

    def into_gemm(n):  # n float32 values read by a GEMM (float16: read, written and read again in half)
        return fb * n if hb == fb else fb * n + 2 * hb * n

    def hidden_forward(d, store_grad):  # GEMM in (a network input, as stored) + z out; epilogue z in, y out (, s out)
        per_out = 4 if store_grad else 3
        total = hb * d[0] + per_out * hb * d[1]
        return total + sum(hb * (a + per_out * b) for a, b in zip(d[1:-2], d[2:-1], strict=True))

    def output(d):  # linear output layer: one addmm in float32; GEMM + epilogue in float16
        return hb * d[-2] + (fb * d[-1] if hb == fb else 2 * hb * d[-1] + fb * d[-1])

    def mass_dual(d):  # GEMM [x; t] -> zz, epilogue zz -> y, s, t; linear output: y = z + b, copy of zt
        hidden = hb * 2 * d[0] + 7 * hb * d[1]
        hidden += sum(hb * (2 * a + 7 * b) for a, b in zip(d[1:-2], d[2:-1], strict=True))
        return hidden + 2 * hb * d[-2] + 4 * hb * d[-1] + 2 * fb * d[-1]

    def reverse(d, seed_stored_hidden):  # seed into the top GEMM; GEMM g -> z, z * s -> g; input layer GEMM only,
        # its adjoint written as stored (half on float16) and read by the inverse-dynamics head
        if len(d) < 3:
            raise ValueError("the adjoint passes need a hidden layer")
        total = (hb * d[-1] if seed_stored_hidden else into_gemm(d[-1])) + 4 * hb * d[-2]
        total += sum(hb * (d[i] + 4 * d[i - 1]) for i in range(len(d) - 2, 1, -1))
        return total + hb * d[1] + hb * d[0]

    def reward_first(d):  # the first layer split: its state part a linear product (of the 36 state columns),
        # the torque part a kernel that reads it (float32, padded to 4 columns) and 12 torques, writes the activations
        n_z, width = d[0] - 12, d[1]
        return output([n_z, width]) + fb * 4 * -(-width // 4) + fb * 12 + hb * width

    mass, pot, force, reward = (dims(m) for m in (nets.mass_net, nets.potential_net, nets.force_net, nets.reward_net))
    return (
        mass_dual(mass)
        + reverse(mass, seed_stored_hidden=True)  # the mass tangent kernel writes the seed as stored
        + hidden_forward(pot, store_grad=True)
        + reverse(pot, seed_stored_hidden=False)  # a float32 unit seed
        + hidden_forward(force, store_grad=False)
        + output(force)
        + reward_first(reward)
        + (hidden_forward(reward[1:], store_grad=False) if len(reward) > 3 else 0)
        + hb * reward[-2]  # the last hidden activations, read by the returns kernel (which applies the last layer)
    )


__all__ = [
    "TorchInversePlanner",
    "actuator",
    "dreamer_rollout",
    "dynamics_terms",
    "forward_accel",
    "forward_step",
    "inverse_dynamics",
    "inverse_point_bytes",
    "inverse_point_flops",
    "inverse_returns",
    "mass_matrix",
    "mlp_flops",
    "tracking_reward",
]
