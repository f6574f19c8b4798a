"""Derivatives of :class:`~pepc_warp.models.mlp.MLP` networks and of Lagrangian mechanics.

Two families live here:

* Analytic layer-by-layer derivatives of an MLP (what DeLaN does, and what the Warp kernels
  replicate): :func:`mlp_jvp` propagates a forward-mode tangent ``J(x) dx`` alongside the
  activations and keeps the activation derivatives, and :func:`mlp_vjp` pulls an output
  cotangent back to the input, ``gy^T J(x)``. Both are plain tensor code, so they run under
  ``torch.no_grad()`` at inference and are differentiable (second order) in training.
* Reference implementations with autograd for *any* callables ``M(q)``, ``V(q)``
  (:func:`lagrangian_terms_autograd`, :func:`coriolis_matrix`), used by the tests to check the
  fast path and by anyone plugging in a hand-written model.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from pepc_warp.models.mlp import MLP


def activation_and_derivative(name: str, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """An activation ``a = act(h)`` and its elementwise derivative ``da/dh``."""
    if name == "tanh":
        a = torch.tanh(h)
        return a, 1.0 - a * a
    if name == "elu":
        a = nn.functional.elu(h)
        return a, torch.where(h > 0, torch.ones_like(h), a + 1.0)
    if name == "softplus":
        return nn.functional.softplus(h), torch.sigmoid(h)
    if name == "relu":
        return torch.relu(h), (h > 0).to(h.dtype)
    if name == "silu":
        s = torch.sigmoid(h)
        return h * s, s * (1.0 + h * (1.0 - s))
    raise ValueError(f"unknown activation {name!r}")


def mlp_jvp(
    mlp: MLP, x: torch.Tensor, dx: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor | None, list[torch.Tensor]]:
    """Evaluate ``mlp(x)``, optionally with the forward-mode tangent ``J(x) dx``.

    Args:
        mlp: The network.
        x: Inputs, shape (N, in_dim).
        dx: Input tangent, shape (N, in_dim), or None.

    Returns:
        ``(y, dy, derivs)``: outputs (N, out_dim), the output tangent (None without ``dx``), and the
        activation derivatives of every hidden layer, for :func:`mlp_vjp`.
    """
    h = (x - mlp.in_mean) / mlp.in_std
    dh = None if dx is None else dx / mlp.in_std
    derivs: list[torch.Tensor] = []
    last = len(mlp.layers) - 1
    for i, layer in enumerate(mlp.layers):
        h = layer(h)
        if dh is not None:
            dh = dh @ layer.weight.T
        if i < last:
            h, d = activation_and_derivative(mlp.activation, h)
            derivs.append(d)
            if dh is not None:
                dh = dh * d
    return h, dh, derivs


def mlp_vjp(mlp: MLP, derivs: list[torch.Tensor], gy: torch.Tensor) -> torch.Tensor:
    """Pull an output cotangent back through the MLP: ``gy^T J(x)``, shape (N, in_dim).

    ``derivs`` are the activation derivatives :func:`mlp_jvp` returned for the same ``x``.
    """
    g = gy
    for i in range(len(mlp.layers) - 1, -1, -1):
        g = g @ mlp.layers[i].weight
        if i > 0:
            g = g * derivs[i - 1]
    return g / mlp.in_std


MassFn = Callable[[torch.Tensor], torch.Tensor]
PotentialFn = Callable[[torch.Tensor], torch.Tensor]


def lagrangian_terms_autograd(
    mass_fn: MassFn,
    potential_fn: PotentialFn,
    q: torch.Tensor,
    qdot: torch.Tensor,
    create_graph: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Reference ``(M, c, G)`` for arbitrary batched callables, with autograd.

    ``c = C(q, qdot) qdot = Mdot qdot - 1/2 d/dq (qdot^T M qdot)`` with ``Mdot`` from one
    forward-mode tangent along ``qdot`` (``torch.func.jvp``), and ``G = dV/dq``; the two gradients
    come from one reverse pass.

    Args:
        mass_fn: ``q (N, n) -> M (N, n, n)``.
        potential_fn: ``q (N, n) -> V (N,)`` or (N, 1).
        q: Generalized coordinates, shape (N, n).
        qdot: Generalized velocities, shape (N, n).
        create_graph: Keep the graph for higher derivatives (training).
    """
    M, Mdot = torch.func.jvp(mass_fn, (q,), (qdot,))
    with torch.enable_grad():
        q_m = q.detach().requires_grad_(True)
        q_v = q.detach().requires_grad_(True)
        ke = 0.5 * torch.einsum("ni,nij,nj->n", qdot, mass_fn(q_m), qdot).sum()
        pot = potential_fn(q_v).sum()
        dke, G = torch.autograd.grad([ke, pot], [q_m, q_v], create_graph=create_graph)
    c = torch.einsum("nij,nj->ni", Mdot, qdot) - dke
    return M, c, G


def coriolis_matrix(mass_fn: MassFn, q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
    """The Christoffel-symbol Coriolis matrix ``C(q, qdot)``, shape (N, n, n) (reference; full Jacobian).

    ``C_kj = sum_i Gamma_ijk qdot_i`` with ``Gamma_ijk = 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k)``,
    the choice for which ``Mdot - 2 C`` is skew-symmetric.
    """
    eye = torch.eye(q.shape[-1], dtype=q.dtype, device=q.device)
    # dM[n, a, b, i] = dM_ab / dq_i, one forward-mode tangent per coordinate
    dM = torch.stack([torch.func.jvp(mass_fn, (q,), (eye[i].expand_as(q),))[1] for i in range(q.shape[-1])], -1)
    t1 = torch.einsum("nkji,ni->nkj", dM, qdot)
    t2 = torch.einsum("nkij,ni->nkj", dM, qdot)
    t3 = torch.einsum("nijk,ni->nkj", dM, qdot)
    return 0.5 * (t1 + t2 - t3)
