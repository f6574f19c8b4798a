"""Evaluation of trained Go1 models on the paper's terrains: episodes of a controller (survival,
episodic reward, tracking) and the Dreamer variants' H-step prediction errors (Fig. 5 analog)."""

from pepc_warp.evaluation.episodes import EpisodeStats, eval_env_config, run_episodes
from pepc_warp.evaluation.prediction import prediction_errors

__all__ = ["EpisodeStats", "eval_env_config", "prediction_errors", "run_episodes"]
