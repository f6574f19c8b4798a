"""What the Lagrangian-kernel tests share (``test_kernels_lagrangian.py``,
``test_kernels_forward_dynamics.py``): float32 arrays from float64 tensors, random states and a
relative error."""

import numpy as np
import torch
import warp as wp

from pepc_warp.kernels.lagrangian import LagrangianWorkspace
from pepc_warp.planning import random_networks, warp_networks

DEV = "cpu"
TOL = 1e-4
ROWS = 29


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def f32(x: torch.Tensor) -> wp.array:
    return wp.array(x.detach().float().numpy(), dtype=float, device=DEV)


def rounded(x: torch.Tensor) -> torch.Tensor:
    """The float32 value the kernels see, in float64."""
    return x.float().double()


def random_setup(mass_kind: str):
    """(float64 networks, workspace of ROWS points) of random [24, 20] tanh networks."""
    nets = random_networks(hidden=(24, 20), mass_kind=mass_kind, activation="tanh", seed=5)
    nets64 = nets.to(torch.float64)
    wn = warp_networks(nets, DEV)
    ws = LagrangianWorkspace(wn.dynamics, ROWS, DEV)
    return nets64, ws


def random_state(seed):
    g = torch.Generator().manual_seed(seed)
    q = 0.5 * torch.randn(ROWS, 18, generator=g, dtype=torch.float64)
    qd = torch.randn(ROWS, 18, generator=g, dtype=torch.float64)
    return rounded(q), rounded(qd)
