"""H-step prediction errors of trained dynamics variants on fresh rollouts (the paper's Fig. 5 analog).

Each model steps in the heading frame of its current state, as the Dreamer dreams (it is trained
on transitions in their start state's frame, so it never saw base x, y or yaw away from 0); errors
are taken in the heading frame of each window's first state; the
squared error of every scored coordinate is divided by that coordinate's variance over the held-out
windows (predicting the windows' mean state scores about 1), then averaged. Two scores per model:
``state``, on the coordinates the model predicts (CoM-LNN: the base only), and ``base``, on the
floating base's 6 positions and 6 velocities, which every variant predicts.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from pepc_warp.envs.observations import Z_BASE_YAW
from pepc_warp.models.evaluation import scored_state, wrap_angle
from pepc_warp.models.frames import from_heading_frame, to_heading_frame
from pepc_warp.models.multistep import windows
from pepc_warp.robots import go1

BASE_COORDS = (*range(go1.NROOT), *range(go1.NQ, go1.NQ + go1.NROOT))
"""Indices into z of the floating base's positions and velocities."""


@torch.no_grad()
def prediction_errors(
    models: dict[str, nn.Module],
    log: dict,
    horizon: int,
    max_windows: int | None = 20000,
    seed: int = 0,
    reframe: bool = True,
) -> dict[str, dict[str, list[float]]]:
    """Normalized MSE per horizon 1..H (``{model: {"state": [...], "base": [...]}}``) of each model's
    open-loop rollout under the recorded torques.

    ``log`` is a transition log (:func:`~pepc_warp.training.transitions.collect_transitions`);
    ``max_windows`` caps the windows (a random subset, fixed by ``seed``). A rollout that turns
    non-finite scores ``inf`` from there on. ``reframe=False`` steps every model in the window's
    first frame instead, as the planners roll out.
    """
    z0, us, truth = windows(log, horizon)
    if max_windows is not None and z0.shape[0] > max_windows:
        pick = torch.randperm(z0.shape[0], generator=torch.Generator().manual_seed(seed))[:max_windows]
        z0, us, truth = z0[pick], us[pick], truth[pick]
    base = list(BASE_COORDS)
    out: dict[str, dict[str, list[float]]] = {}
    for name, model in models.items():
        device = next(model.parameters()).device
        pred = z0.to(device)
        u_d, truth_d = us.to(device), truth.to(device)
        flat = truth_d.reshape(-1, truth_d.shape[-1])
        var = scored_state(model, flat).var(0).clamp(min=1e-8)
        var_base = flat[:, base].var(0).clamp(min=1e-8)
        errs: dict[str, list[float]] = {"state": [], "base": []}
        for k in range(horizon):
            if reframe:
                pred = from_heading_frame(model.step(to_heading_frame(pred, pred), u_d[:, k]), pred)
            else:
                pred = model.step(pred, u_d[:, k])
            if not bool(torch.isfinite(pred).all()):
                for v in errs.values():
                    v.extend([math.inf] * (horizon - k))
                break
            diff = pred - truth_d[:, k]
            diff[:, Z_BASE_YAW] = wrap_angle(diff[:, Z_BASE_YAW])
            errs["state"].append(float((scored_state(model, diff).pow(2) / var).mean()))
            errs["base"].append(float((diff[:, base].pow(2) / var_base).mean()))
        out[name] = errs
    return out


def inverse_map_errors(model, log: dict) -> dict[str, float] | None:
    """How well a Lagrangian model's inverse map g, which the inverse planner applies, gives back the
    recorded torques of ``log``'s valid transitions: the joint torques' RMS error over the RMS
    torque, and the RMS root force it needs (0 for a consistent model); None for other models."""
    if not hasattr(model, "accelerations_from_transition"):
        return None
    z, u, z_next, done = (torch.as_tensor(log[k]).flatten(0, 1) for k in ("z", "u", "z_next", "done"))
    ok = (done < 0.5) & torch.isfinite(z).all(-1) & torch.isfinite(z_next).all(-1)
    z, u, z_next = z[ok], u[ok], z_next[ok]
    device = next(model.parameters()).device
    zh, zh_next = to_heading_frame(z, z).to(device), to_heading_frame(z_next, z).to(device)
    nq = zh.shape[-1] // 2
    with torch.no_grad():
        qddot = model.accelerations_from_transition(zh, zh_next)
        tau = model.inverse(zh[:, :nq], zh[:, nq:], qddot)
    err = model.joint_torques(tau) - u.to(device)
    return {"torque_rel_rmse": float(err.pow(2).mean().sqrt() / u.pow(2).mean().sqrt()),
            "root_force_rms": float(model.root_force(tau)[:, :3].pow(2).sum(-1).mean().sqrt())}  # fmt: skip


def error_columns(errs: dict[str, list[float]], model, log: dict) -> dict[str, float]:
    """The CSV columns of one model: its inverse map's errors on ``log`` (NaN for a model without one)
    and its ``errs`` (one entry of :func:`prediction_errors`) as ``state_h1..`` and ``base_h1..``."""
    row = inverse_map_errors(model, log) or {"torque_rel_rmse": math.nan, "root_force_rms": math.nan}
    row.update({f"state_h{h}": float(v) for h, v in enumerate(errs["state"], start=1)})
    row.update({f"base_h{h}": float(v) for h, v in enumerate(errs["base"], start=1)})
    return row
