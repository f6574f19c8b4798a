"""The device side of :mod:`.dreamer_grid`: the rollout's layout (:class:`GridModel`,
:class:`GridState`, the phase item table) and what a block does in each phase (:func:`phase`).

A robot's row of activations holds the four networks' regions, then :data:`EXTRA` floats. A
phase's warp items are groups of :data:`~.block_mlp.ROWS` outputs of one layer pass of one
(robot, network), dealt round the blocks (:func:`item_spread`, :func:`first_item`); the heads and
the solve are block items, a block per robot.
"""

from __future__ import annotations

import warp as wp

from .activations import activate, activate_grad, sigmoid, softplus
from .block_mlp import LINEAR, ROWS, UNROLL, WARP_SIZE, PackedMLP, block_sync, vec8, warp_sum8
from .grid_sync import fence, grid_arrive, ldcg, ldcg3, signal, warp_wait
from .lagrangian import NQ, NROOT, NU, _lower
from .trajectory import actuator

MASS, POTENTIAL, FORCE, POLICY = 0, 1, 2, 3
"""Network ids (their order in a robot's activation row)."""
NETS = 4
MAX_ROBOTS = 64
"""Most robots the grid rollout takes (a phase's groups are spread over at most one block per SM;
larger batches have the rows to fill the GPU layer by layer)."""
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


def region_floats(width: int, depth: int) -> int:
    """Floats of one network's region of a robot's row at layer width ``width`` with ``depth``
    hidden slots."""
    return (_R_H + 3 * depth + _SLOTS_AFTER_HIDDEN) * width


@wp.struct
class GridModel:
    """The networks, actuator and layout of a :class:`~.dreamer_grid.GridDreamerRollout`."""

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
    during the heads and adjoint phases (see :class:`~.dreamer_grid.GridDreamerRollout`)."""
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
                acc += ldcg(act, b, x_off + k) * wk
                if t_off >= 0:
                    acc_t += ldcg(act, b, t_off + k) * wk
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
            pre = ldcg(s.act, b, s_in + j)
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
                    pre = ldcg(s.act, b, s_in + j)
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
        buf[so + i] = ldcg(s.act, b, o_off + i)
        buf[sdo + i] = ldcg(s.act, b, do_off + i)
        i += lanes
    i = lane
    while i < NQ:
        buf[sv + i] = ldcg(s.qdot, b, i)
        if i < NU:  # (loaded with the rest rather than after the mass terms)
            buf[sa + i] = ldcg(s.act, b, a_off + i)
            buf[sj + i] = ldcg(s.q, b, NROOT + i)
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
    fence()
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
        buf[i] = ldcg(s.act, b, _off(m, MASS, 0) + i)
        i += lanes
    block_sync()
    _build_mass(m, s, b, buf, 0, lane, lanes)
    factor = wp.tile_cholesky(wp.tile_load(s.m_sys[b], shape=(NQ, NQ)))
    inv = wp.tile_cholesky_solve(factor, wp.tile_load(m.eye[0], shape=(NQ, NQ)))
    wp.tile_store(s.m_inv[b], inv)
    fence()
    signal(s.counter, _flag(s, b), ready)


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
            warp_wait(s.counter, _flag(s, b), ready)
        c = lane
        while c < NQ * NQ:
            r = c // NQ
            buf[sinv + c] = ldcg3(s.m_inv, b, r, c - r * NQ)
            c += lanes
    i = lane
    while i < NQ:
        bu = float(0.0)
        if i >= NROOT:
            bu = ldcg(s.act, b, e + E_U + i - NROOT)
        buf[pre + i] = bu
        buf[pre + 32 + i] = ldcg(s.act, b, _off(m, FORCE, 0) + i)
        buf[pre + 64 + i] = ldcg(s.act, b, e + E_MDV + i)
        buf[pre + 96 + i] = ldcg(s.q, b, i)
        buf[pre + 128 + i] = ldcg(s.qdot, b, i)
        i += lanes
    if lane == 0:
        buf[pre + 160] = ldcg(s.act, b, e + E_SCALE)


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
            buf[so + i] = ldcg(s.act, b, _off(m, MASS, 0) + i)
            i += lanes
    if nw <= SOLVE_ITEMS:
        _solve_operands(m, s, b, ready, buf, spre, sinv, lane, lanes)
    block_sync()  # (orders the items' global writes before the block's reads: no fence needed)
    scale = buf[spre + 160]
    gk = _off(m, MASS, 2)
    gv = _off(m, POTENTIAL, 2)
    i = lane
    while i < NQ:
        cor = buf[spre + 64 + i] - ldcg(s.act, b, gk + i) * scale / m.mass.in_std[i]  # c = Mdot v - dK/dq
        g = ldcg(s.act, b, gv + i) / m.potential.in_std[i]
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
        fence()
        block_sync()
        i = lane
        while i < NQ:
            buf[srhs + i] = ldcg(s.rhs_sys, b, i)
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
def ahead_barrier(m: GridModel, g: int, blk: int, grid: int, phase_begin: int) -> int:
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
def item_spread(work: int, nb: int, nw: int, total: int, heads: bool) -> int:
    """Blocks that a phase's ``total`` warp items are dealt round: all ``work`` blocks, or in the
    heads phase, where the items fit the others' ``nw`` warps, those past the ``nb`` block items."""
    if heads and work > nb and total <= (work - nb) * nw:
        return work - nb
    return work


@wp.func
def first_item(blk: int, wid: int, work: int, nb: int, spread: int, total: int) -> int:
    """Warp ``wid``'s first item in block ``blk`` (its later ones follow every ``spread * nw``):
    item ``i`` goes to the block of rank ``i % spread``, ranks counted from block ``nb % work``
    (past the block items); blocks of rank ``spread`` and up take none (``total``)."""
    rank = (blk + work - nb % work) % work
    if rank >= spread:
        return total
    return wid * spread + rank


@wp.func
def phase(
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
                    grid_arrive(s.counter, gg - phase_begin)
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
    spread = item_spread(work, nb, nw, total, p == m.heads)
    item = first_item(blk, wid, work, nb, spread, total)
    while item < total:
        b = item // per_robot
        r = item - b * per_robot
        n = int(NETS - 1)
        for nn in range(NETS - 1):  # the network of this group: the first whose groups end past r
            if r < m.items[row + NETS - 1 - nn, _I_FIRST]:
                n = NETS - 2 - nn
        _dense_item(m, s, row + n, n, b, (r - m.items[row + n, _I_FIRST]) * ROWS, wl, ws)
        item += spread * nw
