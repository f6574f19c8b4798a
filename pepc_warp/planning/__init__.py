"""Sampling-based MPC over the learned dynamics: the inverse-dynamics planner (paper Algorithm 2)
and the forward-dynamics baseline (paper eq. 4), both in Warp kernels, plus a plain PyTorch
version of the inverse planner for comparison."""

from .config import COMMANDS, WEIGHTINGS, PlannerConfig
from .forward import ForwardDynamicsPlanner
from .inverse import InverseDynamicsPlanner
from .networks import PlannerNetworks, WarpNetworks, random_networks, warp_networks
from .reference import GraphedTorchInversePlanner, TorchInversePlanner

__all__ = [
    "COMMANDS",
    "WEIGHTINGS",
    "ForwardDynamicsPlanner",
    "GraphedTorchInversePlanner",
    "InverseDynamicsPlanner",
    "PlannerConfig",
    "PlannerNetworks",
    "TorchInversePlanner",
    "WarpNetworks",
    "random_networks",
    "warp_networks",
]
