"""What the inverse and forward planners share: buffers, the Dreamer rollout, graph capture."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import warp as wp

from pepc_warp.kernels import cem, dense_cublas, dreamer_grid, trajectory
from pepc_warp.kernels.forward_dynamics import forward_step
from pepc_warp.kernels.lagrangian import NQ, NU, LagrangianWorkspace
from pepc_warp.kernels.mlp import Scratch, hidden_dtype, mlp_forward, on_cublas
from pepc_warp.kernels.returns import COMMAND_DIM
from pepc_warp.robots import go1

from .config import PlannerConfig
from .networks import NZ, PlannerNetworks, WarpNetworks, warp_networks


def network_inputs(rows: int, cols: int, config: PlannerConfig, device) -> wp.array2d:
    """Zero input buffer (rows, cols) of a network evaluated over ``rows`` points: float32, or on
    the cuBLAS path (:func:`~pepc_warp.kernels.mlp.on_cublas`) a zero-padded view in the dtype of
    its hidden layers, which its first GEMM reads without a copy."""
    if not on_cublas(rows):
        return wp.zeros((rows, cols), dtype=float, device=device)
    dtype = hidden_dtype(config.precision, rows)
    buf = wp.zeros((rows, dense_cublas.aligned_width(cols, dtype)), dtype=dtype, device=device)
    return dense_cublas.zero_padded_view(buf, rows, cols)


def _assign(dst: wp.array, src, name: str) -> None:
    """Copy ``src`` (Warp array, NumPy or torch) of ``dst``'s shape into ``dst``."""
    if isinstance(src, wp.array):
        if src.shape != dst.shape:
            raise ValueError(f"{name} must have shape {dst.shape}, got {src.shape}")
        wp.copy(dst, src)
        return
    if hasattr(src, "detach"):
        src = src.detach().cpu().numpy()
    src = np.asarray(src, dtype=np.float32)
    if src.shape != dst.shape:
        raise ValueError(f"{name} must have shape {dst.shape}, got {src.shape}")
    dst.assign(src)


def _assign_command(dst: wp.array2d[float], command) -> None:
    """Copy the robots' commands (B, 3) (Warp array, NumPy or torch) into ``dst``, after checking
    that they are given, of ``dst``'s shape and finite."""
    b = dst.shape[0]
    if command is None:
        raise ValueError(
            f"command ({b}, {COMMAND_DIM}) [v_x m/s, v_y m/s, yaw rate rad/s] must be passed to plan() when "
            "config.tracking_lin_weight or config.tracking_ang_weight > 0"
        )
    if isinstance(command, wp.array):
        command = command.numpy()
    elif hasattr(command, "detach"):
        command = command.detach().cpu().numpy()
    command = np.asarray(command, dtype=np.float32)
    if command.shape != dst.shape:
        raise ValueError(f"command must have shape {dst.shape} ([v_x, v_y, yaw rate] per robot), got {command.shape}")
    if not np.isfinite(command).all():
        bad = np.flatnonzero(~np.isfinite(command).all(1))
        raise ValueError(f"command must be finite; robots {bad.tolist()[:8]} have non-finite commands")
    dst.assign(command)


class PlannerBase:
    """Buffers and the per-control-step pipeline; subclasses add the iterations and the command.

    Args:
        networks: PyTorch networks (copied to Warp once) or already converted weights.
        config: Planner settings.
        num_robots: B, robots planned for at once.
        device: Warp device (default: Warp's default device).
        dim: Decision variables per step (18 joint-space coordinates or 12 actions).
    """

    dim: int = NQ

    def __init__(
        self,
        networks: PlannerNetworks | WarpNetworks,
        config: PlannerConfig | None = None,
        num_robots: int = 1,
        device=None,
    ):
        self.device = wp.get_device(device)
        config = PlannerConfig() if config is None else config
        self.config = config
        self.num_robots = int(num_robots)
        if isinstance(networks, PlannerNetworks):
            networks = warp_networks(networks, self.device)
        self.nets = networks
        self.dt = networks.dt
        cfg = config
        b, s, h, d = self.num_robots, cfg.total_samples, cfg.horizon, self.dim
        self.shape = (b, s, h, d)
        dev = self.device

        def zeros(*shape, dtype=float):
            return wp.zeros(shape, dtype=dtype, device=dev)

        self.z = zeros(b, NZ)
        self.q0, self.qdot0 = zeros(b, NQ), zeros(b, NQ)
        self.seed = wp.array([cfg.seed], dtype=int, device=dev)
        self.samples = zeros(b, s, h, d)
        self.mu, self.sigma = zeros(b, h, d), zeros(b, h, d)
        self.mu_prev, self.sigma_prev = zeros(b, h, d), zeros(b, h, d)
        self.has_prev = zeros(b, dtype=int)
        self.returns = zeros(b, s)
        self.elite = zeros(b, cfg.elites, dtype=int)
        self.weights = zeros(b, cfg.elites)
        self.best = zeros(b, cfg.iterations)
        """Best sampled return of each iteration of the last control step, (B, N)."""
        self.target = zeros(b, NU)
        """Joint target of the last control step [rad], (B, 12)."""
        self.u_cmd = zeros(b, NU)
        """Planned joint torque of the first step [N m], (B, 12)."""
        # Dreamer (RL) rollout: joint-space trajectory q_{1:H} and actions a_{0:H-1}
        self.q_rl, self.a_rl = zeros(b, h, NQ), zeros(b, h, NU)
        self._rq, self._rqd = zeros(b, NQ), zeros(b, NQ)
        self._ra, self._ru = zeros(b, NU), zeros(b, NU)
        self._rx = zeros(b, NZ)
        self._a0 = zeros(b, NU)
        """The given first action of the RL rollout (``config.first_action == "given"``), (B, 12)."""
        self.command = zeros(b, COMMAND_DIM)
        """The robots' heading-frame velocity commands of the last control step that tracked
        (``config.tracks``): ``[v_x [m/s], v_y [m/s], yaw rate [rad/s]]``, (B, 3)."""
        hidden = max(networks.max_hidden, 1)
        depth = max(len(n.layers) for n in (networks.policy, networks.reward, networks.value)) - 1
        self._small = LagrangianWorkspace(networks.dynamics, b, dev, hidden=hidden, depth=depth,
                                         concurrent=config.concurrent)  # fmt: skip
        self._policy_scratch = Scratch(2, b * max(networks.policy.max_hidden, 1), dev)
        self.q_default = wp.array(go1.DEFAULT_JOINT_POS, dtype=float, device=dev)
        self.torque_limit = wp.array(go1.TORQUE_LIMIT, dtype=float, device=dev)
        self._grid = None
        """The grid rollout (:class:`~pepc_warp.kernels.dreamer_grid.GridDreamerRollout`), or None."""
        grid_ok = dreamer_grid.supported(networks.dynamics, networks.policy, b)
        if cfg.dreamer_step == "grid" and not grid_ok:
            raise ValueError(f"dreamer_step='grid' takes 1..{dreamer_grid.MAX_ROBOTS} robots, layers up to "
                             f"{dreamer_grid.MAX_WIDTH} wide and a scalar potential")  # fmt: skip
        if cfg.dreamer_step == "grid" or (
            cfg.dreamer_step == "auto"
            and cfg.first_action == "dreamer"
            and dreamer_grid.use_grid(networks.dynamics, networks.policy, b, dev)
        ):
            self._grid = dreamer_grid.GridDreamerRollout(
                networks.dynamics,
                networks.policy,
                b,
                q_default=self.q_default,
                torque_limit=self.torque_limit,
                kp=cfg.kp,
                kd=cfg.kd,
                action_scale=go1.ACTION_SCALE,
                dt=networks.dt,
            )
        self._graph = None
        self._steps = 0

    # ---------------------------------------------------------------------------- public API
    @property
    def points(self) -> int:
        """Trajectory points evaluated per iteration, H * B * S."""
        b, s, h, _ = self.shape
        return h * b * s

    def reset(self, robots=None) -> None:
        """Forget the previous solutions of ``robots`` (indices into the B robots, e.g. those whose
        episodes were just reset; default: all), so that their next step warm-starts from the RL
        rollout only."""
        if robots is None:
            self.has_prev.zero_()
            return
        ids = np.asarray(robots.detach().cpu() if hasattr(robots, "detach") else robots).reshape(-1)
        if ids.size == 0:
            return
        if not np.issubdtype(ids.dtype, np.integer) or ids.min() < 0 or ids.max() >= self.num_robots:
            raise ValueError(f"robots must be integer indices in [0, {self.num_robots}), got {ids.tolist()[:8]}")
        keep = self.has_prev.numpy()
        keep[ids] = 0
        self.has_prev.assign(keep)

    def plan(self, z, first_action=None, command=None) -> wp.array2d[float]:
        """One control step from full states ``z = [q, qdot]`` (B, 36) (Warp array, NumPy or
        torch); returns the joint targets ``self.target`` (B, 12) (also in ``self.u_cmd``: the
        planned torques; ``self.mu``: the planned trajectory). ``first_action`` (B, 12), in the
        policy's action units: the RL rollout's first action, required with
        ``config.first_action == "given"`` and refused otherwise. ``command`` (B, 3): the robots'
        velocity commands ``[v_x [m/s], v_y [m/s], yaw rate [rad/s]]`` in the heading frame of
        ``z`` (unscaled, as the env samples them), required where a tracking weight is > 0
        (``config.tracks``; a ValueError names a missing, misshapen or non-finite one) and not read
        otherwise."""
        self.config.check_first_action(first_action)
        self._set_state(z)
        if first_action is not None:
            _assign(self._a0, first_action, "first_action")
        if self.config.tracks:
            _assign_command(self.command, command)
        use_graph = self.config.use_graph and self.device.is_cuda
        if use_graph and self._graph is None and self._steps > 0:
            # capture after one eager step, so that every module is compiled and loaded
            try:
                with wp.ScopedCapture(device=self.device) as capture:
                    self._control_step()
                self._graph = capture.graph
            except Exception as exc:  # keep planning eagerly rather than fail
                warnings.warn(f"CUDA graph capture failed ({exc}); planning without a graph", stacklevel=2)
                self.config = dataclasses.replace(self.config, use_graph=False)
        if self._graph is not None:
            wp.capture_launch(self._graph)
        else:
            self._control_step()
        self._steps += 1
        return self.target

    # ---------------------------------------------------------------------------- internals
    def _set_state(self, z) -> None:
        _assign(self.z, z, "z")

    def _control_step(self) -> None:
        trajectory.split_state(self.z, self.q0, self.qdot0)
        self._dreamer_rollout()
        cfg = self.config
        cem.warm_start(
            self.mu_prev,
            self.sigma_prev,
            self._rl_mean(),
            self.has_prev,
            alpha=cfg.warm_start_alpha,
            sigma_rl=cfg.sigma_rl,
            mu=self.mu,
            sigma=self.sigma,
        )
        for it in range(cfg.iterations):
            self._sample_and_evaluate(self._draw(it))
            self._refit(it)
        cem.advance_seed(self.seed, cfg.iterations)  # iteration it drew from seed + it
        self._command()
        cem.shift(self.mu, self.sigma, self.dim == NQ, self.mu_prev, self.sigma_prev, self.has_prev)

    def _dreamer_rollout(self) -> None:
        """Algorithm 1: ``a_k = pi(z_k)``, ``z_{k+1} = d(z_k, a_k)`` from the current state."""
        nets, cfg = self.nets, self.config
        if self._grid is not None:  # the whole rollout in one launch
            dreamer_grid.grid_rollout(self._grid, self.q0, self.qdot0, self._rq, self._rqd, self.q_rl, self.a_rl)
            return
        wp.copy(self._rq, self.q0)
        wp.copy(self._rqd, self.qdot0)

        def policy(k):  # a_k, its torques and the record of (q_k, a_k): beside the dynamics networks
            trajectory.state_inputs(self._rq, self._rqd, nets.policy.in_mean, nets.policy.in_std, self._rx)
            mlp_forward(nets.policy, self._rx, self._ra, self._policy_scratch, precision=cfg.precision)
            if k == 0 and cfg.first_action == "given":
                wp.copy(self._ra, self._a0)
            trajectory.actuator_torques(self._ra, self._rq, self._rqd, q_default=self.q_default,
                                        limit=self.torque_limit, kp=cfg.kp, kd=cfg.kd, scale=go1.ACTION_SCALE,
                                        u=self._ru)  # fmt: skip
            trajectory.record_rollout(self._rq, self._ra, k - 1, k, self.q_rl, self.a_rl)  # q_rl[k-1] = q_k

        for k in range(cfg.horizon):
            forward_step(self._small, self._rq, self._rqd, self._ru, self.dt, self._rq, self._rqd,
                         precision=cfg.precision, beside=lambda k=k: policy(k))  # fmt: skip
        trajectory.record_rollout(self._rq, self._ra, cfg.horizon - 1, -1, self.q_rl, self.a_rl)  # q_H

    def _rl_mean(self) -> wp.array3d[float]:
        """The RL rollout in the decision variables (q_{1:H} or a_{0:H-1})."""
        return self.q_rl if self.dim == NQ else self.a_rl

    def _refit(self, iteration: int) -> None:
        """The elites of iteration ``iteration``'s returns, their weights and the refit of (mu, sigma)."""
        cfg = self.config
        cem.rank_elites(self.returns, iteration, self.elite, self.best)
        fit = cem.RefitSettings(temperature=cfg.temperature, mppi=cfg.weighting == "mppi", momentum=cfg.momentum,
                                sigma_min=cfg.sigma_min, sigma_max=cfg.sigma_max)  # fmt: skip
        cem.refit_elites(self.samples, self.returns, self.elite, fit, self.weights, self.mu, self.sigma)

    def _draw(self, iteration: int) -> cem.GaussianDraw:
        """The samples of CEM iteration ``iteration``: around ``mu`` and the RL rollout, from the
        seed plus ``iteration`` (the seed advances once per control step)."""
        cfg = self.config
        return cem.gaussian_draw(self.seed, self.mu, self.sigma, self._rl_mean(), sigma_rl=cfg.sigma_rl,
                                 n_main=cfg.samples, include_mean=cfg.include_means, n_samples=self.samples.shape[1],
                                 seed_offset=iteration, integrations=cfg.noise_integrations)  # fmt: skip

    def _sample_and_evaluate(self, draw: cem.GaussianDraw) -> None:
        """Draw ``self.samples`` and their ``self.returns`` (a planner may draw them inside its
        evaluation's first launch)."""
        cem.draw_samples(draw, self.samples)
        self._evaluate()

    def _evaluate(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _command(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError
