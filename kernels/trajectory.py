"""Trajectory kernels of the planners, each beside its launcher: finite differences (with the
networks' inputs), actuator, reward/value inputs, the Dreamer rollout's records and the applied
command. The returns are in :mod:`.returns`, the reward's torque layer in :mod:`.torque_layer`.

Point layout: the trajectory points of all robots and samples form the rows of (P, ...) arrays
with ``P = H * B * S`` and row ``p = k * (B * S) + b * S + s`` (step-major, so one step of every
rollout is a contiguous block, as the forward rollout produces them).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import warp as wp

from .cem import GaussianDraw, draw_window
from .lagrangian import NQ, NROOT, NU, InputStats, store_inputs
from .mlp import MLPWeights


@wp.func
def _samples_to(samples_in: wp.array4d[float], g: GaussianDraw, drawn: int, b: int, s: int, k: int, d: int):
    """``(q_{k-1}, q_k, q_{k+1})`` of sample ``s`` (entries of steps before 1 are 0): read, or with
    ``drawn`` drawn here (:func:`~.cem.draw_window`)."""
    if drawn != 0:
        return draw_window(g, b, s, k, d)
    out = wp.vec3(0.0)
    for i in range(3):
        if k - 2 + i >= 0:
            out[i] = samples_in[b, s, k - 2 + i, d]
    return out


@wp.kernel(enable_backward=False)
def inverse_points_kernel(
    samples_in: wp.array4d[float],
    g: GaussianDraw,
    drawn: int,
    q0_in: wp.array2d[float],
    qdot0_in: wp.array2d[float],
    dt: float,
    st: InputStats,
    z_mean_in: wp.array[float],
    z_std_in: wp.array[float],
    value_mean_in: wp.array[float],
    value_std_in: wp.array[float],
    # outputs
    samples_out: wp.array4d[float],
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
    qddot_out: wp.array2d[float],
    x_mass_out: wp.array2d(dtype=Any),
    t_mass_out: wp.array2d(dtype=Any),
    x_pot_out: wp.array2d(dtype=Any),
    x_force_out: wp.array2d(dtype=Any),
    x_z_out: wp.array2d(dtype=Any),
    x_value_out: wp.array2d(dtype=Any),
):
    """Operator F on sampled ``q_{1:H}`` with ``q_0`` and ``q_{-1} = q_0 - dt qdot_0``: points
    k = 0..H-1 get ``(q_k, (q_k - q_{k-1})/dt, (q_{k+1} - 2 q_k + q_{k-1})/dt^2)``, and with them
    the standardised inputs of the networks that read them: the Lagrangian networks'
    (:func:`~.lagrangian.store_inputs`) and the state columns ``z_k = [q_k, qdot_k]`` of the
    reward's (``x_z_out``, (P, 36)); the terminal state ``z_H = (q_H, (q_H - q_{H-1})/dt)``
    goes, standardised, to the value's input ``x_value_out`` (B*S, 36). One thread per (robot,
    sample, step, coordinate), so that neighbouring threads touch neighbouring floats. With
    ``drawn`` the samples are not read but drawn from ``g`` (each thread draws the three it
    needs, in one pass over their white draws) and written to ``samples_out``, which saves the
    sampling launch."""
    b, s, k, d = wp.tid()
    n_s = samples_in.shape[1]
    n_h = samples_in.shape[2]
    j = b * n_s + s
    p = k * (samples_in.shape[0] * n_s) + j
    inv_dt = 1.0 / dt
    q0 = q0_in[b, d]
    window = _samples_to(samples_in, g, drawn, b, s, k, d)
    qk = q0
    qm = q0 - dt * qdot0_in[b, d]
    if k >= 1:
        qk = window[1]
        qm = q0
    if k >= 2:
        qm = window[0]
    qn = window[2]
    if drawn != 0:
        samples_out[b, s, k, d] = qn
    vk = (qk - qm) * inv_dt
    if k == 0:
        vk = qdot0_in[b, d]
    q_out[p, d] = qk
    qdot_out[p, d] = vk
    qddot_out[p, d] = (qn - 2.0 * qk + qm) * inv_dt * inv_dt
    store_inputs(p, d, qk, vk, st, x_mass_out, t_mass_out, x_pot_out, x_force_out)
    x_z_out[p, d] = x_z_out.dtype((qk - z_mean_in[d]) / z_std_in[d])
    x_z_out[p, NQ + d] = x_z_out.dtype((vk - z_mean_in[NQ + d]) / z_std_in[NQ + d])
    if k == n_h - 1:
        vn = (qn - qk) * inv_dt
        x_value_out[j, d] = x_value_out.dtype((qn - value_mean_in[d]) / value_std_in[d])
        x_value_out[j, NQ + d] = x_value_out.dtype((vn - value_mean_in[NQ + d]) / value_std_in[NQ + d])


@dataclasses.dataclass(frozen=True)
class PointInputs:
    """Where :func:`finite_differences` writes the networks' standardised inputs of the points
    (float32 or float16 arrays, as their first layers read them)."""

    stats: InputStats
    """The Lagrangian networks' standardisation (:func:`~.lagrangian.input_stats`)."""
    lagrangian: tuple[wp.array2d, wp.array2d, wp.array2d, wp.array2d]
    """``(x_mass, t_mass, x_pot, x_force)``, (P, 18 / 18 / 18 / 36), as
    :meth:`~.lagrangian.LagrangianWorkspace.point_inputs` hands them out."""
    reward: MLPWeights
    reward_z: wp.array2d
    """The reward's state input columns (P, 36) (the ``[:36]`` of its standardisation)."""
    value: MLPWeights
    value_x: wp.array2d
    """The value's input (B*S, 36), of the terminal states."""


def finite_differences(
    samples: wp.array4d[float],
    q0: wp.array2d[float],
    qdot0: wp.array2d[float],
    dt: float,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    qddot: wp.array2d[float],
    inputs: PointInputs,
    draw: GaussianDraw | None = None,
) -> None:
    """Operator F on samples (B, S, H, 18) from (q0, qdot0) (B, 18): points (H*B*S, 18) and the
    networks' inputs (:class:`PointInputs`), in one launch. With ``draw`` (a
    :func:`~.cem.gaussian_draw` of S samples of shape (B, H, 18)) the samples are drawn in the same
    launch and written to ``samples``: the values :func:`~.cem.sample` would draw (without
    advancing the seed)."""
    b, s, h, _ = samples.shape
    p = h * b * s
    shapes = {
        "q": (q, (p, NQ)),
        "qdot": (qdot, (p, NQ)),
        "qddot": (qddot, (p, NQ)),
        "reward_z": (inputs.reward_z, (p, 2 * NQ)),
        "value_x": (inputs.value_x, (b * s, 2 * NQ)),
    }
    for name, (a, shape) in shapes.items():
        if a.shape != shape:
            raise ValueError(f"finite_differences: {name} must have shape {shape}, got {a.shape}")
    if inputs.reward.in_dim < 2 * NQ or inputs.value.in_dim != 2 * NQ:
        raise ValueError("finite_differences: the reward's input must start with z = [q, qdot] and the value's be z")
    if draw is not None and (draw.mu.shape != (b, h, NQ) or draw.n_samples != s):
        raise ValueError(f"finite_differences: draw must be of {s} samples of shape {(b, h, NQ)}, got "
                         f"{draw.n_samples} of {draw.mu.shape}")  # fmt: skip
    wp.launch(
        inverse_points_kernel,
        dim=(b, s, h, NQ),
        inputs=[samples, GaussianDraw() if draw is None else draw, int(draw is not None), q0, qdot0, float(dt)]
        + [inputs.stats, inputs.reward.in_mean, inputs.reward.in_std, inputs.value.in_mean, inputs.value.in_std],
        outputs=[samples, q, qdot, qddot, *inputs.lagrangian, inputs.reward_z, inputs.value_x],
        device=samples.device,
    )


@wp.func
def actuator(a: float, q: float, qdot: float, q_default: float, kp: float, kd: float, scale: float, limit: float):
    """PD actuator: ``u = clip(Kp (q_default + scale a - q) - Kd qdot, +-limit)``."""
    u = kp * (q_default + scale * a - q) - kd * qdot
    return wp.clamp(u, -limit, limit)


@wp.kernel(enable_backward=False)
def actuator_kernel(
    a_in: wp.array2d[float],
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    q_default_in: wp.array[float],
    limit_in: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    # outputs
    u_out: wp.array2d[float],
):
    j, i = wp.tid()
    u_out[j, i] = actuator(
        a_in[j, i], q_in[j, NROOT + i], qdot_in[j, NROOT + i], q_default_in[i], kp, kd, scale, limit_in[i]
    )


def actuator_torques(
    a: wp.array2d[float],
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    *,
    q_default: wp.array[float],
    limit: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    u: wp.array2d[float],
) -> None:
    """PD actuator torques u (N, 12) of actions a (N, 12) in states (q, qdot) (N, 18)."""
    wp.launch(actuator_kernel, dim=(a.shape[0], NU),
              inputs=[a, q, qdot, q_default, limit, float(kp), float(kd), float(scale)], outputs=[u],
              device=a.device)  # fmt: skip


@wp.kernel(enable_backward=False)
def sampled_actuator_kernel(
    samples_in: wp.array4d[float],
    step: int,
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    q_default_in: wp.array[float],
    limit_in: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    # outputs
    u_out: wp.array2d[float],
):
    """Torques of the sampled actions ``a_step`` of every rollout row ``j = b * S + s``."""
    j, i = wp.tid()
    n_s = samples_in.shape[1]
    b = j // n_s
    s = j - b * n_s
    a = samples_in[b, s, step, i]
    u_out[j, i] = actuator(a, q_in[j, NROOT + i], qdot_in[j, NROOT + i], q_default_in[i], kp, kd, scale, limit_in[i])


def sampled_actuator_torques(
    samples: wp.array4d[float],
    step: int,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    *,
    q_default: wp.array[float],
    limit: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    u: wp.array2d[float],
) -> None:
    """PD torques (B*S, 12) of the sampled actions ``samples[:, :, step]`` (samples (B, S, H, 12))."""
    wp.launch(sampled_actuator_kernel, dim=(q.shape[0], NU),
              inputs=[samples, int(step), q, qdot, q_default, limit, float(kp), float(kd), float(scale)],
              outputs=[u], device=q.device)  # fmt: skip


@wp.kernel(enable_backward=False)
def reward_inputs_kernel(
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    u_in: wp.array2d[float],
    u_offset: int,
    row_offset: int,
    mean_in: wp.array[float],
    std_in: wp.array[float],
    # outputs
    x_out: wp.array2d(dtype=Any),
    root_out: wp.array[float],
):
    """Standardised reward input ``cat([q, qdot, u])`` with ``u = u_in[:, u_offset:]`` into row
    ``p`` (float32 or float16 ``x_out``); ``root_out[row_offset + p] = ||u_in[p, :u_offset]||``
    (the root force when ``u_in`` is tau, zero otherwise). One thread per (row, coordinate)."""
    p, i = wp.tid()
    x_out[p, i] = x_out.dtype((q_in[p, i] - mean_in[i]) / std_in[i])
    x_out[p, NQ + i] = x_out.dtype((qdot_in[p, i] - mean_in[NQ + i]) / std_in[NQ + i])
    if i < NU:
        x_out[p, 2 * NQ + i] = x_out.dtype((u_in[p, u_offset + i] - mean_in[2 * NQ + i]) / std_in[2 * NQ + i])
    if i == 0:
        acc = wp.float32(0.0)
        for c in range(u_offset):
            acc += u_in[p, c] * u_in[p, c]
        root_out[row_offset + p] = wp.sqrt(acc)


def reward_inputs(
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    u: wp.array2d[float],
    u_offset: int,
    row_offset: int,
    mean: wp.array[float],
    std: wp.array[float],
    x: wp.array2d[float],
    root: wp.array[float],
) -> None:
    """Standardised reward-network inputs (P, 48) and root-force norms (into ``root[row_offset:]``)."""
    wp.launch(reward_inputs_kernel, dim=(q.shape[0], NQ),
              inputs=[q, qdot, u, int(u_offset), int(row_offset), mean, std], outputs=[x, root],
              device=q.device)  # fmt: skip


@wp.kernel(enable_backward=False)
def state_inputs_kernel(
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    mean_in: wp.array[float],
    std_in: wp.array[float],
    # outputs
    x_out: wp.array2d(dtype=Any),
):
    """Standardised network input ``z = cat([q, qdot])`` (float32 or float16 ``x_out``)."""
    p, i = wp.tid()
    x_out[p, i] = x_out.dtype((q_in[p, i] - mean_in[i]) / std_in[i])
    x_out[p, NQ + i] = x_out.dtype((qdot_in[p, i] - mean_in[NQ + i]) / std_in[NQ + i])


def state_inputs(
    q: wp.array2d[float], qdot: wp.array2d[float], mean: wp.array[float], std: wp.array[float], x: wp.array2d[float]
) -> None:
    """Standardised network inputs (N, 36) of states (q, qdot) (N, 18)."""
    wp.launch(state_inputs_kernel, dim=(q.shape[0], NQ), inputs=[q, qdot, mean, std], outputs=[x], device=q.device)


@wp.kernel(enable_backward=False)
def broadcast_state_kernel(
    q0_in: wp.array2d[float],
    qdot0_in: wp.array2d[float],
    n_samples: int,
    # outputs
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
):
    """Rollout rows ``j = b * S + s`` start from robot b's state."""
    j, i = wp.tid()
    b = j // n_samples
    q_out[j, i] = q0_in[b, i]
    qdot_out[j, i] = qdot0_in[b, i]


def broadcast_state(
    q0: wp.array2d[float], qdot0: wp.array2d[float], samples: int, q: wp.array2d[float], qdot: wp.array2d[float]
) -> None:
    """Rollout start states (B*S, 18) from the robots' states (B, 18)."""
    wp.launch(broadcast_state_kernel, dim=(q.shape[0], NQ), inputs=[q0, qdot0, int(samples)], outputs=[q, qdot],
              device=q.device)  # fmt: skip


@wp.kernel(enable_backward=False)
def record_rollout_kernel(
    q_in: wp.array2d[float],
    a_in: wp.array2d[float],
    q_step: int,
    a_step: int,
    # outputs
    q_traj_out: wp.array3d[float],
    a_traj_out: wp.array3d[float],
):
    """Store a state at ``q_step`` and an action at ``a_step`` of the Dreamer rollout (a negative
    step stores nothing)."""
    b, i = wp.tid()
    if q_step >= 0:
        q_traj_out[b, q_step, i] = q_in[b, i]
    if a_step >= 0 and i < NU:
        a_traj_out[b, a_step, i] = a_in[b, i]


def record_rollout(
    q: wp.array2d[float],
    a: wp.array2d[float],
    q_step: int,
    a_step: int,
    q_traj: wp.array3d[float],
    a_traj: wp.array3d[float],
) -> None:
    """``q_traj[:, q_step] = q`` (B, 18) and ``a_traj[:, a_step] = a`` (B, 12); a negative step
    skips that one. Steps past the horizon are an error."""
    h = q_traj.shape[1]
    if q_step >= h or a_step >= a_traj.shape[1]:
        raise ValueError(f"rollout steps ({q_step}, {a_step}) out of range for horizon {h}")
    wp.launch(record_rollout_kernel, dim=(q.shape[0], NQ), inputs=[q, a, int(q_step), int(a_step)],
              outputs=[q_traj, a_traj], device=q.device)  # fmt: skip


@wp.kernel(enable_backward=False)
def first_point_kernel(
    mu_in: wp.array3d[float],
    q0_in: wp.array2d[float],
    qdot0_in: wp.array2d[float],
    dt: float,
    # outputs
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
    qddot_out: wp.array2d[float],
):
    """Point k = 0 of the planned mean: ``(q_0, qdot_0, (q_1 - q_0 - dt qdot_0)/dt^2)``."""
    b, d = wp.tid()
    q0 = q0_in[b, d]
    v0 = qdot0_in[b, d]
    q_out[b, d] = q0
    qdot_out[b, d] = v0
    qddot_out[b, d] = (mu_in[b, 0, d] - q0 - dt * v0) / (dt * dt)


def first_point(
    mu: wp.array3d[float],
    q0: wp.array2d[float],
    qdot0: wp.array2d[float],
    dt: float,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    qddot: wp.array2d[float],
) -> None:
    """Point k = 0 (B, 18) of the planned joint-space mean mu (B, H, 18)."""
    wp.launch(first_point_kernel, dim=(q0.shape[0], NQ), inputs=[mu, q0, qdot0, float(dt)],
              outputs=[q, qdot, qddot], device=q0.device)  # fmt: skip


@wp.kernel(enable_backward=False)
def inverse_command_kernel(
    mu_in: wp.array3d[float],
    q0_in: wp.array2d[float],
    qdot0_in: wp.array2d[float],
    tau_in: wp.array2d[float],
    kp: float,
    kd: float,
    pd_inversion: int,
    # outputs
    target_out: wp.array2d[float],
    u_out: wp.array2d[float],
    root_out: wp.array2d[float],
):
    """Joint target of the first planned step: the planned angles ``q_1``, or the exact PD
    inversion of the planned torque, ``q + (u + Kd qdot) / Kp``."""
    b, i = wp.tid()
    u = tau_in[b, NROOT + i]
    u_out[b, i] = u
    if pd_inversion != 0:
        target_out[b, i] = q0_in[b, NROOT + i] + (u + kd * qdot0_in[b, NROOT + i]) / kp
    else:
        target_out[b, i] = mu_in[b, 0, NROOT + i]
    if i < NROOT:
        root_out[b, i] = tau_in[b, i]


def inverse_command(
    mu: wp.array3d[float],
    q0: wp.array2d[float],
    qdot0: wp.array2d[float],
    tau: wp.array2d[float],
    *,
    kp: float,
    kd: float,
    pd_inversion: bool,
    target: wp.array2d[float],
    u: wp.array2d[float],
    root: wp.array2d[float],
) -> None:
    """Joint targets, torques (B, 12) and root forces (B, 6) of the first planned step."""
    wp.launch(inverse_command_kernel, dim=(q0.shape[0], NU),
              inputs=[mu, q0, qdot0, tau, float(kp), float(kd), int(pd_inversion)], outputs=[target, u, root],
              device=q0.device)  # fmt: skip


@wp.kernel(enable_backward=False)
def forward_command_kernel(
    mu_in: wp.array3d[float],
    q0_in: wp.array2d[float],
    qdot0_in: wp.array2d[float],
    q_default_in: wp.array[float],
    limit_in: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    # outputs
    target_out: wp.array2d[float],
    u_out: wp.array2d[float],
):
    """Joint target ``q_default + scale a_0`` of the first planned action, and its torque."""
    b, i = wp.tid()
    a = mu_in[b, 0, i]
    target_out[b, i] = q_default_in[i] + scale * a
    u_out[b, i] = actuator(a, q0_in[b, NROOT + i], qdot0_in[b, NROOT + i], q_default_in[i], kp, kd, scale, limit_in[i])


def forward_command(
    mu: wp.array3d[float],
    q0: wp.array2d[float],
    qdot0: wp.array2d[float],
    *,
    q_default: wp.array[float],
    limit: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    target: wp.array2d[float],
    u: wp.array2d[float],
) -> None:
    """Joint targets and torques (B, 12) of the first planned action of mu (B, H, 12)."""
    wp.launch(forward_command_kernel, dim=(q0.shape[0], NU),
              inputs=[mu, q0, qdot0, q_default, limit, float(kp), float(kd), float(scale)], outputs=[target, u],
              device=q0.device)  # fmt: skip


@wp.kernel(enable_backward=False)
def split_state_kernel(
    z_in: wp.array2d[float],
    # outputs
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
):
    b, i = wp.tid()
    q_out[b, i] = z_in[b, i]
    qdot_out[b, i] = z_in[b, NQ + i]


def split_state(z: wp.array2d[float], q: wp.array2d[float], qdot: wp.array2d[float]) -> None:
    """``(q, qdot) = (z[:, :18], z[:, 18:])``."""
    wp.launch(split_state_kernel, dim=(z.shape[0], NQ), inputs=[z], outputs=[q, qdot], device=z.device)
