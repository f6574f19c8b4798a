"""Warp kernels of pepc-warp (installed as ``pepc_warp.kernels``).

Flat modules by pipeline stage, each kernel beside its typed launcher:

- :mod:`.mlp`: dense layers (forward, tangent, adjoint), weight import, and the dispatch to
  - :mod:`.dense_simt` (small batches: a warp per output), or
  - :mod:`.dense_cublas` (cuBLAS products on Warp's stream) with the epilogues of :mod:`.dense_epilogue`;
- :mod:`.activations`: the activations and their derivatives as Warp functions;
- :mod:`.lagrangian`: Lagrangian dynamics terms and inverse dynamics, and
  :mod:`.forward_dynamics`: the forward step from the same terms (Cholesky solve);
- :mod:`.block_mlp`: packed MLP weights and the block primitives (barrier, warp sums, shared rows)
  of the grid rollout;
- :mod:`.dreamer_grid`: the whole Dreamer rollout of a few robots in one launch, each layer spread
  over the grid, grid-wide barriers between the phases (:mod:`.dreamer_grid_phases`: the phases;
  :mod:`.grid_sync`: the barriers, flags and L2 loads);
- :mod:`.cem`: sampling, top-k elites, MPPI weights, refit with momentum, warm start, shift;
- :mod:`.trajectory`: finite differences (with the networks' inputs), actuator, reward/value
  inputs, the Dreamer rollout's records, commands;
- :mod:`.torque_layer`: the reward's first layer split into its state and torque parts, the
  torque part fused with the inverse dynamics' last launch;
- :mod:`.returns`: discounted returns with the root-force penalty (with the reward and value heads)
  and the optional command-tracking reward.
"""

from .cem import rank_elites, refit, refit_elites, sample, shift, warm_start
from .dreamer_grid import GridDreamerRollout, grid_rollout
from .forward_dynamics import forward_solve, forward_step
from .lagrangian import (
    MASS_KINDS,
    NQ,
    NU,
    LagrangianWeights,
    LagrangianWorkspace,
    inverse_dynamics,
    lagrangian_terms,
    lagrangian_weights_from_torch,
)
from .mlp import (
    ACTIVATIONS,
    PRECISIONS,
    DenseLayer,
    MLPWeights,
    Scratch,
    dense_dual,
    dense_forward,
    dense_reverse,
    hidden_dtype,
    mlp_features,
    mlp_forward,
    mlp_pending_features,
    mlp_weights_from_torch,
    standardize,
)
from .returns import (
    ReturnTerms,
    SampledTrajectories,
    TrackingWeights,
    discounted_returns,
    feature_returns,
    tracking_rewards,
)
from .torque_layer import SplitInputLayer, head_torque_layer, split_input_layer
from .trajectory import (
    actuator_torques,
    broadcast_state,
    finite_differences,
    first_point,
    forward_command,
    inverse_command,
    record_rollout,
    reward_inputs,
    sampled_actuator_torques,
    split_state,
    state_inputs,
)

__all__ = [
    "ACTIVATIONS",
    "MASS_KINDS",
    "NQ",
    "NU",
    "PRECISIONS",
    "DenseLayer",
    "GridDreamerRollout",
    "LagrangianWeights",
    "LagrangianWorkspace",
    "MLPWeights",
    "ReturnTerms",
    "SampledTrajectories",
    "Scratch",
    "SplitInputLayer",
    "TrackingWeights",
    "actuator_torques",
    "broadcast_state",
    "dense_dual",
    "dense_forward",
    "dense_reverse",
    "discounted_returns",
    "feature_returns",
    "finite_differences",
    "first_point",
    "forward_command",
    "forward_solve",
    "grid_rollout",
    "head_torque_layer",
    "forward_step",
    "hidden_dtype",
    "inverse_command",
    "inverse_dynamics",
    "lagrangian_terms",
    "lagrangian_weights_from_torch",
    "mlp_features",
    "mlp_forward",
    "mlp_pending_features",
    "mlp_weights_from_torch",
    "record_rollout",
    "rank_elites",
    "refit",
    "refit_elites",
    "reward_inputs",
    "sample",
    "sampled_actuator_torques",
    "shift",
    "split_input_layer",
    "split_state",
    "standardize",
    "state_inputs",
    "tracking_rewards",
    "warm_start",
]
