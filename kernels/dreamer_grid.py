"""The whole Dreamer rollout of a few robots in one launch: every layer spread over the grid.

Layer by layer, one step of Algorithm 1 (``a_k = pi(z_k)``, ``z_{k+1} = d(z_k, a_k)``) is about
25 launches of a handful of rows each, on three streams; their latency, not their work, sets its
time (~57 us per step at B = 1 on an H100). :mod:`.dreamer_step` ran a step in one block per
(robot, network), which streams each network's weights through one SM and was slower still. Here
all ``H`` steps run in one launch of ``grid`` blocks that meet at a grid-wide barrier between
*phases*; inside a phase every warp of the grid takes groups of :data:`~.block_mlp.ROWS` outputs of
any (robot, network):

- ``init``: the state and every network's standardised inputs;
- forward phase ``l``: layer ``l`` of the mass (with the tangent along ``qdot``), potential, force
  and policy networks together (the potential's scalar output is not needed and skipped);
- ``heads`` (a block per robot): ``Mdot qdot``, the scaled adjoint seed of ``K = 1/2 qdot^T M
  qdot`` (as :func:`.lagrangian.lagrangian_terms`), the policy's PD torques and ``a_k``; beside it,
  the warps of the other blocks run the potential's top adjoint layer;
- reverse phases: the adjoint layers of the mass and potential networks down to the first hidden
  layer;
- ``solve`` (a block per robot): the input layers' adjoints (``dK/dx``, ``dV/dx``), ``M = L L^T +
  eps I``, the block's tile Cholesky solve of ``M qddot = B u + H - c - G``, the step of paper
  eq. 3, the record ``q_{k+1}`` and the next step's network inputs.

``M`` depends on ``q`` alone, so with *factor blocks* (``factor_ahead``; the CUDA default where
they fit, see :data:`FACTOR_AHEAD_ON_CUDA`) the last ``B`` blocks build it and its inverse (tile Cholesky, then the
solve against the identity) during the heads and adjoint phases: they arrive at those phases'
barriers ahead (a counter per barrier) and take none of their items, and the solve waits on the
robot's flag and multiplies by ``M^-1``.

With ``L``-layer networks a step is ``2 L + 1`` phases (7 for [256, 256]): a barrier (an atomic
counter, 0.4-1.1 us on an H100) instead of a launch per layer and network. What each warp does in
a phase (layer, sizes, offsets) comes from a small table built on the host (:func:`item_table`).
Values another block wrote are read from L2 (``ld.global.cg``), never from a possibly stale L1
line. The grid must be resident at once (at most one block per SM is launched). On the CPU a block
is one thread and the kernel is launched once per phase, so the same code runs without a barrier.
Float32 throughout.

Measured on an H100 ([256, 256] networks, H = 16, ``scripts/bench_dreamer.py``,
``docs/results/dreamer_grid_table_h100.*``): 1.03x / 1.38x / 1.47x the layer path at B = 1 / 16 /
64. A forward or adjoint phase costs ~5 us at B = 1 (7 us before the item table) and the solve
20 us (31 us with a one-warp shared-memory Cholesky), so most of the launches saved are spent
again inside the phases.
"""

from __future__ import annotations

import functools
import math

import numpy as np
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
"""Threads per block on CUDA (the CPU runs a block as one thread): the fastest of 128 / 256 / 512 on
an H100 at B = 1, 16 and 64."""
MAX_ROBOTS = 64
"""Most robots the grid rollout takes (a phase's groups are spread over at most one block per SM;
larger batches have the rows to fill the GPU layer by layer)."""
MAX_WIDTH = 512
"""Widest layer the grid rollout takes."""
GRID_ON_CUDA = True
"""Whether ``dreamer_step="auto"`` uses the grid rollout on CUDA (for :data:`AUTO_MIN_ROBOTS` to
:data:`MAX_ROBOTS` robots): by measurement on an H100, 1.03x / 1.38x / 1.47x the layer path at
B = 1 / 16 / 64, and the B = 1 planner step 2.648 -> 2.585 ms at H = 16."""
AUTO_MIN_ROBOTS = 1
"""Fewest robots for which ``"auto"`` picks the grid rollout on CUDA."""
FACTOR_AHEAD_ON_CUDA = True
"""Whether :class:`GridDreamerRollout` runs factor blocks ahead of the solve by default on CUDA
(where :meth:`~GridDreamerRollout.factor_ahead_fits`). By measurement on an H100 (B = 1, H = 16,
[256, 256]; ``dreamer_grid_factor_ahead_h100.txt``): the rollout 0.913 -> 0.737 ms, the solve phase
19.4 -> 8.1 us, and the states after 16 steps within 2.1e-7 of float64's (as with the in-solve
factor) at 1, 4 and 16 robots, the same bits in every repeat (``factor_ahead=False`` or
``bench_dreamer.py --grid-factor-ahead off`` opts out)."""
SOLVE_ITEMS = 6
"""Warp items of the solve phase: three groups of :data:`~.block_mlp.ROWS` of the 18 inputs of the
mass's and the potential's input-layer adjoints."""
EXTRA = 64
"""Floats per robot after the four networks' regions: ``Mdot qdot``, seed scale, torques."""
E_MDV, E_SCALE, E_U = 0, 24, 32

# a network's region of a robot's row, in units of the width W: x, its tangent, then hidden
# h / act' s / tangent t (depth slots each), then output, its tangent, the adjoint ping-pong and
# the output seed (_off slots 0..4)
_R_H = 2
_SLOTS_AFTER_HIDDEN = 5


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
    heads: int
    """Phase (within a step) of the heads: after the deepest network's forward phases; the reverse
    phases follow."""
    solve: int
    """Phase (within a step) of the solve; ``solve + 1`` phases make a step."""
    items: wp.array2d[int]
    """Per (phase p within a step, network n), row ``p * 4 + n``: the layer pass the phase runs for
    that network, as :data:`ITEM_FIELDS` (built on the host, :func:`item_table`)."""
    ahead: int
    """Factor blocks (0: none): with ``ahead = B`` the last B blocks factor the robots' mass matrices
    during the heads and adjoint phases (see :class:`GridDreamerRollout`)."""
    eye: wp.array3d[float]
    """The (18, 18) identity, (1, 18, 18): the right-hand side that turns the factor into ``M^-1``."""


ITEM_FIELDS = ("groups", "first_group", "layer", "reverse", "rows", "cols", "w_off", "b_off")
"""Columns of :attr:`GridModel.items`: output groups of :data:`~.block_mlp.ROWS` (0: no pass), the
network's first group among the phase's groups of one robot, the layer, 1 for the adjoint, the
product's rows (outputs) and columns, and the layer's weight and bias offsets."""
_I_GROUPS, _I_FIRST, _I_LAYER, _I_REVERSE, _I_ROWS, _I_COLS, _I_WOFF, _I_BOFF = range(8)


def item_table(nets, heads: int, solve: int) -> list[list[int]]:
    """Rows of :attr:`GridModel.items` for networks ``nets`` (mass, potential, force, policy
    :class:`~.mlp.MLPWeights`): forward phases ``p < heads`` run layer ``p``; reverse phase
    ``r = p - heads`` the mass's adjoint layer ``L - r`` (r >= 1) and the potential's ``L - 1 - r``,
    down to layer 1; the solve runs both input layers' adjoints (layer 0)."""
    rows = []
    for p in range(solve + 1):
        first = 0
        for n, net in enumerate(nets):
            n_layers = len(net.layers)
            li, rev = -1, 0
            if p == solve:
                if n in (MASS, POTENTIAL):
                    li, rev = 0, 1
            elif p < heads:
                if p < n_layers and not (n == POTENTIAL and p == n_layers - 1):
                    li = p
            else:
                r = p - heads
                top = n_layers - r if n == MASS and r >= 1 else n_layers - 1 - r if n == POTENTIAL else -1
                if top >= 1:
                    li, rev = top, 1
            if li < 0:
                rows.append([0, first, 0, 0, 0, 0, 0, 0])
                continue
            out_dim, in_dim = net.dims[li + 1], net.dims[li]
            n_rows, n_cols = (in_dim, out_dim) if rev else (out_dim, in_dim)
            groups = -(-n_rows // ROWS)
            w_off = sum(net.dims[i] * net.dims[i + 1] for i in range(li))
            b_off = sum(net.dims[i + 1] for i in range(li))
            rows.append([groups, first, li, rev, n_rows, n_cols, w_off, b_off])
            first += groups
    return rows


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
    """Per barrier (the one before the launch's phase ``g - phase_begin``) the blocks arrived, then
    per robot (the last :data:`MAX_ROBOTS`) the phase whose factor is ready, plus one; zeroed before
    each launch."""
    m_sys: wp.array3d[float]
    """Per robot: the mass matrix of the solve, (B, 18, 18)."""
    m_inv: wp.array3d[float]
    """Per robot: ``M^-1`` from the factor blocks, (B, 18, 18)."""
    rhs_sys: wp.array2d[float]
    """Per robot: the right-hand side, then the solution, of the solve, (B, 18)."""
    num_robots: int


def supported(dynamics: LagrangianWeights, policy: MLPWeights, num_robots: int) -> bool:
    """Whether the grid rollout takes these networks and this many robots."""
    nets = (dynamics.mass, dynamics.potential, dynamics.force, policy)
    return (
        1 <= num_robots <= MAX_ROBOTS
        and max(max(n.dims) for n in nets) <= MAX_WIDTH
        and dynamics.potential.out_dim == 1
        and (policy.in_dim, policy.out_dim) == (2 * NQ, NU)
    )


def use_grid(dynamics: LagrangianWeights, policy: MLPWeights, num_robots: int, device) -> bool:
    """The ``dreamer_step="auto"`` choice of the grid rollout (CUDA only: on the CPU the fused step
    of :mod:`.dreamer_step` is faster)."""
    if not wp.get_device(device).is_cuda or not GRID_ON_CUDA or num_robots < AUTO_MIN_ROBOTS:
        return False
    return supported(dynamics, policy, num_robots)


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
        block_dim: Threads per block on CUDA (a multiple of 32 in [64, 1024]).
        grid: Blocks on CUDA (default: enough for one output group per warp in the widest phase,
            at most one per SM).
        factor_ahead: Factor the full mass matrix (``M = L L^T + eps I``, the tile Cholesky, then
            ``M^-1``) in blocks of its own while the heads and adjoint phases run, instead of in
            the solve (which then waits for it and multiplies by ``M^-1``): the factor blocks
            arrive at those phases' barriers ahead and skip their items. ``None`` (default): on
            CUDA with :data:`FACTOR_AHEAD_ON_CUDA`, for a full mass when the grid has blocks to
            spare (:meth:`factor_ahead_fits`); never on the CPU unless asked (the tests do).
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
        grid: int | None = None,
        factor_ahead: bool | None = None,
    ):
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
        m.net_size = (_R_H + 3 * m.depth + _SLOTS_AFTER_HIDDEN) * w
        m.extra = NETS * m.net_size
        m.heads = max(layers)
        m.solve = m.heads + max(layers[MASS] - 1, layers[POTENTIAL] - 2, 0) + 1
        m.items = wp.array(item_table(nets, m.heads, m.solve), dtype=int, device=self.device)
        if max(2 * w + 4 * 32, w + 2 * 32 + NQ * NQ) > SHARED_FLOATS:  # the heads' and the solve's floats
            raise ValueError(f"width {w} exceeds the block items' shared memory")
        self.model = m
        self.num_robots = int(num_robots)
        self.block_dim = int(block_dim) if self.device.is_cuda else 1
        self.phases_per_step = m.solve + 1
        if self.device.is_cuda:
            sms = wp.get_device(self.device).sm_count
            widest = max(self._groups(nets, p) for p in range(m.heads))
            need = math.ceil(self.num_robots * widest / (self.block_dim // WARP_SIZE))
            self.grid = int(grid) if grid is not None else max(1, min(sms, need))
            if not 1 <= self.grid <= sms:
                raise ValueError(f"grid must be in [1, {sms}] (one resident block per SM), got {self.grid}")
        else:
            self.grid = self.num_robots
        if factor_ahead is None:
            factor_ahead = self.device.is_cuda and FACTOR_AHEAD_ON_CUDA and m.full != 0 and self.factor_ahead_fits(nets)
        self.factor_ahead = bool(factor_ahead) and m.full != 0
        """Whether factor blocks factor the mass matrices ahead of the solve."""
        m.ahead = self.num_robots if self.factor_ahead else 0
        if not self.device.is_cuda:
            self.grid += m.ahead  # the factor blocks: one more block per robot
        dev = self.device
        m.eye = wp.array(np.eye(NQ, dtype=np.float32)[None], dtype=float, device=dev)
        self.act = wp.zeros((self.num_robots, m.extra + EXTRA), dtype=float, device=dev)
        self.counter = wp.zeros(self.phases(1) + MAX_ROBOTS, dtype=int, device=dev)
        self.m_sys = wp.zeros((self.num_robots, NQ, NQ), dtype=float, device=dev)
        self.m_inv = wp.zeros((self.num_robots, NQ, NQ), dtype=float, device=dev)
        self.rhs_sys = wp.zeros((self.num_robots, NQ), dtype=float, device=dev)
        self.scratch = wp.zeros((1 if dev.is_cuda else self.grid, SHARED_FLOATS), dtype=float, device=dev)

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

    def factor_ahead_fits(self, nets) -> bool:
        """Whether one factor block per robot leaves enough blocks for the warp items of the heads
        and adjoint phases to take one round (CUDA's grid size)."""
        m = self.model
        nw = max(self.block_dim // WARP_SIZE, 1)
        table = item_table(nets, m.heads, m.solve)
        groups = [sum(table[p * NETS + n][_I_GROUPS] for n in range(NETS)) for p in range(m.heads, m.solve)]
        return math.ceil(self.num_robots * max(groups) / nw) + self.num_robots <= self.grid

    def state(self, q0, qdot0, q, qdot, q_rl, a_rl) -> GridState:
        """The :class:`GridState` of one launch on these arrays (the counter sized for ``q_rl``'s
        horizon, reallocated when it is too small)."""
        need = self.phases(q_rl.shape[1]) + MAX_ROBOTS
        if self.counter.shape[0] < need:
            self.counter = wp.zeros(need, dtype=int, device=self.device)
        s = GridState()
        s.q0, s.qdot0, s.q, s.qdot, s.act = q0, qdot0, q, qdot, self.act
        s.q_rl, s.a_rl, s.counter = q_rl, a_rl, self.counter
        s.m_sys, s.m_inv, s.rhs_sys = self.m_sys, self.m_inv, self.rhs_sys
        s.num_robots = self.num_robots
        return s


# --------------------------------------------------------------------------------------------
# Native helpers

# Barriers and flags as in CUTLASS's ``GenericBarrier``: arrive with ``fence.acq_rel.gpu`` and a relaxed
# ``red``, wait by spinning on ``ld.acquire.gpu``, the block's barrier ordering the other threads'
# accesses around the first thread's (rather than ``__threadfence`` before and after a volatile spin).
_RELEASE = (
    'asm volatile("fence.acq_rel.gpu;\\n\\tred.relaxed.gpu.global.{op}.s32 [%0], %1;" :: "l"(p), "r"(v) : "memory");'
)
_RELEASE_ADD = _RELEASE.format(op="add")
_RELEASE_MAX = _RELEASE.format(op="max")
_ACQUIRE_SPIN = """int seen;
    do {
        asm volatile("ld.acquire.gpu.global.b32 %0, [%1];" : "=r"(seen) : "l"(p) : "memory");
    } while (seen < target);"""

_GRID_BARRIER = f"""
#if defined(__CUDA_ARCH__)
__syncthreads();
if (threadIdx.x == 0) {{
    int* p = counter.data + index;
    int v = 1;
    {_RELEASE_ADD}
    {_ACQUIRE_SPIN}
}}
__syncthreads();
#endif
return 0;
"""

_GRID_ARRIVE = f"""
#if defined(__CUDA_ARCH__)
__syncthreads();
if (threadIdx.x == 0) {{
    int* p = counter.data + index;
    int v = 1;
    {_RELEASE_ADD}
}}
#endif
return 0;
"""

_SIGNAL = f"""
#if defined(__CUDA_ARCH__)
__syncthreads();
if (threadIdx.x == 0) {{
    int* p = counter.data + index;
    int v = value;
    {_RELEASE_MAX}
}}
#endif
return 0;
"""

_GRID_WAIT = f"""
#if defined(__CUDA_ARCH__)
if (threadIdx.x == 0) {{
    int* p = counter.data + index;
    {_ACQUIRE_SPIN}
}}
__syncthreads();
#endif
return 0;
"""

_WARP_WAIT = f"""
#if defined(__CUDA_ARCH__)
if ((threadIdx.x & 31) == 0) {{
    int* p = counter.data + index;
    {_ACQUIRE_SPIN}
}}
__syncwarp();
#endif
return 0;
"""

_FENCE = """
#if defined(__CUDA_ARCH__)
__threadfence();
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

_LOAD_CG3 = """
#if defined(__CUDA_ARCH__)
return __ldcg(&a.data[(i * a.shape[1] + j) * a.shape[2] + k]);
#else
return a.data[(i * a.shape[1] + j) * a.shape[2] + k];
#endif
"""


@wp.func_native(_GRID_BARRIER)
def _grid_barrier(counter: wp.array[int], index: int, target: int) -> int:
    """Every block of the grid waits here until ``target`` blocks have arrived at barrier
    ``index`` (``counter[index]``, zero at the launch); orders all their earlier writes before
    everyone's later reads. A no-op on the CPU (one launch per phase)."""
    ...


@wp.func_native(_GRID_ARRIVE)
def _grid_arrive(counter: wp.array[int], index: int) -> int:
    """Arrive at barrier ``index`` without waiting there (a factor block, ahead of the phases it
    skips). A no-op on the CPU."""
    ...


@wp.func_native(_SIGNAL)
def _signal(counter: wp.array[int], index: int, value: int) -> int:
    """Raise ``counter[index]`` to ``value`` after this block's earlier writes (a flag that
    :func:`_grid_wait` reads). A no-op on the CPU."""
    ...


@wp.func_native(_GRID_WAIT)
def _grid_wait(counter: wp.array[int], index: int, target: int) -> int:
    """Wait until ``counter[index] >= target`` (a barrier this block arrived at ahead, or a
    :func:`_signal`); orders the writes before it before this block's later reads. A no-op on the
    CPU."""
    ...


@wp.func_native(_WARP_WAIT)
def _warp_wait(counter: wp.array[int], index: int, target: int) -> int:
    """:func:`_grid_wait` for the calling warp alone (every lane of it calls): its first lane waits
    until ``counter[index] >= target``, then orders the writes before it before the warp's later
    reads. A no-op on the CPU."""
    ...


@wp.func_native(_FENCE)
def _fence() -> int:
    """Order this thread's writes before its later accesses for the whole device (``__threadfence``)."""
    ...


_CLOCK = """
#if defined(__CUDA_ARCH__)
return (wp::int64)clock64();
#else
return (wp::int64)0;
#endif
"""


@wp.func_native(_CLOCK)
def _clock() -> wp.int64:
    """The SM's cycle counter (``clock64``; comparable within a block only); 0 on the CPU."""
    ...


@wp.func_native(_LOAD_CG)
def _ldcg(a: wp.array2d[float], i: int, j: int) -> float:
    """``a[i, j]`` from L2 (what another block wrote in this launch)."""
    ...


@wp.func_native(_LOAD_CG3)
def _ldcg3(a: wp.array3d[float], i: int, j: int, k: int) -> float:
    """``a[i, j, k]`` from L2."""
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


@wp.func
def _pick8(v: vec8, i: int) -> float:
    """``v[i]`` by static indices: a lane-dependent index would put ``v`` in local memory on CUDA."""
    r = float(0.0)
    for c in range(ROWS):
        if c == i:
            r = v[c]
    return r


# --------------------------------------------------------------------------------------------
# Phase items


@wp.func
def _dense_item(m: GridModel, s: GridState, row: int, n: int, b: int, j0: int, wl: int, ws: int):
    """One warp: outputs ``j0 .. j0 + ROWS`` of the layer pass in row ``row`` of the item table for
    network ``n`` and robot ``b``: forward (``y = act(x W^T + b)``, its act' and for the mass its
    tangent) or the adjoint ``g_in = (g W) * s_in`` (at layer 0 without ``s_in``, into adjoint slot
    0). One call site of the products for every pass; the epilogue's operands (bias, act') are
    loaded before the products, so that their latency hides behind them."""
    li = m.items[row, _I_LAYER]
    reverse = m.items[row, _I_REVERSE]
    n_rows = m.items[row, _I_ROWS]
    n_cols = m.items[row, _I_COLS]
    w_off = m.items[row, _I_WOFF]
    b_off = m.items[row, _I_BOFF]
    net = _net(m, n)
    last = li == net.n_layers - 1
    a = net.w
    x_off = _off(m, n, -2)
    t_off = -1
    if reverse != 0:
        a = net.wt
        x_off = _off(m, n, 2 + (li + 1) % 2)
        if last:
            x_off = _off(m, n, 4)
    elif li > 0:
        x_off = _off_h(m, n, 0, li - 1)
        if n == MASS:
            t_off = _off_h(m, n, 2, li - 1)
    elif n == MASS:
        t_off = _off(m, n, -1)
    s_in = _off_h(m, n, 1, li - 1)
    pre = float(1.0)  # bias (forward) or act' of the input (adjoint) of the output this lane finishes
    j = j0 + wl
    if wl < ROWS and j < n_rows:
        if reverse == 0:
            pre = net.b[b_off + j]
        elif li > 0:
            pre = _ldcg(s.act, b, s_in + j)
    z, zt = _rows_dot_cg(a, w_off, n_rows, n_cols, j0, s.act, b, x_off, t_off, wl, ws)
    u = wl
    while u < ROWS:
        j = j0 + u
        if j < n_rows:
            if u != wl:  # the CPU's one lane finishes every output
                pre = float(1.0)
                if reverse == 0:
                    pre = net.b[b_off + j]
                elif li > 0:
                    pre = _ldcg(s.act, b, s_in + j)
            if reverse != 0:
                s.act[b, _off(m, n, 2 + li % 2) + j] = _pick8(z, u) * pre
            else:
                act = net.act
                y_off = _off_h(m, n, 0, li)
                ty_off = _off_h(m, n, 2, li)
                if last:
                    act = LINEAR
                    y_off = _off(m, n, 0)
                    ty_off = _off(m, n, 1)
                zu = _pick8(z, u) + pre
                s.act[b, y_off + j] = activate(act, zu)
                d = activate_grad(act, zu)
                if not last:
                    s.act[b, _off_h(m, n, 1, li) + j] = d
                if t_off >= 0:
                    s.act[b, ty_off + j] = _pick8(zt, u) * d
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


@wp.func
def _heads(m: GridModel, s: GridState, k: int, b: int, buf: wp.array[float], lane: int, lanes: int):
    """Block item of robot ``b``: ``Mdot qdot``, the adjoint seed of K (scaled), the policy's
    torques and the record ``a_k``."""
    w = m.width
    so = 0  # shared floats: o, do (W each), v, w = L^T v, wdot = Ldot^T v, the actions, the joint angles
    sdo = w
    sv = 2 * w
    sw = sv + 32
    swd = sw + 32
    sa = swd + 32
    sj = sa + 16
    n_o = m.mass.dims[m.mass.n_layers]
    o_off = _off(m, MASS, 0)
    do_off = _off(m, MASS, 1)
    a_off = _off(m, POLICY, 0)
    i = lane
    while i < n_o:
        buf[so + i] = _ldcg(s.act, b, o_off + i)
        buf[sdo + i] = _ldcg(s.act, b, do_off + i)
        i += lanes
    i = lane
    while i < NQ:
        buf[sv + i] = _ldcg(s.qdot, b, i)
        if i < NU:  # (loaded with the rest rather than after the mass terms)
            buf[sa + i] = _ldcg(s.act, b, a_off + i)
            buf[sj + i] = _ldcg(s.q, b, NROOT + i)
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
            buf[swd + j] = awd
            j += lanes
        block_sync()
        i = lane
        while i < NQ:
            oi = buf[so + i]
            gi = sigmoid(oi)
            vi = buf[sv + i]
            wi = buf[sw + i]
            acc = gi * buf[sdo + i] * wi + softplus(oi) * buf[swd + i]
            s.act[b, seed + i] = vi * wi * gi * inv
            for jj in range(i):
                c = _lower(i, jj)
                wj = buf[sw + jj]
                acc += buf[sdo + c] * wj + buf[so + c] * buf[swd + jj]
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
    i = lane
    while i < NU:
        a = buf[sa + i]
        s.act[b, e + E_U + i] = actuator(a, buf[sj + i], buf[sv + NROOT + i], m.q_default[i], m.kp, m.kd,
                                         m.action_scale, m.torque_limit[i])  # fmt: skip
        s.a_rl[b, k, i] = a
        i += lanes
    if lane == 0:
        s.act[b, e + E_SCALE] = scale


@wp.func
def _l_at(buf: wp.array[float], o: int, i: int, k: int) -> float:
    """``L[i, k]`` (k <= i) of the full mass factor from the outputs at ``buf[o:]``."""
    if k == i:
        return softplus(buf[o + i])
    return buf[o + _lower(i, k)]


@wp.func
def _build_mass(m: GridModel, s: GridState, b: int, buf: wp.array[float], so: int, lane: int, lanes: int):
    """``M = L L^T + eps I`` of robot ``b`` into ``s.m_sys[b]`` from the full factor's outputs at
    ``buf[so:]``; ends with the block's writes visible to the tile loads."""
    p = lane
    while p < NQ * NQ:
        i = p // NQ
        j = p - i * NQ
        acc = float(0.0)
        for kk in range(wp.min(i, j) + 1):
            acc += _l_at(buf, so, i, kk) * _l_at(buf, so, j, kk)
        if i == j:
            acc += m.eps
        s.m_sys[b, i, j] = acc
        p += lanes
    _fence()
    block_sync()


@wp.func
def _flag(s: GridState, b: int) -> int:
    """Counter slot of robot ``b``'s factor-ready flag."""
    return s.counter.shape[0] - MAX_ROBOTS + b


@wp.func
def _factor(m: GridModel, s: GridState, b: int, ready: int, buf: wp.array[float], lane: int, lanes: int):
    """Factor block item of robot ``b``: ``M^-1`` (``M = L L^T + eps I``, the block's tile Cholesky,
    then the solve against the identity) into ``s.m_inv[b]``; then its flag is raised to ``ready``."""
    n_o = m.mass.dims[m.mass.n_layers]
    i = lane
    while i < n_o:
        buf[i] = _ldcg(s.act, b, _off(m, MASS, 0) + i)
        i += lanes
    block_sync()
    _build_mass(m, s, b, buf, 0, lane, lanes)
    factor = wp.tile_cholesky(wp.tile_load(s.m_sys[b], shape=(NQ, NQ)))
    inv = wp.tile_cholesky_solve(factor, wp.tile_load(m.eye[0], shape=(NQ, NQ)))
    wp.tile_store(s.m_inv[b], inv)
    _fence()
    _signal(s.counter, _flag(s, b), ready)


@wp.func
def _solve_operands(m: GridModel, s: GridState, b: int, ready: int, buf: wp.array[float], pre: int, sinv: int,
                    lane: int, lanes: int):  # fmt: skip
    """What the solve of robot ``b`` reads that earlier phases wrote, into shared memory by ``lanes``
    lanes (whole warps): the actuator torques, the force, ``Mdot qdot``, q and qdot (32 floats each
    from ``pre``), the seed scale (``pre + 160``) and, with factor blocks, ``M^-1`` (``sinv``), each
    warp waiting for the flag to reach ``ready`` before it reads it (0: no wait)."""
    e = m.extra
    if m.full != 0 and m.ahead != 0:
        if ready > 0:
            _warp_wait(s.counter, _flag(s, b), ready)
        c = lane
        while c < NQ * NQ:
            r = c // NQ
            buf[sinv + c] = _ldcg3(s.m_inv, b, r, c - r * NQ)
            c += lanes
    i = lane
    while i < NQ:
        bu = float(0.0)
        if i >= NROOT:
            bu = _ldcg(s.act, b, e + E_U + i - NROOT)
        buf[pre + i] = bu
        buf[pre + 32 + i] = _ldcg(s.act, b, _off(m, FORCE, 0) + i)
        buf[pre + 64 + i] = _ldcg(s.act, b, e + E_MDV + i)
        buf[pre + 96 + i] = _ldcg(s.q, b, i)
        buf[pre + 128 + i] = _ldcg(s.qdot, b, i)
        i += lanes
    if lane == 0:
        buf[pre + 160] = _ldcg(s.act, b, e + E_SCALE)


@wp.func
def _solve(m: GridModel, s: GridState, k: int, b: int, ready: int, buf: wp.array[float], lane: int, lanes: int):
    """Block item of robot ``b``: dK/dx and dV/dx (the input layers' adjoints, by the block's
    warps), the forward dynamics solve, the step, the record ``q_{k+1}`` and the next inputs. With
    factor blocks the solve multiplies by their ``M^-1``, after waiting for the flag to reach
    ``ready`` (0: no wait, the factor came from an earlier launch). The operands from earlier
    phases (:func:`_solve_operands`) load while the six adjoint items run, in the warps past them
    where the block has more than :data:`SOLVE_ITEMS` warps (CUDA), else after them."""
    so = 0  # shared floats: o (W), rhs, solution (32 each), M^-1 (18 x 18, with factor blocks), operands
    srhs = m.width
    sol = srhs
    sinv = srhs + 64
    spre = sinv + NQ * NQ
    ws = wp.min(lanes, WARP_SIZE)
    nw = lanes // ws
    wid = lane // ws
    wl = lane - wid * ws
    spare = SOLVE_ITEMS * ws  # the first lane past the items' warps
    if nw > SOLVE_ITEMS and lane >= spare:
        _solve_operands(m, s, b, ready, buf, spre, sinv, lane - spare, lanes - spare)
    row = m.solve * NETS
    gi = wid
    while gi < SOLVE_ITEMS:  # three groups of 8 of the 18 inputs, for each of the two networks
        n = MASS
        if gi >= 3:
            n = POTENTIAL
        _dense_item(m, s, row + n, n, b, (gi % 3) * ROWS, wl, ws)
        gi += nw
    n_o = m.mass.dims[m.mass.n_layers]
    if m.ahead == 0:
        i = lane
        while i < n_o:
            buf[so + i] = _ldcg(s.act, b, _off(m, MASS, 0) + i)
            i += lanes
    if nw <= SOLVE_ITEMS:
        _solve_operands(m, s, b, ready, buf, spre, sinv, lane, lanes)
    block_sync()  # (orders the items' global writes before the block's reads: no fence needed)
    scale = buf[spre + 160]
    gk = _off(m, MASS, 2)
    gv = _off(m, POTENTIAL, 2)
    i = lane
    while i < NQ:
        cor = buf[spre + 64 + i] - _ldcg(s.act, b, gk + i) * scale / m.mass.in_std[i]  # c = Mdot v - dK/dq
        g = _ldcg(s.act, b, gv + i) / m.potential.in_std[i]
        buf[srhs + i] = buf[spre + i] + buf[spre + 32 + i] - cor - g
        i += lanes
    if m.full != 0 and m.ahead != 0:  # M^-1 from the robot's factor block
        block_sync()
        sol = srhs + 32
        i = lane
        while i < NQ:
            acc = float(0.0)
            for j in range(NQ):
                acc += buf[sinv + i * NQ + j] * buf[srhs + j]
            buf[sol + i] = acc
            i += lanes
    elif m.full != 0:  # M = L L^T + eps I and the block's tile Cholesky, through global scratch
        i = lane
        while i < NQ:
            s.rhs_sys[b, i] = buf[srhs + i]
            i += lanes
        _build_mass(m, s, b, buf, so, lane, lanes)
        x = wp.tile_cholesky_solve(wp.tile_cholesky(wp.tile_load(s.m_sys[b], shape=(NQ, NQ))),
                                   wp.tile_load(s.rhs_sys[b], shape=(NQ,)))  # fmt: skip
        wp.tile_store(s.rhs_sys[b], x)
        _fence()
        block_sync()
        i = lane
        while i < NQ:
            buf[srhs + i] = _ldcg(s.rhs_sys, b, i)
            i += lanes
    else:
        i = lane
        while i < NQ:
            buf[srhs + i] = buf[srhs + i] / (softplus(buf[so + i]) + m.eps)
            i += lanes
    block_sync()
    dt = m.dt
    i = lane
    while i < NQ:
        qdd = buf[sol + i]
        q = buf[spre + 96 + i]
        v = buf[spre + 128 + i]
        q1 = q + v * dt + qdd * dt * dt
        s.q[b, i] = q1
        s.qdot[b, i] = v + qdd * dt
        s.q_rl[b, k, i] = q1
        i += lanes
    block_sync()
    _write_inputs(m, s, b, lane, lanes)


@wp.func
def _ahead_barrier(m: GridModel, g: int, blk: int, grid: int, phase_begin: int) -> int:
    """How block ``blk`` meets the barrier before global phase ``g``: 0 arrives and waits, 1 skips
    it (a factor block that arrived ahead, with nothing to do in phase ``g``), 2 only waits (the
    solve's barrier, arrived at ahead)."""
    if m.ahead == 0 or blk < grid - m.ahead or g == 0:
        return 0
    p = (g - 1) % (m.solve + 1)
    if p <= m.heads or g - (p - m.heads) < phase_begin:  # (the heads phase ran in an earlier launch)
        return 0
    if p < m.solve:
        return 1
    return 2


@wp.func
def _item_spread(work: int, nb: int, nw: int, total: int, heads: bool) -> int:
    """Blocks that a phase's ``total`` warp items are dealt round: all ``work`` blocks, or in the
    heads phase, where the items fit the others' ``nw`` warps, those past the ``nb`` block items."""
    if heads and work > nb and total <= (work - nb) * nw:
        return work - nb
    return work


@wp.func
def _first_item(blk: int, wid: int, work: int, nb: int, spread: int, total: int) -> int:
    """Warp ``wid``'s first item in block ``blk`` (its later ones follow every ``spread * nw``):
    item ``i`` goes to the block of rank ``i % spread``, ranks counted from block ``nb % work``
    (past the block items); blocks of rank ``spread`` and up take none (``total``)."""
    rank = (blk + work - nb % work) % work
    if rank >= spread:
        return total
    return wid * spread + rank


@wp.func
def _phase(
    m: GridModel,
    s: GridState,
    g: int,
    phase_begin: int,
    phase_end: int,
    blk: int,
    lane: int,
    lanes: int,
    grid: int,
    buf: wp.array[float],
):
    """Global phase ``g`` (0: init; then ``solve + 1`` per step) for block ``blk`` of a launch of
    phases ``[phase_begin, phase_end)``."""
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
            b += grid
        return
    k = (g - 1) // (m.solve + 1)
    p = g - 1 - k * (m.solve + 1)
    ahead = m.solve - m.heads  # phases from the heads to the solve
    if p == m.heads or p == m.solve:  # block items first (block-uniform)
        ready = 0  # the solve's wait for the factor: when its heads phase ran in this launch
        if g - ahead >= phase_begin:
            ready = g - ahead + 1
        b = blk
        while b < nb:
            if p == m.heads:
                _heads(m, s, k, b, buf, lane, lanes)
            else:
                _solve(m, s, k, b, ready, buf, lane, lanes)
            block_sync()
            b += grid
    if p == m.solve:
        return
    work = grid  # blocks taking warp items
    if m.ahead > 0 and p >= m.heads:
        work = grid - m.ahead
        if blk >= work:  # a factor block: its robot's M^-1 in the heads phase, nothing after
            if p == m.heads:
                for gg in range(g + 1, wp.min(g + ahead, phase_end - 1) + 1):
                    _grid_arrive(s.counter, gg - phase_begin)
                _factor(m, s, blk - work, g + 1, buf, lane, lanes)
            return
    # warp items: groups of ROWS outputs of any (robot, network), dealt round the blocks (item i to
    # the block of rank i % spread, so that a phase of few items puts one or two on each SM rather
    # than filling a few SMs' warps); ranks start past the block items, and in the heads phase,
    # where its items fit the other blocks, those blocks take none
    ws = wp.min(lanes, WARP_SIZE)
    nw = lanes // ws
    wid = lane // ws
    wl = lane - wid * ws
    row = p * NETS
    last = row + NETS - 1
    per_robot = m.items[last, _I_FIRST] + m.items[last, _I_GROUPS]
    total = per_robot * nb
    spread = _item_spread(work, nb, nw, total, p == m.heads)
    item = _first_item(blk, wid, work, nb, spread, total)
    while item < total:
        b = item // per_robot
        r = item - b * per_robot
        n = int(NETS - 1)
        for nn in range(NETS - 1):  # the network of this group: the first whose groups end past r
            if r < m.items[row + NETS - 1 - nn, _I_FIRST]:
                n = NETS - 2 - nn
        _dense_item(m, s, row + n, n, b, (r - m.items[row + n, _I_FIRST]) * ROWS, wl, ws)
        item += spread * nw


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
                how = _ahead_barrier(m, g, blk, grid, phase_begin)
                if how == 0:
                    _grid_barrier(s.counter, g - phase_begin, grid)
                elif how == 2:
                    _grid_wait(s.counter, g - phase_begin, grid)
            _phase(m, s, g, phase_begin, phase_end, blk, lane, lanes, grid, buf)

    return dreamer_grid_kernel


@functools.cache
def _stamped_rollout_kernel(block_dim: int):
    """:func:`_rollout_kernel` that also stamps each phase of each block with the SM's cycle
    counter (lane 0, after a block barrier): ``stamps[blk, i, 0]`` when the block has finished
    the work before phase ``i`` of the launch and arrives at its barrier, ``stamps[blk, i, 1]``
    when it leaves the barrier and starts the phase's work (the stamps' block barrier makes the
    work of a block end with its slowest warp). A profile, not the planner's kernel."""

    @wp.kernel(enable_backward=False, module="unique", launch_bounds=block_dim,
               name=f"dreamer_grid_stamped_{block_dim}")  # fmt: skip
    def dreamer_grid_stamped_kernel(
        m: GridModel,
        phase_begin: int,
        phase_end: int,
        lanes: int,
        grid: int,
        scratch: wp.array2d[float],
        # outputs
        s: GridState,
        stamps: wp.array3d[wp.int64],
    ):
        blk, lane = wp.tid()
        buf = shared_row(scratch, blk, SHARED_FLOATS)
        for g in range(phase_begin, phase_end):
            block_sync()
            if lane == 0:
                stamps[blk, g - phase_begin, 0] = _clock()
            if g > phase_begin:
                how = _ahead_barrier(m, g, blk, grid, phase_begin)
                if how == 0:
                    _grid_barrier(s.counter, g - phase_begin, grid)
                elif how == 2:
                    _grid_wait(s.counter, g - phase_begin, grid)
            if lane == 0:
                stamps[blk, g - phase_begin, 1] = _clock()
            _phase(m, s, g, phase_begin, phase_end, blk, lane, lanes, grid, buf)
        block_sync()
        if lane == 0:
            stamps[blk, phase_end - phase_begin, 0] = _clock()

    return dreamer_grid_stamped_kernel


def grid_rollout(
    roll: GridDreamerRollout,
    q0: wp.array2d[float],
    qdot0: wp.array2d[float],
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    q_rl: wp.array3d[float],
    a_rl: wp.array3d[float],
    stamps: wp.array3d[wp.int64] | None = None,
) -> None:
    """The Dreamer rollout (Algorithm 1) of ``H = q_rl.shape[1]`` steps from ``(q0, qdot0)`` (B, 18)
    in one launch (CUDA; one per phase on the CPU): ``q_rl[:, k] = q_{k+1}`` (B, H, 18),
    ``a_rl[:, k] = a_k`` (B, H, 12), and the final state in ``(q, qdot)`` (B, 18).

    ``stamps`` (CUDA, int64 ``(grid, phases + 1, 2)``): run the profiling variant, which records
    each block's cycle counter at each barrier (:func:`_stamped_rollout_kernel`)."""
    rows = roll.num_robots
    for name, a, shape in (("q0", q0, (rows, NQ)), ("qdot0", qdot0, (rows, NQ)), ("q", q, (rows, NQ)),
                           ("qdot", qdot, (rows, NQ))):  # fmt: skip
        if a.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    horizon = q_rl.shape[1]
    if q_rl.shape != (rows, horizon, NQ) or a_rl.shape != (rows, horizon, NU) or horizon < 1:
        raise ValueError(f"q_rl, a_rl must be ({rows}, H, {NQ}), ({rows}, H, {NU}); got {q_rl.shape}, {a_rl.shape}")
    s = roll.state(q0, qdot0, q, qdot, q_rl, a_rl)
    lanes = roll.block_dim
    kernel = _rollout_kernel(lanes)
    total = roll.phases(horizon)
    extra = []
    if stamps is not None:  # the profiling variant
        if not roll.device.is_cuda:
            raise ValueError("grid_rollout: phase stamps need a CUDA device (the CPU runs one launch per phase)")
        if stamps.dtype != wp.int64 or stamps.shape != (roll.grid, total + 1, 2):
            raise ValueError(f"grid_rollout: stamps must be int64 ({roll.grid}, {total + 1}, 2), got "
                             f"{stamps.dtype.__name__} {stamps.shape}")  # fmt: skip
        kernel, extra = _stamped_rollout_kernel(lanes), [stamps]
    if roll.device.is_cuda:
        roll.counter.zero_()
        spans = [(0, total)]
    else:
        spans = [(g, g + 1) for g in range(total)]
    for begin, end in spans:
        wp.launch(kernel, dim=(roll.grid, lanes), inputs=[roll.model, begin, end, lanes, roll.grid, roll.scratch],
                  outputs=[s, *extra], block_dim=lanes, device=roll.device)  # fmt: skip
