"""Planner configuration (defaults: the paper's Table III)."""

from __future__ import annotations

import dataclasses
import math

from pepc_warp.kernels.cem import INTEGRATIONS
from pepc_warp.kernels.fused_mlp import FusedShape
from pepc_warp.kernels.mlp import PRECISIONS
from pepc_warp.kernels.returns import PENALTIES, TrackingWeights
from pepc_warp.robots import go1

WEIGHTINGS = ("elite", "mppi")
DREAMER_STEPS = ("auto", "grid", "layers")
FIRST_ACTIONS = ("dreamer", "given")
COMMANDS = ("pd_inversion", "joint_position")


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Sampling-based MPC over learned dynamics (Algorithm 2 of the paper; forward baseline eq. 4)."""

    horizon: int = 8
    """H, planned steps of ``dt`` each."""
    iterations: int = 6
    """N, refinement iterations per control step."""
    samples: int = 500
    """M, trajectories sampled around the current mean each iteration."""
    policy_samples: int = 30
    """M_pi, trajectories sampled around the Dreamer (RL) rollout each iteration."""
    elites: int = 60
    """M_elite, top trajectories the Gaussian is refitted to."""
    gamma: float = 0.99
    """Discount of the rewards; the terminal value is weighted by gamma^H."""
    momentum: float = 0.95
    """beta: ``mu_i = beta mu_elite + (1 - beta) mu_{i-1}`` (same for sigma)."""
    warm_start_alpha: float = 0.5
    """alpha: ``mu_0 = alpha mu_prev + (1 - alpha) mu_RL`` (same for sigma)."""
    root_force_weight: float = 1.0
    """lambda, weight of the root-force penalty (inverse planner) [return per N]."""
    root_force_penalty: str = "norm"
    """Per-step penalty of the root force f = tau[:6]: ``"norm"`` (||f||) or ``"squared"`` (||f||^2)."""
    root_force_limit: float | None = None
    """Discard trajectories whose root force exceeds this at any step [N]; None keeps all."""
    torque_limit_weight: float = 0.0
    """Inverse planner: weight of the planned joint torques' excess over the motors' limits,
    ``sum_k sum_j max(|u_kj| - u_max_j, 0)`` subtracted from the return [return per N m]. 0 (the
    paper) leaves it out. A learned inverse model can plan torques the PD cannot apply; this steers
    the plan back into range (measured: docs/planner_results.md). The forward planner's torques
    come from the clipped PD and never exceed the limits."""
    tracking_lin_weight: float = 0.0
    """w_lin, weight of the analytic linear-velocity tracking reward added to each planned step k,
    ``gamma^k w_lin exp(-|cmd_xy - v_xy(z_{k+1})|^2 / tracking_sigma)`` [return per step], with
    ``v_xy`` the base's world xy velocity rotated by minus its yaw (the heading frame) of the state
    the step ends in (whose velocities the env's reward of that step reads, as the learned reward
    ``r(z_k, u_k)`` predicts it). The learned reward never sees the velocity command; this term
    does (``plan(z, command=...)``). 0 (the paper) leaves it out. The env's own term is
    ``RewardScales.tracking_lin_vel`` times the control step ``dt`` per step
    (:class:`~pepc_warp.kernels.returns.TrackingWeights`)."""
    tracking_ang_weight: float = 0.0
    """w_ang, weight of the yaw-rate tracking reward ``w_ang exp(-(cmd_yaw - yawdot(z_{k+1}))^2 /
    tracking_sigma)`` per planned step (discounted as :attr:`tracking_lin_weight`) [return per
    step], with the yaw Euler rate ``qdot[5]`` for the yaw rate (the heading-frame approximation of
    the body's, exact at zero roll and pitch). 0 leaves it out. The env's own term is
    ``RewardScales.tracking_ang_vel`` times ``dt``."""
    tracking_sigma: float = go1.TRACKING_SIGMA
    """Width of both tracking exponentials [(m/s)^2 and (rad/s)^2]; default the env's
    (:attr:`~pepc_warp.envs.RewardScales.tracking_sigma`)."""
    weighting: str = "elite"
    """``"elite"``: uniform refit over the top M_elite; ``"mppi"``: weights ``exp((R - R_best) / T)``
    over them."""
    temperature: float = 0.1
    """T of the MPPI weights, in units of the return."""
    sigma_rl: float = 0.05
    """Std of the samples around the RL rollout and of the RL part of the warm start (rad or m for the
    inverse planner; action units for the forward planner)."""
    noise_integrations: int = 0
    """How often the samples' white noise is summed along the horizon before sigma scales it
    (:data:`~pepc_warp.kernels.cem.INTEGRATIONS`): 0 (the paper) draws each step independently;
    1 a random walk; 2 noise white in the second difference, which for the inverse planner's
    joint-space samples is the acceleration that its finite differences and inverse model read
    (white noise of std sigma moves those by about sqrt(6) sigma / dt^2). Each step keeps unit
    variance, so sigma is the per-step std either way."""
    sigma_min: float = 0.005
    """Lower clip of the refitted std."""
    sigma_max: float = 2.0
    """Upper clip of the refitted std."""
    include_means: bool = True
    """Make the first sample of each group its mean itself (no noise)."""
    command: str = "pd_inversion"
    """Inverse planner's applied joint target: ``"pd_inversion"`` (q + (u + Kd qdot)/Kp of the planned
    torque) or ``"joint_position"`` (the planned angles q_1). The PD inversion tracks the plan better
    where the inverse model's torques are right, the planned angles once the planned torques leave
    the motors' range (measured: docs/planner_results.md)."""
    kp: float = go1.DEFAULT_KP
    """Joint PD stiffness [N m/rad] of the actuator model and the PD inversion."""
    kd: float = go1.DEFAULT_KD
    """Joint PD damping [N m s/rad]."""
    precision: str = "tf32"
    """Precision of the network layers' cuBLAS products (:data:`~pepc_warp.kernels.mlp.PRECISIONS`):
    ``"float32"``, ``"tf32"`` (tensor cores on CUDA, float32 on the CPU) or ``"float16"`` (half
    operands, products and hidden activations, float32 sums). TF32 is the default: float16 is
    faster but overflows half's range on states far outside the data, where those trajectories are
    discarded (measured: docs/planner_results.md). Small batches run float32 whatever this says."""
    fused: str = ""
    """The Lagrangian networks' passes on the fused kernels (:mod:`pepc_warp.kernels.fused_mlp`:
    one launch per network and pass, float16 activations kept in shared memory, float32 sums, for
    networks of two equal tanh hidden layers) with this tile shape ``"RxC/T"`` (rows per block,
    columns per tile product, threads per block; e.g. ``"32x32/128"``, which fits the shared memory of
    sm_90 and of a CPU block at [256, 256]); ``""`` (the default) runs them layer by
    layer in :attr:`precision`, which was faster at every measured size (measured:
    docs/planner_results.md)."""
    dreamer_step: str = "auto"
    """How the Dreamer rollout advances: ``"grid"`` (the whole rollout of up to
    :data:`~pepc_warp.kernels.dreamer_grid.MAX_ROBOTS` robots in one launch, float32;
    :mod:`pepc_warp.kernels.dreamer_grid`), ``"layers"`` (a launch per layer, in the GEMM precision)
    or ``"auto"``: the grid rollout on CUDA where it takes the robots and networks, else the layers
    (measured: docs/planner_results.md)."""
    first_action: str = "dreamer"
    """The first action of the RL rollout that seeds the plan: ``"dreamer"`` (``pi(z_0)``, Algorithm
    1) or ``"given"`` (the caller's, ``plan(z, first_action=a)``, e.g. the expert actor's action of
    this tick, which the Dreamer's policy head only imitates); the later steps are ``pi``'s either
    way. ``"given"`` rolls the Dreamer layer by layer (not ``dreamer_step="grid"``)."""
    concurrent: bool = True
    """CUDA: evaluate the mass, potential and force networks on three streams (concurrent branches
    of the graph); False runs them in turn on one stream."""
    use_graph: bool = True
    """Capture a whole control step in a CUDA graph (CUDA devices; ignored on the CPU)."""
    seed: int = 0
    """Seed of Warp's RNG (on the device, iteration k of a control step draws from seed + k; the
    seed advances by the iteration count every step)."""

    def __post_init__(self) -> None:
        if min(self.horizon, self.iterations, self.samples, self.elites) < 1 or self.policy_samples < 0:
            raise ValueError("horizon, iterations, samples, elites must be >= 1 and policy_samples >= 0")
        if self.elites > self.samples + self.policy_samples:
            raise ValueError(f"elites ({self.elites}) exceed the samples ({self.samples + self.policy_samples})")
        if self.root_force_penalty not in PENALTIES:
            raise ValueError(f"root_force_penalty must be one of {PENALTIES}")
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}")
        if self.noise_integrations not in INTEGRATIONS:
            raise ValueError(f"noise_integrations must be one of {INTEGRATIONS}, got {self.noise_integrations!r}")
        if self.command not in COMMANDS:
            raise ValueError(f"command must be one of {COMMANDS}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}")
        if self.fused:
            FusedShape.parse(self.fused)
        if self.dreamer_step not in DREAMER_STEPS:
            raise ValueError(f"dreamer_step must be one of {DREAMER_STEPS}")
        if self.first_action not in FIRST_ACTIONS:
            raise ValueError(f"first_action must be one of {FIRST_ACTIONS}")
        if self.first_action == "given" and self.dreamer_step == "grid":
            raise ValueError('first_action="given" rolls the Dreamer layer by layer: dreamer_step "auto" or "layers"')
        if not 0.0 <= self.momentum <= 1.0 or not 0.0 <= self.warm_start_alpha <= 1.0:
            raise ValueError("momentum and warm_start_alpha must lie in [0, 1]")
        if not self.torque_limit_weight >= 0.0 or self.torque_limit_weight == float("inf"):
            raise ValueError(f"torque_limit_weight must be finite and >= 0, got {self.torque_limit_weight}")
        for name in ("tracking_lin_weight", "tracking_ang_weight"):
            if not 0.0 <= getattr(self, name) < math.inf:
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)}")
        if not 0.0 < self.tracking_sigma < math.inf:
            raise ValueError(f"tracking_sigma must be finite and > 0, got {self.tracking_sigma}")
        if self.temperature <= 0 or self.sigma_min <= 0 or self.sigma_max < self.sigma_min:
            raise ValueError("need temperature > 0 and 0 < sigma_min <= sigma_max")

    def check_first_action(self, first_action) -> None:
        """Raise unless a planner's ``first_action`` argument is given exactly when
        :attr:`first_action` is ``"given"``."""
        if (self.first_action == "given") != (first_action is not None):
            raise ValueError(
                f"first_action must be passed exactly when config.first_action is 'given' (it is {self.first_action!r})"
            )

    @property
    def tracks(self) -> bool:
        """Whether the returns have the command-tracking term (a tracking weight > 0), for which
        a planner's ``plan`` needs the robots' commands."""
        return self.tracking_lin_weight > 0.0 or self.tracking_ang_weight > 0.0

    def tracking(self) -> TrackingWeights | None:
        """The tracking term's weights for the return kernels, or None without one."""
        if not self.tracks:
            return None
        return TrackingWeights(self.tracking_lin_weight, self.tracking_ang_weight, self.tracking_sigma)

    def fused_shape(self) -> FusedShape | None:
        """:attr:`fused` as a :class:`~pepc_warp.kernels.fused_mlp.FusedShape`, or None."""
        return FusedShape.parse(self.fused) if self.fused else None

    @property
    def total_samples(self) -> int:
        """S = M + M_pi."""
        return self.samples + self.policy_samples
