"""The deployment controller: one proprioceptive observation per 50 Hz tick in, 12 joint actions out.

Per tick, for a batch of B robots: the observation goes into the controller's own history (the
layout of Go1Env's ``history`` group), the encoder estimates the state ``z_hat`` from it (never
the simulator's state), Algorithm 1 dreams from ``z_hat``, and either the expert actor acts on
proprioception + ``z_hat`` + dream (``policy`` mode, exactly the training inputs) or the planner
of a dynamics variant plans from ``z_hat`` in its heading frame, warm-started by the Dreamer
(``mpc`` mode), for the velocity command that the observation holds (unscaled; read by the
planner where its tracking weights are > 0). The actions are in the policy's units (joint target
= default pose + action_scale * action), so an env steps them as it steps the policy's.

Guards: the policy's actions are computed every tick, and they replace the plan for a tick that
misses its latency budget, for robots whose observation is not finite (the history keeps their
last finite values) and for robots whose planned action is not finite; every such fallback is
counted (:attr:`Controller.log`).
"""

from __future__ import annotations

from pathlib import Path

import torch

from pepc_warp.envs.observations import OBS_COMMANDS, POLICY_OBS_DIM, command_scale
from pepc_warp.models._checks import finite_checks_enabled, set_finite_checks
from pepc_warp.models.frames import to_heading_frame
from pepc_warp.robots import go1

from ._config import ControllerConfig, planner_config
from ._history import ObservationHistory
from ._latency import LatencyLog, Stopwatch
from ._models import ControllerModels, TorchModels
from ._planners import VariantPlanner, check_variant, make_planner


class Controller:
    """Policy or MPC control of ``num_robots`` Go1s from their proprioception.

    Args:
        models: A :class:`~pepc_warp.training.shipped.TrainedGo1`, a path that
            :func:`~pepc_warp.training.shipped.load_trained` reads (a shipped folder or a
            ``model_<it>.pt``; None: the shipped models), or :class:`ControllerModels` (e.g.
            :class:`~pepc_warp.deploy.OnnxModels`, policy mode only).
        num_robots: B, robots per tick (fixed: the planners allocate for it).
        config: Mode, variant, planner settings and the tick budget.
        device: torch device when ``models`` is a path (default: CPU).

    Raises:
        ValueError: an unknown mode or variant, a checkpoint without that variant or without a
            Dreamer (mpc), ``num_robots`` < 1.
    """

    def __init__(
        self,
        models,
        num_robots: int,
        config: ControllerConfig | None = None,
        device: str = "cpu",
    ):
        self.config = config = ControllerConfig() if config is None else config
        if int(num_robots) < 1:
            raise ValueError(f"num_robots must be >= 1, got {num_robots}")
        self.num_robots = int(num_robots)
        self.models = _as_models(models, device, config.cuda_graph)
        self.device = self.models.device
        self.history = ObservationHistory(self.num_robots, self.models.history_length, POLICY_OBS_DIM, self.device)
        self._last_finite = torch.zeros(self.num_robots, POLICY_OBS_DIM, device=self.device)
        self.planner: VariantPlanner | None = None
        if config.mode == "mpc":
            trained = getattr(self.models, "trained", None)
            if trained is None:
                raise ValueError("mpc mode needs the PyTorch modules (the Warp planners copy their weights)")
            check_variant(trained, config.variant)
            planner_cfg = config.planner if config.planner is not None else planner_config(config.variant)
            self.planner = make_planner(trained, config.variant, planner_cfg, self.num_robots)
            self._command_scale = torch.tensor(command_scale(trained.env_cfg.obs_scales), device=self.device)
            """What the observation's command columns are scaled by (the trained env's)."""
        self.default_joint_pos = torch.as_tensor(go1.DEFAULT_JOINT_POS, device=self.device)
        self.log = LatencyLog(config.budget_s)
        """Latencies and fallback counts since construction (``log.summary()``)."""
        self.last_groups: dict[str, torch.Tensor] = {}
        """The actor's inputs of the last tick (``policy``, and ``z_hat``, ``dream`` with a Dreamer)."""
        self.last_fallback = torch.zeros(self.num_robots, dtype=torch.bool, device=self.device)
        """Robots that got the policy's action in the last tick (mpc mode)."""

    @classmethod
    def from_onnx(cls, folder: str | Path, num_robots: int, config: ControllerConfig | None = None, device="cpu"):
        """A policy-mode controller on the ONNX exports in ``folder`` (no training code, no rsl-rl)."""
        from ._onnx import OnnxModels

        return cls(OnnxModels(folder, device=device), num_robots, config or ControllerConfig(mode="policy"))

    # ------------------------------------------------------------------ public API
    @torch.inference_mode()
    def reset(self, robots=None) -> None:
        """Start new episodes for ``robots`` (indices or a (B,) bool mask; default: all): their next
        observation fills their history and their planner forgets its previous solution."""
        ids = self._robot_ids(robots)
        if ids.numel() == 0:
            return
        self.history.reset(ids)
        self._last_finite[ids] = 0.0
        if self.planner is not None:
            self.planner.reset(ids)

    @torch.inference_mode()
    def act(self, obs: torch.Tensor, history_obs: torch.Tensor | None = None) -> torch.Tensor:
        """Actions (B, 12) in the policy's units for one tick's observations ``obs`` (B, 45).

        ``history_obs`` (B, 45), simulation only: what the history keeps instead of ``obs`` (Go1Env
        keeps the noise-free observation in its ``history`` group while the actor reads the noisy
        one); default ``obs``, as on the robot.
        """
        watch = Stopwatch(self.device)
        obs = self._check_obs(obs, "obs")
        history_obs = obs if history_obs is None else self._check_obs(history_obs, "history_obs")
        bad = ~torch.isfinite(obs).all(1) | ~torch.isfinite(history_obs).all(1)
        obs, history_obs = self._hold_finite(obs, bad), self._hold_finite(history_obs, bad)
        self._last_finite = history_obs.clone()
        self.log.nan_fallback_robots += int(bad.sum())
        checks = finite_checks_enabled()
        set_finite_checks(False)  # inputs are finite now; a diverging dream is bounded, not raised
        try:
            groups = {"policy": obs, **self.models.dream_groups(self.history.push(history_obs))}
            self.last_groups = groups
            actions = self.models.act(groups)
            if self.planner is not None:
                actions = self._plan(groups["z_hat"], self._commands(obs), actions, bad, watch)
        finally:
            set_finite_checks(checks)
        self.log.tick_s.append(watch.elapsed())
        return actions

    # ------------------------------------------------------------------ internals
    def _commands(self, obs: torch.Tensor) -> torch.Tensor:
        """The velocity commands ``[v_x [m/s], v_y [m/s], yaw rate [rad/s]]`` (B, 3) in the robots'
        heading frames that observations ``obs`` (B, 45) hold, unscaled by the observation scales
        of the env the models were trained in (mpc mode)."""
        return obs[:, OBS_COMMANDS] / self._command_scale

    def _plan(
        self, z_hat: torch.Tensor, command: torch.Tensor, policy_actions: torch.Tensor, bad: torch.Tensor, watch
    ) -> torch.Tensor:
        """The planner's actions for the robots' commands (B, 3), the policy's where the
        observation or the plan was not finite or the tick ran over its budget."""
        start = watch.elapsed()
        given = policy_actions if self.planner.config.first_action == "given" else None
        tracked = command if self.planner.config.tracks else None
        target = self.planner.plan(to_heading_frame(z_hat, z_hat), first_action=given, command=tracked)
        self.log.planner_s.append(watch.elapsed() - start)
        stats = self.planner.plan_stats()
        if stats["root_force"] is not None:
            self.log.root_force_n.append(stats["root_force"])
        self.log.discarded_share.append(stats["discarded"])
        actions = (target - self.default_joint_pos) / self.models.action_scale
        unplanned = ~torch.isfinite(actions).all(1) & ~bad
        self.log.planner_fallback_robots += int(unplanned.sum())
        fallback = bad | unplanned
        if watch.elapsed() > self.config.budget_s:
            self.log.budget_misses += 1
            if self.config.fallback_on_miss:
                self.log.budget_fallback_robots += int((~fallback).sum())
                fallback = torch.ones_like(fallback)
        if bool(unplanned.any()):
            self.planner.reset(torch.nonzero(unplanned).flatten())
        self.last_fallback = fallback
        return torch.where(fallback[:, None], policy_actions, actions)

    def _check_obs(self, obs, name: str) -> torch.Tensor:
        if not isinstance(obs, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(obs).__name__}")
        if tuple(obs.shape) != (self.num_robots, POLICY_OBS_DIM):
            raise ValueError(
                f"{name} must have shape ({self.num_robots}, {POLICY_OBS_DIM}) (one proprioceptive "
                f"observation per robot), got {tuple(obs.shape)}"
            )
        if not obs.is_floating_point():
            raise TypeError(f"{name} must be a floating-point tensor, got {obs.dtype}")
        return obs.to(self.device, torch.float32)

    def _hold_finite(self, obs: torch.Tensor, bad: torch.Tensor) -> torch.Tensor:
        """``obs`` with the non-finite values of the ``bad`` robots replaced by their last finite ones."""
        if not bool(bad.any()):
            return obs
        keep = torch.isfinite(obs) | ~bad[:, None]
        return torch.where(keep, obs, self._last_finite)

    def _robot_ids(self, robots) -> torch.Tensor:
        if robots is None:
            return torch.arange(self.num_robots, device=self.device)
        ids = torch.as_tensor(robots, device=self.device)
        if ids.dtype == torch.bool:
            if tuple(ids.shape) != (self.num_robots,):
                raise ValueError(f"a robot mask must have shape ({self.num_robots},), got {tuple(ids.shape)}")
            return torch.nonzero(ids).flatten()
        ids = ids.reshape(-1).long()
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.num_robots):
            raise ValueError(f"robot indices must lie in [0, {self.num_robots}), got {ids.tolist()[:8]}")
        return ids


def _as_models(models, device, cuda_graph: bool = True) -> ControllerModels:
    """The controller's view of ``models`` (see :class:`Controller`)."""
    if models is None or isinstance(models, str | Path):
        from pepc_warp.training.shipped import load_trained

        return TorchModels(load_trained(models, device=device), cuda_graph)
    if all(hasattr(models, a) for a in ("actor", "encoder", "dreamer", "dynamics", "env_cfg", "train_cfg")):
        return TorchModels(models, cuda_graph)  # a TrainedGo1
    missing = [a for a in MODEL_API if not hasattr(models, a)]
    if missing:
        raise TypeError(
            f"models must be a TrainedGo1, a path or ControllerModels; {type(models).__name__} lacks {missing}"
        )
    return models


MODEL_API = ("history_length", "dream_horizon", "action_scale", "device", "dream_groups", "act")
"""What :class:`ControllerModels` provide."""
