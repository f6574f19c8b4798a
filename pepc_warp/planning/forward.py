"""The forward-dynamics baseline planner (paper eq. 4), all in Warp kernels.

Samples action sequences ``a_{0:H-1}`` and rolls the learned forward map (paper eq. 3) out step
by step for every sample (a Cholesky solve of the full mass matrix per point and step, or a
division for the diagonal one), with the same reward, value, elite and refit machinery and the
same API as :class:`~pepc_warp.planning.inverse.InverseDynamicsPlanner`.
"""

from __future__ import annotations

import warp as wp

from pepc_warp.kernels import returns, trajectory
from pepc_warp.kernels.forward_dynamics import forward_step
from pepc_warp.kernels.lagrangian import NQ, NU, LagrangianWorkspace
from pepc_warp.kernels.mlp import Scratch, mlp_forward
from pepc_warp.robots import go1

from ._base import PlannerBase, network_inputs
from .config import PlannerConfig
from .networks import NZ, PlannerNetworks, WarpNetworks


class ForwardDynamicsPlanner(PlannerBase):
    """Forward-dynamics MPC over actions; the applied target is ``q_default + ACTION_SCALE a_0``.

    ``config.sigma_rl``/``sigma_min``/``sigma_max`` are in action units here."""

    dim = NU

    def __init__(
        self,
        networks: PlannerNetworks | WarpNetworks,
        config: PlannerConfig | None = None,
        num_robots: int = 1,
        device=None,
    ):
        super().__init__(networks, config, num_robots, device)
        b, s, h, _ = self.shape
        bs = b * s
        dev = self.device
        nets = self.nets
        depth = max(len(n.layers) for n in (nets.reward, nets.value)) - 1
        self._ws = LagrangianWorkspace(nets.dynamics, bs, dev, hidden=nets.max_hidden, depth=depth,
                                      concurrent=self.config.concurrent, fused=self.config.fused_shape())  # fmt: skip
        self.return_terms = returns.ReturnTerms(horizon=h, gamma=self.config.gamma, tracking=self.config.tracking())
        """The return's terms: the discounted rewards and value, and the tracking reward where
        ``config.tracks``. The forward model applies no root force (its root norms are zero) and
        its torques come from the clipped PD, so the root-force and torque-limit terms would be zero."""

        def zeros(*shape):
            return wp.zeros(shape, dtype=float, device=dev)

        self._fq, self._fqd, self._fu = zeros(bs, NQ), zeros(bs, NQ), zeros(bs, NU)
        self._reward, self._root, self._value = zeros(h * bs, 1), zeros(h * bs), zeros(bs, 1)
        self._track = zeros(h * bs) if self.config.tracks else None
        """Tracking rewards of the states each step ends in (step-major, H*B*S), where ``config.tracks``."""
        self._x_reward = network_inputs(bs, NZ + NU, self.config, dev)
        self._x_value = network_inputs(bs, NZ, self.config, dev)
        # the reward of a step runs beside that step's dynamics networks, in a scratch of its own
        own = self._ws.side_stream is not None
        self._reward_scratch = Scratch(2, bs * max(nets.reward.max_hidden, 1), dev) if own else self._ws.scratch

    def _evaluate(self) -> None:
        cfg, nets = self.config, self.nets
        b, s, h, _ = self.shape
        bs = b * s
        trajectory.broadcast_state(self.q0, self.qdot0, s, self._fq, self._fqd)
        for k in range(h):
            trajectory.sampled_actuator_torques(self.samples, k, self._fq, self._fqd, q_default=self.q_default,
                                                limit=self.torque_limit, kp=cfg.kp, kd=cfg.kd,
                                                scale=go1.ACTION_SCALE, u=self._fu)  # fmt: skip

            def reward(k=k):  # r(z_k, u_k), beside the dynamics networks of the same step
                trajectory.reward_inputs(self._fq, self._fqd, self._fu, 0, k * bs, nets.reward.in_mean,
                                         nets.reward.in_std, self._x_reward, self._root)  # fmt: skip
                mlp_forward(nets.reward, self._x_reward, self._reward[k * bs : (k + 1) * bs], self._reward_scratch,
                            precision=cfg.precision)  # fmt: skip

            forward_step(self._ws, self._fq, self._fqd, self._fu, self.dt, self._fq, self._fqd,
                         precision=cfg.precision, beside=reward)  # fmt: skip
            if self._track is not None:  # r_track(z_{k+1}): the state step k ends in
                returns.tracking_rewards(self._fq, self._fqd, self.command, self.return_terms.tracking, k * bs,
                                         self._track)  # fmt: skip
        trajectory.state_inputs(self._fq, self._fqd, nets.value.in_mean, nets.value.in_std, self._x_value)
        mlp_forward(nets.value, self._x_value, self._value, self._ws.scratch, precision=cfg.precision)
        returns.discounted_returns(self._reward, self._root, self._value, self.return_terms, self.returns,
                                   self._track)  # fmt: skip

    def _command(self) -> None:
        cfg = self.config
        trajectory.forward_command(self.mu, self.q0, self.qdot0, q_default=self.q_default, limit=self.torque_limit,
                                   kp=cfg.kp, kd=cfg.kd, scale=go1.ACTION_SCALE, target=self.target,
                                   u=self.u_cmd)  # fmt: skip
