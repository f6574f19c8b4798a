"""The dynamics-model variants of the paper (section IV), selectable by name.

=============  =======================================================  ===============  =========
name           model                                                    trained on       planner
=============  =======================================================  ===============  =========
``onn``        plain MLP ``(z, u) -> z_next``                           next state       forward
``lnn_forward`` Lagrangian, full M                                      next state (f)   forward
``delan``      Lagrangian, diagonal M                                   next state (f)   forward
``lnn_inverse`` Lagrangian, full M                                      torques + root   inverse
                                                                        forces (g)
``com_lnn``    single rigid body (base pose + rates), Lagrangian        next base state  forward
``ours``       Lagrangian, diagonal M (trained as DeLaN)                next state (f)   inverse
=============  =======================================================  ===============  =========

Every variant exposes ``step(z, u)``, ``loss(batch)``, ``fit_normalization(z, u, z_next)``, a
``name`` and a ``planner`` (``"forward"`` / ``"inverse"``); the Lagrangian ones also
``inverse(q, qdot, qddot)``, ``root_force`` and ``joint_torques``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from torch import nn

from pepc_warp.models.com import ComConfig, ComLagrangianDynamics
from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics
from pepc_warp.models.onn import OnnConfig, OpaqueDynamics


@dataclass(frozen=True)
class VariantSpec:
    """How a named variant is built."""

    config_cls: type
    """The config dataclass the keyword arguments of :func:`make_dynamics` go to."""
    model_cls: Callable[[Any], nn.Module]
    planner: str
    """``"forward"`` or ``"inverse"``: the planner the variant is used with."""
    defaults: dict[str, Any]
    """Config fields that define the variant (not overridable)."""
    description: str


VARIANTS: dict[str, VariantSpec] = {
    "onn": VariantSpec(OnnConfig, OpaqueDynamics, "forward", {}, "plain MLP (z, u) -> z_next"),
    "lnn_forward": VariantSpec(
        LagrangianConfig, LagrangianDynamics, "forward", {"mass": "full", "objective": "forward"}, "full M, f"
    ),
    "delan": VariantSpec(
        LagrangianConfig,
        LagrangianDynamics,
        "forward",
        {"mass": "diagonal", "objective": "forward"},
        "diagonal M, f",
    ),
    "lnn_inverse": VariantSpec(
        LagrangianConfig, LagrangianDynamics, "inverse", {"mass": "full", "objective": "inverse"}, "full M, g"
    ),
    "com_lnn": VariantSpec(ComConfig, ComLagrangianDynamics, "forward", {}, "single rigid body (base), Lagrangian"),
    "ours": VariantSpec(
        LagrangianConfig,
        LagrangianDynamics,
        "inverse",
        {"mass": "diagonal", "objective": "forward"},
        "diagonal M, trained through f, planned through g",
    ),
}
"""The registry of variants by name."""

VARIANT_NAMES = tuple(VARIANTS)


def make_dynamics(name: str, **cfg: Any) -> nn.Module:
    """Build the dynamics variant ``name`` with config overrides ``cfg``.

    Args:
        name: One of :data:`VARIANT_NAMES`.
        **cfg: Fields of the variant's config dataclass (e.g. ``hidden``, ``activation``, ``dt``,
            ``nq``, ``nu``, ``eps``); a field that another variant has but this one lacks (e.g.
            ``eps`` for ``onn``) is ignored, an unknown field raises ``TypeError``.

    Raises:
        ValueError: unknown ``name`` (the message lists the valid ones).
    """
    if name not in VARIANTS:
        raise ValueError(f"unknown dynamics variant {name!r}; valid names: {', '.join(VARIANT_NAMES)}")
    spec = VARIANTS[name]
    known = {f.name for cls in (LagrangianConfig, OnnConfig, ComConfig) for f in dataclasses.fields(cls)}
    unknown = sorted(set(cfg) - known)
    if unknown:
        raise TypeError(f"unknown dynamics config field(s) {unknown}; known: {sorted(known)}")
    fixed = sorted(set(cfg) & set(spec.defaults))
    if fixed and any(cfg[k] != spec.defaults[k] for k in fixed):
        raise ValueError(f"variant {name!r} fixes {spec.defaults}; got { ({k: cfg[k] for k in fixed}) }")
    own = {f.name for f in dataclasses.fields(spec.config_cls)}
    kwargs = {k: (tuple(v) if k == "hidden" else v) for k, v in cfg.items() if k in own}
    model = spec.model_cls(spec.config_cls(**{**kwargs, **spec.defaults}))
    model.name = name
    model.planner = spec.planner
    return model
