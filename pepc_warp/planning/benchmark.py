"""What the planner benchmarks share: device-event timing, benchmark sizes and start states, and the
peak rates behind their FLOP and byte floors."""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
import warp as wp

from ..robots import go1
from .config import PlannerConfig

FP32_PEAK = {"H100": 67e12, "H200": 67e12, "A100": 19.5e12, "L40": 90e12, "4090": 82e12}
"""Dense FP32 peaks (SXM parts) [FLOP/s], by a substring of the device name."""
TF32_PEAK = {"H100": 495e12, "H200": 495e12, "A100": 156e12, "L40": 181e12, "4090": 82e12}
"""Dense TF32 tensor-core peaks [FLOP/s]."""
FP16_PEAK = {"H100": 989e12, "H200": 989e12, "A100": 312e12, "L40": 362e12, "4090": 165e12}
"""Dense FP16 tensor-core peaks [FLOP/s]."""
HBM = {"H100": 3.35e12, "H200": 4.8e12, "A100": 2.0e12}
"""Memory bandwidths [B/s]."""

TIMER_KINDS = ("warp_cuda", "torch_cuda", "warp_cpu", "cpu")


def peak_for(device_name: str, table: dict[str, float]) -> float | None:
    """The entry of ``table`` whose key is part of ``device_name`` (None for an unknown device)."""
    for key, val in table.items():
        if key in device_name:
            return val
    return None


class DeviceTimer:
    """Milliseconds of one call: CUDA events on Warp's (``warp_cuda``) or PyTorch's (``torch_cuda``)
    current stream, else the wall clock, after Warp's queue drains (``warp_cpu``) or not (``cpu``)."""

    def __init__(self, kind: str, device=None):
        if kind not in TIMER_KINDS:
            raise ValueError(f"timer kind must be one of {TIMER_KINDS}, got {kind!r}")
        self.kind, self.device = kind, device

    def __call__(self, fn: Callable[[], object]) -> float:
        if self.kind == "warp_cuda":
            e0, e1 = wp.Event(self.device, enable_timing=True), wp.Event(self.device, enable_timing=True)
            wp.record_event(e0)
            fn()
            wp.record_event(e1)
            wp.synchronize_event(e1)
            return wp.get_event_elapsed_time(e0, e1)
        if self.kind == "torch_cuda":
            e0, e1 = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            e0.record()
            fn()
            e1.record()
            e1.synchronize()
            return e0.elapsed_time(e1)
        t0 = time.perf_counter()
        fn()
        if self.kind == "warp_cpu":
            wp.synchronize()
        return 1e3 * (time.perf_counter() - t0)


def median_time(fn, timer: DeviceTimer, warmup: int, repeats: int, budget_s: float) -> tuple[float, int]:
    """(median ms, calls timed) of ``fn`` after ``warmup`` calls: ``repeats`` calls, fewer (at least
    5) where the first one says that ``repeats`` would take longer than ``budget_s``."""
    for _ in range(warmup):
        timer(fn)
    times = [timer(fn)]
    n = max(5, min(repeats, int(budget_s * 1e3 / max(times[0], 1e-3))))
    while len(times) < n:
        times.append(timer(fn))
    return statistics.median(times), len(times)


def capped_config(base: PlannerConfig, horizon: int, robots: int, max_points: int) -> PlannerConfig:
    """``base`` at horizon H, its samples, policy samples and elites shrunk in proportion so that
    H * B * S <= ``max_points`` trajectory points per iteration (at least 4 samples, 1 policy
    sample where ``base`` has any, and 2 elites)."""
    cfg = dataclasses.replace(base, horizon=horizon)
    s = cfg.total_samples
    if horizon * robots * s <= max_points:
        return cfg
    f = max_points / (horizon * robots * s)
    m = max(4, int(cfg.samples * f))
    m_pi = max(1, int(cfg.policy_samples * f)) if cfg.policy_samples else 0
    e = max(2, min(m + m_pi, int(round(cfg.elites * f))))
    return dataclasses.replace(cfg, samples=m, policy_samples=m_pi, elites=e)


FORWARD_SAMPLING = {"sigma_rl": 0.3, "sigma_min": 0.01}
"""The forward baseline's sampling widths in the benchmarks. It samples actions (joint-target
offsets of ``ACTION_SCALE`` rad per unit) around the policy's, which need a wider spread in action
units than the inverse planner's joint angles in rad."""


def forward_sampling(cfg: PlannerConfig) -> PlannerConfig:
    """``cfg`` with :data:`FORWARD_SAMPLING`, for a :class:`~pepc_warp.planning.ForwardDynamicsPlanner`."""
    return dataclasses.replace(cfg, **FORWARD_SAMPLING)


def standing_states(robots: int, seed: int = 0, joint_noise: float = 0.05, velocity_noise: float = 0.1) -> np.ndarray:
    """(B, 36) float32 states z = [q, qdot] of standing Go1s: the base at its nominal height, the
    joints at the default pose plus Gaussian noise of ``joint_noise`` rad, and every velocity
    Gaussian with ``velocity_noise``."""
    rng = np.random.default_rng(seed)
    z = np.zeros((robots, 36), dtype=np.float32)
    z[:, 2] = go1.NOMINAL_BASE_HEIGHT
    z[:, 6:18] = go1.DEFAULT_JOINT_POS + joint_noise * rng.standard_normal((robots, 12))
    z[:, 18:] = velocity_noise * rng.standard_normal((robots, 18))
    return z
