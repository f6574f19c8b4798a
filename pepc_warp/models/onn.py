"""Opaque neural network (ONN) baselines: plain MLPs without physics structure (paper section IV).

:class:`OpaqueDynamics` is the ``onn`` variant, a forward model ``(z, u) -> z_next``. The paper's
ONN maps (observation, action) to the next observation; pepc-warp feeds it the same full state
``z`` and torques ``u`` as the Lagrangian variants so every forward variant shares
``step(z, u)`` and the forward planner maps actions to torques through the same actuator model.

The prediction is ``z_next = z + out_mean + out_scale * net(cat([z, u]))`` (``residual=True``, the
default) or ``out_mean + out_scale * net(...)``; ``out_mean`` / ``out_scale`` are buffers set by
:meth:`OpaqueDynamics.fit_normalization` (the Warp planner must apply them after the MLP).

:class:`OpaqueInverseDynamics` is the matching unstructured inverse model
``(q, qdot, qddot) -> tau`` used as the reference for inverse-dynamics torque errors.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from pepc_warp.models._checks import check_input, check_same_batch, masked_mean, require_keys
from pepc_warp.models.mlp import MLP


@dataclass(frozen=True)
class OnnConfig:
    """Configuration of an :class:`OpaqueDynamics` (and :class:`OpaqueInverseDynamics`)."""

    hidden: tuple[int, ...] = (256, 256)
    activation: str = "tanh"
    dt: float = 0.02
    """Step [s]; used only by the inverse model's finite differences."""
    nq: int = 18
    nu: int = 12
    residual: bool = True
    """Predict ``z_next - z`` (True) or ``z_next`` itself."""
    root_weight: float = 1.0
    """Weight of the root-force term (inverse model only)."""


class OpaqueDynamics(nn.Module):
    """The ``onn`` variant: an MLP ``(z, u) -> z_next``, trained on the next state."""

    def __init__(self, cfg: OnnConfig = OnnConfig()):
        super().__init__()
        self.cfg = cfg
        self.nq, self.nu, self.nz = cfg.nq, cfg.nu, 2 * cfg.nq
        self.name = "onn"
        self.planner = "forward"
        self.net = MLP(self.nz + self.nu, self.nz, cfg.hidden, cfg.activation)
        self.register_buffer("out_mean", torch.zeros(self.nz))
        self.register_buffer("out_scale", torch.ones(self.nz))
        self.register_buffer("z_scale", torch.ones(self.nz))

    def step(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next state, shape (N, 2 nq), from ``z`` (N, 2 nq) and torques ``u`` (N, nu)."""
        check_input(z, "z", self.nz)
        check_input(u, "u", self.nu)
        check_same_batch(z=z, u=u)
        pred = self.out_mean + self.out_scale * self.net(torch.cat([z, u], dim=-1))
        return z + pred if self.cfg.residual else pred

    def forward(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.step(z, u)

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Scaled MSE of the next state (keys ``z``, ``torques``, ``z_next``, optional ``dones``)."""
        require_keys(batch, ("z", "torques", "z_next"), "OpaqueDynamics.loss")
        err = (self.step(batch["z"], batch["torques"]) - batch["z_next"]) / self.z_scale
        return masked_mean(err.pow(2).mean(-1), batch.get("dones"))

    @torch.no_grad()
    def fit_normalization(self, z: torch.Tensor, u: torch.Tensor, z_next: torch.Tensor) -> None:
        """Input standardisation, output de-standardisation and loss scale from a data set."""
        z, u, z_next = (t.reshape(-1, t.shape[-1]) for t in (z, u, z_next))
        x = torch.cat([z, u], dim=-1)
        self.net.set_input_normalization(x.mean(0), x.std(0))
        target = z_next - z if self.cfg.residual else z_next
        self.out_mean.copy_(target.mean(0))
        self.out_scale.copy_(target.std(0).clamp_min(1e-6))
        self.z_scale.copy_((z_next - z).std(0).clamp_min(1e-6))


class OpaqueInverseDynamics(nn.Module):
    """An unstructured inverse model: MLP ``(q, qdot, qddot) -> tau`` (N, nq), root part first.

    ``tau = tau_scale * net(cat([q, qdot, qddot]))``; trained like ``lnn_inverse`` (torque loss plus
    root-force loss), so it is the fair opaque reference for inverse-dynamics torque errors.
    """

    def __init__(self, cfg: OnnConfig = OnnConfig()):
        super().__init__()
        self.cfg = cfg
        self.nq, self.nu, self.nz = cfg.nq, cfg.nu, 2 * cfg.nq
        self.nb = cfg.nq - cfg.nu
        self.name = "onn_inverse"
        self.planner = "inverse"
        self.net = MLP(3 * self.nq, self.nq, cfg.hidden, cfg.activation)
        self.register_buffer("tau_scale", torch.ones(self.nq))

    def inverse(self, q: torch.Tensor, qdot: torch.Tensor, qddot: torch.Tensor) -> torch.Tensor:
        """Generalized force ``tau`` (N, nq) that produces ``qddot`` at ``(q, qdot)``."""
        for name, t in (("q", q), ("qdot", qdot), ("qddot", qddot)):
            check_input(t, name, self.nq)
        check_same_batch(q=q, qdot=qdot, qddot=qddot)
        return self.tau_scale * self.net(torch.cat([q, qdot, qddot], dim=-1))

    def root_force(self, tau: torch.Tensor) -> torch.Tensor:
        return tau[..., : self.nb]

    def joint_torques(self, tau: torch.Tensor) -> torch.Tensor:
        return tau[..., self.nb :]

    def accelerations_from_transition(self, z: torch.Tensor, z_next: torch.Tensor) -> torch.Tensor:
        return (z_next[..., self.nq :] - z[..., self.nq :]) / self.cfg.dt

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Torque MSE plus ``root_weight`` x root-force MSE, both scaled by ``tau_scale``."""
        require_keys(batch, ("z", "torques", "z_next"), "OpaqueInverseDynamics.loss")
        z, z_next, u = batch["z"], batch["z_next"], batch["torques"]
        check_input(z, "z", self.nz)
        check_input(z_next, "z_next", self.nz)
        check_input(u, "u", self.nu)
        qddot = self.accelerations_from_transition(z, z_next)
        tau = self.inverse(z[..., : self.nq], z[..., self.nq :], qddot) / self.tau_scale
        per = (self.joint_torques(tau) - u / self.tau_scale[self.nb :]).pow(2).mean(-1)
        if self.nb > 0:
            per = per + self.cfg.root_weight * self.root_force(tau).pow(2).mean(-1)
        return masked_mean(per, batch.get("dones"))

    @torch.no_grad()
    def fit_normalization(self, z: torch.Tensor, u: torch.Tensor, z_next: torch.Tensor) -> None:
        z, u, z_next = (t.reshape(-1, t.shape[-1]) for t in (z, u, z_next))
        x = torch.cat([z, self.accelerations_from_transition(z, z_next)], dim=-1)
        self.net.set_input_normalization(x.mean(0), x.std(0))
        t_std = u.std(0).clamp_min(1e-3)
        self.tau_scale[self.nb :] = t_std
        self.tau_scale[: self.nb] = t_std.median()
