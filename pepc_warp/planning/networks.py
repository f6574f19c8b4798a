"""The learned networks a planner reads, on the PyTorch side and as Warp weight bundles.

:class:`PlannerNetworks` gathers the PyTorch modules (dynamics: mass, potential, force networks;
Dreamer: policy, reward, value networks) by the weight contract of :mod:`pepc_warp.models.mlp`;
:func:`warp_networks` copies them into Warp arrays once (:class:`WarpNetworks`).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence

import torch
from torch import nn

from pepc_warp.kernels.lagrangian import (
    N_LOWER,
    NQ,
    NU,
    LagrangianWeights,
    lagrangian_weights_from_torch,
)
from pepc_warp.kernels.mlp import MLPWeights, mlp_weights_from_torch
from pepc_warp.models.mlp import MLP
from pepc_warp.robots import go1

NZ = go1.NZ


@dataclasses.dataclass(frozen=True)
class PlannerNetworks:
    """PyTorch modules of the dynamics model and the Dreamer module."""

    mass_net: nn.Module
    """MLP 18 -> 171 (full) or 18 -> 18 (diagonal)."""
    potential_net: nn.Module
    """MLP 18 -> 1, V(q)."""
    force_net: nn.Module
    """MLP 36 -> 18, H(q, qdot) on cat([q, qdot])."""
    policy_net: nn.Module
    """MLP 36 -> 12, Dreamer policy: action a, joint target ``q_default + ACTION_SCALE a``."""
    reward_net: nn.Module
    """MLP 48 -> 1 on cat([z, u]) (u: joint torques [N m])."""
    value_net: nn.Module
    """MLP 36 -> 1 on z."""
    mass_kind: str = "full"
    """``"full"`` or ``"diagonal"``."""
    eps: float = 1e-3
    """Mass-matrix diagonal shift."""
    dt: float = 0.02
    """Step of the finite differences and of the forward map [s]."""

    @classmethod
    def from_models(cls, dynamics: nn.Module, policy_net, reward_net, value_net) -> PlannerNetworks:
        """From a :class:`pepc_warp.models.lagrangian.LagrangianDynamics` and the Dreamer networks."""
        cfg = dynamics.cfg
        if getattr(cfg, "force_sees_torques", False):
            raise ValueError("the Warp planners take force networks of (q, qdot): this model's reads the torques too "
                             "(LagrangianConfig.force_sees_torques)")  # fmt: skip
        if cfg.mass not in ("full", "diagonal"):
            raise ValueError(f"the Warp planners and kernels take a full or a diagonal mass matrix: this model's is "
                             f"{cfg.mass!r} (LagrangianConfig.mass)")  # fmt: skip
        if not cfg.single_euler_step:
            raise ValueError("the Warp planners and kernels integrate one semi-implicit Euler step per control step: "
                             f"this model has integrator={cfg.integrator!r}, substeps={cfg.substeps} "
                             "(LagrangianConfig.integrator / .substeps)")  # fmt: skip
        return cls(
            mass_net=dynamics.mass_net,
            potential_net=dynamics.potential_net,
            force_net=dynamics.force_net,
            policy_net=policy_net,
            reward_net=reward_net,
            value_net=value_net,
            mass_kind=cfg.mass,
            eps=float(cfg.eps),
            dt=float(cfg.dt),
        )

    @classmethod
    def from_dreamer(cls, dreamer: nn.Module) -> PlannerNetworks:
        """From a :class:`pepc_warp.models.dreamer.Dreamer` whose dynamics is a Lagrangian model.

        The planners' actuator is the PD model with ``PlannerConfig.kp``/``kd``; match them to the
        Dreamer's ``actuator`` (its ``kp``/``kd`` attributes)."""
        return cls.from_models(dreamer.dynamics, dreamer.policy_net, dreamer.reward_net, dreamer.value_net)

    def to(self, *args, **kwargs) -> PlannerNetworks:
        """A copy with every module copied, then moved/cast like ``nn.Module.to`` (self is unchanged)."""
        mods = {f: copy.deepcopy(getattr(self, f)).to(*args, **kwargs) for f in _MODULE_FIELDS}
        return dataclasses.replace(self, **mods)


_MODULE_FIELDS = ("mass_net", "potential_net", "force_net", "policy_net", "reward_net", "value_net")


def random_networks(
    hidden: Sequence[int] = (256, 256),
    mass_kind: str = "full",
    activation: str = "tanh",
    seed: int = 0,
    normalization: bool = True,
    dt: float = 0.02,
    eps: float = 1e-3,
) -> PlannerNetworks:
    """Randomly initialised networks by the contract (for tests and benchmarks).

    With ``normalization`` the input standardisations get random means and stds, so that the
    kernels' handling of them is exercised. The mass network's diagonal bias starts at
    ``softplus^-1(1)`` (M near the identity), as the models do."""
    gen = torch.Generator().manual_seed(seed)
    n_mass = NQ + N_LOWER if mass_kind == "full" else NQ
    dims = {
        "mass_net": (NQ, n_mass),
        "potential_net": (NQ, 1),
        "force_net": (NZ, NQ),
        "policy_net": (NZ, NU),
        "reward_net": (NZ + NU, 1),
        "value_net": (NZ, 1),
    }
    mods = {}
    for name, (i, o) in dims.items():
        torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=gen)))
        net = MLP(i, o, hidden, activation)
        if normalization:
            net.set_input_normalization(0.3 * torch.randn(i, generator=gen), 0.5 + torch.rand(i, generator=gen))
        mods[name] = net
    with torch.no_grad():
        mods["mass_net"].layers[-1].bias[:NQ].fill_(0.5413)  # softplus(0.5413) = 1
        mods["mass_net"].layers[-1].weight.mul_(0.1)
    return PlannerNetworks(**mods, mass_kind=mass_kind, eps=eps, dt=dt)


@dataclasses.dataclass(frozen=True)
class WarpNetworks:
    """The Warp weight bundles of a :class:`PlannerNetworks`."""

    dynamics: LagrangianWeights
    policy: MLPWeights
    reward: MLPWeights
    value: MLPWeights
    dt: float

    @property
    def max_hidden(self) -> int:
        return max(self.dynamics.max_hidden, self.policy.max_hidden, self.reward.max_hidden, self.value.max_hidden)


def warp_networks(nets: PlannerNetworks, device=None) -> WarpNetworks:
    """Copy every network of ``nets`` into Warp arrays on ``device`` (float32)."""
    dyn = lagrangian_weights_from_torch(
        nets.mass_net, nets.potential_net, nets.force_net, nets.mass_kind, nets.eps, device
    )
    policy = mlp_weights_from_torch(nets.policy_net, device)
    reward = mlp_weights_from_torch(nets.reward_net, device)
    value = mlp_weights_from_torch(nets.value_net, device)
    for name, net, shape in (
        ("policy", policy, (NZ, NU)),
        ("reward", reward, (NZ + NU, 1)),
        ("value", value, (NZ, 1)),
    ):
        if (net.in_dim, net.out_dim) != shape:
            raise ValueError(f"{name} network must map {shape[0]} -> {shape[1]}, got {net.dims}")
    return WarpNetworks(dynamics=dyn, policy=policy, reward=reward, value=value, dt=float(nets.dt))
