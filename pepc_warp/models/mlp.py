"""The multilayer perceptron every learned module of pepc-warp is built from.

This is the weight contract shared by the PyTorch models (:mod:`pepc_warp.models`) and the
Warp planner kernels (:mod:`pepc_warp.kernels`): an :class:`MLP` is an input standardisation
``x_n = (x - in_mean) / in_std`` followed by ``layers`` (``torch.nn.Linear``), with the same
activation after every layer but the last. The kernels copy ``in_mean``, ``in_std`` and each
layer's ``weight`` (out x in) and ``bias`` into Warp arrays, so nothing else may sit in the
forward pass.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

MIN_INPUT_STD = 1e-3
"""Smallest ``in_std`` of an input that varied in the normalization data."""
IGNORED_INPUT_STD = 1.0e30
"""``in_std`` of an input that was constant in the data its normalization was fit on: it carries no
information (the Go1 models' base x, y and yaw, always 0 in the heading frame), so the network
ignores it rather than amplify a later departure from that constant (a planner's rollout moves
the base) by ``1 / min_std``."""
ACTIVATIONS = ("tanh", "elu", "softplus", "relu", "silu")
"""Activation names an :class:`MLP` (and the Warp kernels) understand."""


def activation_fn(name: str):
    """The elementwise torch function for an activation name."""
    if name == "tanh":
        return torch.tanh
    if name == "elu":
        return nn.functional.elu
    if name == "softplus":
        return nn.functional.softplus
    if name == "relu":
        return torch.relu
    if name == "silu":
        return nn.functional.silu
    raise ValueError(f"unknown activation {name!r}; expected one of {ACTIVATIONS}")


class MLP(nn.Module):
    """A plain MLP with a fixed input standardisation.

    Args:
        in_dim: Input width.
        out_dim: Output width.
        hidden: Hidden layer widths, e.g. ``(256, 256)``.
        activation: One of :data:`ACTIVATIONS`, applied after every hidden layer.
    """

    def __init__(self, in_dim: int, out_dim: int, hidden: Sequence[int] = (256, 256), activation: str = "tanh"):
        super().__init__()
        if in_dim <= 0 or out_dim <= 0 or any(h <= 0 for h in hidden):
            raise ValueError(f"MLP widths must be positive, got in={in_dim}, hidden={tuple(hidden)}, out={out_dim}")
        activation_fn(activation)  # validates the name
        self.in_dim = int(in_dim)
        self.out_dim = int(out_dim)
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = activation
        dims = (self.in_dim, *self.hidden, self.out_dim)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.register_buffer("in_mean", torch.zeros(self.in_dim))
        self.register_buffer("in_std", torch.ones(self.in_dim))

    @torch.no_grad()
    def set_input_normalization(self, mean: torch.Tensor, std: torch.Tensor, min_std: float = MIN_INPUT_STD) -> None:
        """Fix the input standardisation, e.g. from a data set's statistics; an input whose ``std`` is
        0 (constant in the data) gets :data:`IGNORED_INPUT_STD`, others at least ``min_std``."""
        if mean.shape != (self.in_dim,) or std.shape != (self.in_dim,):
            raise ValueError(f"normalization needs shape ({self.in_dim},), got {tuple(mean.shape)}, {tuple(std.shape)}")
        constant = std <= 1e-7 * mean.abs().clamp_min(1.0)
        self.in_mean.copy_(mean)
        self.in_std.copy_(torch.where(constant, torch.full_like(std, IGNORED_INPUT_STD), std.clamp_min(min_std)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"MLP expects inputs with last dimension {self.in_dim}, got shape {tuple(x.shape)}")
        act = activation_fn(self.activation)
        h = (x - self.in_mean) / self.in_std
        for i, layer in enumerate(self.layers):
            h = layer(h)
            if i < len(self.layers) - 1:
                h = act(h)
        return h
