"""Multi-step training of a dynamics model: the loss of its open-loop rollouts under the recorded torques.

The one-step loss of :meth:`loss` scores each transition alone; a model that is good for one step can
still drift over the 16 steps that the planners and Fig. 5 roll out. :func:`rollout_loss` rolls the
model ``H`` steps from each window's first state, as :func:`pepc_warp.evaluation.prediction_errors`
scores it (each step in the heading frame of the state it starts from), and backpropagates through
the whole rollout, on the reset-free windows of a transition log (:func:`windows`).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from pepc_warp.models.evaluation import adam_fit, wrap_angle
from pepc_warp.models.frames import YAW, from_heading_frame, to_heading_frame


def windows(log: dict, horizon: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every ``horizon``-step window of a transition log without a done or non-finite state:
    ``(z0 (W, 36), u (W, H, 12), truth (W, H, 36))``, the states in the heading frame of z0."""
    z, u, z_next, done = (torch.as_tensor(log[k]) for k in ("z", "u", "z_next", "done"))
    t = z.shape[0]
    if horizon < 1 or t < horizon:
        raise ValueError(f"need 1 <= horizon <= {t} recorded steps, got horizon {horizon}")
    bad = done.bool() | ~torch.isfinite(z_next).all(-1) | ~torch.isfinite(z).all(-1)
    starts = range(t - horizon + 1)
    ok = torch.stack([~bad[s : s + horizon].any(0) for s in starts])  # (S, E)
    if not bool(ok.any()):
        raise ValueError(f"no {horizon}-step window without a reset in the log")
    z0 = torch.stack([z[s] for s in starts])[ok]
    us = torch.stack([u[s : s + horizon] for s in starts]).permute(0, 2, 1, 3)[ok]
    truth = torch.stack([z_next[s : s + horizon] for s in starts]).permute(0, 2, 1, 3)[ok]
    return to_heading_frame(z0, z0), us, to_heading_frame(truth, z0[:, None])


def supports_rollout_loss(model: nn.Module) -> bool:
    """Whether ``model`` trains through its forward map on the whole state (``onn``, ``delan``,
    ``ours``, ``lnn_forward``), so that :func:`rollout_loss` applies; ``lnn_inverse`` (inverse
    objective) and ``com_lnn`` (a reduced state) keep their one-step loss."""
    scale = getattr(model, "z_scale", None)
    objective = getattr(getattr(model, "cfg", None), "objective", "forward")
    return isinstance(scale, torch.Tensor) and scale.ndim == 1 and objective == "forward"


def ramped_horizon(step: int, horizon: int, ramp_steps: int) -> int:
    """Rollout length at training step ``step``: 1 at the start, growing linearly to ``horizon`` over
    ``ramp_steps`` steps (0: ``horizon`` from the start). An untrained full-M model's long rollouts
    diverge, and its training with them."""
    if ramp_steps <= 0:
        return horizon
    return min(horizon, 1 + (horizon - 1) * step // ramp_steps)


def rollout_loss(model: nn.Module, z0: torch.Tensor, us: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """Mean over the steps k = 1..H of the squared error of the k-step prediction, per coordinate
    divided by ``k * model.z_scale`` (the spread of one-step changes, so k = 1 is the one-step loss
    and a drift that grows like k weighs the same at every step); ``z0`` (W, 36), ``us`` (W, H, 12),
    ``truth`` (W, H, 36) in the heading frame of ``z0``."""
    if us.ndim != 3 or truth.ndim != 3 or us.shape[:2] != truth.shape[:2] or z0.shape[0] != us.shape[0]:
        raise ValueError(
            f"rollout_loss: z0 (W, nz), us (W, H, nu), truth (W, H, nz) expected, got "
            f"{tuple(z0.shape)}, {tuple(us.shape)}, {tuple(truth.shape)}"
        )
    scale = getattr(model, "z_scale", None)
    if not isinstance(scale, torch.Tensor) or scale.shape != z0.shape[-1:]:
        raise ValueError(f"rollout_loss: {type(model).__name__} does not predict the whole state with a z_scale")
    pred, total = z0, z0.new_zeros(())
    horizon = us.shape[1]
    for k in range(horizon):
        pred = from_heading_frame(model.step(to_heading_frame(pred, pred), us[:, k]), pred)
        diff = pred - truth[:, k]
        diff = torch.cat([diff[:, :YAW], wrap_angle(diff[:, YAW : YAW + 1]),
                          diff[:, YAW + 1 :]], dim=-1)  # fmt: skip
        total = total + (diff / ((k + 1) * scale)).pow(2).mean()
    return total / horizon


def window_transitions(
    z0: torch.Tensor, us: torch.Tensor, truth: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The windows' recorded transitions, flat: ``(z, u, z_next)`` of shape (W * H, ...), each in the
    heading frame of the state it starts from (as the models are trained and rolled out)."""
    starts = torch.cat([z0[:, None], truth[:, :-1]], dim=1)  # each step's start, in z0's frame
    z, z_next = to_heading_frame(starts, starts), to_heading_frame(truth, starts)
    return z.flatten(0, 1), us.flatten(0, 1), z_next.flatten(0, 1)


def window_inverse_loss(
    model: nn.Module, z0: torch.Tensor, us: torch.Tensor, truth: torch.Tensor, **root
) -> torch.Tensor:
    """Mean of the model's :meth:`inverse_loss` over the recorded transitions of the windows (each
    in the heading frame of the state it starts from; ``root``: its ``root_weight`` / ``root_loss``):
    what keeps the inverse map ``g`` that the inverse planner applies consistent while the forward
    map trains on its rollouts."""
    if not hasattr(model, "inverse_loss"):
        raise ValueError(f"window_inverse_loss: {type(model).__name__} has no inverse map")
    return model.inverse_loss(*window_transitions(z0, us, truth), **root).mean()


def train_dynamics_rollouts(
    model: nn.Module,
    z0: torch.Tensor,
    us: torch.Tensor,
    truth: torch.Tensor,
    steps: int,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
    max_grad_norm: float | None = 10.0,
    ramp_steps: int = 0,
    fit_normalization: bool = True,
    log_every: int = 0,
    inverse_weight: float = 0.0,
    inverse_root_weight: float | None = None,
) -> list[float]:
    """Fit the model's normalisation on the windows' transitions (unless ``fit_normalization`` is
    False: a trained model keeps the one its weights were fitted with) and train it on
    :func:`rollout_loss` with Adam (:func:`~pepc_warp.models.evaluation.adam_fit`)
    for ``steps`` minibatches of ``batch_size`` windows, the first :func:`ramped_horizon` steps of
    each window over the first ``ramp_steps``, the loss printed every ``log_every`` steps (0: never),
    plus ``inverse_weight`` times :func:`window_inverse_loss` on the same windows (0: off; its root
    term weighted by ``inverse_root_weight``, None: the model's ``root_weight``).
    Returns the training losses."""
    if steps < 1 or batch_size < 1:
        raise ValueError(f"train_dynamics_rollouts: steps and batch_size must be >= 1, got {steps}, {batch_size}")
    if not 0.0 <= inverse_weight < math.inf:
        raise ValueError(f"train_dynamics_rollouts: inverse_weight must be finite and >= 0, got {inverse_weight}")
    if inverse_weight > 0.0 and not hasattr(model, "inverse_loss"):
        raise ValueError(f"train_dynamics_rollouts: an inverse_weight needs a model with an inverse map, "
                         f"not {type(model).__name__}")  # fmt: skip
    if not all(bool(torch.isfinite(t).all()) for t in (z0, us, truth)):
        raise ValueError("train_dynamics_rollouts: the windows hold non-finite values")
    if fit_normalization:
        model.fit_normalization(*window_transitions(z0, us, truth))
    gen = torch.Generator(device="cpu").manual_seed(seed)
    n, horizon = z0.shape[0], us.shape[1]

    def loss_at(i: int) -> torch.Tensor:
        idx = torch.randint(0, n, (min(batch_size, n),), generator=gen).to(z0.device)
        k = ramped_horizon(i, horizon, ramp_steps)
        loss = rollout_loss(model, z0[idx], us[idx, :k], truth[idx, :k])
        if inverse_weight > 0.0:
            loss = loss + inverse_weight * window_inverse_loss(
                model, z0[idx], us[idx, :k], truth[idx, :k], root_weight=inverse_root_weight
            )
        return loss

    return adam_fit(model, steps, loss_at, lr, max_grad_norm, log_every)
