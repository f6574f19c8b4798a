"""The shipped policy's Go1 rollouts as training and held-out transitions, for the dynamics studies."""

from __future__ import annotations

import argparse
from pathlib import Path

TRAIN_SHARE = 0.75
"""Share of the robots whose rollouts train the models (the rest are held out)."""


def shipped_policy_logs(terrain: str, num_envs: int, steps: int, device: str, seed: int):
    """``(train, test)``: the raw transition logs (world frame, torch, (T, robots, ...)) of the first
    :data:`TRAIN_SHARE` of the robots and of the rest, from the shipped policy on ``terrain``."""
    from pepc_warp.evaluation import policy_log
    from pepc_warp.training.shipped import load_trained

    log = policy_log(load_trained(None, device=device), terrain, num_envs, steps, device, seed)
    cut = int(TRAIN_SHARE * log["z"].shape[1])
    return tuple({k: v[:, s] for k, v in log.items()} for s in (slice(0, cut), slice(cut, None)))


def heading_transitions(log: dict) -> dict:
    """A raw log's transitions in their start states' heading frames (``done`` also marks
    non-finite next states), as :func:`pepc_warp.models.evaluation.train_dynamics` takes them."""
    import torch

    from pepc_warp.models.frames import to_heading_frame

    bad = log["done"].bool() | ~torch.isfinite(log["z_next"]).all(-1)
    return {"z": to_heading_frame(log["z"], log["z"]), "u": log["u"],
            "z_next": to_heading_frame(log["z_next"], log["z"]), "done": bad.float()}  # fmt: skip


def shipped_policy_transitions(terrain: str, num_envs: int, steps: int, device: str, seed: int):
    """``(train, test)``: ``train`` the heading-frame transitions of the first :data:`TRAIN_SHARE` of the
    robots (:func:`heading_transitions`), ``test`` the raw log of the others (NumPy, for
    :func:`pepc_warp.evaluation.prediction_errors`)."""
    train, test = shipped_policy_logs(terrain, num_envs, steps, device, seed)
    return heading_transitions(train), {k: v.numpy() for k, v in test.items()}


def add_rollout_arguments(p: argparse.ArgumentParser) -> None:
    """The dynamics studies' common options: ``--out``, the rollouts (``--terrain``, ``--num-envs``,
    ``--steps``) and the fitted networks' ``--hidden``."""
    p.add_argument("--out", type=Path, required=True, help="CSV of the rows")
    p.add_argument("--terrain", default="flat", help="evaluation terrain of the rollouts")
    p.add_argument("--num-envs", type=int, default=64, help="robots rolled out (a quarter held out)")
    p.add_argument("--steps", type=int, default=200, help="recorded control steps per robot")
    p.add_argument("--hidden", type=int, nargs="+", default=[64, 64], help="widths of the fitted networks")
