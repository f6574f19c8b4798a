"""Per-tick latency of the controller against its budget, and the counts of its fallbacks."""

from __future__ import annotations

import dataclasses
import statistics
import time

import torch


def synchronize(device: torch.device) -> None:
    """Wait for queued GPU work (torch's and Warp's) so that a clock reading is the real latency."""
    if device.type == "cuda":
        import warp as wp

        wp.synchronize_device(f"cuda:{device.index or 0}")
        torch.cuda.synchronize(device)


@dataclasses.dataclass
class LatencyLog:
    """What a controller measured since it was built (or since :meth:`clear`)."""

    budget_s: float
    """The tick budget [s]."""
    tick_s: list[float] = dataclasses.field(default_factory=list)
    """Wall time of every tick: observation in, actions out [s]."""
    planner_s: list[float] = dataclasses.field(default_factory=list)
    """Wall time of the planner alone in every MPC tick [s]."""
    budget_misses: int = 0
    """Ticks over the budget."""
    budget_fallback_robots: int = 0
    """Robot-ticks that got the policy's action because their tick missed the budget."""
    nan_fallback_robots: int = 0
    """Robot-ticks with a non-finite observation (the policy acted on the last finite values)."""
    planner_fallback_robots: int = 0
    """Robot-ticks whose planned action was not finite (the policy acted instead)."""
    root_force_n: list[torch.Tensor] = dataclasses.field(default_factory=list)
    """Inverse planner, every MPC tick: mean over the robots of the first planned step's root-force
    norm [N] (0-d tensors, kept on the device until :meth:`summary`)."""
    discarded_share: list[torch.Tensor] = dataclasses.field(default_factory=list)
    """Every MPC tick: share of the last CEM iteration's samples that were discarded (over the
    root-force limit, or a non-finite return; 0-d tensors)."""

    def clear(self) -> None:
        self.tick_s.clear()
        self.planner_s.clear()
        self.root_force_n.clear()
        self.discarded_share.clear()
        self.budget_misses = self.budget_fallback_robots = 0
        self.nan_fallback_robots = self.planner_fallback_robots = 0

    def summary(self) -> dict[str, float]:
        """Counts and latency statistics [ms] (NaN where nothing was measured)."""

        def ms(values: list[float], q: float | None = None) -> float:
            if not values:
                return float("nan")
            if q is None:
                return 1e3 * statistics.median(values)
            return 1e3 * sorted(values)[min(len(values) - 1, int(q * len(values)))]

        return {
            "ticks": len(self.tick_s),
            "tick_ms_median": ms(self.tick_s),
            "tick_ms_p95": ms(self.tick_s, 0.95),
            "tick_ms_max": 1e3 * max(self.tick_s) if self.tick_s else float("nan"),
            "planner_ms_median": ms(self.planner_s),
            "planner_ms_p95": ms(self.planner_s, 0.95),
            "budget_ms": 1e3 * self.budget_s,
            "budget_misses": self.budget_misses,
            "budget_fallback_robots": self.budget_fallback_robots,
            "nan_fallback_robots": self.nan_fallback_robots,
            "planner_fallback_robots": self.planner_fallback_robots,
            "root_force_mean": _mean(self.root_force_n),
            "discarded_share": _mean(self.discarded_share),
        }


def _mean(values: list[torch.Tensor]) -> float:
    """Mean of per-tick 0-d tensors (NaN for none), read back once."""
    return float(torch.stack(values).double().mean()) if values else float("nan")


class Stopwatch:
    """Wall time since construction, after synchronizing ``device``."""

    def __init__(self, device: torch.device):
        self.device = device
        synchronize(device)
        self.start = time.perf_counter()

    def elapsed(self) -> float:
        synchronize(self.device)
        return time.perf_counter() - self.start
