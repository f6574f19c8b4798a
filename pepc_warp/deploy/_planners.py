"""One planner interface for every dynamics variant: the Warp inverse planner (``ours``,
``lnn_inverse``), the Warp forward planner (``delan``, ``lnn_forward``) and the PyTorch forward
CEM (``onn``, ``com_lnn``, whose models have no Warp kernels).

Every planner takes states in the heading frame of the robot's current estimate (base at the
origin, zero yaw: how the Dreamer's networks were trained, :mod:`pepc_warp.models.frames`) and
returns joint targets [rad]. The inverse planner's decision variables are joint-space positions,
base pose included, so after each step its shifted solution is moved into the heading frame of
its own first planned pose, where the next step's estimate will put the robot.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import torch

from pepc_warp.models.frames import rotate_xy
from pepc_warp.models.lagrangian import LagrangianDynamics
from pepc_warp.models.variants import VARIANT_NAMES, VARIANTS
from pepc_warp.planning import ForwardDynamicsPlanner, InverseDynamicsPlanner, PlannerConfig, PlannerNetworks

from ._latency import synchronize
from ._torch_cem import TorchForwardPlanner, discarded_share

YAW = 5
"""Index of yaw in q."""


class VariantPlanner(Protocol):
    """What the controller calls, whatever the variant."""

    variant: str
    backend: str
    """``"warp_inverse"``, ``"warp_forward"`` or ``"torch_forward"`` (the PyTorch path)."""
    config: PlannerConfig

    def plan(
        self, z: torch.Tensor, first_action: torch.Tensor | None = None, command: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Joint targets (B, 12) [rad] from heading-frame states (B, 36); ``first_action`` (B, 12):
        the RL rollout's first action, exactly when ``config.first_action == "given"``; ``command``
        (B, 3): the robots' heading-frame commands ``[v_x [m/s], v_y [m/s], yaw rate [rad/s]]``,
        required where ``config.tracks`` (a tracking weight > 0) and not read otherwise."""

    def reset(self, robots: torch.Tensor) -> None:
        """Forget the previous solutions of ``robots``."""

    def plan_stats(self) -> dict[str, torch.Tensor | None]:
        """The last step's mean planned root-force norm [N] (None where the planner plans none) and
        share of discarded samples, as 0-d tensors on the planner's device (read without a sync)."""


def warp_device(device: torch.device) -> str:
    """The Warp device of a torch device."""
    return "cpu" if device.type == "cpu" else f"cuda:{device.index or 0}"


class WarpPlanner:
    """A Warp planner (:class:`~pepc_warp.planning.InverseDynamicsPlanner` or
    :class:`~pepc_warp.planning.ForwardDynamicsPlanner`) on torch tensors."""

    def __init__(self, variant: str, planner, device: torch.device):
        self.variant, self.planner, self.device = variant, planner, device
        self.inverse = isinstance(planner, InverseDynamicsPlanner)
        self.backend = "warp_inverse" if self.inverse else "warp_forward"
        self.config = planner.config

    def reset(self, robots: torch.Tensor) -> None:
        self.planner.reset(robots.detach().cpu().numpy())

    def plan(
        self, z: torch.Tensor, first_action: torch.Tensor | None = None, command: torch.Tensor | None = None
    ) -> torch.Tensor:
        import warp as wp

        # torch's and Warp's streams may differ: each side's work is complete before the other reads it
        synchronize(self.device)
        a0 = None if first_action is None else wp.from_torch(first_action.contiguous().float())
        self.planner.plan(wp.from_torch(z.contiguous().float()), first_action=a0, command=command)
        synchronize(self.device)
        target = wp.to_torch(self.planner.target).clone()
        if self.inverse:
            self._reframe()
        return target

    @torch.no_grad()
    def plan_stats(self) -> dict[str, torch.Tensor | None]:
        import warp as wp

        root = wp.to_torch(self.planner.root_cmd).norm(dim=1).mean() if self.inverse else None
        return {"root_force": root, "discarded": discarded_share(wp.to_torch(self.planner.returns))}

    @torch.no_grad()
    def _reframe(self) -> None:
        """Move the kept (shifted) solution into the heading frame of the first planned pose."""
        import warp as wp

        mu_prev, ref = wp.to_torch(self.planner.mu_prev), wp.to_torch(self.planner.mu)[:, 0]
        yaw = ref[:, YAW, None]
        mu_prev[..., 0:2] = rotate_xy(mu_prev[..., 0:2] - ref[:, None, 0:2], -yaw)
        mu_prev[..., YAW] -= yaw


def check_variant(trained, variant: str) -> None:
    """Raise a clear error for an unknown variant or one the checkpoint lacks."""
    if variant not in VARIANT_NAMES:
        raise ValueError(f"unknown dynamics variant {variant!r}; valid names: {', '.join(VARIANT_NAMES)}")
    if trained.dreamer is None:
        raise ValueError("the checkpoint was trained without the Dreamer (plain PPO): MPC needs its networks")
    if variant not in trained.dynamics:
        raise ValueError(
            f"the checkpoint has no {variant!r} dynamics; it has {', '.join(trained.dynamics)} "
            "(train with --also-train to add variants)"
        )


def make_planner(trained, variant: str, config: PlannerConfig, num_robots: int) -> VariantPlanner:
    """The planner of ``variant`` over a :class:`~pepc_warp.training.shipped.TrainedGo1`'s modules
    (its dynamics, the Dreamer's policy, reward and value), for ``num_robots`` robots on the
    modules' device (the variant's planner model where the checkpoint has one:
    :meth:`~pepc_warp.training.shipped.TrainedGo1.planning_dynamics`); the PD gains come from the
    Dreamer's actuator model."""
    check_variant(trained, variant)
    dreamer, dynamics = trained.dreamer, trained.planning_dynamics(variant)
    device = next(dreamer.parameters()).device
    act = dreamer.actuator
    config = dataclasses.replace(config, kp=float(act.kp), kd=float(act.kd))
    if isinstance(dynamics, LagrangianDynamics):
        nets = PlannerNetworks.from_models(dynamics, dreamer.policy_net, dreamer.reward_net, dreamer.value_net)
        cls = InverseDynamicsPlanner if VARIANTS[variant].planner == "inverse" else ForwardDynamicsPlanner
        return WarpPlanner(variant, cls(nets, config, num_robots, warp_device(device)), device)
    return TorchForwardPlanner(
        dynamics.step, dreamer.policy, dreamer.reward, dreamer.value, act, config, num_robots, device, variant
    )
