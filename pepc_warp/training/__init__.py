"""Training: PPO with the encoder and the Dreamer (paper III-B), its configuration and the rsl-rl runner."""

from pepc_warp.training.dream_observations import DreamObservations
from pepc_warp.training.dreamer_config import DreamerConfig
from pepc_warp.training.ppo_config import PRESETS, ModelConfig, PPOConfig, TrainConfig, preset, to_rsl_rl_dict
from pepc_warp.training.runner import Go1Runner, load_checkpoint_file, make_runner, train_config_from_saved

__all__ = [
    "PRESETS",
    "DreamObservations",
    "DreamerConfig",
    "Go1Runner",
    "ModelConfig",
    "PPOConfig",
    "TrainConfig",
    "load_checkpoint_file",
    "make_runner",
    "preset",
    "to_rsl_rl_dict",
    "train_config_from_saved",
]
