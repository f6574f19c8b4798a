"""Discounted returns of the planners' trajectories with the root-force penalty and the optional
command-tracking reward, each kernel beside its launcher: from the rewards and values
(:func:`discounted_returns`, with the tracking rewards of :func:`tracking_rewards`), or with the
reward and value networks' last layers applied to their last hidden features
(:func:`feature_returns`, which takes the tracking rewards off the sampled trajectories itself).

Point layout: the trajectory points of all robots and samples form the rows of (P, ...) arrays
with ``P = H * B * S`` and row ``p = k * (B * S) + b * S + s`` (step-major, so one step of every
rollout is a contiguous block, as the forward rollout produces them).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import warp as wp

from .activations import ACTIVATION_IDS, activate
from .cem import DISCARDED
from .lagrangian import NQ, NROOT
from .mlp import MLPWeights

PENALTIES = ("norm", "squared")
"""Root-force penalty per step: ``||tau[:6]||`` or ``||tau[:6]||^2``."""
NO_LIMIT = 3.0e38
"""The root-force limit the kernels get for none (finite: a float32 argument)."""
BASE_X, BASE_Y, BASE_YAW = 0, 1, 5
"""Columns of the base's world x, y and yaw in q, and of their rates in qdot
(:mod:`pepc_warp.envs.coords`)."""
COMMAND_DIM = 3
"""A robot's velocity command: forward and lateral velocity [m/s] and yaw rate [rad/s], in its
heading frame (the env's commands)."""


@dataclasses.dataclass(frozen=True)
class TrackingWeights:
    """The analytic command-tracking reward of a planned state ``z = [q, qdot]`` for the command
    ``c = (c_x, c_y, c_yaw)``, in the form of legged_gym's velocity-tracking terms,

    ``r_track(z) = lin_weight exp(-|c_xy - v_xy|^2 / sigma) + ang_weight exp(-(c_yaw - yawdot)^2 / sigma)``,

    with ``v_xy`` the base's world xy velocity ``qdot[0:2]`` rotated by minus its yaw ``q[5]`` (the
    heading frame) and ``yawdot = qdot[5]`` the yaw Euler rate: the heading-frame approximation of
    the body-frame velocities that the env's reward reads, exact at zero roll and pitch."""

    lin_weight: float
    """Weight of the linear-velocity term [return per step]."""
    ang_weight: float
    """Weight of the yaw-rate term [return per step]."""
    sigma: float
    """Width of both exponentials [(m/s)^2 and (rad/s)^2]."""

    def __post_init__(self) -> None:
        for name in ("lin_weight", "ang_weight"):
            w = getattr(self, name)
            if not 0.0 <= w < math.inf:
                raise ValueError(f"TrackingWeights: {name} must be finite and >= 0, got {w}")
        if not 0.0 < self.sigma < math.inf:
            raise ValueError(f"TrackingWeights: sigma must be finite and > 0, got {self.sigma}")

    def args(self) -> list:
        """The kernels' ``track_lin, track_ang, track_sigma`` arguments."""
        return [float(self.lin_weight), float(self.ang_weight), float(self.sigma)]


NO_TRACKING = TrackingWeights(0.0, 0.0, 1.0)
"""The kernels' tracking arguments without a tracking term (both weights 0: never evaluated)."""


@wp.func
def tracking_reward(
    cmd_x: float,
    cmd_y: float,
    cmd_yaw: float,
    vx: float,
    vy: float,
    yaw: float,
    yaw_rate: float,
    lin_weight: float,
    ang_weight: float,
    sigma: float,
) -> float:
    """:class:`TrackingWeights`' reward of a state with world xy velocity ``(vx, vy)``, yaw and yaw
    Euler rate, for the heading-frame command ``(cmd_x, cmd_y, cmd_yaw)``."""
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    ex = cmd_x - (c * vx + s * vy)
    ey = cmd_y - (c * vy - s * vx)
    ew = cmd_yaw - yaw_rate
    return lin_weight * wp.exp(-(ex * ex + ey * ey) / sigma) + ang_weight * wp.exp(-(ew * ew) / sigma)


@dataclasses.dataclass(frozen=True, eq=False)
class ReturnTerms:
    """What a trajectory's return adds to its discounted rewards and terminal value,

    ``R = sum_k gamma^k (r_k + r_track(z_{k+1})) + gamma^H V(z_H) - root_weight sum_k pen(||f_k||)
    - torque_weight sum_k sum_j max(|u_kj| - torque_limit_j, 0)``,

    and which trajectories it discards (:data:`~pepc_warp.kernels.cem.DISCARDED`): those with
    ``||f_k|| > root_limit`` at some step, or with a non-finite return."""

    horizon: int
    """H, steps per trajectory."""
    gamma: float
    """Discount of the rewards; the value is weighted by gamma^H."""
    root_weight: float = 0.0
    """lambda, weight of the root-force penalty [return per N, or per N^2 when squared]."""
    root_penalty: str = "norm"
    """Per-step root-force penalty, one of :data:`PENALTIES`."""
    root_limit: float | None = None
    """Discard above this root force [N]; None keeps all."""
    torque_weight: float = 0.0
    """Weight of the joint torques' excess over ``torque_limit`` [return per N m]; 0 leaves it out."""
    torque_limit: wp.array | None = None
    """(12,) torque magnitudes [N m]; needed where ``torque_weight`` > 0."""
    tracking: TrackingWeights | None = None
    """The command-tracking reward added per step, ``gamma^k r_track(z_{k+1})`` (the state the step
    ends in, whose velocities the env's reward of that step reads); None leaves it out."""

    def __post_init__(self) -> None:
        if self.horizon < 1 or not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"ReturnTerms: need horizon >= 1 and 0 < gamma <= 1, got {self.horizon}, {self.gamma}")
        if self.root_penalty not in PENALTIES:
            raise ValueError(f"ReturnTerms: root_penalty must be one of {PENALTIES}, got {self.root_penalty!r}")
        for name in ("root_weight", "torque_weight"):
            w = getattr(self, name)
            if not 0.0 <= w < math.inf:
                raise ValueError(f"ReturnTerms: {name} must be finite and >= 0, got {w}")
        if self.root_limit is not None and not self.root_limit > 0.0:
            raise ValueError(f"ReturnTerms: root_limit must be > 0 or None, got {self.root_limit}")
        if self.torque_limit is None:
            if self.torque_weight != 0.0:
                raise ValueError("ReturnTerms: a torque_weight needs the torque_limit array")
        elif self.torque_limit.shape != (NQ - NROOT,):
            raise ValueError(f"ReturnTerms: torque_limit must be ({NQ - NROOT},), got {self.torque_limit.shape}")

    def root_args(self) -> list:
        """The kernels' ``n_steps, gamma, root_weight, squared, root_limit`` arguments."""
        limit = NO_LIMIT if self.root_limit is None else min(float(self.root_limit), NO_LIMIT)
        return [int(self.horizon), float(self.gamma), float(self.root_weight), int(self.root_penalty == "squared"),
                limit]  # fmt: skip

    @property
    def tracks(self) -> bool:
        """Whether the return has a tracking term (a :attr:`tracking` with a weight > 0)."""
        return self.tracking is not None and (self.tracking.lin_weight > 0.0 or self.tracking.ang_weight > 0.0)


_PLACEHOLDERS: dict = {}


def _placeholder(shape: tuple, device) -> wp.array:
    """A zero float array of ``shape`` on ``device`` (one per shape and device), for a kernel input
    that its flags leave unread."""
    key = (shape, str(device))
    if key not in _PLACEHOLDERS:
        _PLACEHOLDERS[key] = wp.zeros(shape, dtype=float, device=device)
    return _PLACEHOLDERS[key]


def _check_command(command: wp.array, robots: int, where: str) -> None:
    if command.ndim != 2 or command.shape != (robots, COMMAND_DIM) or command.dtype != wp.float32:
        raise ValueError(f"{where}: command must be a float32 ({robots}, {COMMAND_DIM}) array, got {command.dtype} "
                         f"{command.shape}")  # fmt: skip


@wp.kernel(enable_backward=False)
def returns_kernel(
    reward_in: wp.array2d[float],
    root_in: wp.array[float],
    value_in: wp.array2d[float],
    track_in: wp.array[float],
    n_steps: int,
    gamma: float,
    root_weight: float,
    squared: int,
    root_limit: float,
    tracked: int,
    # outputs
    returns_out: wp.array2d[float],
):
    """``R = sum_k gamma^k r_k - lambda sum_k pen(||f_root,k||) + gamma^H V(z_H)``, with ``tracked``
    also ``sum_k gamma^k`` of the step-major tracking rewards ``track_in``; trajectories
    with any ``||f_root,k|| > root_limit``, or whose return is not finite (a blown-up model, or
    a value past float16's range in half storage), get :data:`~pepc_warp.kernels.cem.DISCARDED`,
    so that they never become elites."""
    b, s = wp.tid()
    n_s = returns_out.shape[1]
    n_bs = returns_out.shape[0] * n_s
    j = b * n_s + s
    ret = wp.float32(0.0)
    pen = wp.float32(0.0)
    disc = wp.float32(1.0)
    worst = wp.float32(0.0)
    for k in range(n_steps):
        p = k * n_bs + j
        ret += disc * reward_in[p, 0]
        if tracked != 0:
            ret += disc * track_in[p]
        f = root_in[p]
        worst = wp.max(worst, f)
        if squared != 0:
            pen += f * f
        else:
            pen += f
        disc *= gamma
    ret += disc * value_in[j, 0] - root_weight * pen
    if worst > root_limit or not wp.isfinite(ret) or not wp.isfinite(worst):
        ret = DISCARDED
    returns_out[b, s] = ret


def discounted_returns(
    reward: wp.array2d[float],
    root: wp.array[float],
    value: wp.array2d[float],
    terms: ReturnTerms,
    # outputs
    returns: wp.array2d[float],
    track: wp.array[float] | None = None,
) -> None:
    """Returns (B, S) from step-major rewards (H*B*S, 1), root norms (H*B*S,), values (B*S, 1),
    with ``terms``' root-force penalty and limit (it takes no torques, so no torque term) and, where
    ``terms`` tracks, the step-major tracking rewards ``track`` (H*B*S,) of :func:`tracking_rewards`."""
    if terms.torque_weight != 0.0:
        raise ValueError("discounted_returns takes no torques: use feature_returns for a torque_weight")
    rows = terms.horizon * returns.shape[0] * returns.shape[1]
    if terms.tracks:
        if track is None or track.shape != (rows,):
            got = None if track is None else track.shape
            raise ValueError(f"discounted_returns: tracking needs the step-major tracking rewards ({rows},), got {got}")
    else:
        track = _placeholder((1,), returns.device)
    wp.launch(returns_kernel, dim=returns.shape,
              inputs=[reward, root, value, track, *terms.root_args(), int(terms.tracks)], outputs=[returns],
              device=returns.device)  # fmt: skip


@wp.kernel(enable_backward=False)
def tracking_rewards_kernel(
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    command_in: wp.array2d[float],
    n_samples: int,
    row_offset: int,
    track_lin: float,
    track_ang: float,
    track_sigma: float,
    # outputs
    track_out: wp.array[float],
):
    """``track_out[row_offset + j]`` = :func:`tracking_reward` of rollout row ``j = b * S + s``'s
    state for robot ``b``'s command."""
    j = wp.tid()
    b = j // n_samples
    track_out[row_offset + j] = tracking_reward(
        command_in[b, 0], command_in[b, 1], command_in[b, 2], qdot_in[j, BASE_X], qdot_in[j, BASE_Y],
        q_in[j, BASE_YAW], qdot_in[j, BASE_YAW], track_lin, track_ang, track_sigma,
    )  # fmt: skip


def tracking_rewards(
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    command: wp.array2d[float],
    tracking: TrackingWeights,
    row_offset: int,
    # outputs
    track: wp.array[float],
) -> None:
    """Tracking rewards (:class:`TrackingWeights`) of the rollout states (q, qdot) (B*S, 18) for the
    robots' commands (B, 3), into ``track[row_offset:row_offset + B*S]``."""
    rows = q.shape[0]
    if qdot.shape != q.shape or q.shape[1:] != (NQ,) or rows % command.shape[0] != 0:
        raise ValueError(f"tracking_rewards: states must be (B*S, {NQ}) for B = {command.shape[0]}, got {q.shape} "
                         f"and {qdot.shape}")  # fmt: skip
    _check_command(command, command.shape[0], "tracking_rewards")
    if not 0 <= row_offset <= track.shape[0] - rows:
        raise ValueError(f"tracking_rewards: rows {row_offset}..{row_offset + rows} past the output {track.shape}")
    wp.launch(tracking_rewards_kernel, dim=rows,
              inputs=[q, qdot, command, rows // command.shape[0], int(row_offset), *tracking.args()], outputs=[track],
              device=q.device)  # fmt: skip


RETURN_THREADS = 256
"""Threads per trajectory of :func:`feature_returns` (CUDA; one on the CPU). At [256] features and
H = 16 each thread loads 16 reward features, all independent of one another."""


@wp.struct
class FeatureHead:
    """How :func:`feature_returns_kernel` reads a network's output off its last hidden features."""

    weight: wp.array2d[float]
    """The last (linear, one output) layer's weight, (1, W)."""
    bias: wp.array[float]
    """Its bias, (1,)."""
    hidden_bias: wp.array[float]
    """The last hidden layer's bias (W,), added to pending features (``act >= 0``)."""
    act: int
    """-1: the features are activations; else they are the last hidden layer's pending product
    (:func:`~.mlp.mlp_pending_features`), to which ``hidden_bias`` and this activation (an
    :data:`~.activations.ACTIVATION_IDS` value) are applied here."""


def feature_head(net: MLPWeights, pending: bool) -> FeatureHead:
    """:class:`FeatureHead` of ``net``, whose features are pending products or activations."""
    head = FeatureHead()
    head.weight, head.bias = net.layers[-1].weight, net.layers[-1].bias
    head.hidden_bias = net.layers[-2].bias if pending else head.bias
    head.act = ACTIVATION_IDS[net.activation] if pending else -1
    return head


@wp.func
def _feature(h_in: wp.array2d(dtype=Any), head: FeatureHead, row: int, c: int) -> float:
    """Column ``c`` of feature row ``row``, activated if pending (the head's weight not applied)."""
    x = float(h_in[row, c])
    if head.act >= 0:
        x = activate(head.act, x + head.hidden_bias[c])
    return x


@wp.func
def _sample_tracking(
    samples_in: wp.array4d[float],
    q0_in: wp.array2d[float],
    command_in: wp.array2d[float],
    b: int,
    s: int,
    k: int,
    inv_dt: float,
    lin_weight: float,
    ang_weight: float,
    sigma: float,
) -> float:
    """:func:`tracking_reward` of the state that step ``k`` of sample ``s`` ends in,
    ``z_{k+1} = (q_{k+1}, (q_{k+1} - q_k) / dt)`` (the finite differences of
    :func:`~.trajectory.finite_differences`; ``q_{k+1}`` is ``samples_in[b, s, k]``, ``q_0`` robot
    ``b``'s start)."""
    x = samples_in[b, s, k, BASE_X]
    y = samples_in[b, s, k, BASE_Y]
    yaw = samples_in[b, s, k, BASE_YAW]
    x0 = q0_in[b, BASE_X]
    y0 = q0_in[b, BASE_Y]
    yaw0 = q0_in[b, BASE_YAW]
    if k >= 1:
        x0 = samples_in[b, s, k - 1, BASE_X]
        y0 = samples_in[b, s, k - 1, BASE_Y]
        yaw0 = samples_in[b, s, k - 1, BASE_YAW]
    return tracking_reward(command_in[b, 0], command_in[b, 1], command_in[b, 2], (x - x0) * inv_dt,
                           (y - y0) * inv_dt, yaw, (yaw - yaw0) * inv_dt, lin_weight, ang_weight, sigma)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class SampledTrajectories:
    """What :func:`feature_returns` reads the tracking rewards off: the sampled joint-space
    trajectories, where they start and the robots' commands."""

    samples: wp.array4d[float]
    """``q_{1:H}`` of every sample, (B, S, H, 18)."""
    q0: wp.array2d[float]
    """The robots' current ``q_0``, (B, 18)."""
    command: wp.array2d[float]
    """The robots' heading-frame commands ``(v_x [m/s], v_y [m/s], yaw rate [rad/s])``, (B, 3)."""
    dt: float
    """Step of the finite differences [s]."""


@wp.kernel(enable_backward=False)
def feature_returns_kernel(
    reward_h_in: wp.array2d(dtype=Any),
    reward_head: FeatureHead,
    value_h_in: wp.array2d(dtype=Any),
    value_head: FeatureHead,
    tau_in: wp.array2d[float],
    torque_limit_in: wp.array[float],
    samples_in: wp.array4d[float],
    q0_in: wp.array2d[float],
    command_in: wp.array2d[float],
    n_steps: int,
    gamma: float,
    root_weight: float,
    squared: int,
    root_limit: float,
    torque_weight: float,
    inv_dt: float,
    track_lin: float,
    track_ang: float,
    track_sigma: float,
    # outputs
    returns_out: wp.array2d[float],
):
    """:func:`returns_kernel`'s return, less ``torque_weight`` times the joint torques' excess over
    their limits, ``sum_k sum_j max(|tau_k[6 + j]| - limit_j, 0)`` (skipped at weight 0), plus the
    tracking rewards ``sum_k gamma^k r_track(z_{k+1})`` of the sampled joint-space trajectories
    (:func:`_sample_tracking`; skipped where both tracking weights are 0), with the
    reward and value networks' last (linear, one output) layers applied here to their last hidden
    features, ``r_k = w . h_k + b`` (with pending features also the last hidden layer's bias and
    activation, :class:`FeatureHead`), and the root force ``||tau_k[:6]||`` taken from the
    torques: one block of :data:`RETURN_THREADS` threads per trajectory ``j = b * S + s``. The
    threads split the (step, column) products of all steps at once, so that each issues a few
    independent loads rather than a chain of one per step; then a block sum (and max of the root
    forces)."""
    j, t = wp.tid()
    n_t = wp.block_dim()
    n_s = returns_out.shape[1]
    n_bs = returns_out.shape[0] * n_s
    width_r = reward_h_in.shape[1]
    width_v = value_h_in.shape[1]
    ret = wp.float32(0.0)
    worst = wp.float32(0.0)
    # sum_k gamma^k w . h_k: each thread takes columns c and, where the width divides the block,
    # every (n_t / width)-th step of its one column, so the column's weight and bias load once and
    # gamma^k is a running product (no division or pow per term); four loads in flight
    c = t
    k0 = int(0)
    ks = int(1)
    if width_r <= n_t and n_t % width_r == 0:
        c = t % width_r
        k0 = t // width_r
        ks = n_t // width_r
    g1 = wp.pow(gamma, float(ks))
    g2 = g1 * g1
    g3 = g2 * g1
    g4 = g2 * g2
    while c < width_r:
        col = wp.float32(0.0)
        disc = wp.pow(gamma, float(k0))
        k = k0
        while k + 3 * ks < n_steps:
            h0 = _feature(reward_h_in, reward_head, k * n_bs + j, c)
            h1 = _feature(reward_h_in, reward_head, (k + ks) * n_bs + j, c)
            h2 = _feature(reward_h_in, reward_head, (k + 2 * ks) * n_bs + j, c)
            h3 = _feature(reward_h_in, reward_head, (k + 3 * ks) * n_bs + j, c)
            col += disc * ((h0 + g1 * h1) + (g2 * h2 + g3 * h3))
            disc *= g4
            k += 4 * ks
        while k < n_steps:
            col += disc * _feature(reward_h_in, reward_head, k * n_bs + j, c)
            disc *= g1
            k += ks
        ret += col * reward_head.weight[0, c]
        c += n_t
    k = t
    while k < n_steps:  # the steps' bias and root-force penalty
        p = k * n_bs + j
        f2 = wp.float32(0.0)
        for d in range(NROOT):
            f2 += tau_in[p, d] * tau_in[p, d]
        f = wp.sqrt(f2)
        worst = wp.max(worst, f)
        pen = f
        if squared != 0:
            pen = f2
        ret += wp.pow(gamma, float(k)) * reward_head.bias[0] - root_weight * pen
        if torque_weight != 0.0:
            excess = wp.float32(0.0)
            for d in range(NQ - NROOT):
                excess += wp.max(wp.abs(tau_in[p, NROOT + d]) - torque_limit_in[d], 0.0)
            ret -= torque_weight * excess
        if track_lin != 0.0 or track_ang != 0.0:
            ret += wp.pow(gamma, float(k)) * _sample_tracking(samples_in, q0_in, command_in, j // n_s, j % n_s, k,
                                                              inv_dt, track_lin, track_ang, track_sigma)  # fmt: skip
        k += n_t
    disc_h = wp.pow(gamma, float(n_steps))
    c = t
    while c < width_v:  # gamma^H V(z_H)
        ret += disc_h * _feature(value_h_in, value_head, j, c) * value_head.weight[0, c]
        c += n_t
    if t == 0:
        ret += disc_h * value_head.bias[0]
    total = wp.tile_sum(wp.tile(ret))
    top = wp.tile_max(wp.tile(worst))
    if t == 0:
        r = total[0]
        if top[0] > root_limit or not wp.isfinite(r):
            r = DISCARDED
        returns_out[j // n_s, j % n_s] = r


def feature_returns(
    reward_h: wp.array2d,
    reward: MLPWeights,
    value_h: wp.array2d,
    value: MLPWeights,
    tau: wp.array2d[float],
    terms: ReturnTerms,
    # outputs
    returns: wp.array2d[float],
    reward_pending: bool = False,
    value_pending: bool = False,
    sampled: SampledTrajectories | None = None,
) -> None:
    """Returns (B, S) from the reward's last hidden features (H*B*S, W_r) (step-major), the
    value's of the terminal states (B*S, W_v) and the torques (H*B*S, 18), whose first 6 are the
    root force; the two networks' last layers are applied here (:func:`feature_returns_kernel`).
    The features are activations (:func:`~.mlp.mlp_features`), or with ``reward_pending`` /
    ``value_pending`` the last hidden layer's product without its bias and activation
    (:func:`~.mlp.mlp_pending_features`), which are applied here too. ``terms`` weighs the root
    force ``tau[:, :6]`` and the joint torques' excess over their limits (:class:`ReturnTerms`); where
    it tracks, ``sampled`` gives the trajectories whose tracking rewards are added."""
    n_bs = returns.shape[0] * returns.shape[1]
    horizon = terms.horizon
    for name, net, h, rows in (("reward", reward, reward_h, horizon * n_bs), ("value", value, value_h, n_bs)):
        if net.out_dim != 1 or h.shape != (rows, net.dims[-2]):
            raise ValueError(f"feature_returns: the {name} network must end in one output and its features be "
                             f"({rows}, {net.dims[-2]}); got out_dim {net.out_dim}, features {h.shape}")  # fmt: skip
    for name, net, pending in (("reward", reward, reward_pending), ("value", value, value_pending)):
        if pending and len(net.layers) < 2:
            raise ValueError(f"feature_returns: pending {name} features need a hidden layer, got dims {net.dims}")
    if tau.shape != (horizon * n_bs, NQ):
        raise ValueError(f"feature_returns: tau must be ({horizon * n_bs}, {NQ}), got {tau.shape}")
    torque_limit = _placeholder((NQ - NROOT,), returns.device) if terms.torque_limit is None else terms.torque_limit
    dev = returns.device
    tracking = terms.tracking if terms.tracks else NO_TRACKING
    if terms.tracks:
        if sampled is None:
            raise ValueError("feature_returns: tracking needs the sampled trajectories (sampled=SampledTrajectories)")
        b, s = returns.shape
        if sampled.samples.shape != (b, s, horizon, NQ) or sampled.q0.shape != (b, NQ) or not sampled.dt > 0.0:
            raise ValueError(f"feature_returns: sampled trajectories must be ({b}, {s}, {horizon}, {NQ}) from q0 "
                             f"({b}, {NQ}) with dt > 0, got {sampled.samples.shape}, {sampled.q0.shape}, "
                             f"dt {sampled.dt}")  # fmt: skip
        _check_command(sampled.command, b, "feature_returns")
        track_inputs = [sampled.samples, sampled.q0, sampled.command]
        inv_dt = 1.0 / float(sampled.dt)
    else:
        unread = ((1, 1, 1, NQ), (1, NQ), (1, COMMAND_DIM))
        track_inputs = [_placeholder(shape, dev) for shape in unread]
        inv_dt = 1.0
    wp.launch_tiled(
        feature_returns_kernel,
        dim=(n_bs,),
        inputs=[reward_h, feature_head(reward, reward_pending), value_h, feature_head(value, value_pending), tau,
                torque_limit, *track_inputs, *terms.root_args(), float(terms.torque_weight), inv_dt,
                *tracking.args()],
        outputs=[returns],
        block_dim=RETURN_THREADS,
        device=returns.device,
    )  # fmt: skip
