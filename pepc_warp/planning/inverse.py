"""The inverse-dynamics planner (paper Algorithm 2), all in Warp kernels."""

from __future__ import annotations

import warp as wp

from pepc_warp.kernels import trajectory
from pepc_warp.kernels.lagrangian import NQ, NU, LagrangianWorkspace, inverse_dynamics
from pepc_warp.kernels.mlp import Scratch, mlp_forward, standardize

from ._base import PlannerBase, network_inputs
from .config import PlannerConfig
from .networks import NZ, PlannerNetworks, WarpNetworks


class InverseDynamicsPlanner(PlannerBase):
    """Samples joint-space trajectories ``q_{1:H}``, gets ``qdot``/``qddot`` by finite differences
    and the torques by the learned inverse dynamics, scores them with the learned reward and value
    (minus the root-force penalty) and refits a Gaussian to the elites.

    Every control step (:meth:`plan`) is one CUDA graph on CUDA devices after the first call.
    """

    dim = NQ

    def __init__(
        self,
        networks: PlannerNetworks | WarpNetworks,
        config: PlannerConfig | None = None,
        num_robots: int = 1,
        device=None,
    ):
        super().__init__(networks, config, num_robots, device)
        b, s, h, _ = self.shape
        rows = h * b * s
        dev = self.device
        nets = self.nets
        depth = max(len(n.layers) for n in (nets.reward, nets.value)) - 1
        self._ws = LagrangianWorkspace(nets.dynamics, rows, dev, hidden=nets.max_hidden, depth=depth,
                                      concurrent=self.config.concurrent)  # fmt: skip

        def zeros(*shape):
            return wp.zeros(shape, dtype=float, device=dev)

        self._q, self._qd, self._qdd = zeros(rows, NQ), zeros(rows, NQ), zeros(rows, NQ)
        self._z_last, self._value = zeros(b * s, NZ), zeros(b * s, 1)
        self._reward, self._root = zeros(rows, 1), zeros(rows)
        # reward and value inputs: as their first GEMMs read them (see network_inputs)
        self._x_reward = network_inputs(rows, NZ + NU, self.config, dev)
        self._x_value = network_inputs(b * s, NZ, self.config, dev)
        self._cq, self._cqd, self._cqdd = zeros(b, NQ), zeros(b, NQ), zeros(b, NQ)
        self.root_cmd = zeros(b, NQ - NU)
        """Root force of the first planned step [N], (B, 6)."""
        # the value network needs only z_H: on CUDA it runs beside the dynamics, in its own scratch
        self._value_stream, self._value_scratch = None, self._ws.scratch
        if dev.is_cuda and self.config.concurrent:
            self._value_stream = wp.Stream(dev)
            self._value_scratch = Scratch(2, b * s * max(nets.value.max_hidden, 1), dev)

    @property
    def points(self) -> int:
        """Trajectory points evaluated per iteration, H * B * S."""
        b, s, h, _ = self.shape
        return h * b * s

    def _evaluate(self) -> None:
        cfg, nets = self.config, self.nets
        h = cfg.horizon
        trajectory.finite_differences(self.samples, self.q0, self.qdot0, self.dt, self._q, self._qd, self._qdd,
                                      self._z_last)  # fmt: skip
        if self._value_stream is not None:
            with wp.ScopedStream(self._value_stream, sync_enter=True):
                self._value_of_last_state()
        tau = inverse_dynamics(self._ws, self._q, self._qd, self._qdd, cfg.precision, cfg.gemm)
        trajectory.reward_inputs(self._q, self._qd, tau, NQ - NU, 0, nets.reward.in_mean, nets.reward.in_std,
                                 self._x_reward, self._root)  # fmt: skip
        mlp_forward(
            nets.reward, self._x_reward, self._reward, self._ws.scratch, precision=cfg.precision, backend=cfg.gemm
        )
        if self._value_stream is None:
            self._value_of_last_state()
        else:
            wp.get_stream(self.device).wait_stream(self._value_stream)
        trajectory.discounted_returns(self._reward, self._root, self._value, h, cfg.gamma, cfg.root_force_weight,
                                      cfg.root_force_penalty == "squared", self.root_limit, self.returns)  # fmt: skip

    def _value_of_last_state(self) -> None:
        nets = self.nets
        standardize(nets.value, self._z_last, self._x_value)
        mlp_forward(nets.value, self._x_value, self._value, self._value_scratch, precision=self.config.precision,
                    backend=self.config.gemm)  # fmt: skip

    def _command(self) -> None:
        cfg = self.config
        trajectory.first_point(self.mu, self.q0, self.qdot0, self.dt, self._cq, self._cqd, self._cqdd)
        tau = inverse_dynamics(self._small, self._cq, self._cqd, self._cqdd, cfg.precision, cfg.gemm)
        trajectory.inverse_command(self.mu, self.q0, self.qdot0, tau, cfg.kp, cfg.kd, cfg.command == "pd_inversion",
                                   self.target, self.u_cmd, self.root_cmd)  # fmt: skip
