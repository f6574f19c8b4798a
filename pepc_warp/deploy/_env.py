"""Driving a :class:`~pepc_warp.envs.Go1Env` with a controller: resets and observations handed over."""

from __future__ import annotations

from collections.abc import Callable

import torch

from pepc_warp.envs.observations import POLICY_OBS_DIM


def env_policy(controller, env) -> Callable:
    """``act(obs) -> actions`` for ``env``'s observation groups (e.g. for
    :func:`~pepc_warp.evaluation.run_episodes`): robots whose episodes the env has just started
    (reset inside its last step) are reset in the controller first; the actor reads the noisy
    ``policy`` group and the history keeps the noise-free one (the critic's first 45 columns), as
    the env's own ``history`` group does."""

    def act(obs) -> torch.Tensor:
        fresh = env.episode_length_buf == 0
        if bool(fresh.any()):
            controller.reset(fresh)
        return controller.act(obs["policy"], history_obs=obs["critic"][:, :POLICY_OBS_DIM])

    return act
