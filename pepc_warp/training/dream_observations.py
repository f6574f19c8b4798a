"""The expert actor's Dreamer inputs as observation groups: ``z_hat`` (36) and ``dream`` (H x 36).

Wraps :class:`~pepc_warp.envs.Go1Env` so that rsl-rl stores and normalizes the encoder's state
estimate and the dreamt trajectory of Algorithm 1 like any other group. Both are zeros until the
encoder and the Dreamer are attached (the runner builds them after the env).
"""

from __future__ import annotations

import torch

from pepc_warp.models.dreamer import DREAM_CLIP, Dreamer, Encoder
from pepc_warp.models.graphed import GraphedActorInputs
from pepc_warp.robots import go1

NZ = go1.NZ
__all__ = ["DREAM_CLIP", "DreamObservations"]


class DreamObservations:
    """A Go1 env whose observations also carry ``z_hat = E(o_{t-M:t})`` and the dream ``y_t`` (flattened).

    Both are in the heading frame of ``z_hat`` (:mod:`pepc_warp.models.frames`). Every other
    attribute is the wrapped env's.
    """

    def __init__(self, env, horizon: int, cuda_graph: bool = True):
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.env = env
        self.horizon = int(horizon)
        self.cuda_graph = bool(cuda_graph)
        """Replay the encoder and the dream from a CUDA graph on a CUDA env (:mod:`pepc_warp.models.graphed`)."""
        self.encoder: Encoder | None = None
        self.dreamer: Dreamer | None = None
        self.inputs: GraphedActorInputs | None = None
        self._obs = self._augment(env.get_observations())

    def __getattr__(self, name):  # everything else is the env's (num_envs, device, cfg, ...)
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length_buf = value

    def attach(self, encoder: Encoder, dreamer: Dreamer) -> None:
        """Use these modules from now on (and recompute the current observations with them)."""
        self.encoder, self.dreamer = encoder, dreamer
        self.inputs = GraphedActorInputs(encoder, dreamer, self.horizon, enabled=self.cuda_graph)
        self.refresh()

    def refresh(self):
        """The current observations with the Dreamer groups recomputed (after the modules changed)."""
        self._obs = self._augment(self.env.get_observations())
        return self._obs

    @torch.no_grad()
    def dream_inputs(self, history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(z_hat (N, 36), dream (N, H*36))`` from flattened observation histories (N, M*45)."""
        n = history.shape[0]
        if self.inputs is None:
            zeros = history.new_zeros
            return zeros(n, NZ), zeros(n, self.horizon * NZ)
        return self.inputs(history)

    def _augment(self, obs):
        obs["z_hat"], obs["dream"] = self.dream_inputs(obs["history"])
        return obs

    def get_observations(self):
        return self._obs

    def reset(self):
        self._obs = self._augment(self.env.reset())
        return self._obs

    def step(self, actions: torch.Tensor):
        obs, rewards, dones, extras = self.env.step(actions)
        self._obs = self._augment(obs)
        return self._obs, rewards, dones, extras
