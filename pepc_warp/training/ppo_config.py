"""PPO training configuration (frozen dataclasses) and its conversion to rsl-rl 5.x's dict."""

from __future__ import annotations

from dataclasses import dataclass, field

from pepc_warp.config import to_dict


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
    logger: str = "tensorboard"
    run_name: str = ""


def to_rsl_rl_dict(cfg: TrainConfig) -> dict:
    """The ``train_cfg`` dict that ``rsl_rl.runners.OnPolicyRunner`` expects (rsl-rl 5.x keys)."""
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
    return {
        "num_steps_per_env": cfg.num_steps_per_env,
        "save_interval": cfg.save_interval,
        "obs_groups": {"actor": list(cfg.actor_obs_groups), "critic": list(cfg.critic_obs_groups)},
        "actor": actor,
        "critic": critic,
        "algorithm": algorithm,
        "logger": cfg.logger,
        "run_name": cfg.run_name,
        "check_for_nan": True,
    }
