"""Training: PPO configuration and the rsl-rl runner."""

from pepc_warp.training.ppo_config import ModelConfig, PPOConfig, TrainConfig, to_rsl_rl_dict
from pepc_warp.training.runner import Go1Runner, load_checkpoint_file

__all__ = ["Go1Runner", "ModelConfig", "PPOConfig", "TrainConfig", "load_checkpoint_file", "to_rsl_rl_dict"]
