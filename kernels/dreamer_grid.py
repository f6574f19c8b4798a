"""The whole Dreamer rollout of a few robots in one launch: every layer spread over the grid.

Layer by layer, one step of Algorithm 1 (``a_k = pi(z_k)``, ``z_{k+1} = d(z_k, a_k)``) is about
25 launches of a handful of rows each, on three streams; their latency, not their work, sets its
time. Here all ``H`` steps run in one launch of ``grid`` blocks that meet at a grid-wide barrier
between *phases*; inside a phase every warp of the grid takes groups of :data:`~.block_mlp.ROWS`
outputs of any (robot, network):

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
they fit) the last ``B`` blocks build it and its inverse (tile Cholesky, then the solve against the
identity) during the heads and adjoint phases: they arrive at those phases'
barriers ahead (a counter per barrier) and take none of their items, and the solve waits on the
robot's flag and multiplies by ``M^-1``.

With ``L``-layer networks a step is ``2 L + 1`` phases (7 for [256, 256]): a barrier (an atomic
counter) instead of a launch per layer and network. What each warp does in a phase (layer, sizes,
offsets) comes from a small table built on the host (:func:`~.dreamer_grid_phases.item_table`).
Values another block wrote are read from L2 (``ld.global.cg``), never from a possibly stale L1
line. The grid must be resident at once (at most one block per SM is launched). On the CPU a block
is one thread and the kernel is launched once per phase, so the same code runs without a barrier.
Float32 throughout.

Here: the host side (weights, layout, grid size; :class:`GridDreamerRollout`), the kernel and its
launcher (:func:`grid_rollout`); the phases and the layout they share with the host are in
:mod:`.dreamer_grid_phases`, the grid barriers, flags and L2 loads in :mod:`.grid_sync`.

Faster than the layer path for a few robots on CUDA (measured: docs/planner_results.md).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import warp as wp

from .block_mlp import ROWS, SHARED_FLOATS, WARP_SIZE, block_sync, pack_mlp, shared_row
from .dreamer_grid_phases import (
    EXTRA,
    ITEM_FIELDS,
    MASS,
    MAX_ROBOTS,
    NETS,
    POTENTIAL,
    GridModel,
    GridState,
    ahead_barrier,
    item_table,
    phase,
    region_floats,
)
from .grid_sync import clock, grid_barrier, grid_wait
from .lagrangian import NQ, NU, LagrangianWeights
from .mlp import MLPWeights

BLOCK_DIM = 256
"""Threads per block on CUDA (the CPU runs a block as one thread; measured: docs/planner_results.md)."""


MAX_WIDTH = 512
"""Widest layer the grid rollout takes."""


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
    """The ``dreamer_step="auto"`` choice of the grid rollout: on CUDA, where it is supported (on the
    CPU, whose launches cost little, the layer path runs)."""
    return wp.get_device(device).is_cuda and supported(dynamics, policy, num_robots)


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
            CUDA for a full mass when the grid has blocks to spare (:meth:`factor_ahead_fits`;
            measured: docs/planner_results.md); never on the CPU unless asked (the tests do).
    """

    def __init__(
        self,
        dynamics: LagrangianWeights,
        policy: MLPWeights,
        num_robots: int,
        *,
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
        m.net_size = region_floats(w, m.depth)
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
            factor_ahead = self.device.is_cuda and m.full != 0 and self.factor_ahead_fits(nets)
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
        g = ITEM_FIELDS.index("groups")
        groups = [sum(table[p * NETS + n][g] for n in range(NETS)) for p in range(m.heads, m.solve)]
        return math.ceil(self.num_robots * max(groups) / nw) + self.num_robots <= self.grid

    def state(self, q0, qdot0, q, qdot, q_rl, a_rl) -> GridState:
        """The :class:`~.dreamer_grid_phases.GridState` of one launch on these arrays (the counter sized for ``q_rl``'s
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


@wp.func
def _meet(m: GridModel, s: GridState, g: int, phase_begin: int, blk: int, grid: int) -> int:
    """Block ``blk``'s barrier before global phase ``g`` (none before the launch's first phase)."""
    if g > phase_begin:
        how = ahead_barrier(m, g, blk, grid, phase_begin)
        if how == 0:
            grid_barrier(s.counter, g - phase_begin, grid)
        elif how == 2:
            grid_wait(s.counter, g - phase_begin, grid)
    return 0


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
            _meet(m, s, g, phase_begin, blk, grid)
            phase(m, s, g, phase_begin, phase_end, blk, lane, lanes, grid, buf)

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
                stamps[blk, g - phase_begin, 0] = clock()
            _meet(m, s, g, phase_begin, blk, grid)
            if lane == 0:
                stamps[blk, g - phase_begin, 1] = clock()
            phase(m, s, g, phase_begin, phase_end, blk, lane, lanes, grid, buf)
        block_sync()
        if lane == 0:
            stamps[blk, phase_end - phase_begin, 0] = clock()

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
