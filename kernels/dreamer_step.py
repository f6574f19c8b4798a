"""The Dreamer rollout of a few robots in one launch per step (the small-batch fast path).

One step of Algorithm 1 (``a_k = pi(z_k)``, ``z_{k+1} = d(z_k, a_k)``) over B robots is, layer by
layer, about 25 launches of a handful of rows each (:func:`.lagrangian.forward_step` and the
policy network); their latency, not their work, sets its time. :func:`dreamer_terms` evaluates all
four networks of a step in one launch of ``4 B`` blocks (:mod:`.block_mlp`), one block per
(robot, network):

- mass: primal and tangent along ``qdot``, ``Mdot qdot`` and the adjoint of ``K = 1/2 qdot^T M
  qdot`` (``dK/dx``, seed scaled by :func:`.lagrangian.seed_scale`), as :func:`.lagrangian.lagrangian_terms`;
- potential: hidden forward and the adjoint of V (``dV/dx``);
- force: ``H(q, qdot)``;
- policy: ``a = pi(z)``, the PD actuator's torques ``u``, and the rollout record (``q_k``, ``a_k``).

The terms land in a :class:`.lagrangian.LagrangianWorkspace`, whose solve
(:func:`.lagrangian.forward_solve`) then advances the state. Float32 throughout.
"""

from __future__ import annotations

import functools

import warp as wp

from .activations import sigmoid, softplus
from .block_mlp import (
    BlockLayout,
    PackedMLP,
    block_layout,
    block_mlp_forward,
    block_mlp_reverse,
    block_sync,
    pack_mlp,
    shared_row,
)
from .lagrangian import NQ, NROOT, NU, LagrangianWeights, LagrangianWorkspace, _lower
from .mlp import MLPWeights
from .trajectory import actuator

ROLES = 4
"""Blocks per robot: mass, potential, force, policy networks."""
BLOCK_DIM = 512
"""Threads per block on CUDA (the CPU runs each block as one thread): the fastest of 128-1024 on an
H100 for B <= 16 (1024 was 7% faster at B = 64)."""
FUSED_MIN_ROBOTS = 16
FUSED_MAX_ROBOTS = 64
"""``dreamer_step="auto"`` on CUDA fuses the step for FUSED_MIN_ROBOTS <= B <= FUSED_MAX_ROBOTS,
where it measured faster (H100, [256, 256] networks, ``scripts/bench_dreamer.py``: 1.16x at B=16,
1.5x at B=64). Below, one block per network streams all of its weights through one SM and is
latency-bound (0.75x at B=1: 1.25 ms against 0.93 ms at H=16), where the per-layer SIMT launches
spread each layer over every SM; above, the layer path's shared GEMMs read each weight once for
all robots (0.4x at B=128). On the CPU the fused step is always used (5.2x faster than the layer
path at B=1 with [16, 16] networks and H=4, ``bench_dreamer.py --quick``)."""
MAX_WIDTH = 512
"""Widest layer (input, hidden or output) the fused step takes; wider networks run layer by layer."""


@wp.struct
class DreamerModel:
    """The networks of one Dreamer step and the actuator, bundled for :func:`dreamer_terms`."""

    mass: PackedMLP
    potential: PackedMLP
    force: PackedMLP
    policy: PackedMLP
    full: int
    """1: full mass factor (18 -> 171); 0: diagonal (18 -> 18)."""
    lay: BlockLayout
    q_default: wp.array[float]
    """Default joint angles [rad], shape (12,)."""
    torque_limit: wp.array[float]
    """Joint torque limits [N m], shape (12,)."""
    kp: float
    kd: float
    action_scale: float


@wp.struct
class DreamerTerms:
    """Outputs of :func:`dreamer_terms`: the Lagrangian terms of the workspace, the torques, the record."""

    o: wp.array2d[float]
    mdv: wp.array2d[float]
    gk: wp.array2d[float]
    gk_scale: wp.array[float]
    gv: wp.array2d[float]
    h: wp.array2d[float]
    u: wp.array2d[float]
    """Actuator torques of the policy's action [N m], (B, 12)."""
    q_rl: wp.array3d[float]
    """Rollout states, (B, H, 18): ``q_rl[:, k - 1] = q_k``."""
    a_rl: wp.array3d[float]
    """Rollout actions, (B, H, 12): ``a_rl[:, k] = a_k``."""


def use_fused(dynamics: LagrangianWeights, policy: MLPWeights, num_robots: int, device) -> bool:
    """The ``dreamer_step="auto"`` choice for ``num_robots`` robots on ``device``."""
    if not fused_supported(dynamics, policy):
        return False
    if not wp.get_device(device).is_cuda:
        return True
    return FUSED_MIN_ROBOTS <= num_robots <= FUSED_MAX_ROBOTS


def fused_supported(dynamics: LagrangianWeights, policy: MLPWeights) -> bool:
    """Whether these networks fit the fused step (every layer at most :data:`MAX_WIDTH` wide)."""
    nets = (dynamics.mass, dynamics.potential, dynamics.force, policy)
    return max(max(n.dims) for n in nets) <= MAX_WIDTH


class DreamerStep:
    """Packed weights and scratch of the fused Dreamer step for ``num_robots`` robots.

    Args:
        dynamics: Lagrangian dynamics weights.
        policy: Dreamer policy weights (36 -> 12).
        num_robots: B.
        q_default: Default joint angles, Warp array (12,).
        torque_limit: Torque limits, Warp array (12,).
        kp, kd, action_scale: PD actuator of the policy's actions.
        block_dim: Threads per block on CUDA (a multiple of 32; the CPU runs a block as one thread).
    """

    def __init__(
        self,
        dynamics: LagrangianWeights,
        policy: MLPWeights,
        num_robots: int,
        q_default: wp.array,
        torque_limit: wp.array,
        kp: float,
        kd: float,
        action_scale: float,
        block_dim: int = BLOCK_DIM,
    ):
        if block_dim < 32 or block_dim % 32 != 0 or block_dim > 1024:
            raise ValueError(f"block_dim must be a multiple of 32 in [32, 1024], got {block_dim}")
        if not fused_supported(dynamics, policy):
            raise ValueError(f"the fused Dreamer step takes layers up to {MAX_WIDTH} wide")
        if (policy.in_dim, policy.out_dim) != (2 * NQ, NU):
            raise ValueError(f"policy network must map {2 * NQ} -> {NU}, got {policy.dims}")
        nets = (dynamics.mass, dynamics.potential, dynamics.force, policy)
        width = max(max(n.dims) for n in nets)
        depth = max(len(n.layers) for n in nets) - 1
        m = DreamerModel()
        m.mass, m.potential, m.force, m.policy = (pack_mlp(n) for n in nets)
        m.full = int(dynamics.mass_kind == "full")
        m.lay, row = block_layout(width, depth)
        m.q_default, m.torque_limit = q_default, torque_limit
        m.kp, m.kd, m.action_scale = float(kp), float(kd), float(action_scale)
        self.model = m
        self.num_robots = int(num_robots)
        self.block_dim = int(block_dim)
        self.device = q_default.device
        # the CPU's block scratch rows (CUDA blocks keep theirs in shared memory)
        rows = ROLES * self.num_robots if not self.device.is_cuda else 1
        self.scratch = wp.zeros((rows, row), dtype=float, device=self.device)


@wp.func
def _seed_scale(buf: wp.array[float], v: int) -> float:
    """:func:`.lagrangian.seed_scale` of the qdot at ``buf[v:v + 18]``."""
    c = wp.float32(1.0)
    for i in range(NQ):
        c += buf[v + i] * buf[v + i]
    s = wp.float32(1.0)
    while s < c and s < 1.0e30:
        s *= 2.0
    return s


# --------------------------------------------------------------------------------------------
# Roles (one block each; every lane calls them, so that the barriers inside line up)


@wp.func
def _mass_role(
    m: DreamerModel, q_in: wp.array2d[float], qdot_in: wp.array2d[float], b: int, buf: wp.array[float], lane: int,
    lanes: int, out: DreamerTerms,
):  # fmt: skip
    net = m.mass
    lay = m.lay
    w = lay.width
    v = lay.extra  # qdot, read by the heads' loops
    i = lane
    while i < NQ:
        vi = qdot_in[b, i]
        buf[lay.x + i] = (q_in[b, i] - net.in_mean[i]) / net.in_std[i]
        buf[lay.x + w + i] = vi / net.in_std[i]
        buf[v + i] = vi
        i += lanes
    block_sync()
    block_mlp_forward(net, lay, buf, 0, 1, lane, lanes)
    o = lay.out
    do = lay.out + w
    seed = lay.x  # the inputs are spent; the seed (<= 171 floats) fits their 2 * width
    aux = lay.g  # w = L^T v and wdot = Ldot^T v (the adjoint's ping-pong is not in use yet)
    scale = _seed_scale(buf, v)
    inv = 1.0 / scale
    if m.full != 0:
        j = lane
        while j < NQ:
            oj = buf[o + j]
            vj = buf[v + j]
            sw = softplus(oj) * vj
            swd = sigmoid(oj) * buf[do + j] * vj
            for ii in range(j + 1, NQ):
                c = _lower(ii, j)
                vi = buf[v + ii]
                sw += buf[o + c] * vi
                swd += buf[do + c] * vi
            buf[aux + j] = sw
            buf[aux + NQ + j] = swd
            j += lanes
        block_sync()
        i = lane
        while i < NQ:
            oi = buf[o + i]
            gi = sigmoid(oi)
            vi = buf[v + i]
            wi = buf[aux + i]
            acc = gi * buf[do + i] * wi + softplus(oi) * buf[aux + NQ + i]
            buf[seed + i] = vi * wi * gi * inv
            for jj in range(i):
                c = _lower(i, jj)
                wj = buf[aux + jj]
                acc += buf[do + c] * wj + buf[o + c] * buf[aux + NQ + jj]
                buf[seed + c] = vi * wj * inv
            out.mdv[b, i] = acc
            i += lanes
    else:
        i = lane
        while i < NQ:
            vi = buf[v + i]
            g = sigmoid(buf[o + i])
            out.mdv[b, i] = g * buf[do + i] * vi
            buf[seed + i] = 0.5 * vi * vi * g * inv
            i += lanes
    k = lane
    while k < out.o.shape[1]:
        out.o[b, k] = buf[o + k]
        k += lanes
    if lane == 0:
        out.gk_scale[b] = scale
    block_sync()
    block_mlp_reverse(net, lay, buf, seed, lay.out, lane, lanes)
    i = lane
    while i < NQ:
        out.gk[b, i] = buf[lay.out + i]
        i += lanes


@wp.func
def _potential_role(
    m: DreamerModel, q_in: wp.array2d[float], b: int, buf: wp.array[float], lane: int, lanes: int,
    out: DreamerTerms,
):  # fmt: skip
    net = m.potential
    lay = m.lay
    i = lane
    while i < NQ:
        buf[lay.x + i] = (q_in[b, i] - net.in_mean[i]) / net.in_std[i]
        i += lanes
    block_sync()
    block_mlp_forward(net, lay, buf, 1, 0, lane, lanes)
    if lane == 0:
        buf[lay.x] = 1.0  # unit seed on V
    block_sync()
    block_mlp_reverse(net, lay, buf, lay.x, lay.out, lane, lanes)
    i = lane
    while i < NQ:
        out.gv[b, i] = buf[lay.out + i]
        i += lanes


@wp.func
def _state_inputs(net: PackedMLP, lay: BlockLayout, q_in: wp.array2d[float], qdot_in: wp.array2d[float], b: int,
                  buf: wp.array[float], lane: int, lanes: int):  # fmt: skip
    i = lane
    while i < NQ:
        buf[lay.x + i] = (q_in[b, i] - net.in_mean[i]) / net.in_std[i]
        buf[lay.x + NQ + i] = (qdot_in[b, i] - net.in_mean[NQ + i]) / net.in_std[NQ + i]
        i += lanes
    block_sync()


@wp.func
def _force_role(
    m: DreamerModel, q_in: wp.array2d[float], qdot_in: wp.array2d[float], b: int, buf: wp.array[float], lane: int,
    lanes: int, out: DreamerTerms,
):  # fmt: skip
    _state_inputs(m.force, m.lay, q_in, qdot_in, b, buf, lane, lanes)
    block_mlp_forward(m.force, m.lay, buf, 0, 0, lane, lanes)
    i = lane
    while i < NQ:
        out.h[b, i] = buf[m.lay.out + i]
        i += lanes


@wp.func
def _policy_role(
    m: DreamerModel, q_in: wp.array2d[float], qdot_in: wp.array2d[float], step: int, b: int,
    buf: wp.array[float], lane: int, lanes: int, out: DreamerTerms,
):  # fmt: skip
    _state_inputs(m.policy, m.lay, q_in, qdot_in, b, buf, lane, lanes)
    block_mlp_forward(m.policy, m.lay, buf, 0, 0, lane, lanes)
    i = lane
    while i < NQ:
        if i < NU:
            a = buf[m.lay.out + i]
            j = NROOT + i
            out.u[b, i] = actuator(a, q_in[b, j], qdot_in[b, j], m.q_default[i], m.kp, m.kd, m.action_scale,
                                   m.torque_limit[i])  # fmt: skip
            out.a_rl[b, step, i] = a
        if step >= 1:
            out.q_rl[b, step - 1, i] = q_in[b, i]
        i += lanes


@functools.cache
def _terms_kernel(block_dim: int):
    @wp.kernel(enable_backward=False, module="unique", launch_bounds=block_dim, name=f"dreamer_terms_{block_dim}")
    def dreamer_terms_kernel(
        m: DreamerModel,
        q_in: wp.array2d[float],
        qdot_in: wp.array2d[float],
        step: int,
        lanes: int,
        scratch: wp.array2d[float],
        # outputs
        out: DreamerTerms,
    ):
        blk, lane = wp.tid()
        b = blk // ROLES
        role = blk - b * ROLES
        buf = shared_row(scratch, blk, m.lay.size)
        if role == 0:
            _mass_role(m, q_in, qdot_in, b, buf, lane, lanes, out)
        elif role == 1:
            _potential_role(m, q_in, b, buf, lane, lanes, out)
        elif role == 2:
            _force_role(m, q_in, qdot_in, b, buf, lane, lanes, out)
        else:
            _policy_role(m, q_in, qdot_in, step, b, buf, lane, lanes, out)

    return dreamer_terms_kernel


def dreamer_terms(
    step_ws: DreamerStep,
    ws: LagrangianWorkspace,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    step: int,
    u: wp.array2d[float],
    q_rl: wp.array3d[float],
    a_rl: wp.array3d[float],
) -> None:
    """Fill the Lagrangian terms of ``ws`` (as :func:`.lagrangian.lagrangian_terms`), the policy's
    torques ``u`` (B, 12), ``a_rl[:, step]`` and (step >= 1) ``q_rl[:, step - 1] = q`` for states
    (q, qdot) (B, 18), in one launch."""
    rows = step_ws.num_robots
    if q.shape != (rows, NQ) or qdot.shape != (rows, NQ) or u.shape != (rows, NU):
        raise ValueError(f"q, qdot must be ({rows}, {NQ}) and u ({rows}, {NU}); got {q.shape}, {qdot.shape}, {u.shape}")
    if ws.rows < rows:
        raise ValueError(f"workspace holds {ws.rows} rows, the fused step needs {rows}")
    if not 0 <= step < q_rl.shape[1]:
        raise ValueError(f"step {step} outside the rollout's {q_rl.shape[1]} steps")
    out = DreamerTerms()
    out.o, out.mdv, out.gk, out.gk_scale = ws.o[:rows], ws.mdv[:rows], ws.gk[:rows], ws.gk_scale[:rows]
    out.gv, out.h, out.u, out.q_rl, out.a_rl = ws.gv[:rows], ws.h[:rows], u, q_rl, a_rl
    lanes = step_ws.block_dim if q.device.is_cuda else 1
    wp.launch(
        _terms_kernel(lanes),
        dim=(ROLES * rows, lanes),
        inputs=[step_ws.model, q, qdot, int(step), lanes, step_ws.scratch],
        outputs=[out],
        block_dim=lanes,
        device=q.device,
    )
