"""The whole Dreamer rollout of a few robots in one launch: every layer spread over the grid.

Layer by layer, one step of Algorithm 1 (``a_k = pi(z_k)``, ``z_{k+1} = d(z_k, a_k)``) is about
25 launches of a handful of rows each; their latency, not their work, sets its time (~57 us per
step at B = 1 on an H100). :mod:`.dreamer_step` ran a step in one block per (robot, network), which
streams each network's weights through one SM and was slower still. Here all ``H`` steps run in
one launch of ``grid`` blocks that meet at a grid-wide barrier between *phases*; inside a phase
every warp of the grid takes groups of :data:`~.block_mlp.ROWS` outputs of any (robot, network):

- ``init``: the state and every network's standardised inputs;
- forward phase ``l``: layer ``l`` of the mass (with the tangent along ``qdot``), potential, force
  and policy networks together (the potential's scalar output is not needed and skipped);
- ``heads`` (a block per robot): ``Mdot qdot``, the scaled adjoint seed of ``K = 1/2 qdot^T M
  qdot`` (as :func:`.lagrangian.lagrangian_terms`), the policy's PD torques and ``a_k``; beside it,
  the warps of the other blocks run the potential's top adjoint layer;
- reverse phases: the adjoint layers of the mass and potential networks down to the first hidden
  layer;
- ``solve`` (a block per robot): the input layer's adjoints (``dK/dx``, ``dV/dx``), ``M = L L^T +
  eps I``, a one-warp Cholesky solve of ``M qddot = B u + H - c - G``, the step of paper eq. 3, the
  record ``q_{k+1}`` and the next step's network inputs.

With ``L``-layer networks a step is ``2 L + 1`` phases (7 for [256, 256]): a barrier (an atomic
counter, about a microsecond) instead of a launch per layer and network. Values another block
wrote are read from L2 (``ld.global.cg``), never from a possibly stale L1 line. The grid must be
resident at once (at most one block per SM is launched). On the CPU a block is one thread and the
kernel is launched once per phase, so the same code runs without a barrier. Float32 throughout.
"""

from __future__ import annotations

import functools
import math

import warp as wp

from .activations import activate, activate_grad, sigmoid, softplus
from .block_mlp import (
    LINEAR,
    ROWS,
    SHARED_FLOATS,
    UNROLL,
    WARP_SIZE,
    PackedMLP,
    block_sync,
    pack_mlp,
    rows_dot,
    shared_row,
    vec8,
    warp_sum8,
)
from .lagrangian import NQ, NROOT, NU, LagrangianWeights, _lower
from .mlp import MLPWeights
from .trajectory import actuator

MASS, POTENTIAL, FORCE, POLICY = 0, 1, 2, 3
"""Network ids (their order in a robot's activation row)."""
NETS = 4
BLOCK_DIM = 256
"""Threads per block on CUDA (the CPU runs a block as one thread)."""
FOLD_INPUT = True
"""Default of :attr:`GridDreamerRollout.fold_input`."""
FOLD_HEADS = True
"""Default of :attr:`GridDreamerRollout.fold_heads`."""
TILE_SOLVE = False
"""Default of :attr:`GridDreamerRollout.tile_solve`."""
MAX_ROBOTS = 64
"""Most robots the grid rollout takes (a phase's groups are spread over at most one block per SM;
larger batches have the rows to fill the GPU layer by layer)."""
MAX_WIDTH = 512
"""Widest layer the grid rollout takes (the block items stage two layers' widths in shared
memory)."""
EXTRA = 64
"""Floats per robot after the four networks' regions: ``Mdot qdot``, seed scale, torques."""
E_MDV, E_SCALE, E_U = 0, 24, 32

# net region offsets (in units of the width W): x, its tangent, hidden h / act' s / tangent t
# (depth slots each), output and its tangent, the adjoint ping-pong, the output seed
_R_X, _R_TX, _R_H = 0, 1, 2


@wp.struct
class GridModel:
    """The networks, actuator and layout of a :class:`GridDreamerRollout`."""

    mass: PackedMLP
    potential: PackedMLP
    force: PackedMLP
    policy: PackedMLP
    full: int
    """1: full mass factor (18 -> 171); 0: diagonal (18 -> 18)."""
    q_default: wp.array[float]
    """Default joint angles [rad], (12,)."""
    torque_limit: wp.array[float]
    """Joint torque limits [N m], (12,)."""
    kp: float
    kd: float
    action_scale: float
    eps: float
    """Mass-matrix diagonal shift."""
    dt: float
    """Step of the forward map [s]."""
    width: int
    """W: the widest layer; every activation slot is W floats."""
    depth: int
    """Hidden-layer slots per network (the deepest network's hidden layers)."""
    net_size: int
    """Floats of one network's region of a robot's row."""
    extra: int
    """Offset of the robot's :data:`EXTRA` floats."""
    lmax: int
    """Layers of the deepest network."""
    first_layer: int
    """First layer run by the forward phases: 1 when the solve (and ``init``) run every network's
    input layer for their robot (:attr:`GridDreamerRollout.fold_input`), else 0."""
    tile_solve: int
    """1: the solve factors with the block's tile Cholesky (:attr:`GridDreamerRollout.tile_solve`);
    0: one warp in shared memory."""
    fold_heads: int
    """1: no heads phase; the mass's top adjoint warps build the seed they need, the solve computes
    ``Mdot qdot``, the torques and the record (:attr:`GridDreamerRollout.fold_heads`)."""
    heads: int
    """Phase (within a step) of the heads, or of the first reverse phase when folded; the reverse
    phases follow."""
    solve: int
    """Phase (within a step) of the solve; ``solve + 1`` phases make a step."""


@wp.struct
class GridState:
    """Inputs, running state, activations and outputs of one rollout."""

    q0: wp.array2d[float]
    """Initial joint-space state q, (B, 18) (read by ``init``)."""
    qdot0: wp.array2d[float]
    q: wp.array2d[float]
    """Running state, (B, 18) each (after the launch: q_H, qdot_H)."""
    qdot: wp.array2d[float]
    act: wp.array2d[float]
    """Per robot: the four networks' activation regions, then the extras, (B, row)."""
    q_rl: wp.array3d[float]
    """Rollout states, (B, H, 18): ``q_rl[:, k] = q_{k+1}``."""
    a_rl: wp.array3d[float]
    """Rollout actions, (B, H, 12): ``a_rl[:, k] = a_k``."""
    counter: wp.array[int]
    """Barrier count of the launch (zeroed before it)."""
    m_sys: wp.array3d[float]
    """Per robot: the mass matrix of the tile solve, (B, 18, 18)."""
    rhs_sys: wp.array2d[float]
    """Per robot: the right-hand side, then the solution, of the tile solve, (B, 18)."""
    num_robots: int
    horizon: int


def supported(dynamics: LagrangianWeights, policy: MLPWeights, num_robots: int) -> bool:
    """Whether the grid rollout takes these networks and this many robots."""
    nets = (dynamics.mass, dynamics.potential, dynamics.force, policy)
    return (
        1 <= num_robots <= MAX_ROBOTS
        and max(max(n.dims) for n in nets) <= MAX_WIDTH
        and dynamics.potential.out_dim == 1
        and (policy.in_dim, policy.out_dim) == (2 * NQ, NU)
    )


GRID_ON_CUDA = False
"""Whether ``dreamer_step="auto"`` uses the grid rollout on CUDA (for up to :data:`AUTO_MAX_ROBOTS`
robots); set by measurement."""
AUTO_MAX_ROBOTS = 16
"""Most robots for which ``"auto"`` picks the grid rollout on CUDA."""


def use_grid(dynamics: LagrangianWeights, policy: MLPWeights, num_robots: int, device) -> bool:
    """The ``dreamer_step="auto"`` choice of the grid rollout (CUDA only: on the CPU the fused step
    of :mod:`.dreamer_step` is faster)."""
    if not wp.get_device(device).is_cuda or not GRID_ON_CUDA:
        return False
    return num_robots <= AUTO_MAX_ROBOTS and supported(dynamics, policy, num_robots)


class GridDreamerRollout:
    """Packed weights, layout and scratch of the grid rollout of ``num_robots`` robots.

    Args:
        dynamics: Lagrangian dynamics weights.
        policy: Dreamer policy weights (36 -> 12).
        num_robots: B (at most :data:`MAX_ROBOTS`).
        q_default: Default joint angles, Warp array (12,).
        torque_limit: Torque limits, Warp array (12,).
        kp, kd, action_scale: PD actuator of the policy's actions.
        dt: Step of the forward map [s].
        block_dim: Threads per block on CUDA (a multiple of 32 in [64, 1024]; default :data:`BLOCK_DIM`).
        grid: Blocks on CUDA (default: enough for one output group per warp in the widest phase,
            at most one per SM).
        fold_input: Run every network's input layer in the solve (and ``init``) block of its robot
            rather than in a phase of its own (networks with a hidden layer; one phase fewer a
            step; default :data:`FOLD_INPUT`).
        fold_heads: Let the mass network's top adjoint warps build their seed and the solve compute
            ``Mdot qdot`` and the torques, rather than a heads phase (a mass network with a hidden
            layer, blocks of at most 512 threads; one phase fewer a step; default
            :data:`FOLD_HEADS`).
        tile_solve: Factor the full mass matrix with the block's tile Cholesky (``wp.tile_cholesky``,
            cuSolverDx on CUDA) rather than one warp in shared memory (default :data:`TILE_SOLVE`).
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
        block_dim: int | None = None,
        grid: int | None = None,
        fold_input: bool | None = None,
        fold_heads: bool | None = None,
        tile_solve: bool | None = None,
    ):
        block_dim = BLOCK_DIM if block_dim is None else block_dim
        fold_input = FOLD_INPUT if fold_input is None else fold_input
        fold_heads = FOLD_HEADS if fold_heads is None else fold_heads
        self.tile_solve = bool(TILE_SOLVE if tile_solve is None else tile_solve)
        if block_dim < 64 or block_dim % 32 != 0 or block_dim > 1024:
            raise ValueError(f"block_dim must be a multiple of 32 in [64, 1024], got {block_dim}")
        if not supported(dynamics, policy, num_robots):
            raise ValueError(
                f"the grid rollout takes 1..{MAX_ROBOTS} robots (got {num_robots}), layers up to {MAX_WIDTH} wide, "
                f"a scalar potential and a 36 -> 12 policy"
            )
        nets = (dynamics.mass, dynamics.potential, dynamics.force, policy)
        self.device = q_default.device
        m = GridModel()
        m.mass, m.potential, m.force, m.policy = (pack_mlp(n) for n in nets)
        m.full = int(dynamics.mass_kind == "full")
        m.q_default, m.torque_limit = q_default, torque_limit
        m.kp, m.kd, m.action_scale = float(kp), float(kd), float(action_scale)
        m.eps, m.dt = float(dynamics.eps), float(dt)
        w = max(max(n.dims) for n in nets)
        layers = [len(n.layers) for n in nets]
        m.width = w
        m.depth = max(max(layers) - 1, 1)
        m.net_size = (2 + 3 * m.depth + 5) * w
        m.extra = NETS * m.net_size
        m.lmax = max(layers)
        self.fold_input = bool(fold_input) and min(layers) >= 2
        self.fold_heads = bool(fold_heads) and layers[MASS] >= 2 and (not self.device.is_cuda or block_dim <= 512)
        m.first_layer = int(self.fold_input)
        m.fold_heads = int(self.fold_heads)
        m.tile_solve = int(self.tile_solve)
        lag = 1 - m.fold_heads
        m.heads = m.lmax - m.first_layer
        m.solve = m.heads + max(layers[MASS] - 2 + lag, layers[POTENTIAL] - 2, 0) + 1
        if 2 * w + 4 * 32 > SHARED_FLOATS or _S_END > SHARED_FLOATS:
            raise ValueError(f"width {w} exceeds the block items' shared memory")
        self.model = m
        self.num_robots = int(num_robots)
        self.block_dim = int(block_dim) if self.device.is_cuda else 1
        self.phases_per_step = m.solve + 1
        if self.device.is_cuda:
            sms = wp.get_device(self.device).sm_count
            widest = max(self._groups(nets, p) for p in range(m.first_layer, m.lmax))
            need = math.ceil(self.num_robots * widest / (self.block_dim // WARP_SIZE))
            self.grid = int(grid) if grid is not None else max(1, min(sms, need))
            if not 1 <= self.grid <= sms:
                raise ValueError(f"grid must be in [1, {sms}] (one resident block per SM), got {self.grid}")
        else:
            self.grid = self.num_robots
        self.act = wp.zeros((self.num_robots, m.extra + EXTRA), dtype=float, device=self.device)
        self.counter = wp.zeros(1, dtype=int, device=self.device)
        self.m_sys = wp.zeros((self.num_robots, NQ, NQ), dtype=float, device=self.device)
        self.rhs_sys = wp.zeros((self.num_robots, NQ), dtype=float, device=self.device)
        self.scratch = wp.zeros((self.grid if not self.device.is_cuda else 1, SHARED_FLOATS), dtype=float,
                                device=self.device)  # fmt: skip

    @staticmethod
    def _groups(nets, p: int) -> int:
        """Output groups of forward phase ``p`` for one robot (host-side, for the grid size)."""
        total = 0
        for n, net in enumerate(nets):
            last = len(net.layers) - 1
            if p <= last and not (n == POTENTIAL and p == last):
                total += -(-net.dims[p + 1] // ROWS)
        return total

    def phases(self, horizon: int) -> int:
        """Phases of a rollout of ``horizon`` steps (``init`` and ``phases_per_step`` per step)."""
        return 1 + horizon * self.phases_per_step


# --------------------------------------------------------------------------------------------
# Native helpers

_GRID_BARRIER = """
#if defined(__CUDA_ARCH__)
__syncthreads();
if (threadIdx.x == 0) {
    __threadfence();
    atomicAdd(counter.data, 1);
    volatile int* c = counter.data;
    while (*c < target) { }
    __threadfence();
}
__syncthreads();
#endif
return 0;
"""

_FENCE = """
#if defined(__CUDA_ARCH__)
__threadfence();
#endif
return 0;
"""

_SYNC_WARP = """
#if defined(__CUDA_ARCH__)
__syncwarp();
#endif
return 0;
"""

_LOAD_CG = """
#if defined(__CUDA_ARCH__)
return __ldcg(&a.data[i * a.shape[1] + j]);
#else
return a.data[i * a.shape[1] + j];
#endif
"""


@wp.func_native(_GRID_BARRIER)
def _grid_barrier(counter: wp.array[int], target: int) -> int:
    """Every block of the grid waits here until ``target`` blocks have arrived (the launch's
    barriers count on from zero); orders all their earlier writes before everyone's later reads.
    A no-op on the CPU (one launch per phase)."""
    ...


@wp.func_native(_FENCE)
def _fence() -> int:
    """Order this thread's writes before its later accesses for the whole device (``__threadfence``)."""
    ...


@wp.func_native(_SYNC_WARP)
def _sync_warp() -> int:
    """Barrier (and memory order) of the warp's lanes; a no-op on the CPU."""
    ...


@wp.func_native(_LOAD_CG)
def _ldcg(a: wp.array2d[float], i: int, j: int) -> float:
    """``a[i, j]`` from L2 (what another block wrote in this launch)."""
    ...


@wp.func
def _net(m: GridModel, n: int) -> PackedMLP:
    if n == MASS:
        return m.mass
    if n == POTENTIAL:
        return m.potential
    if n == FORCE:
        return m.force
    return m.policy


# a network's region: x, tx, h[depth], s[depth], t[depth], out, tout, g0, g1, seed (W floats each)
@wp.func
def _off_h(m: GridModel, n: int, slot: int, l: int) -> int:
    """Offset of hidden slot ``slot`` (0: h, 1: s, 2: t) of layer ``l`` of network ``n``."""
    return n * m.net_size + (_R_H + slot * m.depth + l) * m.width


@wp.func
def _off(m: GridModel, n: int, k: int) -> int:
    """Offset of the region's slot past the hidden ones: 0 out, 1 tout, 2 g0, 3 g1, 4 seed; -2 x,
    -1 tx."""
    if k < 0:
        return n * m.net_size + (k + 2) * m.width
    return n * m.net_size + (_R_H + 3 * m.depth + k) * m.width


@wp.func
def _row(a_off: int, j: int, n_rows: int, n_cols: int) -> int:
    return a_off + wp.min(j, n_rows - 1) * n_cols


@wp.func
def _rows_dot_cg(
    a: wp.array[float], a_off: int, n_rows: int, n_cols: int, j0: int,
    act: wp.array2d[float], b: int, x_off: int, t_off: int, wl: int, ws: int,
):  # fmt: skip
    """``sum_k A[j0 + u, k] x[k]`` for u < ROWS (and of the tangent at ``t_off >= 0``), x in row
    ``b`` of ``act`` read from L2; rows past the end repeat the last. Warp-reduced."""
    r0 = _row(a_off, j0, n_rows, n_cols)
    r1 = _row(a_off, j0 + 1, n_rows, n_cols)
    r2 = _row(a_off, j0 + 2, n_rows, n_cols)
    r3 = _row(a_off, j0 + 3, n_rows, n_cols)
    r4 = _row(a_off, j0 + 4, n_rows, n_cols)
    r5 = _row(a_off, j0 + 5, n_rows, n_cols)
    r6 = _row(a_off, j0 + 6, n_rows, n_cols)
    r7 = _row(a_off, j0 + 7, n_rows, n_cols)
    acc = vec8()
    acc_t = vec8()
    k0 = wl
    while k0 < n_cols:
        for u in range(UNROLL):
            k = k0 + u * ws
            if k < n_cols:
                wk = vec8(a[r0 + k], a[r1 + k], a[r2 + k], a[r3 + k], a[r4 + k], a[r5 + k], a[r6 + k], a[r7 + k])
                acc += _ldcg(act, b, x_off + k) * wk
                if t_off >= 0:
                    acc_t += _ldcg(act, b, t_off + k) * wk
        k0 += ws * UNROLL
    acc = warp_sum8(acc)
    if t_off >= 0:
        acc_t = warp_sum8(acc_t)
    return acc, acc_t


# --------------------------------------------------------------------------------------------
# Phase items


@wp.func
def _forward_groups(m: GridModel, n: int, p: int) -> int:
    """Output groups of layer ``p`` of network ``n`` (0 when it has no layer ``p``, and for the
    potential's unused scalar output)."""
    net = _net(m, n)
    last = net.n_layers - 1
    if p > last or (n == POTENTIAL and p == last):
        return 0
    return (net.dims[p + 1] + ROWS - 1) // ROWS


@wp.func
def _reverse_layer(m: GridModel, n: int, r: int) -> int:
    """The adjoint layer of network ``n`` in reverse phase ``r`` (0 = heads, or the first reverse
    phase when folded), or -1 (layers >= 1 only: the input layer's adjoint runs in the solve)."""
    if n == MASS:
        lag = 1 - m.fold_heads
        li = m.mass.n_layers - 1 - (r - lag)
        if r >= lag and li >= 1:
            return li
    elif n == POTENTIAL:
        li = m.potential.n_layers - 1 - r
        if li >= 1:
            return li
    return -1


@wp.func
def _reverse_groups(m: GridModel, n: int, r: int) -> int:
    li = _reverse_layer(m, n, r)
    if li < 0:
        return 0
    return (_net(m, n).dims[li] + ROWS - 1) // ROWS


@wp.func
def _forward_item(m: GridModel, s: GridState, n: int, p: int, b: int, j0: int, wl: int, ws: int):
    """Outputs ``j0 .. j0 + ROWS`` of layer ``p`` of network ``n`` for robot ``b`` (one warp)."""
    net = _net(m, n)
    n_in = net.dims[p]
    n_out = net.dims[p + 1]
    last = p == net.n_layers - 1
    act = net.act
    if last:
        act = LINEAR
    x_off = _off(m, n, -2)
    t_off = -1
    if n == MASS:
        t_off = _off(m, n, -1)
    if p > 0:
        x_off = _off_h(m, n, 0, p - 1)
        if n == MASS:
            t_off = _off_h(m, n, 2, p - 1)
    y_off = _off_h(m, n, 0, p)
    s_off = _off_h(m, n, 1, p)
    ty_off = _off_h(m, n, 2, p)
    if last:
        y_off = _off(m, n, 0)
        ty_off = _off(m, n, 1)
    z, zt = _rows_dot_cg(net.w, net.w_off[p], n_out, n_in, j0, s.act, b, x_off, t_off, wl, ws)
    u = wl
    while u < ROWS:
        j = j0 + u
        if j < n_out:
            zu = z[u] + net.b[net.b_off[p] + j]
            s.act[b, y_off + j] = activate(act, zu)
            g = activate_grad(act, zu)
            if not last:
                s.act[b, s_off + j] = g
            if t_off >= 0:
                s.act[b, ty_off + j] = zt[u] * g
        u += ws


# a warp's shared floats when it builds the mass seed itself (fold_heads): o, v, w, seed
WARP_FLOATS = 512
_W_O, _W_V, _W_W, _W_SEED = 0, 176, 208, 240


@wp.func
def _warp_seed(m: GridModel, s: GridState, b: int, buf: wp.array[float], base: int, wl: int, ws: int):
    """The scaled adjoint seed of K for robot ``b`` at ``buf[base + _W_SEED:]``, built by one warp
    from the mass outputs and qdot (as :func:`_heads`)."""
    n_o = m.mass.dims[m.mass.n_layers]
    o_off = _off(m, MASS, 0)
    i = wl
    while i < n_o:
        buf[base + _W_O + i] = _ldcg(s.act, b, o_off + i)
        i += ws
    i = wl
    while i < NQ:
        buf[base + _W_V + i] = _ldcg(s.qdot, b, i)
        i += ws
    _sync_warp()
    o = base + _W_O
    v = base + _W_V
    sw = base + _W_W
    seed = base + _W_SEED
    inv = 1.0 / _seed_scale(buf, v)
    if m.full != 0:
        j = wl
        while j < NQ:
            aw = softplus(buf[o + j]) * buf[v + j]
            for ii in range(j + 1, NQ):
                aw += buf[o + _lower(ii, j)] * buf[v + ii]
            buf[sw + j] = aw
            j += ws
        _sync_warp()
        i = wl
        while i < NQ:
            vi = buf[v + i]
            buf[seed + i] = vi * buf[sw + i] * sigmoid(buf[o + i]) * inv
            for jj in range(i):
                buf[seed + _lower(i, jj)] = vi * buf[sw + jj] * inv
            i += ws
    else:
        i = wl
        while i < NQ:
            vi = buf[v + i]
            buf[seed + i] = 0.5 * vi * vi * sigmoid(buf[o + i]) * inv
            i += ws
    _sync_warp()


@wp.func
def _reverse_item(
    m: GridModel, s: GridState, n: int, li: int, b: int, k0: int, buf: wp.array[float], wid: int, wl: int, ws: int
):  # fmt: skip
    """Inputs ``k0 .. k0 + ROWS`` of the adjoint of layer ``li >= 1`` of network ``n``:
    ``g_in = (g W) * s_in`` (one warp)."""
    net = _net(m, n)
    n_in = net.dims[li]
    n_out = net.dims[li + 1]
    g_off = _off(m, n, 2 + (li + 1) % 2)
    top = li == net.n_layers - 1
    if top:
        g_off = _off(m, n, 4)
    out_off = _off(m, n, 2 + li % 2)
    s_off = _off_h(m, n, 1, li - 1)
    g = vec8()
    if top and n == MASS and m.fold_heads != 0:
        base = wid * WARP_FLOATS
        _warp_seed(m, s, b, buf, base, wl, ws)
        g, unused = rows_dot(net.wt, net.w_off[li], n_in, n_out, k0, buf, base + _W_SEED, -1, wl, ws)
        _sync_warp()  # the warp's next item rewrites its shared floats
    else:
        g, unused = _rows_dot_cg(net.wt, net.w_off[li], n_in, n_out, k0, s.act, b, g_off, -1, wl, ws)
    u = wl
    while u < ROWS:
        k = k0 + u
        if k < n_in:
            s.act[b, out_off + k] = g[u] * _ldcg(s.act, b, s_off + k)
        u += ws


@wp.func
def _write_inputs(m: GridModel, s: GridState, b: int, lane: int, lanes: int):
    """Every network's standardised inputs from the state ``(s.q, s.qdot)[b]`` (the potential's
    output seed is 1)."""
    i = lane
    while i < NQ:
        q = s.q[b, i]
        v = s.qdot[b, i]
        s.act[b, _off(m, MASS, -2) + i] = (q - m.mass.in_mean[i]) / m.mass.in_std[i]
        s.act[b, _off(m, MASS, -1) + i] = v / m.mass.in_std[i]
        s.act[b, _off(m, POTENTIAL, -2) + i] = (q - m.potential.in_mean[i]) / m.potential.in_std[i]
        for n in range(FORCE, NETS):
            net = _net(m, n)
            s.act[b, _off(m, n, -2) + i] = (q - net.in_mean[i]) / net.in_std[i]
            s.act[b, _off(m, n, -2) + NQ + i] = (v - net.in_mean[NQ + i]) / net.in_std[NQ + i]
        i += lanes
    if lane == 0:
        s.act[b, _off(m, POTENTIAL, 4)] = 1.0


@wp.func
def _seed_scale(buf: wp.array[float], v: int) -> float:
    """:func:`.lagrangian.seed_scale` of the qdot at ``buf[v:v + 18]``."""
    c = wp.float32(1.0)
    for i in range(NQ):
        c += buf[v + i] * buf[v + i]
    sc = wp.float32(1.0)
    while sc < c and sc < 1.0e30:
        sc *= 2.0
    return sc


# heads' shared floats: o, do (W each), then v, w, wdot
@wp.func
def _heads(m: GridModel, s: GridState, k: int, b: int, buf: wp.array[float], lane: int, lanes: int):
    """Block item of robot ``b``: ``Mdot qdot``, the adjoint seed of K (scaled), the policy's
    torques and the record ``a_k``."""
    w = m.width
    so = 0
    sdo = w
    sv = 2 * w
    sw = sv + 32  # w = L^T v, then wdot = Ldot^T v at sw + 32
    n_o = m.mass.dims[m.mass.n_layers]
    o_off = _off(m, MASS, 0)
    do_off = _off(m, MASS, 1)
    i = lane
    while i < n_o:
        buf[so + i] = _ldcg(s.act, b, o_off + i)
        buf[sdo + i] = _ldcg(s.act, b, do_off + i)
        i += lanes
    i = lane
    while i < NQ:
        buf[sv + i] = _ldcg(s.qdot, b, i)
        i += lanes
    block_sync()
    scale = _seed_scale(buf, sv)
    inv = 1.0 / scale
    seed = _off(m, MASS, 4)
    e = m.extra
    if m.full != 0:
        j = lane
        while j < NQ:
            oj = buf[so + j]
            vj = buf[sv + j]
            aw = softplus(oj) * vj
            awd = sigmoid(oj) * buf[sdo + j] * vj
            for ii in range(j + 1, NQ):
                c = _lower(ii, j)
                vi = buf[sv + ii]
                aw += buf[so + c] * vi
                awd += buf[sdo + c] * vi
            buf[sw + j] = aw
            buf[sw + 32 + j] = awd
            j += lanes
        block_sync()
        i = lane
        while i < NQ:
            oi = buf[so + i]
            gi = sigmoid(oi)
            vi = buf[sv + i]
            wi = buf[sw + i]
            acc = gi * buf[sdo + i] * wi + softplus(oi) * buf[sw + 32 + i]
            s.act[b, seed + i] = vi * wi * gi * inv
            for jj in range(i):
                c = _lower(i, jj)
                wj = buf[sw + jj]
                acc += buf[sdo + c] * wj + buf[so + c] * buf[sw + 32 + jj]
                s.act[b, seed + c] = vi * wj * inv
            s.act[b, e + E_MDV + i] = acc
            i += lanes
    else:
        i = lane
        while i < NQ:
            vi = buf[sv + i]
            g = sigmoid(buf[so + i])
            s.act[b, e + E_MDV + i] = g * buf[sdo + i] * vi
            s.act[b, seed + i] = 0.5 * vi * vi * g * inv
            i += lanes
    a_off = _off(m, POLICY, 0)
    i = lane
    while i < NU:
        a = _ldcg(s.act, b, a_off + i)
        jq = NROOT + i
        s.act[b, e + E_U + i] = actuator(a, _ldcg(s.q, b, jq), buf[sv + jq], m.q_default[i], m.kp, m.kd,
                                         m.action_scale, m.torque_limit[i])  # fmt: skip
        s.a_rl[b, k, i] = a
        i += lanes
    if lane == 0:
        s.act[b, e + E_SCALE] = scale
    block_sync()


@wp.func
def _l_at(buf: wp.array[float], o: int, i: int, k: int) -> float:
    """``L[i, k]`` (k <= i) of the full mass factor from the outputs at ``buf[o:]``."""
    if k == i:
        return softplus(buf[o + i])
    return buf[o + _lower(i, k)]


@wp.func
def _warp_cholesky_solve(buf: wp.array[float], mm: int, d: int, rhs: int, y: int, wl: int, ws: int):
    """One warp: ``M x = rhs`` for the SPD ``M`` (18 x 18, row-major at ``buf[mm:]``), by a
    right-looking Cholesky (pivots to ``d``, the factor over M's lower triangle); x replaces rhs."""
    for j in range(NQ):
        dj = wp.sqrt(wp.max(buf[mm + j * NQ + j], 1.0e-20))
        _sync_warp()
        if wl == 0:
            buf[d + j] = dj
        i = j + 1 + wl
        while i < NQ:
            buf[mm + i * NQ + j] = buf[mm + i * NQ + j] / dj
            i += ws
        _sync_warp()
        n = NQ - 1 - j
        p = wl
        while p < n * n:
            ii = p // n
            kk = p - ii * n
            if kk <= ii:
                r = j + 1 + ii
                c = j + 1 + kk
                buf[mm + r * NQ + c] = buf[mm + r * NQ + c] - buf[mm + r * NQ + j] * buf[mm + c * NQ + j]
            p += ws
        _sync_warp()
    for i in range(NQ):  # L y = rhs
        yi = buf[rhs + i] / buf[d + i]
        _sync_warp()
        k = i + 1 + wl
        while k < NQ:
            buf[rhs + k] = buf[rhs + k] - buf[mm + k * NQ + i] * yi
            k += ws
        if wl == 0:
            buf[y + i] = yi
        _sync_warp()
    for ii in range(NQ):  # L^T x = y
        i = NQ - 1 - ii
        xi = buf[y + i] / buf[d + i]
        _sync_warp()
        k = wl
        while k < i:
            buf[y + k] = buf[y + k] - buf[mm + i * NQ + k] * xi
            k += ws
        if wl == 0:
            buf[rhs + i] = xi
        _sync_warp()


# the solve's shared floats: o, do, v, w, wdot, dK/dx, dV/dx, rhs, y, pivots, Mdot qdot, u, M
_S_O, _S_DO, _S_V, _S_W, _S_WD, _S_GK, _S_GV = 0, 192, 384, 416, 448, 480, 512
_S_RHS, _S_Y, _S_D, _S_MDV, _S_U, _S_M = 544, 576, 608, 640, 672, 704
_S_END = _S_M + NQ * NQ


@wp.func
def _layer_groups(m: GridModel, p: int) -> int:
    """Output groups of layer ``p`` over the four networks, for one robot."""
    total = int(0)
    for n in range(NETS):
        total += _forward_groups(m, n, p)
    return total


@wp.func
def _group_net(m: GridModel, p: int, r: int):
    """(network, group within it) of group ``r`` of layer ``p`` over the four networks."""
    n = int(-1)
    for nn in range(NETS):
        c = _forward_groups(m, nn, p)
        if n < 0:
            if r < c:
                n = nn
            else:
                r -= c
    return n, r


@wp.func
def _block_input_layer(m: GridModel, s: GridState, b: int, lane: int, lanes: int):
    """Layer 0 of every network for robot ``b`` by the warps of one block (after its inputs were
    written by this block: a fence and a barrier first)."""
    _fence()
    block_sync()
    ws = wp.min(lanes, WARP_SIZE)
    nw = lanes // ws
    wid = lane // ws
    wl = lane - wid * ws
    gi = wid
    total = _layer_groups(m, 0)
    while gi < total:
        n, r = _group_net(m, 0, gi)
        _forward_item(m, s, n, 0, b, r * ROWS, wl, ws)
        gi += nw


@wp.func
def _solve(m: GridModel, s: GridState, k: int, b: int, buf: wp.array[float], lane: int, lanes: int):
    """Block item of robot ``b``: dK/dx and dV/dx (the input layers' adjoints), with ``fold_heads``
    also ``Mdot qdot``, the torques and the record ``a_k``; the forward dynamics solve, the step,
    the record ``q_{k+1}``, the next inputs and with ``first_layer = 1`` the next input layers."""
    ws = wp.min(lanes, WARP_SIZE)
    nw = lanes // ws
    wid = lane // ws
    wl = lane - wid * ws
    gi = wid
    while gi < 6:  # three groups of 8 of the 18 inputs, for each of the two networks
        n = MASS
        if gi >= 3:
            n = POTENTIAL
        net = _net(m, n)
        k0 = (gi % 3) * ROWS
        g_off = _off(m, n, 3)  # layer 1's adjoint (li % 2 = 1)
        if net.n_layers == 1:
            g_off = _off(m, n, 4)
        g, unused = _rows_dot_cg(net.wt, net.w_off[0], NQ, net.dims[1], k0, s.act, b, g_off, -1, wl, ws)
        u = wl
        while u < ROWS:
            if k0 + u < NQ:
                buf[_S_GK + (gi // 3) * 32 + k0 + u] = g[u]
            u += ws
        gi += nw
    n_o = m.mass.dims[m.mass.n_layers]
    i = lane
    while i < n_o:
        buf[_S_O + i] = _ldcg(s.act, b, _off(m, MASS, 0) + i)
        if m.fold_heads != 0:
            buf[_S_DO + i] = _ldcg(s.act, b, _off(m, MASS, 1) + i)
        i += lanes
    i = lane
    while i < NQ:
        buf[_S_V + i] = _ldcg(s.qdot, b, i)
        i += lanes
    block_sync()
    e = m.extra
    scale = float(0.0)
    if m.fold_heads != 0:
        scale = _seed_scale(buf, _S_V)
        if m.full != 0:
            j = lane
            while j < NQ:
                oj = buf[_S_O + j]
                vj = buf[_S_V + j]
                aw = softplus(oj) * vj
                awd = sigmoid(oj) * buf[_S_DO + j] * vj
                for ii in range(j + 1, NQ):
                    c = _lower(ii, j)
                    vi = buf[_S_V + ii]
                    aw += buf[_S_O + c] * vi
                    awd += buf[_S_DO + c] * vi
                buf[_S_W + j] = aw
                buf[_S_WD + j] = awd
                j += lanes
            block_sync()
            i = lane
            while i < NQ:
                oi = buf[_S_O + i]
                acc = sigmoid(oi) * buf[_S_DO + i] * buf[_S_W + i] + softplus(oi) * buf[_S_WD + i]
                for jj in range(i):
                    c = _lower(i, jj)
                    acc += buf[_S_DO + c] * buf[_S_W + jj] + buf[_S_O + c] * buf[_S_WD + jj]
                buf[_S_MDV + i] = acc
                i += lanes
        else:
            i = lane
            while i < NQ:
                buf[_S_MDV + i] = sigmoid(buf[_S_O + i]) * buf[_S_DO + i] * buf[_S_V + i]
                i += lanes
        i = lane
        while i < NU:
            a = _ldcg(s.act, b, _off(m, POLICY, 0) + i)
            jq = NROOT + i
            buf[_S_U + i] = actuator(a, _ldcg(s.q, b, jq), buf[_S_V + jq], m.q_default[i], m.kp, m.kd,
                                     m.action_scale, m.torque_limit[i])  # fmt: skip
            s.a_rl[b, k, i] = a
            i += lanes
    else:
        scale = _ldcg(s.act, b, e + E_SCALE)
        i = lane
        while i < NQ:
            buf[_S_MDV + i] = _ldcg(s.act, b, e + E_MDV + i)
            if i < NU:
                buf[_S_U + i] = _ldcg(s.act, b, e + E_U + i)
            i += lanes
    block_sync()
    h_off = _off(m, FORCE, 0)
    i = lane
    while i < NQ:
        bu = float(0.0)
        if i >= NROOT:
            bu = buf[_S_U + i - NROOT]
        cor = buf[_S_MDV + i] - buf[_S_GK + i] * scale / m.mass.in_std[i]  # Coriolis c = Mdot qdot - dK/dq
        buf[_S_RHS + i] = bu + _ldcg(s.act, b, h_off + i) - cor - buf[_S_GV + i] / m.potential.in_std[i]
        i += lanes
    if m.full != 0:
        p = lane
        while p < NQ * NQ:
            i = p // NQ
            j = p - i * NQ
            acc = float(0.0)
            for kk in range(wp.min(i, j) + 1):
                acc += _l_at(buf, _S_O, i, kk) * _l_at(buf, _S_O, j, kk)
            if i == j:
                acc += m.eps
            if m.tile_solve != 0:
                s.m_sys[b, i, j] = acc
            else:
                buf[_S_M + p] = acc
            p += lanes
        if m.tile_solve != 0:  # the block's tile Cholesky (cuSolverDx on CUDA), through global scratch
            i = lane
            while i < NQ:
                s.rhs_sys[b, i] = buf[_S_RHS + i]
                i += lanes
            _fence()
            block_sync()
            x = wp.tile_cholesky_solve(wp.tile_cholesky(wp.tile_load(s.m_sys[b], shape=(NQ, NQ))),
                                       wp.tile_load(s.rhs_sys[b], shape=(NQ,)))  # fmt: skip
            wp.tile_store(s.rhs_sys[b], x)
            _fence()
            block_sync()
            i = lane
            while i < NQ:
                buf[_S_RHS + i] = _ldcg(s.rhs_sys, b, i)
                i += lanes
        else:
            block_sync()
            if wid == 0:
                _warp_cholesky_solve(buf, _S_M, _S_D, _S_RHS, _S_Y, wl, ws)
    else:
        i = lane
        while i < NQ:
            buf[_S_RHS + i] = buf[_S_RHS + i] / (softplus(buf[_S_O + i]) + m.eps)
            i += lanes
    block_sync()
    dt = m.dt
    i = lane
    while i < NQ:
        qdd = buf[_S_RHS + i]
        q = _ldcg(s.q, b, i)
        v = buf[_S_V + i]
        q1 = q + v * dt + qdd * dt * dt
        s.q[b, i] = q1
        s.qdot[b, i] = v + qdd * dt
        s.q_rl[b, k, i] = q1
        i += lanes
    block_sync()
    _write_inputs(m, s, b, lane, lanes)
    if m.first_layer != 0:
        _block_input_layer(m, s, b, lane, lanes)


@wp.func
def _phase(m: GridModel, s: GridState, g: int, blk: int, lane: int, lanes: int, grid: int, buf: wp.array[float]):
    """Global phase ``g`` (0: init; then ``solve + 1`` per step) for block ``blk``."""
    ws = wp.min(lanes, WARP_SIZE)
    nw = lanes // ws
    wid = lane // ws
    wl = lane - wid * ws
    nb = s.num_robots
    if g == 0:
        b = blk
        while b < nb:
            i = lane
            while i < NQ:
                s.q[b, i] = s.q0[b, i]
                s.qdot[b, i] = s.qdot0[b, i]
                i += lanes
            block_sync()
            _write_inputs(m, s, b, lane, lanes)
            if m.first_layer != 0:
                _block_input_layer(m, s, b, lane, lanes)
            block_sync()
            b += grid
        return
    k = (g - 1) // (m.solve + 1)
    p = g - 1 - k * (m.solve + 1)
    if p == m.solve or (p == m.heads and m.fold_heads == 0):  # block items first (block-uniform)
        b = blk
        while b < nb:
            if p == m.solve:
                _solve(m, s, k, b, buf, lane, lanes)
            else:
                _heads(m, s, k, b, buf, lane, lanes)
            block_sync()
            b += grid
    if p == m.solve:
        return
    # warp items: groups of ROWS outputs of any (robot, network); blocks past the block items first
    per_robot = int(0)
    if p < m.heads:
        per_robot = _layer_groups(m, p + m.first_layer)
    else:
        for n in range(NETS):
            per_robot += _reverse_groups(m, n, p - m.heads)
    total = per_robot * nb
    first = (blk + grid - nb % grid) % grid
    item = first * nw + wid
    while item < total:
        b = item // per_robot
        r = item - b * per_robot
        if p < m.heads:
            n, j = _group_net(m, p + m.first_layer, r)
            _forward_item(m, s, n, p + m.first_layer, b, j * ROWS, wl, ws)
        else:
            n = int(-1)
            for nn in range(NETS):  # the network of this group, r its group within it
                c = _reverse_groups(m, nn, p - m.heads)
                if n < 0:
                    if r < c:
                        n = nn
                    else:
                        r -= c
            _reverse_item(m, s, n, _reverse_layer(m, n, p - m.heads), b, r * ROWS, buf, wid, wl, ws)
        item += grid * nw


@functools.cache
def _rollout_kernel(block_dim: int):
    @wp.kernel(enable_backward=False, module="unique", launch_bounds=block_dim, name=f"dreamer_grid_{block_dim}")
    def dreamer_grid_kernel(
        m: GridModel,
        phase_begin: int,
        phase_end: int,
        lanes: int,
        grid: int,
        scratch: wp.array2d[float],
        # outputs
        s: GridState,
    ):
        blk, lane = wp.tid()
        buf = shared_row(scratch, blk, SHARED_FLOATS)
        for g in range(phase_begin, phase_end):
            if g > phase_begin:
                _grid_barrier(s.counter, (g - phase_begin) * grid)
            _phase(m, s, g, blk, lane, lanes, grid, buf)

    return dreamer_grid_kernel


def grid_rollout(
    roll: GridDreamerRollout,
    q0: wp.array2d[float],
    qdot0: wp.array2d[float],
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    q_rl: wp.array3d[float],
    a_rl: wp.array3d[float],
) -> None:
    """The Dreamer rollout (Algorithm 1) of ``H = q_rl.shape[1]`` steps from ``(q0, qdot0)`` (B, 18)
    in one launch (CUDA; one per phase on the CPU): ``q_rl[:, k] = q_{k+1}`` (B, H, 18),
    ``a_rl[:, k] = a_k`` (B, H, 12), and the final state in ``(q, qdot)`` (B, 18)."""
    rows = roll.num_robots
    for name, a, shape in (("q0", q0, (rows, NQ)), ("qdot0", qdot0, (rows, NQ)), ("q", q, (rows, NQ)),
                           ("qdot", qdot, (rows, NQ))):  # fmt: skip
        if a.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    horizon = q_rl.shape[1]
    if q_rl.shape != (rows, horizon, NQ) or a_rl.shape != (rows, horizon, NU) or horizon < 1:
        raise ValueError(f"q_rl, a_rl must be ({rows}, H, {NQ}), ({rows}, H, {NU}); got {q_rl.shape}, {a_rl.shape}")
    s = GridState()
    s.q0, s.qdot0, s.q, s.qdot, s.act = q0, qdot0, q, qdot, roll.act
    s.q_rl, s.a_rl, s.counter = q_rl, a_rl, roll.counter
    s.m_sys, s.rhs_sys = roll.m_sys, roll.rhs_sys
    s.num_robots, s.horizon = rows, horizon
    lanes = roll.block_dim
    kernel = _rollout_kernel(lanes)
    total = roll.phases(horizon)
    if roll.device.is_cuda:
        roll.counter.zero_()
        spans = [(0, total)]
    else:
        spans = [(g, g + 1) for g in range(total)]
    for begin, end in spans:
        wp.launch(kernel, dim=(roll.grid, lanes), inputs=[roll.model, begin, end, lanes, roll.grid, roll.scratch],
                  outputs=[s], block_dim=lanes, device=roll.device)  # fmt: skip
