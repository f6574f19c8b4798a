"""The forward-dynamics CEM planner in batched PyTorch: the PyTorch path, for the variants that have
no Warp planner (``onn``, ``com_lnn``).

It runs the same algorithm as :class:`~pepc_warp.planning.ForwardDynamicsPlanner` (paper eq. 4)
with the same :class:`~pepc_warp.planning.PlannerConfig` fields, over any model's own
``step(z, u)``: a Dreamer rollout ``a_k = pi(z_k)`` warm-starts the Gaussian over action sequences
``a_{0:H-1}`` (blended with the previous solution by alpha), each iteration samples M sequences
around the mean and M_pi around the rollout, rolls every sample out through the actuator model and
``step``, scores it with the learned reward and value, and refits the Gaussian to the elites with
momentum beta. The applied target is ``q_default + action_scale a_0`` of the final mean. Samples
whose rollout is not finite are discarded. With a tracking weight (``config.tracks``) each step
also earns the command-tracking reward of the state it ends in
(:func:`~pepc_warp.planning.reference.tracking_reward`, as the Warp planners).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from pepc_warp.kernels.returns import COMMAND_DIM
from pepc_warp.models._checks import finite_checks_enabled, set_finite_checks
from pepc_warp.planning import PlannerConfig
from pepc_warp.planning.reference import integrated_noise, tracking_reward
from pepc_warp.robots import go1

DISCARDED = -1.0e30
"""Return of a sample whose rollout is not finite (as the Warp kernels' discarded samples)."""


def discarded_share(returns: torch.Tensor) -> torch.Tensor:
    """Share of the samples whose return is :data:`DISCARDED` (0-d, on the returns' device: no sync)."""
    return (returns <= 0.5 * DISCARDED).float().mean()


class TorchForwardPlanner:
    """Batched CEM over action sequences through ``step(z, u)``, on torch tensors.

    Args:
        step: ``step(z (N, 36), u (N, 12)) -> z_next``, the dynamics model's forward map.
        policy, reward, value: The Dreamer's ``pi(z) -> a``, ``r(z, u) -> (N,)``, ``V(z) -> (N,)``.
        actuator: ``actuator(z, a) -> u``, the Dreamer's PD model (it has ``action_scale`` and
            ``default_joint_pos``).
        config: Planner settings (``kp``, ``kd``, ``precision``, the root-force and graph fields do
            not apply: the actuator model holds the gains).
        num_robots: B.
        device: torch device.
        variant: Name of the dynamics variant (for reports).
    """

    backend = "torch_forward"

    def __init__(
        self,
        step: Callable,
        policy: Callable,
        reward: Callable,
        value: Callable,
        actuator,
        config: PlannerConfig | None = None,
        num_robots: int = 1,
        device="cpu",
        variant: str = "",
    ):
        self.variant = variant
        self.step_fn, self.policy, self.reward, self.value, self.actuator = step, policy, reward, value, actuator
        self.config = cfg = PlannerConfig() if config is None else config
        self.num_robots = b = int(num_robots)
        self.device = torch.device(device)
        h, d = cfg.horizon, go1.NU
        self.shape = (b, cfg.total_samples, h, d)

        def zeros(*shape, dtype=torch.float32):
            return torch.zeros(shape, dtype=dtype, device=self.device)

        self.mu, self.sigma = zeros(b, h, d), zeros(b, h, d)
        self.mu_prev, self.sigma_prev = zeros(b, h, d), zeros(b, h, d)
        self.has_prev = zeros(b, dtype=torch.bool)
        self.a_rl = zeros(b, h, d)
        """The Dreamer rollout's actions a_{0:H-1} of the last control step, (B, H, 12)."""
        self.best = zeros(b, cfg.iterations)
        """Best sampled return of each iteration of the last control step, (B, N)."""
        self.u_cmd = zeros(b, d)
        """Torque of the applied first action [N m], (B, 12)."""
        self.returns = zeros(b, cfg.total_samples)
        """Returns of the last CEM iteration's samples, (B, S)."""
        self.command = zeros(b, COMMAND_DIM)
        """The robots' heading-frame commands of the last control step that tracked
        (``config.tracks``): ``[v_x [m/s], v_y [m/s], yaw rate [rad/s]]``, (B, 3)."""
        self.generator = torch.Generator(device=self.device).manual_seed(cfg.seed)
        self.action_scale = float(actuator.action_scale)
        self.q_default = torch.as_tensor(actuator.default_joint_pos, dtype=torch.float32, device=self.device)

    def reset(self, robots=None) -> None:
        """Forget the previous solutions of ``robots`` (default: all)."""
        if robots is None:
            self.has_prev.zero_()
        else:
            self.has_prev[torch.as_tensor(robots, device=self.device).long()] = False

    @torch.no_grad()
    def plan(
        self, z: torch.Tensor, first_action: torch.Tensor | None = None, command: torch.Tensor | None = None
    ) -> torch.Tensor:
        """One control step from states ``z`` (B, 36); returns the joint targets (B, 12) [rad].
        ``first_action`` (B, 12): the RL rollout's first action, exactly when
        ``config.first_action == "given"`` (as the Warp planners). ``command`` (B, 3): the robots'
        heading-frame commands ``[v_x [m/s], v_y [m/s], yaw rate [rad/s]]``, required where
        ``config.tracks`` and not read otherwise (as the Warp planners)."""
        if tuple(z.shape) != (self.num_robots, go1.NZ):
            raise ValueError(f"z must have shape ({self.num_robots}, {go1.NZ}), got {tuple(z.shape)}")
        self.config.check_first_action(first_action)
        if first_action is not None and tuple(first_action.shape) != (self.num_robots, go1.NU):
            raise ValueError(
                f"first_action must have shape ({self.num_robots}, {go1.NU}), got {tuple(first_action.shape)}"
            )
        cmd = None
        if self.config.tracks:
            cmd = self.command = self._check_command(command)
        checks = finite_checks_enabled()
        set_finite_checks(False)  # sampled rollouts may diverge: they are discarded, not raised
        try:
            a0 = None if first_action is None else first_action.to(self.device, torch.float32)
            return self._control_step(z.to(self.device, torch.float32), a0, cmd)
        finally:
            set_finite_checks(checks)

    def _check_command(self, command) -> torch.Tensor:
        """The commands (B, 3) on the planner's device, or a ValueError naming what is wrong."""
        b = self.num_robots
        if command is None:
            raise ValueError(
                f"command ({b}, {COMMAND_DIM}) [v_x m/s, v_y m/s, yaw rate rad/s] must be passed to plan() when "
                "config.tracking_lin_weight or config.tracking_ang_weight > 0"
            )
        command = torch.as_tensor(command, dtype=torch.float32, device=self.device)
        if tuple(command.shape) != (b, COMMAND_DIM):
            raise ValueError(f"command must have shape ({b}, {COMMAND_DIM}) ([v_x, v_y, yaw rate] per robot), got "
                             f"{tuple(command.shape)}")  # fmt: skip
        finite = torch.isfinite(command).all(1)
        if not bool(finite.all()):
            bad = torch.nonzero(~finite).flatten().tolist()
            raise ValueError(f"command must be finite; robots {bad[:8]} have non-finite commands")
        return command

    def _control_step(
        self, z: torch.Tensor, first_action: torch.Tensor | None = None, command: torch.Tensor | None = None
    ) -> torch.Tensor:
        cfg = self.config
        self.a_rl = self._dreamer_rollout(z, first_action)
        alpha = cfg.warm_start_alpha
        prev = self.has_prev[:, None, None]
        self.mu = torch.where(prev, alpha * self.mu_prev + (1 - alpha) * self.a_rl, self.a_rl)
        self.sigma = torch.where(prev, alpha * self.sigma_prev + (1 - alpha) * cfg.sigma_rl,
                                 torch.full_like(self.sigma, cfg.sigma_rl))  # fmt: skip
        for it in range(cfg.iterations):
            samples = self._draw()
            returns = self._returns(z, samples, command)
            self._refit(samples, returns, it)
        self.returns = returns
        a0 = self.mu[:, 0]
        self.u_cmd = self.actuator(z, a0)
        self.mu_prev = torch.cat([self.mu[:, 1:], self.mu[:, -1:]], dim=1)
        self.sigma_prev = torch.cat([self.sigma[:, 1:], self.sigma[:, -1:]], dim=1)
        self.has_prev.fill_(True)
        return self.q_default + self.action_scale * a0

    def plan_stats(self) -> dict[str, torch.Tensor | None]:
        """The last step's share of discarded (non-finite) samples; no root force (forward models)."""
        return {"root_force": None, "discarded": discarded_share(self.returns)}

    def _dreamer_rollout(self, z: torch.Tensor, first_action: torch.Tensor | None = None) -> torch.Tensor:
        """Algorithm 1's actions ``a_k = pi(z_k)``, ``z_{k+1} = step(z_k, u(z_k, a_k))``, (B, H, 12);
        ``a_0 = first_action`` where given."""
        actions = []
        for k in range(self.config.horizon):
            a = first_action if k == 0 and first_action is not None else self.policy(z)
            z = self.step_fn(z, self.actuator(z, a))
            actions.append(a)
        return torch.nan_to_num(torch.stack(actions, dim=1), nan=0.0, posinf=0.0, neginf=0.0)

    def _draw(self) -> torch.Tensor:
        """Samples (B, S, H, 12): M around the mean, M_pi around the rollout (each group's first is
        its mean itself with ``include_means``), the noise integrated ``noise_integrations`` times."""
        cfg = self.config
        b, s, h, d = self.shape
        white = torch.randn(b, s, h, d, generator=self.generator, device=self.device)
        noise = integrated_noise(white, cfg.noise_integrations)
        if cfg.include_means:
            noise[:, 0] = 0.0
            if cfg.policy_samples > 0:
                noise[:, cfg.samples] = 0.0
        main = self.mu[:, None] + self.sigma[:, None] * noise[:, : cfg.samples]
        around_rl = self.a_rl[:, None] + cfg.sigma_rl * noise[:, cfg.samples :]
        return torch.cat([main, around_rl], dim=1)

    def _returns(self, z: torch.Tensor, samples: torch.Tensor, command: torch.Tensor | None = None) -> torch.Tensor:
        """Discounted learned rewards plus the terminal value of every sample, (B, S); with
        ``command`` (B, 3) also the discounted tracking rewards of the states the steps end in."""
        cfg = self.config
        b, s, h, d = samples.shape
        zk = z[:, None].expand(b, s, z.shape[-1]).reshape(b * s, -1)
        flat = samples.reshape(b * s, h, d)
        cmd = None if command is None else command.repeat_interleave(s, dim=0)  # row b * S + s: robot b's
        ret = torch.zeros(b * s, device=self.device)
        for k in range(h):
            u = self.actuator(zk, flat[:, k])
            ret = ret + cfg.gamma**k * self.reward(zk, u)
            zk = self.step_fn(zk, u)
            if cmd is not None:
                ret = ret + cfg.gamma**k * tracking_reward(zk[:, : go1.NQ], zk[:, go1.NQ :], cmd, cfg)
        ret = ret + cfg.gamma**h * self.value(zk)
        ret = torch.where(torch.isfinite(ret), ret, torch.full_like(ret, DISCARDED))
        return ret.reshape(b, s)

    def _refit(self, samples: torch.Tensor, returns: torch.Tensor, iteration: int) -> None:
        """Weighted Gaussian of the elites, blended in with momentum and clipped (as the Warp refit)."""
        cfg = self.config
        top, idx = torch.topk(returns, cfg.elites, dim=1)
        self.best[:, iteration] = top[:, 0]
        if cfg.weighting == "mppi":
            w = torch.exp((top - top[:, :1]) / cfg.temperature)
        else:
            w = torch.ones_like(top)
        w = (w / w.sum(1, keepdim=True))[:, :, None, None]
        elites = torch.gather(samples, 1, idx[:, :, None, None].expand(-1, -1, *samples.shape[2:]))
        mean = (w * elites).sum(1)
        std = (w * (elites - mean[:, None]) ** 2).sum(1).sqrt()
        beta = cfg.momentum
        self.mu = beta * mean + (1 - beta) * self.mu
        self.sigma = (beta * std + (1 - beta) * self.sigma).clamp(cfg.sigma_min, cfg.sigma_max)
