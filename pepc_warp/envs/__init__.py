"""Batched Newton environments."""

from pepc_warp.envs.actuators import ActuatorNet, ActuatorNetModule, PDActuator, fit_actuator_net
from pepc_warp.envs.config import (
    ActuatorConfig,
    CommandConfig,
    DomainRandConfig,
    Go1EnvConfig,
    InitConfig,
    NoiseConfig,
    ObsScales,
    RewardScales,
    SimConfig,
    TerminationConfig,
)
from pepc_warp.envs.go1_env import Go1Env, build_robot, resolve_device
from pepc_warp.envs.observations import POLICY_OBS_DIM
from pepc_warp.envs.step_kernels import TERMINATION_CAUSES

__all__ = [
    "POLICY_OBS_DIM",
    "TERMINATION_CAUSES",
    "ActuatorConfig",
    "ActuatorNet",
    "ActuatorNetModule",
    "CommandConfig",
    "DomainRandConfig",
    "Go1Env",
    "Go1EnvConfig",
    "InitConfig",
    "NoiseConfig",
    "ObsScales",
    "PDActuator",
    "RewardScales",
    "SimConfig",
    "TerminationConfig",
    "build_robot",
    "fit_actuator_net",
    "resolve_device",
]
