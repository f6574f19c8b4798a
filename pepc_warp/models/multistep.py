"""Multi-step training of a dynamics model: the loss of its open-loop rollouts under the recorded torques.

The one-step loss of :meth:`loss` scores each transition alone; a model that is good for one step can
still drift over the 16 steps that the planners and Fig. 5 roll out. :func:`rollout_loss` rolls the
model ``H`` steps from each window's first state, as :func:`pepc_warp.evaluation.prediction_errors`
scores it (each step in the heading frame of the state it starts from), and backpropagates through
the whole rollout. Windows come from :func:`pepc_warp.evaluation.prediction.windows`.
"""

from __future__ import annotations

import torch
from torch import nn

from pepc_warp.envs.observations import Z_BASE_YAW
from pepc_warp.models.evaluation import wrap_angle
from pepc_warp.models.frames import from_heading_frame, to_heading_frame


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
        diff = torch.cat([diff[:, :Z_BASE_YAW], wrap_angle(diff[:, Z_BASE_YAW : Z_BASE_YAW + 1]),
                          diff[:, Z_BASE_YAW + 1 :]], dim=-1)  # fmt: skip
        total = total + (diff / ((k + 1) * scale)).pow(2).mean()
    return total / horizon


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
) -> list[float]:
    """Fit the model's normalisation on the windows' transitions and train it on
    :func:`rollout_loss` with Adam (cosine schedule, as :func:`~pepc_warp.models.evaluation.train_dynamics`)
    for ``steps`` minibatches of ``batch_size`` windows. Returns the training losses."""
    if steps < 1 or batch_size < 1:
        raise ValueError(f"train_dynamics_rollouts: steps and batch_size must be >= 1, got {steps}, {batch_size}")
    if not all(bool(torch.isfinite(t).all()) for t in (z0, us, truth)):
        raise ValueError("train_dynamics_rollouts: the windows hold non-finite values")
    starts = torch.cat([z0[:, None], truth[:, :-1]], dim=1)  # each step's start, in z0's frame
    ref = starts.reshape(-1, starts.shape[-1])
    model.fit_normalization(
        to_heading_frame(ref, ref), us.reshape(-1, us.shape[-1]), to_heading_frame(truth.reshape(ref.shape), ref)
    )
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps, eta_min=lr * 0.05)
    gen = torch.Generator(device="cpu").manual_seed(seed)
    n = z0.shape[0]
    losses = []
    model.train()
    for _ in range(steps):
        idx = torch.randint(0, n, (min(batch_size, n),), generator=gen).to(z0.device)
        loss = rollout_loss(model, z0[idx], us[idx], truth[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if max_grad_norm is not None:
            nn.utils.clip_grad_norm_(model.parameters(), max_grad_norm)
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
    model.eval()
    return losses
