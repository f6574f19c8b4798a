"""Settings of the deployment controller and the paper's evaluation horizons per dynamics variant."""

from __future__ import annotations

import dataclasses

from pepc_warp.models.variants import VARIANT_NAMES, VARIANTS
from pepc_warp.planning import PlannerConfig
from pepc_warp.robots import go1

MODES = ("policy", "mpc")
"""``policy``: the expert actor alone; ``mpc``: the planner of a dynamics variant."""

EVAL_HORIZONS: dict[str, int] = {
    "ours": 9,
    "delan": 9,
    "onn": 9,
    "lnn_forward": 9,
    "lnn_inverse": 9,
    "com_lnn": 5,
}
"""Planning horizon H of each variant in the paper's terrain evaluation (Table II: H = 9, CoM-LNN
H = 5; the LNN variants, absent from Table II, take H = 9). Table III's deployment default is H = 8
(:class:`~pepc_warp.planning.PlannerConfig`)."""

DEPLOY_PLANNER = PlannerConfig(first_action="given")
"""The controller's planner defaults: Table III, with the RL rollout that seeds each plan starting
from the expert actor's action of the tick instead of the Dreamer policy head's (Algorithm 1's,
``first_action="dreamer"``); seeded so, MPC kept the policy's reward where the head's seed lost
about half of it (measured: docs/results.md)."""

INVERSE_SIGMA_RL = 0.05 * go1.ACTION_SCALE
"""The inverse planner's sample std around the RL rollout [rad, m] in deployment: the forward
planner's spread of joint targets (``sigma_rl`` = 0.05 action units times the action scale) in the
joint angles the inverse planner samples. At 0.05 rad, each sampled angle moves the finite-difference
accelerations, and so the applied torques, far more than the forward planner's samples move its
actions, and MPC with ``ours`` lost a fifth of the policy's reward (measured: docs/results.md)."""

TICK_BUDGET_S = go1.CONTROL_DT
"""The 50 Hz control tick [s]: a control step that takes longer misses its tick."""


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """What a :class:`~pepc_warp.deploy.Controller` runs and how it guards its tick."""

    mode: str = "mpc"
    """``"policy"`` (the expert actor on proprioception, z_hat and the dream, as in training) or
    ``"mpc"`` (the planner of ``variant``, warm-started by the Dreamer)."""
    variant: str = "ours"
    """Dynamics variant the planner uses (:data:`~pepc_warp.models.VARIANT_NAMES`; mpc mode)."""
    planner: PlannerConfig | None = None
    """Planner settings; None: :func:`deploy_planner` (:data:`DEPLOY_PLANNER` with the variant's
    :data:`EVAL_HORIZONS` horizon and, for the inverse planners, :data:`INVERSE_SIGMA_RL`). The PD
    gains are always taken from the Dreamer's actuator model."""
    budget_s: float = TICK_BUDGET_S
    """Latency budget of one tick [s]; a tick over it returns the policy's actions instead."""
    fallback_on_miss: bool = True
    """Return the policy's actions for a tick that missed its budget (False: count it only)."""
    cuda_graph: bool = True
    """On CUDA, run the encoder and the actor's dream from a CUDA graph (PyTorch models only;
    :mod:`pepc_warp.models.graphed`)."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown controller mode {self.mode!r}; expected one of {MODES}")
        if self.variant not in VARIANT_NAMES:
            raise ValueError(f"unknown dynamics variant {self.variant!r}; valid names: {', '.join(VARIANT_NAMES)}")
        if not self.budget_s > 0:
            raise ValueError(f"budget_s must be > 0, got {self.budget_s}")


def deploy_planner(variant: str) -> PlannerConfig:
    """The controller's planner for ``variant``: :data:`DEPLOY_PLANNER` at the variant's evaluation
    horizon, with :data:`INVERSE_SIGMA_RL` for the inverse planners (``ours``, ``lnn_inverse``)."""
    if variant not in EVAL_HORIZONS:
        raise ValueError(f"unknown dynamics variant {variant!r}; valid names: {', '.join(EVAL_HORIZONS)}")
    cfg = dataclasses.replace(DEPLOY_PLANNER, horizon=EVAL_HORIZONS[variant])
    return dataclasses.replace(cfg, sigma_rl=INVERSE_SIGMA_RL) if VARIANTS[variant].planner == "inverse" else cfg


def planner_config(variant: str, base: PlannerConfig | None = None, horizon: int | None = None) -> PlannerConfig:
    """``base`` (default :func:`deploy_planner`) with the variant's evaluation horizon, or ``horizon``
    if given."""
    if variant not in EVAL_HORIZONS:
        raise ValueError(f"unknown dynamics variant {variant!r}; valid names: {', '.join(EVAL_HORIZONS)}")
    base = deploy_planner(variant) if base is None else base
    return dataclasses.replace(base, horizon=EVAL_HORIZONS[variant] if horizon is None else int(horizon))
