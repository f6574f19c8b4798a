"""Supervised training of the encoder and the Dreamer modules (paper section III-B).

Each module (encoder, dynamics, policy, reward, value) has its own loss and optimiser and is
trained on ground-truth inputs from the batch, so no gradient crosses modules. A batch is a dict
of tensors with the keys of :data:`BATCH_KEYS`:

``obs_history`` (N, M, p), ``actions`` (N, 12) (expert actions), ``torques`` (N, 12), ``rewards``
(N,), ``z`` (N, 36), ``z_next`` (N, 36), ``value_targets`` (N,), ``dones`` (N,) (1 where ``z_next``
does not follow from ``z``: masked out of the dynamics loss).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import torch
from torch import nn

from pepc_warp.models._checks import require_keys
from pepc_warp.models.dreamer import Dreamer, Encoder

BATCH_KEYS = ("obs_history", "actions", "torques", "rewards", "z", "z_next", "value_targets", "dones")
MODULES = ("encoder", "dynamics", "policy", "reward", "value")


@dataclass(frozen=True)
class DreamerTrainConfig:
    """Optimiser settings (Adam) of the Dreamer modules."""

    lr: float = 1e-3
    dynamics_lr: float | None = None
    """Learning rate of the dynamics model (None: ``lr``)."""
    max_grad_norm: float | None = 1.0
    """Gradient-norm clip per module (None: off)."""


def optimizer_step(
    optimizer: torch.optim.Optimizer,
    loss: torch.Tensor,
    params: Iterable[nn.Parameter],
    max_grad_norm: float | None,
    reduce_gradients: Callable[[list[nn.Parameter]], None] | None = None,
) -> float:
    """One optimiser step on ``loss``; returns its value. Raises on a non-finite loss.
    ``reduce_gradients`` runs between the backward pass and the clipping (multi-GPU: the average)."""
    if not bool(torch.isfinite(loss)):
        raise FloatingPointError(f"non-finite training loss {float(loss)}")
    params = list(params)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if reduce_gradients is not None:
        reduce_gradients(params)
    if max_grad_norm is not None:
        nn.utils.clip_grad_norm_(params, max_grad_norm)
    optimizer.step()
    return float(loss.detach())


class DreamerTrainer:
    """One Adam optimiser per module; :meth:`update` takes one step of each on a batch.

    Args:
        dreamer: The Dreamer (dynamics, policy, reward, value).
        encoder: The state encoder, or None to train only the Dreamer.
        cfg: Optimiser settings.
    """

    def __init__(
        self, dreamer: Dreamer, encoder: Encoder | None = None, cfg: DreamerTrainConfig = DreamerTrainConfig()
    ):
        self.dreamer, self.encoder, self.cfg = dreamer, encoder, cfg
        modules = {
            "encoder": encoder,
            "dynamics": dreamer.dynamics,
            "policy": dreamer.policy_net,
            "reward": dreamer.reward_net,
            "value": dreamer.value_net,
        }
        self.modules = {k: m for k, m in modules.items() if m is not None}
        self.optimizers = {
            k: torch.optim.Adam(m.parameters(), lr=(cfg.dynamics_lr or cfg.lr) if k == "dynamics" else cfg.lr)
            for k, m in self.modules.items()
        }
        self.reduce_gradients: Callable[[list[nn.Parameter]], None] | None = None
        """Called on each module's parameters after its backward pass (multi-GPU: their average)."""

    def losses(self, batch: dict[str, torch.Tensor], names: Iterable[str] | None = None) -> dict[str, torch.Tensor]:
        """The loss of each module in ``names`` (default: all) on the batch (with graphs, for :meth:`update`)."""
        names = list(self.modules if names is None else names)
        unknown = sorted(set(names) - set(self.modules))
        if unknown:
            raise KeyError(f"unknown module(s) {unknown}; this trainer has {sorted(self.modules)}")
        keys = [k for k in BATCH_KEYS if k != "obs_history" or "encoder" in names]
        require_keys(batch, keys, "DreamerTrainer")
        loss_fns = {
            "dynamics": self.dreamer.dynamics_loss,
            "policy": self.dreamer.policy_loss,
            "reward": self.dreamer.reward_loss,
            "value": self.dreamer.value_loss,
            "encoder": self.encoder.loss if self.encoder is not None else None,
        }
        return {k: loss_fns[k](batch) for k in names}

    def update(self, batch: dict[str, torch.Tensor], names: Iterable[str] | None = None) -> dict[str, float]:
        """One optimiser step per module in ``names`` (default: all); returns the losses (before the step)."""
        losses = self.losses(batch, names)
        return {
            k: optimizer_step(
                self.optimizers[k], loss, self.modules[k].parameters(), self.cfg.max_grad_norm, self.reduce_gradients
            )
            for k, loss in losses.items()
        }

    @torch.no_grad()
    def fit_normalization(self, batch: dict[str, torch.Tensor]) -> None:
        """Fix every module's input standardisation from a (large, early) batch; call once."""
        self.dreamer.fit_normalization(batch)
        if self.encoder is not None:
            require_keys(batch, ("obs_history",), "DreamerTrainer.fit_normalization")
            self.encoder.fit_normalization(batch["obs_history"])
