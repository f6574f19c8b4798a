"""The physics step shared by :class:`~pepc_warp.envs.Go1Env` and the bare-physics benchmark.

:class:`Physics` holds Newton's ``SolverMuJoCo`` with the project's solver settings
(pyramidal cone, ``impratio`` 1, explicit contact and constraint pools per world) and, when
``SimConfig.collision_pipeline == "newton"``, Newton's own :class:`newton.CollisionPipeline`
whose contacts the solver consumes instead of running MuJoCo-Warp's collision detection.
:meth:`Physics.step` is one substep either way and is safe to capture in a CUDA graph.
"""

from __future__ import annotations

import newton

from pepc_warp.envs.config import SimConfig


class Physics:
    """One solver (and optionally one Newton collision pipeline) for a finalized model."""

    def __init__(self, model: newton.Model, sim: SimConfig, num_envs: int):
        self.model = model
        self.sim = sim
        use_mujoco_contacts = sim.collision_pipeline == "mujoco"
        self.pipeline = None
        self.contacts = None
        if not use_mujoco_contacts:
            self.pipeline = newton.CollisionPipeline(
                model,
                broad_phase=sim.newton_broad_phase,
                rigid_contact_max=sim.contacts_per_world * num_envs,
            )
            self.contacts = self.pipeline.contacts()
        self.solver = newton.solvers.SolverMuJoCo(
            model,
            use_mujoco_contacts=use_mujoco_contacts,
            nconmax=sim.contacts_per_world,
            njmax=sim.constraints_per_world,
            cone="pyramidal",
            impratio=1.0,
            iterations=sim.solver_iterations,
            ls_iterations=sim.ls_iterations,
            tolerance=sim.solver_tolerance,
            ls_tolerance=sim.ls_tolerance,
        )

    @property
    def mjw_data(self):
        """MuJoCo-Warp's data (its ``contact`` list holds this substep's contacts either way)."""
        return self.solver.mjw_data

    def step(self, state_in: newton.State, state_out: newton.State, control: newton.Control, dt: float) -> None:
        """One physics substep from ``state_in`` to ``state_out``."""
        if self.pipeline is not None:
            self.pipeline.collide(state_in, self.contacts)
        self.solver.step(state_in, state_out, control, self.contacts, dt)
