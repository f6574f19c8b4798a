"""The inverse-dynamics planner (paper Algorithm 2), all in Warp kernels."""

from __future__ import annotations

import warp as wp

from pepc_warp.kernels import cem, returns, torque_layer, trajectory
from pepc_warp.kernels.lagrangian import NQ, NU, LagrangianWorkspace, StreamBranch, inverse_dynamics, inverse_terms
from pepc_warp.kernels.mlp import Scratch, hidden_dtype, mlp_pending_features, on_cublas

from ._base import PlannerBase, network_inputs
from .config import PlannerConfig
from .networks import NZ, PlannerNetworks, WarpNetworks


def _join(device, stream) -> None:
    """The current stream waits for ``stream``'s work so far (nothing without one)."""
    if stream is not None:
        wp.get_stream(device).wait_stream(stream)


class InverseDynamicsPlanner(PlannerBase):
    """Samples joint-space trajectories ``q_{1:H}``, gets ``qdot``/``qddot`` by finite differences
    and the torques by the learned inverse dynamics, scores them with the learned reward and value
    (minus the root-force penalty, plus the command-tracking reward where ``config.tracks``) and
    refits a Gaussian to the elites.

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
                                      concurrent=cfg.concurrent, fused=cfg.fused_shape())  # fmt: skip
        self.return_terms = returns.ReturnTerms(
            horizon=cfg.horizon,
            gamma=cfg.gamma,
            root_weight=cfg.root_force_weight,
            root_penalty=cfg.root_force_penalty,
            root_limit=cfg.root_force_limit,
            torque_weight=cfg.torque_limit_weight,
            torque_limit=self.torque_limit,
            tracking=cfg.tracking(),
        )
        """The return's root-force, torque-limit and tracking terms
        (:class:`~pepc_warp.kernels.returns.ReturnTerms`)."""
        self._sampled = returns.SampledTrajectories(self.samples, self.q0, self.command, self.dt)
        """What the returns kernel reads the tracking rewards off (where ``config.tracks``)."""

        def zeros(*shape):
            return wp.zeros(shape, dtype=float, device=dev)

        self._q, self._qd, self._qdd = zeros(rows, NQ), zeros(rows, NQ), zeros(rows, NQ)
        # network inputs, as their first GEMMs read them (see network_inputs): the finite
        # differences write the reward's state columns and the value's terminal states
        self._x_reward_z = network_inputs(rows, NZ, cfg, dev)
        self._x_value = network_inputs(b * s, NZ, cfg, dev)
        self._inputs = trajectory.PointInputs(
            stats=self._ws.stats,
            lagrangian=self._ws.point_inputs(rows, cfg.precision),
            reward=nets.reward,
            reward_z=self._x_reward_z,
            value=nets.value,
            value_x=self._x_value,
        )
        # the reward's first layer, split: its state part beside the inverse dynamics, the torques' after
        self._reward_in = torque_layer.split_input_layer(nets.reward)
        # on cuBLAS the state part stays a bare product (torque_layer_state)
        self._reward_pre = None if on_cublas(rows) else torque_layer.torque_layer_pre(self._reward_in, rows, dev)
        self._reward_state = None  # (state part, whether it is a bare product), from the reward's stream
        self._cq, self._cqd, self._cqdd = zeros(b, NQ), zeros(b, NQ), zeros(b, NQ)
        self.root_cmd = zeros(b, NQ - NU)
        """Root force of the first planned step [N], (B, 6)."""
        # the value network and the reward's state part need only F's outputs: on CUDA they run
        # beside the dynamics, on streams and temporaries of their own (also on the CPU, where the
        # reward's hidden activations wait in the workspace's scratch for the returns)
        concurrent = dev.is_cuda and cfg.concurrent
        self._value_stream = wp.Stream(dev) if concurrent else None
        self._reward_stream = wp.Stream(dev) if concurrent else None
        self._value_scratch = Scratch(2, b * s * max(nets.value.max_hidden, 1), dev)
        self._reward_temps = Scratch(1, 1, dev)
        self._value_features = None  # (features, pending) of the value network, from its stream

    def _sample_and_evaluate(self, draw: cem.GaussianDraw) -> None:
        self._evaluate(draw)  # F draws the samples

    def _evaluate(self, draw: cem.GaussianDraw | None = None) -> None:
        """Returns of the samples (with ``draw``, drawn by F first): F (with every network's
        inputs); beside the inverse dynamics the value network and the state part of the reward's
        first layer; the torques with that layer's torque part (one launch), the rest of the reward
        network up to its last hidden layer,
        then one launch for the reward and value heads and the discounted returns (on the cuBLAS
        path it also adds both networks' last hidden bias and activation to their products; with
        ``config.tracks`` it also adds the samples' tracking rewards)."""
        cfg, nets = self.config, self.nets
        trajectory.finite_differences(self.samples, self.q0, self.qdot0, self.dt, self._q, self._qd, self._qdd,
                                      self._inputs, draw)  # fmt: skip
        with StreamBranch(self._reward_stream):
            self._reward_state = torque_layer.torque_layer_state(
                self._reward_in, self._x_reward_z, self._reward_pre, precision=cfg.precision, temps=self._reward_temps
            )
        with StreamBranch(self._value_stream):
            self._value_features = mlp_pending_features(nets.value, self._x_value, self._value_scratch,
                                                        precision=cfg.precision)  # fmt: skip
        terms = inverse_terms(self._ws, self._q, self._qd, self._qdd, precision=cfg.precision, inputs_ready=True)
        rows, scratch = self._q.shape[0], self._ws.scratch
        tau = self._ws.tau[:rows]
        h0 = scratch.view(0, rows, self._reward_in.width, hidden_dtype(cfg.precision, rows))
        _join(self.device, self._reward_stream)
        state, product = self._reward_state
        torque_layer.head_torque_layer(self._reward_in, state, terms, tau, h0, product=product)  # torques, layer 0
        reward_h, reward_pending = mlp_pending_features(nets.reward, h0, scratch, precision=cfg.precision,
                                                        first=1)  # fmt: skip
        _join(self.device, self._value_stream)
        value_h, value_pending = self._value_features
        returns.feature_returns(reward_h, nets.reward, value_h, nets.value, tau, self.return_terms, self.returns,
                                reward_pending, value_pending, self._sampled)  # fmt: skip

    def _command(self) -> None:
        cfg = self.config
        trajectory.first_point(self.mu, self.q0, self.qdot0, self.dt, self._cq, self._cqd, self._cqdd)
        tau = inverse_dynamics(self._small, self._cq, self._cqd, self._cqdd, precision=cfg.precision)
        trajectory.inverse_command(self.mu, self.q0, self.qdot0, tau, kp=cfg.kp, kd=cfg.kd,
                                   pd_inversion=cfg.command == "pd_inversion", target=self.target, u=self.u_cmd,
                                   root=self.root_cmd)  # fmt: skip
