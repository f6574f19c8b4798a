"""The ``com_lnn`` baseline: a single rigid body with Lagrangian dynamics (paper section IV).

The robot is reduced to its floating base, used as the CoM proxy: the reduced state is
``c = cat([q[:nb], qdot[:nb]])`` (Go1: base position + roll-pitch-yaw and their rates, 6 + 6),
``nb = base_dims``. The body is a fully actuated :class:`LagrangianDynamics` (``nq = nu = nb``)
driven by a wrench that a network computes from the reduced state and the joint torques,
``w = wrench_net(cat([c, u]))`` (the legs' net contact wrench on the body).

``step(z, u)`` returns a full-width ``z_next``: the base part from the body model, the joint part
extrapolated at constant joint velocity (``q_j + qdot_j dt``, ``qdot_j``); the model is trained and
scored only on :meth:`ComLagrangianDynamics.reduce` of the states.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from pepc_warp.models._checks import check_input, check_same_batch, masked_mean, require_keys
from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics
from pepc_warp.models.mlp import MLP


@dataclass(frozen=True)
class ComConfig:
    """Configuration of a :class:`ComLagrangianDynamics`."""

    hidden: tuple[int, ...] = (256, 256)
    activation: str = "tanh"
    eps: float = 1e-3
    dt: float = 0.02
    nq: int = 18
    """Coordinates of the full state the model reads."""
    nu: int = 12
    """Joint torques the model reads."""
    base_dims: int = 6
    """Leading coordinates of q kept as the rigid-body (CoM) state."""
    mass: Literal["full", "diagonal"] = "full"
    """Mass structure of the 6-DoF body (full: the rigid body's rotational inertia couples)."""

    def __post_init__(self) -> None:
        if not 0 < self.base_dims <= self.nq:
            raise ValueError(f"base_dims must be in 1..nq={self.nq}, got {self.base_dims}")


class ComLagrangianDynamics(nn.Module):
    """The ``com_lnn`` variant: Lagrangian single-rigid-body dynamics of the base."""

    def __init__(self, cfg: ComConfig = ComConfig()):
        super().__init__()
        self.cfg = cfg
        self.nq, self.nu, self.nz = cfg.nq, cfg.nu, 2 * cfg.nq
        self.nb = cfg.base_dims
        self.name = "com_lnn"
        self.planner = "forward"
        body_cfg = LagrangianConfig(
            mass=cfg.mass,
            hidden=cfg.hidden,
            activation=cfg.activation,
            eps=cfg.eps,
            dt=cfg.dt,
            nq=self.nb,
            nu=self.nb,
        )
        self.body = LagrangianDynamics(body_cfg)
        self.wrench_net = MLP(2 * self.nb + self.nu, self.nb, cfg.hidden, cfg.activation)

    def reduce(self, z: torch.Tensor) -> torch.Tensor:
        """The rigid-body state ``cat([q[:nb], qdot[:nb]])``, shape (N, 2 nb)."""
        return torch.cat([z[..., : self.nb], z[..., self.nq : self.nq + self.nb]], dim=-1)

    def step_reduced(self, c: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next rigid-body state (N, 2 nb) from the rigid-body state ``c`` and joint torques ``u``."""
        check_input(c, "c", 2 * self.nb)
        check_input(u, "u", self.nu)
        check_same_batch(c=c, u=u)
        return self.body.step(c, self.wrench_net(torch.cat([c, u], dim=-1)))

    def step(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Full-width next state: base from the body model, joints at constant velocity."""
        check_input(z, "z", self.nz)
        c_next = self.step_reduced(self.reduce(z), u)
        q, qdot = z[..., : self.nq], z[..., self.nq :]
        q_next = torch.cat([c_next[..., : self.nb], (q + qdot * self.cfg.dt)[..., self.nb :]], dim=-1)
        qdot_next = torch.cat([c_next[..., self.nb :], qdot[..., self.nb :]], dim=-1)
        return torch.cat([q_next, qdot_next], dim=-1)

    def forward(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.step(z, u)

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Scaled MSE of the next rigid-body state (keys ``z``, ``torques``, ``z_next``, ``dones``)."""
        require_keys(batch, ("z", "torques", "z_next"), "ComLagrangianDynamics.loss")
        check_input(batch["z"], "z", self.nz)
        check_input(batch["z_next"], "z_next", self.nz)
        pred = self.step_reduced(self.reduce(batch["z"]), batch["torques"])
        err = (pred - self.reduce(batch["z_next"])) / self.body.z_scale
        return masked_mean(err.pow(2).mean(-1), batch.get("dones"))

    @torch.no_grad()
    def fit_normalization(self, z: torch.Tensor, u: torch.Tensor, z_next: torch.Tensor) -> None:
        c, c_next = self.reduce(z).reshape(-1, 2 * self.nb), self.reduce(z_next).reshape(-1, 2 * self.nb)
        u = u.reshape(-1, self.nu)
        self.body.fit_normalization(c, torch.zeros_like(c[:, : self.nb]), c_next)
        x = torch.cat([c, u], dim=-1)
        self.wrench_net.set_input_normalization(x.mean(0), x.std(0))
