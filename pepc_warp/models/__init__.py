"""Learned models of pepc-warp: Lagrangian dynamics variants, encoder and Dreamer (paper III-A/B, IV)."""

from pepc_warp.models._checks import set_finite_checks
from pepc_warp.models.com import ComConfig, ComLagrangianDynamics
from pepc_warp.models.derivatives import coriolis_matrix, lagrangian_terms_autograd, mlp_jvp, mlp_vjp
from pepc_warp.models.dreamer import Dreamer, DreamRollout, Encoder, PDTorqueModel, dream
from pepc_warp.models.dreamer_training import BATCH_KEYS, DreamerTrainConfig, DreamerTrainer, optimizer_step
from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics, positions_to_rates
from pepc_warp.models.mlp import MLP
from pepc_warp.models.onn import OnnConfig, OpaqueDynamics, OpaqueInverseDynamics
from pepc_warp.models.variants import VARIANT_NAMES, VARIANTS, make_dynamics

__all__ = [
    "BATCH_KEYS",
    "MLP",
    "VARIANTS",
    "VARIANT_NAMES",
    "ComConfig",
    "ComLagrangianDynamics",
    "DreamRollout",
    "Dreamer",
    "DreamerTrainConfig",
    "DreamerTrainer",
    "Encoder",
    "LagrangianConfig",
    "LagrangianDynamics",
    "OnnConfig",
    "OpaqueDynamics",
    "OpaqueInverseDynamics",
    "PDTorqueModel",
    "coriolis_matrix",
    "dream",
    "positions_to_rates",
    "lagrangian_terms_autograd",
    "make_dynamics",
    "mlp_jvp",
    "mlp_vjp",
    "optimizer_step",
    "set_finite_checks",
]
