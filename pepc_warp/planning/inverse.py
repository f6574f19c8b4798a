"""The inverse-dynamics planner (paper Algorithm 2), all in Warp kernels."""

from __future__ import annotations

import warp as wp

from pepc_warp.kernels import trajectory
from pepc_warp.kernels.lagrangian import NQ, NU, LagrangianWorkspace, TorqueInputs, inverse_dynamics
from pepc_warp.kernels.mlp import Scratch, mlp_features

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
        cfg, nets = self.config, self.nets
        for name, net in (("reward", nets.reward), ("value", nets.value)):
            if net.out_dim != 1 or len(net.layers) < 2:
                raise ValueError(f"the {name} network must have a hidden layer and one output, got dims {net.dims}")
        depth = max(len(n.layers) for n in (nets.reward, nets.value)) - 1
        self._ws = LagrangianWorkspace(nets.dynamics, rows, dev, hidden=nets.max_hidden, depth=depth,
                                      concurrent=cfg.concurrent)  # fmt: skip

        def zeros(*shape):
            return wp.zeros(shape, dtype=float, device=dev)

        self._q, self._qd, self._qdd = zeros(rows, NQ), zeros(rows, NQ), zeros(rows, NQ)
        # reward and value inputs: as their first GEMMs read them (see network_inputs); the finite
        # differences write the state columns, the inverse-dynamics head the torques
        self._x_reward = network_inputs(rows, NZ + NU, cfg, dev)
        self._x_value = network_inputs(b * s, NZ, cfg, dev)
        self._inputs = trajectory.PointInputs(self._ws.stats, self._ws.point_inputs(rows, cfg.precision, cfg.gemm),
                                              nets.reward, self._x_reward, nets.value, self._x_value)  # fmt: skip
        self._torque_inputs = TorqueInputs(self._x_reward, NZ, nets.reward.in_mean, nets.reward.in_std)
        self._cq, self._cqd, self._cqdd = zeros(b, NQ), zeros(b, NQ), zeros(b, NQ)
        self.root_cmd = zeros(b, NQ - NU)
        """Root force of the first planned step [N], (B, 6)."""
        # the value network needs only z_H: on CUDA it runs beside the dynamics; its own scratch
        # either way, since the reward's hidden activations wait in the workspace's for the returns
        self._value_stream = wp.Stream(dev) if dev.is_cuda and cfg.concurrent else None
        self._value_scratch = Scratch(2, b * s * max(nets.value.max_hidden, 1), dev)
        self._value_h = None

    @property
    def points(self) -> int:
        """Trajectory points evaluated per iteration, H * B * S."""
        b, s, h, _ = self.shape
        return h * b * s

    def _evaluate(self) -> None:
        """Returns of the samples: F, the inverse dynamics, the reward and value networks up to
        their last hidden layers, then one launch for their heads and the discounted returns."""
        cfg, nets = self.config, self.nets
        trajectory.finite_differences(self.samples, self.q0, self.qdot0, self.dt, self._q, self._qd, self._qdd,
                                      self._inputs)  # fmt: skip
        if self._value_stream is not None:
            with wp.ScopedStream(self._value_stream, sync_enter=True):
                self._value_features()
        tau = inverse_dynamics(self._ws, self._q, self._qd, self._qdd, cfg.precision, cfg.gemm, inputs_ready=True,
                               torque_inputs=self._torque_inputs)  # fmt: skip
        reward_h = mlp_features(nets.reward, self._x_reward, self._ws.scratch, precision=cfg.precision,
                                backend=cfg.gemm)  # fmt: skip
        if self._value_stream is None:
            self._value_features()
        else:
            wp.get_stream(self.device).wait_stream(self._value_stream)
        trajectory.feature_returns(reward_h, nets.reward, self._value_h, nets.value, tau, cfg.horizon, cfg.gamma,
                                   cfg.root_force_weight, cfg.root_force_penalty == "squared", self.root_limit,
                                   self.returns)  # fmt: skip

    def _value_features(self) -> None:
        self._value_h = mlp_features(self.nets.value, self._x_value, self._value_scratch,
                                     precision=self.config.precision, backend=self.config.gemm)  # fmt: skip

    def _command(self) -> None:
        cfg = self.config
        trajectory.first_point(self.mu, self.q0, self.qdot0, self.dt, self._cq, self._cqd, self._cqdd)
        tau = inverse_dynamics(self._small, self._cq, self._cqd, self._cqdd, cfg.precision, cfg.gemm)
        trajectory.inverse_command(self.mu, self.q0, self.qdot0, tau, cfg.kp, cfg.kd, cfg.command == "pd_inversion",
                                   self.target, self.u_cmd, self.root_cmd)  # fmt: skip
