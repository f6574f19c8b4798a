"""Go1 transitions (z, a, u, z_next, done, ...) from :class:`~pepc_warp.envs.Go1Env`, for dynamics learning.

The Dreamer and the dynamics variants learn from logs of the simulator. Two action sources:

- a trained policy (the paper: the Dreamer is supervised on the PPO rollouts), optionally with
  exploration noise on top of its actions, so that the dynamics see actions off the policy too;
- smooth random joint offsets around the default pose (no policy): an Ornstein-Uhlenbeck walk
  ``a' = keep a + sqrt(1 - keep^2) std n``, whose stationary std is ``std``.

``z_next`` of a transition that ended an episode is the terminal state (before the reset), and
``done`` marks it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from tqdm import trange

KEYS = ("z", "a", "u", "z_next", "done", "obs_history", "reward")
"""Arrays of a log, each (steps, envs, ...)."""
OU_KEEP = 0.9
"""Per-step correlation of the exploration walk (0.9 at 50 Hz: a time constant of ~0.2 s)."""


def collect_transitions(
    env,
    steps: int,
    policy: Callable[[dict], torch.Tensor] | None = None,
    action_std: float = 0.5,
    seed: int = 0,
    progress: bool = True,
) -> dict[str, np.ndarray]:
    """Step ``env`` ``steps`` times and return the log (:data:`KEYS`, (steps, envs, ...), plus ``dt``).

    Args:
        env: A :class:`~pepc_warp.envs.Go1Env` (its current state is the start).
        steps: Control steps to record.
        policy: Observations -> actions (e.g. ``runner.get_inference_policy()``); None for the random walk.
        action_std: Std of the exploration walk, added to the policy's actions or alone; 0 for none.
        seed: Seed of the walk's noise.
        progress: Show a progress bar.
    """
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    if not math.isfinite(action_std) or action_std < 0:
        raise ValueError(f"action_std must be finite and >= 0, got {action_std!r}")
    gen = torch.Generator(device=env.device).manual_seed(seed)
    noise = torch.zeros(env.num_envs, env.num_actions, device=env.device)
    scale = math.sqrt(1.0 - OU_KEEP**2) * action_std
    out = {k: [] for k in KEYS}
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in trange(steps, desc="collect", unit="step", disable=not progress):
            noise = OU_KEEP * noise + scale * torch.randn(noise.shape, generator=gen, device=noise.device)
            a = noise.clone() if policy is None else policy(obs) + noise
            if not torch.isfinite(a).all():
                raise ValueError("the policy returned non-finite actions")
            z, hist = obs["state"].clone(), obs["history"].clone()
            obs, rew, dones, extras = env.step(a)
            for key, value in (
                ("z", z),
                ("obs_history", hist),
                ("a", a),
                ("u", extras["torques"]),
                ("z_next", extras["terminal_state"]),
                ("done", dones),
                ("reward", rew),
            ):
                out[key].append(value.clone())
    log = {k: torch.stack(v).cpu().numpy() for k, v in out.items()}
    log["dt"] = np.float32(env.dt)
    return log
