"""Joint actuator models, evaluated every physics substep in Warp kernels.

Both models turn joint targets into torques ``u`` that the env writes into Newton's
``control.joint_f`` (generalized forces), so the applied torque is known exactly:

- :class:`PDActuator`: ``u = s (Kp (q* - q) - Kd qd)``, clipped by the torque limits and a
  DC-motor torque-speed line; ``s`` is the per-env, per-joint motor strength.
- :class:`ActuatorNet`: Hwangbo et al. (2019): an MLP shared by all joints on the last 3 samples
  of position error and joint velocity (6 inputs, softsign hidden layers) -> torque, then the
  same limits. Trainable from logged data with :func:`fit_actuator_net`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import warp as wp
from torch import nn

from pepc_warp.envs.config import ActuatorConfig

ACTUATOR_NET_HISTORY = 3
"""Samples of (position error, velocity) the actuator network sees."""
ACTUATOR_NET_HIDDEN = 32
"""Width of the actuator network's two hidden layers."""


@wp.struct
class JointLayout:
    """Where one world's 12 actuated joints sit in Newton's flat joint arrays."""

    coords_per_world: int
    dofs_per_world: int
    q_offset: int
    """First joint coordinate after the free joint (7)."""
    qd_offset: int
    """First joint dof after the free joint (6)."""


@wp.struct
class MotorParams:
    """Shared actuator parameters."""

    kp: float
    kd: float
    velocity_limit: float
    torque_speed_limit: int
    inv_decimation: float
    torque_limit: wp.array[float]
    """[N m], shape (12,)."""


@wp.func
def limit_torque(tau: float, qd: float, tau_max: float, motor: MotorParams) -> float:
    lim = tau_max
    if motor.torque_speed_limit != 0 and tau * qd > 0.0:
        lim = tau_max * wp.clamp(1.0 - wp.abs(qd) / motor.velocity_limit, 0.0, 1.0)
    return wp.clamp(tau, -lim, lim)


@wp.func
def write_torque(
    layout: JointLayout,
    motor: MotorParams,
    env: int,
    j: int,
    tau: float,
    joint_f_out: wp.array[float],
    torque_mean_out: wp.array2d[float],
):
    """Joint ``j``'s torque into Newton's generalized forces, and its share of the control step's mean."""
    joint_f_out[env * layout.dofs_per_world + layout.qd_offset + j] = tau
    torque_mean_out[env, j] = torque_mean_out[env, j] + tau * motor.inv_decimation


@wp.kernel(enable_backward=False)
def pd_torque_kernel(
    layout: JointLayout,
    motor: MotorParams,
    joint_q_in: wp.array[float],
    joint_qd_in: wp.array[float],
    target_in: wp.array2d[float],
    strength_in: wp.array2d[float],
    # outputs
    joint_f_out: wp.array[float],
    torque_mean_out: wp.array2d[float],
):
    env, j = wp.tid()
    q = joint_q_in[env * layout.coords_per_world + layout.q_offset + j]
    qd = joint_qd_in[env * layout.dofs_per_world + layout.qd_offset + j]
    tau = strength_in[env, j] * (motor.kp * (target_in[env, j] - q) - motor.kd * qd)
    tau = limit_torque(tau, qd, motor.torque_limit[j], motor)
    write_torque(layout, motor, env, j, tau, joint_f_out, torque_mean_out)


@wp.struct
class ActuatorNetWeights:
    """Weights of :class:`ActuatorNet` (``W`` as out x in)."""

    w0: wp.array2d[float]
    b0: wp.array[float]
    w1: wp.array2d[float]
    b1: wp.array[float]
    w2: wp.array2d[float]
    b2: wp.array[float]
    in_scale: wp.array[float]
    """Per-input scaling (6,), applied before the first layer."""


@wp.func
def softsign(x: float) -> float:
    return x / (1.0 + wp.abs(x))


@wp.kernel(enable_backward=False)
def net_torque_kernel(
    layout: JointLayout,
    motor: MotorParams,
    net: ActuatorNetWeights,
    joint_q_in: wp.array[float],
    joint_qd_in: wp.array[float],
    target_in: wp.array2d[float],
    strength_in: wp.array2d[float],
    # outputs
    history_out: wp.array3d[float],
    joint_f_out: wp.array[float],
    torque_mean_out: wp.array2d[float],
):
    env, j = wp.tid()
    q = joint_q_in[env * layout.coords_per_world + layout.q_offset + j]
    qd = joint_qd_in[env * layout.dofs_per_world + layout.qd_offset + j]
    # history_out[env, j] = [e_t, e_t-1, e_t-2, v_t, v_t-1, v_t-2]
    history_out[env, j, 2] = history_out[env, j, 1]
    history_out[env, j, 1] = history_out[env, j, 0]
    history_out[env, j, 0] = target_in[env, j] - q
    history_out[env, j, 5] = history_out[env, j, 4]
    history_out[env, j, 4] = history_out[env, j, 3]
    history_out[env, j, 3] = qd
    h0 = wp.vector(dtype=float, length=ACTUATOR_NET_HIDDEN)
    for o in range(ACTUATOR_NET_HIDDEN):
        acc = net.b0[o]
        for i in range(2 * ACTUATOR_NET_HISTORY):
            acc += net.w0[o, i] * history_out[env, j, i] * net.in_scale[i]
        h0[o] = softsign(acc)
    h1 = wp.vector(dtype=float, length=ACTUATOR_NET_HIDDEN)
    for o in range(ACTUATOR_NET_HIDDEN):
        acc = net.b1[o]
        for i in range(ACTUATOR_NET_HIDDEN):
            acc += net.w1[o, i] * h0[i]
        h1[o] = softsign(acc)
    tau = net.b2[0]
    for i in range(ACTUATOR_NET_HIDDEN):
        tau += net.w2[0, i] * h1[i]
    tau = limit_torque(strength_in[env, j] * tau, qd, motor.torque_limit[j], motor)
    write_torque(layout, motor, env, j, tau, joint_f_out, torque_mean_out)


def _motor_params(cfg: ActuatorConfig, decimation: int, device) -> MotorParams:
    motor = MotorParams()
    motor.kp = float(cfg.kp)
    motor.kd = float(cfg.kd)
    motor.velocity_limit = float(cfg.velocity_limit)
    motor.torque_speed_limit = int(cfg.torque_speed_limit)
    motor.inv_decimation = 1.0 / float(decimation)
    motor.torque_limit = wp.array(np.asarray(cfg.torque_limits, dtype=np.float32), dtype=float, device=device)
    return motor


@dataclass
class _Buffers:
    joint_q: wp.array
    joint_qd: wp.array
    target: wp.array
    strength: wp.array
    joint_f: wp.array
    torque_mean: wp.array


class PDActuator:
    """PD joint drive with torque and torque-speed limits (one Warp launch per substep)."""

    def __init__(self, cfg: ActuatorConfig, layout: JointLayout, num_envs: int, decimation: int, device):
        self.cfg = cfg
        self.layout = layout
        self.num_envs = num_envs
        self.device = device
        self.motor = _motor_params(cfg, decimation, device)

    def reset(self, env_ids: torch.Tensor | None = None) -> None:
        """PD has no internal state."""

    def reset_masked(self, mask: torch.Tensor) -> None:
        """Forget the state of the envs where ``mask`` (N,) is true (no host sync)."""

    def compute(self, buf: _Buffers) -> None:
        wp.launch(
            pd_torque_kernel,
            dim=(self.num_envs, 12),
            inputs=[self.layout, self.motor, buf.joint_q, buf.joint_qd, buf.target, buf.strength],
            outputs=[buf.joint_f, buf.torque_mean],
            device=self.device,
        )


class ActuatorNetModule(nn.Module):
    """The PyTorch twin of the actuator network, for training (softsign MLP 6 -> 32 -> 32 -> 1)."""

    def __init__(self):
        super().__init__()
        n_in = 2 * ACTUATOR_NET_HISTORY
        self.layers = nn.ModuleList(
            [
                nn.Linear(n_in, ACTUATOR_NET_HIDDEN),
                nn.Linear(ACTUATOR_NET_HIDDEN, ACTUATOR_NET_HIDDEN),
                nn.Linear(ACTUATOR_NET_HIDDEN, 1),
            ]
        )
        self.register_buffer("in_scale", torch.ones(n_in))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: (..., 6) = [e_t, e_t-1, e_t-2, v_t, v_t-1, v_t-2] -> torque (...)."""
        h = x * self.in_scale
        h = nn.functional.softsign(self.layers[0](h))
        h = nn.functional.softsign(self.layers[1](h))
        return self.layers[2](h).squeeze(-1)

    def save(self, path: str | Path) -> None:
        torch.save({"kind": "pepc_warp.actuator_net", "state_dict": self.state_dict()}, path)

    @classmethod
    def load(cls, path: str | Path) -> ActuatorNetModule:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"actuator network checkpoint {path} does not exist")
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # noqa: BLE001 - any unpickling failure means a corrupt file
            raise ValueError(f"actuator network checkpoint {path} is corrupt or not a torch file: {err}") from err
        if not isinstance(data, dict) or data.get("kind") != "pepc_warp.actuator_net":
            raise ValueError(f"{path} is not an actuator network checkpoint (saved by ActuatorNetModule.save)")
        net = cls()
        net.load_state_dict(data["state_dict"])
        return net


class ActuatorNet(PDActuator):
    """Learned actuator network evaluated in a Warp kernel each substep."""

    def __init__(
        self,
        cfg: ActuatorConfig,
        layout: JointLayout,
        num_envs: int,
        decimation: int,
        device,
        module: ActuatorNetModule | None = None,
    ):
        super().__init__(cfg, layout, num_envs, decimation, device)
        if module is None:
            if not cfg.net_checkpoint:
                raise ValueError(
                    "actuator.kind='net' needs actuator.net_checkpoint (a file saved by ActuatorNetModule.save)"
                )
            module = ActuatorNetModule.load(cfg.net_checkpoint)
        self.module = module
        self.weights = ActuatorNetWeights()
        p = {k: v.detach().float().cpu().numpy() for k, v in module.state_dict().items()}
        for i in range(3):
            setattr(self.weights, f"w{i}", wp.array(p[f"layers.{i}.weight"], dtype=float, device=device))
            setattr(self.weights, f"b{i}", wp.array(p[f"layers.{i}.bias"], dtype=float, device=device))
        self.weights.in_scale = wp.array(p["in_scale"], dtype=float, device=device)
        self.history = wp.zeros((num_envs, 12, 2 * ACTUATOR_NET_HISTORY), dtype=float, device=device)
        self._history_t = wp.to_torch(self.history)

    def reset(self, env_ids: torch.Tensor | None = None) -> None:
        if env_ids is None:
            self._history_t.zero_()
        else:
            self._history_t[env_ids] = 0.0

    def reset_masked(self, mask: torch.Tensor) -> None:
        self._history_t.mul_((~mask).view(-1, 1, 1).to(self._history_t.dtype))

    def compute(self, buf: _Buffers) -> None:
        wp.launch(
            net_torque_kernel,
            dim=(self.num_envs, 12),
            inputs=[
                self.layout,
                self.motor,
                self.weights,
                buf.joint_q,
                buf.joint_qd,
                buf.target,
                buf.strength,
            ],
            outputs=[self.history, buf.joint_f, buf.torque_mean],
            device=self.device,
        )


def actuator_net_features(pos_err: torch.Tensor, vel: torch.Tensor) -> torch.Tensor:
    """Network inputs from logged series ``(T, ...)`` of position error and velocity.

    Returns ``(T - 2, ..., 6)`` = [e_t, e_t-1, e_t-2, v_t, v_t-1, v_t-2] for t = 2 .. T-1.
    """
    if pos_err.shape != vel.shape or pos_err.shape[0] < ACTUATOR_NET_HISTORY:
        raise ValueError(f"need matching series of >= 3 samples, got {tuple(pos_err.shape)} and {tuple(vel.shape)}")
    e = [pos_err[2 - k : pos_err.shape[0] - k] for k in range(ACTUATOR_NET_HISTORY)]
    v = [vel[2 - k : vel.shape[0] - k] for k in range(ACTUATOR_NET_HISTORY)]
    return torch.stack(e + v, dim=-1)


def fit_actuator_net(
    features: torch.Tensor,
    torques: torch.Tensor,
    epochs: int = 200,
    lr: float = 3e-3,
    batch_size: int = 4096,
    seed: int = 0,
) -> tuple[ActuatorNetModule, float]:
    """Train an :class:`ActuatorNetModule` on logged ``features`` (N, 6) -> ``torques`` (N,).

    Returns the network and its final mean squared error [N^2 m^2] on the data.
    """
    features = features.reshape(-1, 2 * ACTUATOR_NET_HISTORY).float()
    torques = torques.reshape(-1).float()
    if features.shape[0] != torques.shape[0]:
        raise ValueError(f"{features.shape[0]} feature rows but {torques.shape[0]} torques")
    if not (torch.isfinite(features).all() and torch.isfinite(torques).all()):
        raise ValueError("actuator training data contains NaN or Inf")
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    net = ActuatorNetModule()
    net.in_scale.copy_(1.0 / features.std(0).clamp_min(1e-3))
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    n = features.shape[0]
    for _ in range(epochs):
        perm = torch.randperm(n, generator=gen)
        for start in range(0, n, batch_size):
            idx = perm[start : start + batch_size]
            loss = nn.functional.mse_loss(net(features[idx]), torques[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        mse = float(nn.functional.mse_loss(net(features), torques))
    return net, mse


def make_actuator(cfg: ActuatorConfig, layout: JointLayout, num_envs: int, decimation: int, device):
    """The actuator named by ``cfg.kind``."""
    if cfg.kind == "pd":
        return PDActuator(cfg, layout, num_envs, decimation, device)
    if cfg.kind == "net":
        return ActuatorNet(cfg, layout, num_envs, decimation, device)
    raise ValueError(f"unknown actuator kind {cfg.kind!r}; expected 'pd' or 'net'")
