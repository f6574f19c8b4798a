"""Evaluation of trained Go1 models on the paper's terrains: episodes of a controller (survival,
episodic reward, tracking, latency) and the Dreamer variants' H-step prediction errors (Fig. 5 analog)."""

from pepc_warp.evaluation.episodes import START_STATES, EpisodeStats, cause_names, eval_env_config, run_episodes
from pepc_warp.evaluation.methods import Method, controller_config, parse_method, policy_log, run_method
from pepc_warp.evaluation.prediction import error_columns, inverse_map_errors, prediction_errors

__all__ = [
    "START_STATES",
    "EpisodeStats",
    "cause_names",
    "Method",
    "controller_config",
    "error_columns",
    "eval_env_config",
    "inverse_map_errors",
    "parse_method",
    "policy_log",
    "prediction_errors",
    "run_episodes",
    "run_method",
]
