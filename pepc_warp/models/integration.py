"""Integration of ``qddot = a(q, qdot)`` over one control step, the torque held (issue 30).

A control step ``dt`` is split into ``substeps`` equal steps ``h = dt / substeps`` of one scheme:

* ``"euler"``: semi-implicit (symplectic) Euler, the paper's eq. 3 per substep::

      qdot' = qdot + a(q, qdot) h,   q' = q + qdot' h

  One substep is exactly the models' historical update, whose inverse the planners' finite
  differences recover in closed form.
* ``"midpoint"``: the explicit midpoint rule (second-order Runge-Kutta)::

      (q_m, qdot_m) = (q + qdot h/2, qdot + a(q, qdot) h/2)
      q' = q + qdot_m h,   qdot' = qdot + a(q_m, qdot_m) h

The functions use only array arithmetic, so they serve torch tensors and NumPy arrays alike (the
learned models and the known systems of :mod:`pepc_warp.models.systems`).
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from typing import Any

INTEGRATORS = ("euler", "midpoint")
"""The schemes of :func:`integrate`."""

Accel = Callable[[Any, Any], Any]
"""``a(q, qdot) -> qddot`` with the torque already bound."""


def check_integration(integrator: str, substeps: int) -> None:
    """Raise ``ValueError`` for an unknown scheme or a substep count that is not an integer >= 1."""
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, numbers.Integral) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")


def is_single_euler_step(integrator: str, substeps: int) -> bool:
    """Whether the update is one semi-implicit Euler step (the default, with a closed-form inverse)."""
    return integrator == "euler" and substeps == 1


def euler_substep(accel: Accel, q, qdot, h: float, qddot=None):
    """One semi-implicit Euler step of ``h``; ``qddot`` is ``a(q, qdot)`` where already known."""
    qddot = accel(q, qdot) if qddot is None else qddot
    qdot_next = qdot + qddot * h
    return q + qdot_next * h, qdot_next


def midpoint_substep(accel: Accel, q, qdot, h: float, qddot=None):
    """One explicit midpoint (RK2) step of ``h``; ``qddot`` is ``a(q, qdot)`` where already known."""
    qddot = accel(q, qdot) if qddot is None else qddot
    half = 0.5 * h
    qdot_mid = qdot + qddot * half
    qddot_mid = accel(q + qdot * half, qdot_mid)
    return q + qdot_mid * h, qdot + qddot_mid * h


_SUBSTEPS = {"euler": euler_substep, "midpoint": midpoint_substep}


def integrate(accel: Accel, q, qdot, dt: float, substeps: int = 1, integrator: str = "euler", qddot0=None):
    """``(q, qdot)`` after ``dt`` in ``substeps`` steps of ``integrator``.

    Args:
        accel: ``a(q, qdot) -> qddot``, the torque held over the whole step.
        q, qdot: The state at the start, arrays of the same shape.
        dt: The control step [s].
        substeps: Equal steps of ``dt / substeps`` each.
        integrator: One of :data:`INTEGRATORS`.
        qddot0: ``a(q, qdot)`` at the start where the caller has it already (saves one evaluation).
    """
    check_integration(integrator, substeps)
    substep = _SUBSTEPS[integrator]
    h = dt / substeps
    q, qdot = substep(accel, q, qdot, h, qddot0)
    for _ in range(substeps - 1):
        q, qdot = substep(accel, q, qdot, h)
    return q, qdot
