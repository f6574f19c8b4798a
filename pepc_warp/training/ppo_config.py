"""PPO training configuration (frozen dataclasses) and its conversion to rsl-rl 5.x's dict."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from pepc_warp.config import to_dict
from pepc_warp.training.dreamer_config import DreamerConfig

DREAMER_GROUPS = ("z_hat", "dream")
"""Observation groups the Dreamer adds to the expert actor's input."""


@dataclass(frozen=True)
class ModelConfig:
    """An rsl-rl ``MLPModel`` (actor or critic)."""

    hidden_dims: tuple[int, ...] = (512, 256, 128)
    """Hidden layer widths (the paper's RL MLP)."""
    activation: str = "elu"
    obs_normalization: bool = True
    """Running mean/std normalisation of the model's inputs."""


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (legged_gym / the paper's Table III)."""

    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.01
    learning_rate: float = 1.0e-3
    max_grad_norm: float = 1.0
    schedule: str = "adaptive"
    desired_kl: float = 0.01


@dataclass(frozen=True)
class TrainConfig:
    """One training run: runner settings, actor, critic and algorithm."""

    num_steps_per_env: int = 24
    """Env steps per env and iteration (legged_gym: 24; the paper: 100)."""
    max_iterations: int = 1500
    save_interval: int = 100
    init_std: float = 1.0
    """Initial action noise std of the Gaussian policy."""
    actor_obs_groups: tuple[str, ...] = ("policy",)
    critic_obs_groups: tuple[str, ...] = ("critic",)
    """Asymmetric actor-critic: the critic sees the privileged group."""
    actor: ModelConfig = field(default_factory=ModelConfig)
    critic: ModelConfig = field(default_factory=ModelConfig)
    algorithm: PPOConfig = field(default_factory=PPOConfig)
    dreamer: DreamerConfig = field(default_factory=DreamerConfig)
    """The encoder and the Dreamer trained beside PPO (``dreamer.enabled=False``: plain PPO)."""
    checkpoint_sim_state: bool = True
    """Checkpoints carry the whole simulation state (about 14 kB per env), so that ``--resume``
    continues the same episodes; False keeps them small and a resumed run restarts its episodes."""
    logger: str = "tensorboard"
    run_name: str = ""

    @property
    def actor_groups(self) -> tuple[str, ...]:
        """The actor's observation groups: proprioception, then z_hat and the dream when the Dreamer is on."""
        return self.actor_obs_groups + (DREAMER_GROUPS if self.dreamer.enabled else ())


PRESETS = ("legged_gym", "paper")
"""``legged_gym``: its PPO settings (24 steps per env, 4 mini-batches, ELU); ``paper``: Table III."""


def preset(name: str) -> TrainConfig:
    """The :class:`TrainConfig` of a preset (the paper's uses 4096 envs, set on the env)."""
    if name == "legged_gym":
        return TrainConfig()
    if name == "paper":
        model = ModelConfig(hidden_dims=(512, 256, 128), activation="tanh")
        return TrainConfig(
            num_steps_per_env=100,
            actor=model,
            critic=model,
            algorithm=dataclasses.replace(PPOConfig(), num_mini_batches=25),
            dreamer=DreamerConfig(hidden=(256, 256), activation="tanh"),
        )
    raise ValueError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}")


def to_rsl_rl_dict(cfg: TrainConfig, env_cfg=None) -> dict:
    """The ``train_cfg`` dict that ``rsl_rl.runners.OnPolicyRunner`` expects (rsl-rl 5.x keys).

    With the Dreamer on, the algorithm is :class:`~pepc_warp.training.dreamer_ppo.DreamerPPO`,
    which needs the env's history length, control step and PD gains from ``env_cfg``.
    """
    actor = to_dict(cfg.actor)
    critic = to_dict(cfg.critic)
    actor.update(
        class_name="MLPModel",
        distribution_cfg={
            "class_name": "GaussianDistribution",
            "init_std": cfg.init_std,
            "std_type": "scalar",
        },
    )
    critic.update(class_name="MLPModel")
    algorithm = to_dict(cfg.algorithm)
    algorithm["class_name"] = "PPO"
    if cfg.dreamer.enabled:
        if env_cfg is None:
            raise ValueError("the Dreamer needs the env config (history length, control step, PD gains)")
        algorithm["class_name"] = "pepc_warp.training.dreamer_ppo:DreamerPPO"
        algorithm["dreamer"] = {
            "config": to_dict(cfg.dreamer),
            "history_length": env_cfg.history_length,
            "dt": env_cfg.sim.dt * env_cfg.sim.decimation,
            "kp": env_cfg.actuator.kp,
            "kd": env_cfg.actuator.kd,
        }
    return {
        "num_steps_per_env": cfg.num_steps_per_env,
        "save_interval": cfg.save_interval,
        "obs_groups": {"actor": list(cfg.actor_groups), "critic": list(cfg.critic_obs_groups)},
        "actor": actor,
        "critic": critic,
        "algorithm": algorithm,
        "logger": cfg.logger,
        "run_name": cfg.run_name,
        "check_for_nan": True,
        "checkpoint_sim_state": cfg.checkpoint_sim_state,
    }
