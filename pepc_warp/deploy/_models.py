"""The networks a controller runs, behind one small interface: the trained PyTorch modules
(:class:`TorchModels`) or their ONNX exports (:class:`~pepc_warp.deploy.OnnxModels`)."""

from __future__ import annotations

from typing import Protocol

import torch

from pepc_warp.envs.observations import POLICY_OBS_DIM
from pepc_warp.models.graphed import GraphedActorInputs


class ControllerModels(Protocol):
    """What :class:`~pepc_warp.deploy.Controller` needs of the trained networks."""

    history_length: int
    """M, observations the encoder reads."""
    dream_horizon: int
    """H of Algorithm 1 (the dream the actor reads); 0 without an encoder and a Dreamer."""
    action_scale: float
    """Joint target = default pose + action_scale * action [rad per action unit]."""
    device: torch.device

    def dream_groups(self, history: torch.Tensor) -> dict[str, torch.Tensor]:
        """The actor's Dreamer groups ``{"z_hat": (B, 36), "dream": (B, H*36)}`` from flattened
        histories (B, M*45); empty without a Dreamer."""

    def act(self, groups: dict[str, torch.Tensor]) -> torch.Tensor:
        """The expert actor's deterministic actions (B, 12) from its observation groups."""


class TorchModels:
    """The trained PyTorch modules of a :class:`~pepc_warp.training.shipped.TrainedGo1`."""

    def __init__(self, trained, cuda_graph: bool = True):
        self.trained = trained
        self.history_length = int(trained.env_cfg.history_length)
        self.has_dreamer = trained.dreamer is not None
        self.dream_horizon = int(trained.train_cfg.dreamer.horizon) if self.has_dreamer else 0
        self.inputs = (
            GraphedActorInputs(trained.encoder, trained.dreamer, self.dream_horizon, enabled=cuda_graph)
            if self.has_dreamer
            else None
        )
        """The encoder and the dream, from a CUDA graph on CUDA (:mod:`pepc_warp.models.graphed`)."""
        self.action_scale = float(trained.env_cfg.action_scale)
        self.device = next(trained.actor.parameters()).device
        self.obs_dim = POLICY_OBS_DIM

    @torch.no_grad()
    def dream_groups(self, history: torch.Tensor) -> dict[str, torch.Tensor]:
        if not self.has_dreamer:
            return {}
        z_hat, dream = self.inputs(history)
        return {"z_hat": z_hat, "dream": dream}

    @torch.no_grad()
    def act(self, groups: dict[str, torch.Tensor]) -> torch.Tensor:
        from tensordict import TensorDict

        batch = next(iter(groups.values())).shape[0]
        return self.trained.actor(TensorDict(groups, batch_size=[batch], device=self.device))
