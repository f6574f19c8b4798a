"""PPO that also trains the encoder and the Dreamer module on its own rollouts (paper III-B, Fig. 2).

Selected through rsl-rl's ``algorithm.class_name``. During the rollout it copies what PPO's
storage lacks into pre-allocated buffers (applied torques, raw rewards, the state reached before
any reset, whether that state is finite, the expert's mean action); after PPO's update it trains
the encoder, the Dreamer's dynamics, policy, reward and value networks and any extra dynamics
variants, each with its own optimizer, on supervised targets: no gradient crosses modules or
reaches PPO (paper eq. L_Dreamer). Under ``torchrun`` these modules are broadcast from rank 0 and
their gradients averaged over the ranks, as rsl-rl does for the actor and critic.
"""

from __future__ import annotations

import time

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.utils.utils import reduce_gradients_in_buckets
from torch import nn

from pepc_warp.config import from_dict, to_dict
from pepc_warp.models.dreamer import Dreamer, Encoder, PDTorqueModel
from pepc_warp.models.dreamer_training import DreamerTrainConfig, DreamerTrainer, optimizer_step
from pepc_warp.models.frames import to_heading_frame
from pepc_warp.models.multistep import ramped_horizon, rollout_loss, supports_rollout_loss, windows
from pepc_warp.models.variants import make_dynamics
from pepc_warp.robots import go1
from pepc_warp.training.distributed import broadcast_modules
from pepc_warp.training.dreamer_config import DreamerConfig

NZ, NU = go1.NZ, go1.NU


def build_modules(dreamer: dict, history_width: int) -> tuple[Encoder, Dreamer, nn.ModuleDict]:
    """The encoder, the Dreamer and the extra dynamics variants of a run, untrained.

    ``dreamer`` is the ``algorithm.dreamer`` block of the rsl-rl train config (see
    :func:`~pepc_warp.training.ppo_config.to_rsl_rl_dict`); ``history_width`` the width of the
    flattened ``history`` observation group (M x 45).
    """
    cfg = from_dict(DreamerConfig, dreamer["config"])
    m = int(dreamer["history_length"])
    if history_width % m:
        raise ValueError(f"history group width {history_width} is not a multiple of history_length {m}")
    model_kw = dict(hidden=cfg.hidden, activation=cfg.activation, dt=float(dreamer["dt"]))
    encoder = Encoder(m, history_width // m, NZ, cfg.encoder_hidden, cfg.activation)
    actuator = PDTorqueModel(kp=dreamer["kp"], kd=dreamer["kd"])
    model = Dreamer(make_dynamics(cfg.dynamics, **model_kw), actuator, cfg.hidden, cfg.activation)
    extra = nn.ModuleDict({v: make_dynamics(v, **model_kw) for v in cfg.also_train})
    return encoder, model, extra


class TransitionBuffer:
    """What the Dreamer needs per rollout step beyond PPO's storage, shape (T, N, ...)."""

    def __init__(self, steps: int, num_envs: int, device):
        def zeros(*shape, dtype=torch.float32):
            return torch.zeros(steps, num_envs, *shape, dtype=dtype, device=device)

        self.torques = zeros(NU)
        """Applied joint torques u_t [N m] (mean over the control step)."""
        self.rewards = zeros()
        """Simulator reward r_t, before PPO's time-out bootstrap."""
        self.z_next = zeros(NZ)
        """z_{t+1} as the physics left it, before the env reset any robot (world frame)."""
        self.valid = zeros(dtype=torch.bool)
        """False where z_{t+1} was not finite (such transitions stay out of the dynamics loss)."""
        self.expert_actions = zeros(NU)
        """The expert actor's mean action at z_t."""
        self.resets = zeros(dtype=torch.bool)
        """True where the env reset after step t: PPO's next observed state starts a new episode."""

    def add(self, step: int, torques, rewards, z_next, valid, expert_actions, resets) -> None:
        self.torques[step].copy_(torques)
        self.rewards[step].copy_(rewards.reshape(-1))
        self.z_next[step].copy_(z_next)
        self.valid[step].copy_(valid.reshape(-1))
        self.expert_actions[step].copy_(expert_actions)
        self.resets[step].copy_(resets.reshape(-1).bool())


class DreamerPPO(PPO):
    """rsl-rl PPO plus the encoder, the Dreamer and extra dynamics variants.

    Args:
        dreamer: ``{"config": DreamerConfig as a dict, "history_length": M, "dt": control step [s],
            "kp": ..., "kd": ...}`` (from the ``algorithm`` block of the train config).
        **kwargs: rsl-rl's PPO arguments.
    """

    def __init__(self, actor, critic, storage, dreamer: dict, **kwargs):
        super().__init__(actor, critic, storage, **kwargs)
        self.dreamer_cfg = cfg = from_dict(DreamerConfig, dreamer["config"])
        modules = build_modules(dreamer, storage.observations["history"].shape[-1])
        self.encoder, self.dreamer, self.extra_dynamics = (m.to(self.device) for m in modules)
        train_cfg = DreamerTrainConfig(lr=cfg.learning_rate, max_grad_norm=cfg.max_grad_norm)
        self.dreamer_trainer = DreamerTrainer(self.dreamer, self.encoder, train_cfg)
        self.extra_optimizers = {
            v: torch.optim.Adam(m.parameters(), lr=cfg.learning_rate) for v, m in self.extra_dynamics.items()
        }
        self.reduce_gradients = None
        """Averages a module's gradients over the ranks (multi-GPU), else None."""
        if self.is_multi_gpu:
            # averaged as PPO's own gradients are, in buckets of PPO's size
            self.reduce_gradients = lambda params: reduce_gradients_in_buckets(
                params, self.gpu_world_size, self.grad_reduce_bucket_mb
            )
            self.dreamer_trainer.reduce_gradients = self.reduce_gradients
        self.transitions = TransitionBuffer(storage.num_transitions_per_env, storage.num_envs, self.device)
        if cfg.rollout_horizon > storage.num_transitions_per_env:
            raise ValueError(
                f"dreamer.rollout_horizon={cfg.rollout_horizon} exceeds the rollout's "
                f"{storage.num_transitions_per_env} steps per env"
            )
        self.normalization_fitted = False
        """Whether the modules' input standardisations were fixed (from the first rollout)."""
        self.dreamer_updates = 0
        """Dreamer updates so far (the rollout loss's ramp; checkpointed)."""
        self.timings: dict[str, float] = {}
        """Seconds of the last update: ``ppo``, ``dreamer`` and each variant's ``dynamics_<name>`` part of it."""

    # ------------------------------------------------------------------ rollout
    def act(self, obs):
        actions = super().act(obs)
        self._expert_mean = self.actor.output_distribution_params[0]
        return actions

    def process_env_step(self, obs, rewards, dones, extras) -> None:
        step = self.storage.step
        valid = extras.get("valid_next_state")
        if valid is None:
            valid = torch.ones_like(dones, dtype=torch.bool)
        tr = (extras["torques"], rewards, extras["terminal_state"], valid, self._expert_mean, dones)
        self.transitions.add(step, *tr)
        super().process_env_step(obs, rewards, dones, extras)

    # ------------------------------------------------------------------ update
    def rollout_batch(self) -> dict[str, torch.Tensor]:
        """The last rollout as one flat supervised batch (heading-frame states; ``dones`` masks invalid ones)."""
        obs, tr = self.storage.observations, self.transitions
        z_world = obs["state"]
        batch = {
            "obs_history": obs["history"],
            "actions": tr.expert_actions,
            "torques": tr.torques,
            "rewards": tr.rewards,
            "z": to_heading_frame(z_world, z_world),
            "z_next": to_heading_frame(tr.z_next, z_world),
            "value_targets": self.storage.returns[..., 0],
            "dones": (~tr.valid).float(),
        }
        return {k: v.reshape(-1, *v.shape[2:]) for k, v in batch.items()}

    def rollout_windows(self, horizon: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
        """The last rollout's ``horizon``-step windows without a reset or a non-finite state
        (:func:`~pepc_warp.models.multistep.windows`), or None where it has none."""
        tr = self.transitions
        log = {"z": self.storage.observations["state"], "u": tr.torques, "z_next": tr.z_next,
               "done": (tr.resets | ~tr.valid).float()}  # fmt: skip
        try:
            return windows(log, horizon)
        except ValueError:  # every env reset within ``horizon`` steps: the one-step loss this update
            return None

    def update(self) -> dict[str, float]:
        t0 = time.perf_counter()
        losses = super().update()
        t1 = time.perf_counter()
        self.timings = {}
        losses.update(self.update_dreamer(self.rollout_batch()))
        if str(self.device).startswith("cuda"):
            torch.cuda.synchronize(self.device)
        self.timings.update(ppo=t1 - t0, dreamer=time.perf_counter() - t1)
        return losses

    def update_dreamer(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """Mini-batch passes of every module over ``batch``; returns the mean losses by log name."""
        if not self.normalization_fitted:  # every module from the same rows: those with a finite next state
            valid = batch["dones"] < 0.5
            fit = {k: v[valid] for k, v in batch.items()}
            self.dreamer_trainer.fit_normalization(fit)
            for model in self.extra_dynamics.values():
                model.fit_normalization(fit["z"], fit["torques"], fit["z_next"])
            if self.is_multi_gpu:  # each rank fitted its own rollout: every rank takes rank 0's
                broadcast_modules(self.dreamer_modules())
            self.normalization_fitted = True
        cfg = self.dreamer_cfg
        n = batch["z"].shape[0]
        size = max(n // cfg.num_mini_batches, 1)
        others = [k for k in self.dreamer_trainer.modules if k != "dynamics"]
        dynamics = {cfg.dynamics: (self.dreamer.dynamics, self.dreamer_trainer.optimizers["dynamics"])}
        dynamics.update({k: (m, self.extra_optimizers[k]) for k, m in self.extra_dynamics.items()})
        horizon = ramped_horizon(self.dreamer_updates, cfg.rollout_horizon, cfg.rollout_ramp)
        self.dreamer_updates += 1
        rolled = {name for name, (m, _) in dynamics.items() if horizon > 1 and supports_rollout_loss(m)}
        win = self.rollout_windows(horizon) if rolled else None
        if win is not None:  # as many model steps per mini-batch as the one-step loss, no window twice per pass
            w_size = max(min(size // horizon, win[0].shape[0] // cfg.num_mini_batches), 1)
        sums: dict[str, float] = {}
        seconds = dict.fromkeys(dynamics, 0.0)
        count = 0
        for _ in range(cfg.num_learning_epochs):
            order = torch.randperm(n, device=self.device)
            w_order = torch.randperm(win[0].shape[0], device=self.device) if win is not None else None
            for j, start in enumerate(range(0, size * cfg.num_mini_batches, size)):
                idx = order[start : start + size]
                mb = {k: v[idx] for k, v in batch.items()}
                if win is not None:
                    w_idx = w_order[(j * w_size) % win[0].shape[0] :][:w_size]
                    w_mb = tuple(t[w_idx] for t in win)
                step = self.dreamer_trainer.update(mb, others)
                for name, (model, opt) in dynamics.items():
                    t0 = time.perf_counter()  # optimizer_step reads the loss back: the time includes the work
                    loss = rollout_loss(model, *w_mb) if win is not None and name in rolled else model.loss(mb)
                    step[f"dynamics_{name}"] = optimizer_step(
                        opt, loss, model.parameters(), cfg.max_grad_norm, self.reduce_gradients
                    )
                    seconds[name] += time.perf_counter() - t0
                for k, v in step.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
        self.timings.update({f"dynamics_{k}": v for k, v in seconds.items()})
        names = {"encoder": "encoder", "policy": "dreamer_policy", "reward": "dreamer_reward", "value": "dreamer_value"}
        return {names.get(k, k): v / count for k, v in sums.items()}

    # ------------------------------------------------------------------ multi-GPU
    def dreamer_modules(self) -> list[nn.Module]:
        """The modules beside rsl-rl's actor and critic: encoder, Dreamer, extra dynamics variants."""
        return [self.encoder, self.dreamer, self.extra_dynamics]

    def broadcast_parameters(self) -> None:
        super().broadcast_parameters()
        broadcast_modules(self.dreamer_modules())

    # ------------------------------------------------------------------ modes, checkpoints
    def train_mode(self) -> None:
        super().train_mode()
        for m in (self.encoder, self.dreamer, self.extra_dynamics):
            m.train()

    def eval_mode(self) -> None:
        super().eval_mode()
        for m in (self.encoder, self.dreamer, self.extra_dynamics):
            m.eval()

    def save(self) -> dict:
        saved = super().save()
        saved["encoder_state_dict"] = self.encoder.state_dict()
        saved["dreamer_state_dict"] = self.dreamer.state_dict()
        saved["extra_dynamics_state_dict"] = self.extra_dynamics.state_dict()
        saved["dreamer_optimizer_state_dict"] = {k: o.state_dict() for k, o in self.dreamer_trainer.optimizers.items()}
        saved["extra_optimizer_state_dict"] = {k: o.state_dict() for k, o in self.extra_optimizers.items()}
        saved["dreamer_config"] = to_dict(self.dreamer_cfg)
        saved["normalization_fitted"] = self.normalization_fitted
        saved["dreamer_updates"] = self.dreamer_updates
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        with_dreamer = load_cfg is None or load_cfg.get("dreamer", True)
        missing = [k for k in ("encoder_state_dict", "dreamer_state_dict") if k not in loaded_dict]
        if with_dreamer and missing:
            raise KeyError(f"checkpoint has no {missing}: it was not written by a Dreamer run")
        iteration = super().load(loaded_dict, load_cfg, strict)
        if not with_dreamer:
            return iteration
        saved = loaded_dict.get("dreamer_config")
        if saved is not None and from_dict(DreamerConfig, saved).variants != self.dreamer_cfg.variants:
            raise ValueError(
                f"checkpoint trained dynamics {from_dict(DreamerConfig, saved).variants}, "
                f"this run asks for {self.dreamer_cfg.variants}"
            )
        self.encoder.load_state_dict(loaded_dict["encoder_state_dict"], strict=strict)
        self.dreamer.load_state_dict(loaded_dict["dreamer_state_dict"], strict=strict)
        self.extra_dynamics.load_state_dict(loaded_dict["extra_dynamics_state_dict"], strict=strict)
        if load_cfg is None or load_cfg.get("optimizer", True):
            for k, o in self.dreamer_trainer.optimizers.items():
                o.load_state_dict(loaded_dict["dreamer_optimizer_state_dict"][k])
            for k, o in self.extra_optimizers.items():
                o.load_state_dict(loaded_dict["extra_optimizer_state_dict"][k])
        self.normalization_fitted = bool(loaded_dict.get("normalization_fitted", True))
        self.dreamer_updates = int(loaded_dict.get("dreamer_updates", 0))
        return iteration
