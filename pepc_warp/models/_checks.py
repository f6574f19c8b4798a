"""Input validation shared by the models: shapes, dtypes and finiteness, with clear messages."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import torch

_CHECK_FINITE = True


def set_finite_checks(enabled: bool) -> None:
    """Turn the NaN/inf checks on model inputs on or off (on by default).

    The finiteness check reads a value back from the device, which synchronises CUDA; turn it off
    for timing runs and inside the planner loop once the inputs are trusted.
    """
    global _CHECK_FINITE
    _CHECK_FINITE = bool(enabled)


def finite_checks_enabled() -> bool:
    """Whether :func:`check_input` rejects non-finite values."""
    return _CHECK_FINITE


def check_input(x: torch.Tensor, name: str, width: int) -> None:
    """Raise ``ValueError`` unless ``x`` is a floating tensor of shape (N, width) (any leading dims)."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim < 1 or x.shape[-1] != width:
        raise ValueError(f"{name} must have shape (..., {width}), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
    if _CHECK_FINITE and not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name} contains {bad} non-finite value(s) (NaN or inf)")


def check_same_batch(**tensors: torch.Tensor) -> None:
    """Raise ``ValueError`` unless all tensors share their leading (batch) shape."""
    shapes = {k: tuple(int(d) for d in v.shape[:-1]) for k, v in tensors.items()}  # ints also while tracing
    if len(set(shapes.values())) > 1:
        detail = ", ".join(f"{k}{tuple(tensors[k].shape)}" for k in shapes)
        raise ValueError(f"inputs must share their leading (batch) dimensions, got {detail}")


def require_keys(batch: Mapping[str, torch.Tensor], keys: Iterable[str], who: str) -> None:
    """Raise ``KeyError`` naming every key of ``keys`` missing from ``batch``."""
    missing = [k for k in keys if k not in batch]
    if missing:
        raise KeyError(f"{who} needs batch keys {sorted(keys)}; missing {missing} (got {sorted(batch)})")


def masked_mean(per_sample: torch.Tensor, dones: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``per_sample`` (N,) over the samples whose ``dones`` flag is 0 (all if None)."""
    if dones is None:
        return per_sample.mean()
    keep = 1.0 - dones.reshape(per_sample.shape).to(per_sample.dtype)
    return (per_sample * keep).sum() / keep.sum().clamp_min(1.0)
