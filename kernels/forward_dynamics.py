"""Forward dynamics of the Lagrangian model (paper eq. 3), batched over points.

From the terms that :func:`~.lagrangian.lagrangian_terms` leaves in a
:class:`~.lagrangian.LagrangianWorkspace`: ``qddot = M^-1 (B u + H - c - G)`` with a per-point
Cholesky solve of the full mass matrix ``M = L L^T + eps I`` (in one thread's registers, or by a
block with Warp's tile Cholesky) or a division for the diagonal one, then the semi-implicit step
``q' = q + qdot dt + qddot dt^2``, ``qdot' = qdot + qddot dt`` (:func:`forward_step`).
"""

from __future__ import annotations

import warp as wp

from .lagrangian import NQ, NROOT, NU, LagrangianWorkspace, StreamBranch, _lower, lagrangian_terms
from .mlp import softplus

vec18 = wp.types.vector(length=NQ, dtype=float)
mat18 = wp.types.matrix(shape=(NQ, NQ), dtype=float)


@wp.func
def _l_entry(o: wp.array2d[float], p: int, i: int, k: int) -> float:
    """``L[i, k]`` (k <= i) of the full factor: softplus on the diagonal, raw output below."""
    if k == i:
        return softplus(o[p, i])
    return o[p, _lower(i, k)]


@wp.func
def _cholesky_solve(a: mat18, b: vec18) -> vec18:
    """Solve ``a x = b`` for SPD ``a`` (in-register Cholesky, lower factor)."""
    for j in range(NQ):
        d = a[j, j]
        for k in range(j):
            d -= a[j, k] * a[j, k]
        d = wp.sqrt(wp.max(d, 1.0e-20))
        a[j, j] = d
        for i in range(j + 1, NQ):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / d
    y = vec18()
    for i in range(NQ):
        s = b[i]
        for k in range(i):
            s -= a[i, k] * y[k]
        y[i] = s / a[i, i]
    x = vec18()
    for ii in range(NQ):
        i = NQ - 1 - ii
        s = y[i]
        for k in range(i + 1, NQ):
            s -= a[k, i] * x[k]
        x[i] = s / a[i, i]
    return x


@wp.kernel(enable_backward=False)
def forward_head_kernel(
    o_in: wp.array2d[float],
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    u_in: wp.array2d[float],
    mdv_in: wp.array2d[float],
    gk_in: wp.array2d[float],
    gk_scale_in: wp.array[float],
    gv_in: wp.array2d[float],
    h_in: wp.array2d[float],
    mass_std_in: wp.array[float],
    pot_std_in: wp.array[float],
    full: int,
    eps: float,
    dt: float,
    # outputs
    qddot_out: wp.array2d[float],
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
):
    """``qddot = M^-1 (B u + H - c - G)`` and the semi-implicit step of paper eq. 3.

    ``q_out``/``qdot_out`` may alias ``q_in``/``qdot_in`` (each thread owns its row)."""
    p = wp.tid()
    rhs = vec18()
    for i in range(NQ):
        bu = wp.float32(0.0)
        if i >= NROOT:
            bu = u_in[p, i - NROOT]
        c = mdv_in[p, i] - gk_in[p, i] * gk_scale_in[p] / mass_std_in[i]
        rhs[i] = bu + h_in[p, i] - c - gv_in[p, i] / pot_std_in[i]
    qdd = vec18()
    if full != 0:
        m = mat18()
        for i in range(NQ):
            for j in range(i + 1):
                # (L L^T)_ij = sum_k<=j L_ik L_jk
                acc = wp.float32(0.0)
                for k in range(j + 1):
                    acc += _l_entry(o_in, p, i, k) * _l_entry(o_in, p, j, k)
                m[i, j] = acc
                m[j, i] = acc
            m[i, i] = m[i, i] + eps
        qdd = _cholesky_solve(m, rhs)
    else:
        for i in range(NQ):
            qdd[i] = rhs[i] / (softplus(o_in[p, i]) + eps)
    for i in range(NQ):
        q = q_in[p, i]
        v = qdot_in[p, i]
        qddot_out[p, i] = qdd[i]
        q_out[p, i] = q + v * dt + qdd[i] * dt * dt
        qdot_out[p, i] = v + qdd[i] * dt


@wp.kernel(enable_backward=False)
def forward_system_kernel(
    o_in: wp.array2d[float],
    u_in: wp.array2d[float],
    mdv_in: wp.array2d[float],
    gk_in: wp.array2d[float],
    gk_scale_in: wp.array[float],
    gv_in: wp.array2d[float],
    h_in: wp.array2d[float],
    mass_std_in: wp.array[float],
    pot_std_in: wp.array[float],
    eps: float,
    # outputs
    m_out: wp.array3d[float],
    rhs_out: wp.array2d[float],
):
    """The linear system of the forward dynamics for the block solve: ``M = L L^T + eps I`` and
    ``B u + H - c - G``, one thread per (point, i, j)."""
    p, i, j = wp.tid()
    acc = wp.float32(0.0)
    for k in range(wp.min(i, j) + 1):
        acc += _l_entry(o_in, p, i, k) * _l_entry(o_in, p, j, k)
    if i == j:
        acc += eps
    m_out[p, i, j] = acc
    if j == 0:
        bu = wp.float32(0.0)
        if i >= NROOT:
            bu = u_in[p, i - NROOT]
        c = mdv_in[p, i] - gk_in[p, i] * gk_scale_in[p] / mass_std_in[i]
        rhs_out[p, i] = bu + h_in[p, i] - c - gv_in[p, i] / pot_std_in[i]


@wp.kernel(enable_backward=False, module="unique")
def forward_block_solve_kernel(
    m_in: wp.array3d[float],
    rhs_in: wp.array2d[float],
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    dt: float,
    # outputs
    qddot_out: wp.array2d[float],
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
):
    """One block per point: cooperative Cholesky solve ``qddot = M^-1 rhs`` and the step of paper
    eq. 3 (``q_out``/``qdot_out`` may alias ``q_in``/``qdot_in``)."""
    p = wp.tid()
    m = wp.tile_load(m_in[p], shape=(NQ, NQ))
    rhs = wp.tile_load(rhs_in[p], shape=(NQ,))
    qdd = wp.tile_cholesky_solve(wp.tile_cholesky(m), rhs)
    q = wp.tile_load(q_in[p], shape=(NQ,))
    v = wp.tile_load(qdot_in[p], shape=(NQ,))
    wp.tile_store(qddot_out[p], qdd)
    wp.tile_store(q_out[p], q + v * dt + qdd * (dt * dt))
    wp.tile_store(qdot_out[p], v + qdd * dt)


SOLVES = ("auto", "thread", "block")
"""Forward-dynamics solves: one thread per point, one block per point, or by batch size."""
BLOCK_SOLVE_MAX_ROWS = 2048
"""``"auto"`` solves with one block per point up to this many points (latency-bound batches,
e.g. the Dreamer rollout of a few robots) and with one thread per point above it."""
BLOCK_SOLVE_DIM = 32
"""Threads per point of the block solve."""


# --------------------------------------------------------------------------------------------
# Launchers


def forward_step(
    ws: LagrangianWorkspace,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    u: wp.array2d[float],
    dt: float,
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
    *,
    precision: str = "tf32",
    solve: str = "auto",
    beside=None,
) -> wp.array2d[float]:
    """One step of paper eq. 3 from (q, qdot) (P, 18) under joint torques u (P, 12).

    Writes the next state into ``q_out``/``qdot_out`` (which may be ``q``/``qdot``) and returns
    the view ``ws.qddot[:P]``. ``solve`` (one of :data:`SOLVES`) picks how the full mass matrix
    is solved: ``"thread"`` (one thread factors a point's matrix in registers; throughput for
    large batches), ``"block"`` (a block of :data:`BLOCK_SOLVE_DIM` threads per point, Warp's
    cooperative tile Cholesky; latency for small batches) or ``"auto"`` (block up to
    :data:`BLOCK_SOLVE_MAX_ROWS` points).

    ``beside`` (optional, no arguments) launches work that only the solve needs, such as what
    fills ``u``: on CUDA workspaces with streams it runs on a stream of its own, concurrently with
    the networks (which read only q and qdot), and the solve waits for it; elsewhere it runs
    first. It must not write ``q``, ``qdot`` or the workspace."""
    if u.shape != (q.shape[0], NU):
        raise ValueError(f"u must have shape {(q.shape[0], NU)}, got {u.shape}")
    if solve not in SOLVES:
        raise ValueError(f"solve must be one of {SOLVES}, got {solve!r}")
    if beside is not None:
        with StreamBranch(ws.side_stream):
            beside()
    lagrangian_terms(ws, q, qdot, precision=precision)
    if ws.side_stream is not None and beside is not None:
        wp.get_stream(ws._device).wait_stream(ws.side_stream)
    return forward_solve(ws, q, qdot, u, dt, q_out, qdot_out, solve)


def forward_solve(
    ws: LagrangianWorkspace,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    u: wp.array2d[float],
    dt: float,
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
    solve: str = "auto",
) -> wp.array2d[float]:
    """The second half of :func:`forward_step`: from the terms already in ``ws`` (of
    :func:`lagrangian_terms`), ``qddot = M^-1 (B u + H - c - G)`` and the step; returns
    ``ws.qddot[:P]``."""
    if solve not in SOLVES:
        raise ValueError(f"solve must be one of {SOLVES}, got {solve!r}")
    rows = q.shape[0]
    w = ws.weights
    qddot = ws.qddot[:rows]
    block = solve == "block" or (solve == "auto" and rows <= BLOCK_SOLVE_MAX_ROWS)
    if w.mass_kind == "full" and block:
        m, rhs = ws.system(rows)
        wp.launch(
            forward_system_kernel,
            dim=(rows, NQ, NQ),
            inputs=[ws.o[:rows], u, ws.mdv[:rows], ws.gk[:rows], ws.gk_scale[:rows], ws.gv[:rows], ws.h[:rows]]
            + [w.mass.in_std, w.potential.in_std, w.eps],
            outputs=[m, rhs],
            device=q.device,
        )
        wp.launch_tiled(
            forward_block_solve_kernel,
            dim=rows,
            inputs=[m, rhs, q, qdot, float(dt)],
            outputs=[qddot, q_out, qdot_out],
            block_dim=BLOCK_SOLVE_DIM,
            device=q.device,
        )
        return qddot
    wp.launch(
        forward_head_kernel,
        dim=rows,
        inputs=[ws.o[:rows], q, qdot, u, ws.mdv[:rows], ws.gk[:rows], ws.gk_scale[:rows], ws.gv[:rows], ws.h[:rows]]
        + [w.mass.in_std, w.potential.in_std, int(w.mass_kind == "full"), w.eps, float(dt)],
        outputs=[qddot, q_out, qdot_out],
        device=q.device,
    )
    return qddot
