"""Deployment: a controller that turns one proprioceptive observation per 50 Hz tick into joint
actions, by the expert policy or by MPC with any dynamics variant, for a batch of robots."""

from ._config import (
    DEPLOY_PLANNER,
    EVAL_HORIZONS,
    INVERSE_SIGMA_RL,
    MODES,
    TICK_BUDGET_S,
    ControllerConfig,
    deploy_planner,
    planner_config,
)
from ._controller import Controller
from ._env import env_policy
from ._history import ObservationHistory
from ._latency import LatencyLog
from ._models import ControllerModels, TorchModels
from ._onnx import DEPLOY_FILE as ONNX_DEPLOY_FILE
from ._onnx import MANIFEST_FILE as ONNX_MANIFEST_FILE
from ._onnx import OnnxModels
from ._planners import VariantPlanner, check_variant, make_planner
from ._torch_cem import TorchForwardPlanner

__all__ = [
    "DEPLOY_PLANNER",
    "INVERSE_SIGMA_RL",
    "EVAL_HORIZONS",
    "MODES",
    "ONNX_DEPLOY_FILE",
    "ONNX_MANIFEST_FILE",
    "TICK_BUDGET_S",
    "Controller",
    "ControllerConfig",
    "ControllerModels",
    "LatencyLog",
    "ObservationHistory",
    "OnnxModels",
    "TorchForwardPlanner",
    "TorchModels",
    "VariantPlanner",
    "deploy_planner",
    "check_variant",
    "env_policy",
    "make_planner",
    "planner_config",
]
