"""The shipped policy's Go1 rollouts as training and held-out transitions, for the dynamics studies."""

from __future__ import annotations

TRAIN_SHARE = 0.75
"""Share of the robots whose rollouts train the models (the rest are held out)."""


def shipped_policy_logs(terrain: str, num_envs: int, steps: int, device: str, seed: int):
    """``(train, test)``: the raw transition logs (world frame, torch, (T, robots, ...)) of the first
    :data:`TRAIN_SHARE` of the robots and of the rest, from the shipped policy on ``terrain``."""
    import torch

    from pepc_warp.evaluation import controller_config, eval_env_config, parse_method, run_method
    from pepc_warp.robots import go1
    from pepc_warp.training.shipped import load_trained

    trained = load_trained(None, device=device)
    env_cfg = eval_env_config(trained.env_cfg, terrain, num_envs, steps * go1.CONTROL_DT, device, seed)
    stats, _ = run_method(trained, controller_config(parse_method("policy")), env_cfg, record_steps=steps,
                          progress=False)  # fmt: skip
    log = {k: torch.as_tensor(v) for k, v in stats.log.items()}
    cut = int(TRAIN_SHARE * log["z"].shape[1])
    return tuple({k: v[:, s] for k, v in log.items()} for s in (slice(0, cut), slice(cut, None)))


def shipped_policy_transitions(terrain: str, num_envs: int, steps: int, device: str, seed: int):
    """``(train, test)``: ``train`` the heading-frame transitions of the first :data:`TRAIN_SHARE` of the
    robots (``done`` marks resets and non-finite next states), ``test`` the raw log of the others (NumPy,
    for :func:`pepc_warp.evaluation.prediction_errors`)."""
    import torch

    from pepc_warp.models.frames import to_heading_frame

    train, test = shipped_policy_logs(terrain, num_envs, steps, device, seed)
    bad = train["done"].bool() | ~torch.isfinite(train["z_next"]).all(-1)
    data = {"z": to_heading_frame(train["z"], train["z"]), "u": train["u"],
            "z_next": to_heading_frame(train["z_next"], train["z"]), "done": bad.float()}  # fmt: skip
    return data, {k: v.numpy() for k, v in test.items()}
