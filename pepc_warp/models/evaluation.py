"""Training and scoring of dynamics variants on transition data sets (tests, ``scripts/eval_dynamics.py``).

A data set is a dict with ``z`` and ``z_next`` (T, E, 2 nq), ``u`` (T, E, nu) and ``done`` (T, E):
``E`` parallel episodes (environments) of ``T`` consecutive transitions, ``z[t + 1] == z_next[t]``
within an episode; ``done[t, e] = 1`` marks a transition whose ``z_next`` does not follow from
``(z, u)`` (a reset): it is masked out of the losses and no rollout window crosses it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

DATA_KEYS = ("z", "u", "z_next", "done")


def as_dataset(arrays, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu") -> dict:
    """Validate a mapping of arrays (NumPy or torch) and return float tensors in the (T, E, .) layout.

    Arrays of shape (T, .) (one episode) are given an E axis of 1.
    """
    missing = [k for k in DATA_KEYS if k not in arrays]
    if missing:
        raise KeyError(f"transition data needs arrays {list(DATA_KEYS)}; missing {missing} (got {sorted(arrays)})")
    out = {k: torch.as_tensor(np.asarray(arrays[k]), dtype=dtype, device=device) for k in DATA_KEYS}
    if out["done"].ndim == 1:
        out = {k: v.unsqueeze(1) for k, v in out.items()}
    if out["z"].ndim != 3 or out["done"].ndim != 2:
        raise ValueError(f"z must be (T, E, nz) or (T, nz) and done (T, E) or (T,), got {tuple(out['z'].shape)}")
    t, e, nz = out["z"].shape
    for k, shape in (("z_next", (t, e, nz)), ("done", (t, e))):
        if tuple(out[k].shape) != shape:
            raise ValueError(
                f"{k} must have shape {shape} to match z {tuple(out['z'].shape)}, got {tuple(out[k].shape)}"
            )
    if tuple(out["u"].shape[:2]) != (t, e) or out["u"].ndim != 3:
        raise ValueError(f"u must have shape ({t}, {e}, nu), got {tuple(out['u'].shape)}")
    if nz % 2:
        raise ValueError(f"z must hold [q, qdot] (even width), got width {nz}")
    for k, v in out.items():
        if not bool(torch.isfinite(v).all()):
            raise ValueError(f"transition array {k!r} contains non-finite values")
    return out


def wrap_angle(x: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to [-pi, pi)."""
    return torch.remainder(x + math.pi, 2 * math.pi) - math.pi


def unwrap_transitions(data: dict, angle_dims: tuple[int, ...]) -> dict:
    """Make ``z_next`` continuous with ``z`` on the angle coordinates ``angle_dims`` (indices into q).

    ``z_next[..., d] = z[..., d] + wrap(z_next[..., d] - z[..., d])``, so a yaw crossing +-pi is a small
    step rather than a 2 pi jump. Rollout errors on those coordinates are wrapped the same way.
    """
    if not angle_dims:
        return data
    out = dict(data)
    zn = data["z_next"].clone()
    idx = list(angle_dims)
    zn[..., idx] = data["z"][..., idx] + wrap_angle(data["z_next"][..., idx] - data["z"][..., idx])
    out["z_next"] = zn
    return out


def split_episodes(data: dict, holdout: float = 0.2) -> tuple[dict, dict]:
    """Split along the episode axis E (along time T if E == 1) into train / held-out parts."""
    t, e = data["done"].shape
    axis, n = (1, e) if e > 1 else (0, t)
    n_test = max(1, int(round(holdout * n)))
    if n - n_test < 1:
        raise ValueError(f"not enough episodes / steps ({n}) to hold out {holdout:.0%}")
    cut = n - n_test
    train = {k: v.narrow(axis, 0, cut) for k, v in data.items()}
    test = {k: v.narrow(axis, cut, n - cut) for k, v in data.items()}
    return train, test


def flat_batch(data: dict) -> dict[str, torch.Tensor]:
    """The (T, E, .) data set flattened to a training batch with the keys the models' ``loss`` reads."""
    nz, nu = data["z"].shape[-1], data["u"].shape[-1]
    return {
        "z": data["z"].reshape(-1, nz),
        "torques": data["u"].reshape(-1, nu),
        "z_next": data["z_next"].reshape(-1, nz),
        "dones": data["done"].reshape(-1),
    }


def adam_fit(
    model: nn.Module,
    steps: int,
    loss_at: Callable[[int], torch.Tensor],
    lr: float = 1e-3,
    max_grad_norm: float | None = 10.0,
    log_every: int = 0,
) -> list[float]:
    """``steps`` Adam steps on ``loss_at(i)`` (the loss of step ``i``), the learning rate annealed by a
    cosine to 5% of ``lr``, gradients clipped to ``max_grad_norm``; the model trains in train mode and
    ends in eval mode. Returns the losses."""
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(steps, 1), eta_min=lr * 0.05)
    losses = []
    model.train()
    for i in range(steps):
        loss = loss_at(i)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if max_grad_norm is not None:
            nn.utils.clip_grad_norm_(model.parameters(), max_grad_norm)
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if log_every and (i + 1) % log_every == 0:
            print(f"  step {i + 1}/{steps} loss {losses[-1]:.4g}", flush=True)
    model.eval()
    return losses


def train_dynamics(
    model: nn.Module,
    data: dict,
    steps: int,
    batch_size: int | None = 1024,
    lr: float = 1e-3,
    seed: int = 0,
    max_grad_norm: float | None = 10.0,
    log_every: int = 0,
) -> list[float]:
    """Fit the model's normalisation on ``data`` and train it with Adam for ``steps`` minibatch steps.

    Returns the training losses. ``batch_size=None`` trains full-batch.
    """
    batch = flat_batch(data)
    model.fit_normalization(batch["z"], batch["torques"], batch["z_next"])
    gen = torch.Generator(device="cpu").manual_seed(seed)
    n = batch["z"].shape[0]

    def loss_at(_: int) -> torch.Tensor:
        if batch_size is None or batch_size >= n:
            return model.loss(batch)
        idx = torch.randint(0, n, (batch_size,), generator=gen).to(batch["z"].device)
        return model.loss({k: v[idx] for k, v in batch.items()})

    return adam_fit(model, steps, loss_at, lr, max_grad_norm, log_every)


def scored_state(model: nn.Module, z: torch.Tensor) -> torch.Tensor:
    """The part of the state a model is scored on (the base state for ``com_lnn``, else all of z)."""
    return model.reduce(z) if hasattr(model, "reduce") else z


@torch.no_grad()
def rollout_errors(
    model: nn.Module,
    data: dict,
    horizon: int,
    normalize: torch.Tensor | None = None,
    angle_dims: tuple[int, ...] = (),
) -> torch.Tensor:
    """MSE of open-loop rollouts under the recorded torques, per horizon 1..H, shape (H,).

    Windows start at every step whose next ``horizon`` transitions contain no ``done``. The error is
    averaged over windows and scored coordinates; ``normalize`` (per scored coordinate) divides the
    squared error (e.g. by the variance of the state). Errors on the q coordinates ``angle_dims`` are
    wrapped to [-pi, pi).
    """
    z, u, z_next, done = data["z"], data["u"], data["z_next"], data["done"]
    t = z.shape[0]
    if t < horizon:
        raise ValueError(f"episodes of {t} steps are shorter than the horizon {horizon}")
    starts = [s for s in range(t - horizon + 1)]
    ok = torch.stack([done[s : s + horizon].sum(0) == 0 for s in starts])  # (S, E)
    if not bool(ok.any()):
        raise ValueError(f"no {horizon}-step window without a done flag in the data")
    zs = torch.stack([z[s] for s in starts])[ok]  # (W, nz)
    us = torch.stack([u[s : s + horizon] for s in starts], 0).permute(0, 2, 1, 3)[ok]  # (W, H, nu)
    truth = torch.stack([z_next[s : s + horizon] for s in starts], 0).permute(0, 2, 1, 3)[ok]  # (W, H, nz)
    errs = []
    pred = zs
    for k in range(horizon):
        pred = model.step(pred, us[:, k])
        if not bool(torch.isfinite(pred).all()):
            errs.extend([math.inf] * (horizon - k))
            break
        diff = pred - truth[:, k]
        if angle_dims:
            diff[:, list(angle_dims)] = wrap_angle(diff[:, list(angle_dims)])
        se = scored_state(model, diff).pow(2)
        if normalize is not None:
            se = se / normalize
        errs.append(float(se.mean()))
    return torch.tensor(errs)


@torch.no_grad()
def torque_error(model: nn.Module, data: dict) -> tuple[float, float]:
    """Inverse-dynamics errors on the data: (joint-torque MSE, mean squared root force)."""
    batch = flat_batch(data)
    keep = batch["dones"] == 0
    z, z_next, u = batch["z"][keep], batch["z_next"][keep], batch["torques"][keep]
    nq = z.shape[-1] // 2
    qddot = model.accelerations_from_transition(z, z_next)
    sees_torques = getattr(getattr(model, "cfg", None), "force_sees_torques", False)
    tau = model.inverse(z[:, :nq], z[:, nq:], qddot, u) if sees_torques else model.inverse(z[:, :nq], z[:, nq:], qddot)
    root = model.root_force(tau)
    root_ms = float(root.pow(2).mean()) if root.shape[-1] else 0.0
    return float((model.joint_torques(tau) - u).pow(2).mean()), root_ms
