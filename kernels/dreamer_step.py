"""The Dreamer rollout of a few robots in one launch per step (the small-batch fast path).

One step of Algorithm 1 (``a_k = pi(z_k)``, ``z_{k+1} = d(z_k, a_k)``) over B robots is, layer by
layer, about 25 launches of a handful of rows each (:func:`.forward_dynamics.forward_step` and the
policy network); their latency, not their work, sets its time. :func:`fused_dreamer_step` runs a
whole step in one launch of ``4 B`` blocks (:mod:`.block_mlp`), one block per (robot, network):

- mass: primal and tangent along ``qdot``, ``Mdot qdot`` and the adjoint of ``K = 1/2 qdot^T M
  qdot`` (``dK/dx``, seed scaled by :func:`.lagrangian.seed_scale`), as :func:`.lagrangian.lagrangian_terms`;
- potential: hidden forward and the adjoint of V (``dV/dx``);
- force: ``H(q, qdot)``;
- policy: ``a = pi(z)``, the PD actuator's torques ``u``, and the rollout record (``q_k``, ``a_k``);

then the mass block, once the robot's other three have signalled (a counter in global memory),
solves ``M qddot = B u + H - c - G`` by a cooperative Cholesky in shared memory and advances the
state. The terms also land in a :class:`.lagrangian.LagrangianWorkspace`. Float32 throughout.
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
FUSED_ON_CUDA = False
"""Whether ``dreamer_step="auto"`` fuses on CUDA: no, by measurement. On an H100 ([256, 256]
networks, H = 16, ``scripts/bench_dreamer.py``) this version (the solve in the launch behind a
per-robot counter, one call site per layer pass) ran at 0.54x / 0.82x / 0.61x / 0.14x the layer
path's speed at B = 1 / 16 / 64 / 128 (``docs/results/dreamer_step_insolve_h100.*``), slower
than its predecessor (the solve as two further launches: 0.75x / 1.16x / 1.5x / 0.4x,
``dreamer_step_h100.*``), whose wins at 16 <= B <= 64 moved the whole planner step by ~1%. One
block per network streams all of its weights through one SM and is latency-bound, where the
per-layer SIMT launches spread each layer over every SM. On the CPU the fused step is always used
(5.2x faster than the layer path at B = 1 with [16, 16] networks and H = 4,
``bench_dreamer.py --quick``)."""
MAX_WIDTH = 512
"""Widest layer (input, hidden or output) the fused step takes; wider networks run layer by layer."""


@wp.struct
class DreamerModel:
    """The networks of one Dreamer step and the actuator, bundled for :func:`fused_dreamer_step`."""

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
    eps: float
    """Mass-matrix diagonal shift."""
    dt: float
    """Step of the forward map [s]."""


@wp.struct
class DreamerTerms:
    """Outputs of :func:`fused_dreamer_step`: the Lagrangian terms, torques, record and next state."""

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
    qddot: wp.array2d[float]
    """Forward-dynamics accelerations, (B, 18)."""
    q_out: wp.array2d[float]
    """Next state (may alias the input state), (B, 18) each."""
    qdot_out: wp.array2d[float]
    ready: wp.array[int]
    """Per robot: how many of its other blocks have finished (reset by its mass block)."""


def use_fused(dynamics: LagrangianWeights, policy: MLPWeights, num_robots: int, device) -> bool:
    """The ``dreamer_step="auto"`` choice for ``num_robots`` robots on ``device``."""
    if not fused_supported(dynamics, policy):
        return False
    if not wp.get_device(device).is_cuda:
        return True
    return FUSED_ON_CUDA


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
        dt: Step of the forward map [s].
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
        dt: float,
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
        m.eps, m.dt = float(dynamics.eps), float(dt)
        self.model = m
        self.num_robots = int(num_robots)
        self.block_dim = int(block_dim)
        self.device = q_default.device
        # the CPU's block scratch rows (CUDA blocks keep theirs in shared memory)
        rows = ROLES * self.num_robots if not self.device.is_cuda else 1
        self.scratch = wp.zeros((rows, row), dtype=float, device=self.device)
        self.ready = wp.zeros(self.num_robots, dtype=int, device=self.device)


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
# The kernel. Every role runs the same forward and adjoint call sites with its own network, so
# that the (unrolled) layer code exists once in the binary, not once per role: the instruction
# cache holds it.

POTENTIAL, FORCE, POLICY, MASS = 0, 1, 2, 3
"""Roles by block (``blk % ROLES``); the mass block comes last: it waits for the other three of its
robot, which the CPU (running blocks in order) has then finished, and which CUDA, dispatching
lower-numbered blocks first, has made resident or finished (the forward-progress assumption of
single-pass scans)."""

# floats after ``lay.extra`` in the block's scratch row
X_V, X_MDV, X_SCALE, X_D, X_RHS, X_Y, X_M = 0, 32, 56, 64, 96, 128, 160

_FENCE = """
#if defined(__CUDA_ARCH__)
__threadfence();
#endif
return 0;
"""

_SIGNAL = """
#if defined(__CUDA_ARCH__)
atomicAdd(&counter.data[b], 1);
#else
counter.data[b] += 1;
#endif
return 0;
"""

_WAIT = """
#if defined(__CUDA_ARCH__)
volatile int* flag = counter.data + b;
while (*flag < target) { __nanosleep(64); }
__threadfence();
#endif
counter.data[b] = 0;
return 0;
"""

_LOAD_L2 = """
#if defined(__CUDA_ARCH__)
return __ldcg(&a.data[i * a.shape[1] + j]);
#else
return a.data[i * a.shape[1] + j];
#endif
"""


@wp.func_native(_FENCE)
def _fence() -> int:
    """Order this thread's writes before its later ones for the whole device (``__threadfence``)."""
    ...


@wp.func_native(_SIGNAL)
def _signal(counter: wp.array[int], b: int) -> int:
    """Lane 0 of a finished block (after every lane's fence and a barrier): count it for robot ``b``."""
    ...


@wp.func_native(_WAIT)
def _wait(counter: wp.array[int], b: int, target: int) -> int:
    """Lane 0 of the mass block: wait until ``target`` blocks of robot ``b`` are done, then reset
    the count for the next launch."""
    ...


@wp.func_native(_LOAD_L2)
def _load_l2(a: wp.array2d[float], i: int, j: int) -> float:
    """``a[i, j]`` from L2 (not a possibly stale L1 line): what another block wrote."""
    ...


@wp.func
def _role_net(m: DreamerModel, role: int) -> PackedMLP:
    if role == MASS:
        return m.mass
    if role == POTENTIAL:
        return m.potential
    if role == FORCE:
        return m.force
    return m.policy


@wp.func
def _stage_inputs(
    net: PackedMLP, lay: BlockLayout, role: int, q_in: wp.array2d[float], qdot_in: wp.array2d[float], b: int,
    buf: wp.array[float], lane: int, lanes: int,
):  # fmt: skip
    """Standardised inputs at ``lay.x``: q (potential), q and the tangent qdot / std plus qdot itself
    at ``lay.extra`` (mass), [q, qdot] (force, policy)."""
    i = lane
    while i < NQ:
        q = q_in[b, i]
        v = qdot_in[b, i]
        buf[lay.x + i] = (q - net.in_mean[i]) / net.in_std[i]
        if role == MASS:
            buf[lay.x + lay.width + i] = v / net.in_std[i]
            buf[lay.extra + X_V + i] = v
        elif role != POTENTIAL:
            buf[lay.x + NQ + i] = (v - net.in_mean[NQ + i]) / net.in_std[NQ + i]
        i += lanes
    block_sync()


@wp.func
def _mass_heads(m: DreamerModel, b: int, buf: wp.array[float], lane: int, lanes: int, out: DreamerTerms):
    """From the mass outputs and their tangent: ``Mdot qdot`` and the adjoint seed of K at
    ``lay.x`` (the spent inputs; <= 171 floats fit their 2 * width), divided by the seed scale."""
    lay = m.lay
    o = lay.out
    do = lay.out + lay.width
    v = lay.extra + X_V
    seed = lay.x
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
            buf[lay.extra + X_MDV + i] = acc
            i += lanes
    else:
        i = lane
        while i < NQ:
            vi = buf[v + i]
            g = sigmoid(buf[o + i])
            out.mdv[b, i] = g * buf[do + i] * vi
            buf[lay.extra + X_MDV + i] = g * buf[do + i] * vi
            buf[seed + i] = 0.5 * vi * vi * g * inv
            i += lanes
    k = lane
    while k < out.o.shape[1]:
        out.o[b, k] = buf[o + k]
        k += lanes
    if lane == 0:
        out.gk_scale[b] = scale
        buf[lay.extra + X_SCALE] = scale


@wp.func
def _policy_outputs(
    m: DreamerModel, q_in: wp.array2d[float], qdot_in: wp.array2d[float], step: int, b: int,
    buf: wp.array[float], lane: int, lanes: int, out: DreamerTerms,
):  # fmt: skip
    """The action's torques ``u`` and the rollout record."""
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


@wp.func
def _l_at(buf: wp.array[float], o: int, i: int, k: int) -> float:
    """``L[i, k]`` (k <= i) of the full mass factor from the outputs at ``buf[o:]``."""
    if k == i:
        return softplus(buf[o + i])
    return buf[o + _lower(i, k)]


@wp.func
def _mass_solve(
    m: DreamerModel, q_in: wp.array2d[float], b: int, buf: wp.array[float], lane: int, lanes: int,
    out: DreamerTerms,
):  # fmt: skip
    """After the other blocks of robot ``b``: ``qddot = M^-1 (B u + H - c - G)`` (cooperative
    Cholesky of ``M = L L^T + eps I`` in shared memory, one barrier per column and per
    substitution step) and the step of paper eq. 3. dK/dx is at ``lay.g``."""
    lay = m.lay
    e = lay.extra
    o = lay.out
    mm = e + X_M
    rhs = e + X_RHS
    y = e + X_Y
    d = e + X_D
    scale = buf[e + X_SCALE]
    i = lane
    while i < NQ:
        bu = float(0.0)
        if i >= NROOT:
            bu = _load_l2(out.u, b, i - NROOT)
        c = buf[e + X_MDV + i] - buf[lay.g + i] * scale / m.mass.in_std[i]
        buf[rhs + i] = bu + _load_l2(out.h, b, i) - c - _load_l2(out.gv, b, i) / m.potential.in_std[i]
        i += lanes
    if m.full != 0:
        p = lane
        while p < NQ * NQ:
            i = p // NQ
            j = p - i * NQ
            acc = float(0.0)
            for k in range(wp.min(i, j) + 1):
                acc += _l_at(buf, o, i, k) * _l_at(buf, o, j, k)
            if i == j:
                acc += m.eps
            buf[mm + p] = acc
            p += lanes
        block_sync()
        # right-looking Cholesky: phase j scales column j - 1 by its pivot and updates the trailing
        # block by column j (disjoint entries), then one barrier
        for j in range(NQ + 1):
            if j > 0:
                jm = j - 1
                dm = buf[d + jm]
                i = jm + lane
                while i < NQ:
                    if i == jm:
                        buf[mm + jm * NQ + jm] = dm
                    else:
                        buf[mm + i * NQ + jm] = buf[mm + i * NQ + jm] / dm
                    i += lanes
            if j < NQ:
                dj = wp.sqrt(wp.max(buf[mm + j * NQ + j], 1.0e-20))
                inv2 = 1.0 / (dj * dj)
                if lane == 0:
                    buf[d + j] = dj
                p = lane
                while p < NQ * NQ:
                    i = p // NQ
                    k = p - i * NQ
                    if k > j and k <= i:
                        buf[mm + p] = buf[mm + p] - buf[mm + i * NQ + j] * buf[mm + k * NQ + j] * inv2
                    p += lanes
            block_sync()
        for i in range(NQ):  # L y = rhs
            yi = buf[rhs + i] / buf[mm + i * NQ + i]
            k = i + 1 + lane
            while k < NQ:
                buf[rhs + k] = buf[rhs + k] - buf[mm + k * NQ + i] * yi
                k += lanes
            if lane == 0:
                buf[y + i] = yi
            block_sync()
        for ii in range(NQ):  # L^T x = y, x into the rhs slots
            i = NQ - 1 - ii
            xi = buf[y + i] / buf[mm + i * NQ + i]
            k = lane
            while k < i:
                buf[y + k] = buf[y + k] - buf[mm + i * NQ + k] * xi
                k += lanes
            if lane == 0:
                buf[rhs + i] = xi
            block_sync()
    else:
        i = lane
        while i < NQ:
            buf[rhs + i] = buf[rhs + i] / (softplus(buf[o + i]) + m.eps)
            i += lanes
        block_sync()
    dt = m.dt
    i = lane
    while i < NQ:
        qdd = buf[rhs + i]
        q = q_in[b, i]
        v = buf[e + X_V + i]
        out.qddot[b, i] = qdd
        out.q_out[b, i] = q + v * dt + qdd * dt * dt
        out.qdot_out[b, i] = v + qdd * dt
        i += lanes


@functools.cache
def _step_kernel(block_dim: int):
    @wp.kernel(enable_backward=False, module="unique", launch_bounds=block_dim, name=f"dreamer_step_{block_dim}")
    def dreamer_step_kernel(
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
        role = blk - b * ROLES  # block-uniform: the barriers below line up
        buf = shared_row(scratch, blk, m.lay.size)
        lay = m.lay
        net = _role_net(m, role)
        _stage_inputs(net, lay, role, q_in, qdot_in, b, buf, lane, lanes)
        block_mlp_forward(net, lay, buf, int(role == POTENTIAL), int(role == MASS), lane, lanes)
        if role == MASS:
            _mass_heads(m, b, buf, lane, lanes, out)
        elif role == POTENTIAL:
            if lane == 0:
                buf[lay.x] = 1.0  # unit seed on V
        elif role == FORCE:
            i = lane
            while i < NQ:
                out.h[b, i] = buf[lay.out + i]
                i += lanes
        else:
            _policy_outputs(m, q_in, qdot_in, step, b, buf, lane, lanes, out)
        if role == MASS or role == POTENTIAL:  # adjoints: dK/dx and dV/dx, to lay.g
            block_sync()
            block_mlp_reverse(net, lay, buf, lay.x, lay.g, lane, lanes)
            i = lane
            while i < NQ:
                if role == MASS:
                    out.gk[b, i] = buf[lay.g + i]
                else:
                    out.gv[b, i] = buf[lay.g + i]
                i += lanes
        if role == MASS:  # the solve, once the robot's other blocks are done
            if lane == 0:
                _wait(out.ready, b, ROLES - 1)
            block_sync()
            _mass_solve(m, q_in, b, buf, lane, lanes, out)
        else:
            _fence()
            block_sync()
            if lane == 0:
                _signal(out.ready, b)

    return dreamer_step_kernel


def fused_dreamer_step(
    step_ws: DreamerStep,
    ws: LagrangianWorkspace,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    step: int,
    u: wp.array2d[float],
    q_rl: wp.array3d[float],
    a_rl: wp.array3d[float],
) -> wp.array2d[float]:
    """Step ``step`` of the Dreamer rollout in one launch, for states (q, qdot) (B, 18) advanced in
    place: the policy's torques ``u`` (B, 12), ``a_rl[:, step]`` and (step >= 1)
    ``q_rl[:, step - 1] = q``; the Lagrangian terms in ``ws`` (as
    :func:`.lagrangian.lagrangian_terms`); ``qddot`` (returned, ``ws.qddot[:B]``) and the next state
    (paper eq. 3)."""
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
    out.qddot, out.q_out, out.qdot_out, out.ready = ws.qddot[:rows], q, qdot, step_ws.ready
    lanes = step_ws.block_dim if q.device.is_cuda else 1
    wp.launch(
        _step_kernel(lanes),
        dim=(ROLES * rows, lanes),
        inputs=[step_ws.model, q, qdot, int(step), lanes, step_ws.scratch],
        outputs=[out],
        block_dim=lanes,
        device=q.device,
    )
    return out.qddot
