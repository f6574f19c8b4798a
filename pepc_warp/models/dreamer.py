"""Encoder and Dreamer module (paper section III-B) and physics-informed dreaming (Algorithm 1).

* :class:`Encoder` ``E``: observation history (M x p) -> full state ``z`` (36), regressed on the
  simulator's ``z``.
* :class:`Dreamer`: a dynamics variant ``d`` (:mod:`pepc_warp.models.variants`), a policy
  ``pi(z) -> a`` (imitating the expert's action), a reward ``r(z, u)`` (on torques, so both
  planners can use it) and a value ``V(z)`` (regressed on the critic's targets).
* Actions ``a`` are joint-angle offsets (joint target = default + ``ACTION_SCALE`` a); dreaming maps
  them to torques with an injectable actuator, :class:`PDTorqueModel` by default.
* :func:`dream` / :meth:`Dreamer.dream`: Algorithm 1, batched over environments, horizon H.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from pepc_warp.models._checks import check_input, require_keys
from pepc_warp.models.frames import from_heading_frame, to_heading_frame
from pepc_warp.models.mlp import MLP
from pepc_warp.robots import go1

DREAM_CLIP = 100.0
"""Bound on the state estimate and the dreamt states given to the expert actor, so that a diverging
dream cannot feed it inf."""

Actuator = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""``actuator(z, a) -> u``: torques (N, nu) from states (N, nz) and actions (N, na)."""


class PDTorqueModel:
    """The PD actuator model ``u = clip(kp (q0 + s a - q_j) - kd qdot_j, -limit, limit)``.

    ``q_j`` / ``qdot_j`` are the joint coordinates of ``z = [q, qdot]`` (the last ``nu`` of each
    half). Defaults are the Go1 constants of :mod:`pepc_warp.robots.go1`. Any callable with the same
    signature (e.g. a learned actuator network that keeps its own history) can replace it.
    """

    def __init__(
        self,
        kp: float = go1.DEFAULT_KP,
        kd: float = go1.DEFAULT_KD,
        default_joint_pos: Sequence[float] | np.ndarray = go1.DEFAULT_JOINT_POS,
        torque_limit: Sequence[float] | np.ndarray | float = go1.TORQUE_LIMIT,
        action_scale: float = go1.ACTION_SCALE,
        nq: int = go1.NQ,
    ):
        self.kp, self.kd, self.action_scale = float(kp), float(kd), float(action_scale)
        self.default_joint_pos = torch.as_tensor(np.asarray(default_joint_pos, dtype=np.float64))
        self.nu = self.default_joint_pos.numel()
        self.torque_limit = torch.tensor(np.broadcast_to(np.asarray(torque_limit, dtype=np.float64), (self.nu,)).copy())
        self.nq = int(nq)
        if not 0 < self.nu <= self.nq:
            raise ValueError(f"need 0 < joints ({self.nu}) <= nq ({self.nq})")
        self._constants: dict[tuple[torch.device, torch.dtype], tuple[torch.Tensor, torch.Tensor]] = {}
        """``(q0, limit)`` per device and dtype: copied once, so that a call makes no host-to-device
        copy (which a CUDA graph capture forbids)."""

    def constants_like(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The default joint positions and torque limits on ``z``'s device, in its dtype."""
        key = (z.device, z.dtype)
        if key not in self._constants:
            self._constants[key] = (self.default_joint_pos.to(z), self.torque_limit.to(z))
        return self._constants[key]

    def __call__(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        check_input(z, "z", 2 * self.nq)
        check_input(a, "a", self.nu)
        q_j = z[..., self.nq - self.nu : self.nq]
        qd_j = z[..., 2 * self.nq - self.nu :]
        q0, lim = self.constants_like(z)
        u = self.kp * (q0 + self.action_scale * a - q_j) - self.kd * qd_j
        return torch.maximum(torch.minimum(u, lim), -lim)


class Encoder(nn.Module):
    """``E``: observation history (N, M, p) or (N, M p) -> full state z (N, nz)."""

    def __init__(
        self,
        history_len: int,
        obs_dim: int,
        nz: int = 36,
        hidden: Sequence[int] = (256, 256),
        activation="tanh",
    ):
        super().__init__()
        self.history_len, self.obs_dim, self.nz = int(history_len), int(obs_dim), int(nz)
        self.net = MLP(self.history_len * self.obs_dim, self.nz, hidden, activation)

    def _flat(self, obs_history: torch.Tensor) -> torch.Tensor:
        if obs_history.ndim >= 3:
            if tuple(obs_history.shape[-2:]) != (self.history_len, self.obs_dim):
                raise ValueError(
                    f"obs_history must be (N, {self.history_len}, {self.obs_dim}) or "
                    f"(N, {self.history_len * self.obs_dim}), got {tuple(obs_history.shape)}"
                )
            obs_history = obs_history.flatten(-2)
        check_input(obs_history, "obs_history (flattened)", self.history_len * self.obs_dim)
        return obs_history

    def forward(self, obs_history: torch.Tensor) -> torch.Tensor:
        return self.net(self._flat(obs_history))

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """MSE to the simulator's state (keys ``obs_history``, ``z``)."""
        require_keys(batch, ("obs_history", "z"), "Encoder.loss")
        check_input(batch["z"], "z", self.nz)
        return (self(batch["obs_history"]) - batch["z"]).pow(2).mean()

    @torch.no_grad()
    def fit_normalization(self, obs_history: torch.Tensor) -> None:
        x = self._flat(obs_history).reshape(-1, self.net.in_dim)
        self.net.set_input_normalization(x.mean(0), x.std(0))


@dataclass
class DreamRollout:
    """A dreamt trajectory (Algorithm 1), batched over N start states."""

    states: torch.Tensor
    """Dreamt states ``z_{t+1..t+H}``, shape (N, H, nz)."""
    actions: torch.Tensor
    """Policy actions ``a_{t..t+H-1}``, shape (N, H, na)."""
    torques: torch.Tensor
    """Actuator torques ``u_{t..t+H-1}``, shape (N, H, nu)."""


class Dreamer(nn.Module):
    """The Dreamer module: dynamics ``d``, policy ``pi``, reward ``r`` and value ``V`` on the full state.

    Args:
        dynamics: A dynamics variant (anything with ``step(z, u)``, ``loss(batch)``, ``nz``, ``nu``).
        actuator: ``actuator(z, a) -> u``; default :class:`PDTorqueModel` with the Go1 constants.
        hidden, activation: Of ``policy_net``, ``reward_net``, ``value_net``.
        na: Action width (default: the dynamics' ``nu``).
    """

    def __init__(
        self,
        dynamics: nn.Module,
        actuator: Actuator | None = None,
        hidden: Sequence[int] = (256, 256),
        activation: str = "tanh",
        na: int | None = None,
    ):
        super().__init__()
        self.dynamics = dynamics
        self.nz, self.nu = int(dynamics.nz), int(dynamics.nu)
        self.na = self.nu if na is None else int(na)
        self.actuator = actuator if actuator is not None else PDTorqueModel(nq=self.nz // 2)
        self.policy_net = MLP(self.nz, self.na, hidden, activation)
        self.reward_net = MLP(self.nz + self.nu, 1, hidden, activation)
        self.value_net = MLP(self.nz, 1, hidden, activation)

    def policy(self, z: torch.Tensor) -> torch.Tensor:
        """``pi(z) -> a``, shape (N, na)."""
        check_input(z, "z", self.nz)
        return self.policy_net(z)

    def reward(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``r(z, u)``, shape (N,)."""
        check_input(z, "z", self.nz)
        check_input(u, "u", self.nu)
        return self.reward_net(torch.cat([z, u], dim=-1))[..., 0]

    def value(self, z: torch.Tensor) -> torch.Tensor:
        """``V(z)``, shape (N,)."""
        check_input(z, "z", self.nz)
        return self.value_net(z)[..., 0]

    def dream_step(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``d(z, a)``: ``(z_next, u)`` with ``u = actuator(z, a)`` and ``z_next = dynamics.step(z, u)``."""
        u = self.actuator(z, a)
        return self.dynamics.step(z, u), u

    def dream(self, z: torch.Tensor, horizon: int, grad: bool = False, heading_frame: bool = False) -> DreamRollout:
        """Algorithm 1 from estimated states ``z`` (N, nz): roll ``pi`` and ``d`` for ``horizon`` steps.

        Runs without autograd unless ``grad`` (the dreamt trajectory is an input of the expert actor,
        no gradient flows back into the Dreamer). With ``heading_frame`` every step is taken in the
        heading frame of its own start state (:mod:`pepc_warp.models.frames`), as the Dreamer is
        trained, and the states are returned in the frame of ``z``.
        """
        check_input(z, "z", self.nz)
        with torch.set_grad_enabled(grad and torch.is_grad_enabled()):
            return dream_rollout(self.policy_net, self.dream_step, z, horizon, heading_frame)

    # ------------------------------------------------------------------ supervised losses
    def policy_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Imitation of the expert action: MSE of ``pi(z)`` to ``actions``."""
        require_keys(batch, ("z", "actions"), "Dreamer.policy_loss")
        check_input(batch["actions"], "actions", self.na)
        return (self.policy(batch["z"]) - batch["actions"]).pow(2).mean()

    def reward_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """MSE of ``r(z, u)`` to the simulator's reward (keys ``z``, ``torques``, ``rewards``)."""
        require_keys(batch, ("z", "torques", "rewards"), "Dreamer.reward_loss")
        r = batch["rewards"]
        return (self.reward(batch["z"], batch["torques"]) - r.reshape(r.shape[0])).pow(2).mean()

    def value_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """MSE of ``V(z)`` to the critic's targets (keys ``z``, ``value_targets``)."""
        require_keys(batch, ("z", "value_targets"), "Dreamer.value_loss")
        v = batch["value_targets"]
        return (self.value(batch["z"]) - v.reshape(v.shape[0])).pow(2).mean()

    def dynamics_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The dynamics variant's own loss (done transitions masked out)."""
        return self.dynamics.loss(batch)

    @torch.no_grad()
    def fit_normalization(self, batch: dict[str, torch.Tensor]) -> None:
        """Input standardisation of the four networks from a batch (keys ``z``, ``torques``, ``z_next``)."""
        require_keys(batch, ("z", "torques", "z_next"), "Dreamer.fit_normalization")
        z, u = batch["z"].reshape(-1, self.nz), batch["torques"].reshape(-1, self.nu)
        self.dynamics.fit_normalization(z, u, batch["z_next"].reshape(-1, self.nz))
        for net in (self.policy_net, self.value_net):
            net.set_input_normalization(z.mean(0), z.std(0))
        zu = torch.cat([z, u], dim=-1)
        self.reward_net.set_input_normalization(zu.mean(0), zu.std(0))


def dream_rollout(
    policy: Callable[[torch.Tensor], torch.Tensor],
    dream_step: Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
    z: torch.Tensor,
    horizon: int,
    heading_frame: bool = False,
) -> DreamRollout:
    """Algorithm 1's loop for any ``policy(z) -> a`` and ``dream_step(z, a) -> (z_next, u)`` (the
    Dreamer's modules, or their ONNX exports at deployment); see :meth:`Dreamer.dream`."""
    if int(horizon) < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    states, actions, torques = [], [], []
    zk = z
    for _ in range(int(horizon)):
        local = to_heading_frame(zk, zk) if heading_frame else zk
        a = policy(local)
        nxt, u = dream_step(local, a)
        zk = from_heading_frame(nxt, zk) if heading_frame else nxt
        states.append(zk)
        actions.append(a)
        torques.append(u)
    return DreamRollout(torch.stack(states, -2), torch.stack(actions, -2), torch.stack(torques, -2))


@torch.no_grad()
def actor_inputs(encoder, dreamer, obs_history: torch.Tensor, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The expert actor's Dreamer groups ``(z_hat (N, 36), dream (N, H*36))`` from flattened
    observation histories (N, M*p): ``z_hat = E(o_{t-M:t})`` and Algorithm 1's dream in the heading
    frame of ``z_hat``, both bounded by :data:`DREAM_CLIP` (a diverging dream becomes finite).

    ``encoder`` is any ``history -> z`` map and ``dreamer`` anything with :meth:`Dreamer.dream`:
    training (``DreamObservations``) and deployment (``pepc_warp.deploy``) compute them here alike.
    """
    z_hat = encoder(obs_history)
    states = dreamer.dream(z_hat, horizon, heading_frame=True).states
    dream_flat = torch.nan_to_num(states.flatten(1), nan=0.0).clamp_(-DREAM_CLIP, DREAM_CLIP)
    return z_hat.clamp(-DREAM_CLIP, DREAM_CLIP), dream_flat


def dream(encoder: Encoder, dreamer: Dreamer, obs_history: torch.Tensor, horizon: int) -> DreamRollout:
    """Algorithm 1 (physics-informed dreaming): ``z = E(o_{t-M:t})``, then ``horizon`` steps of pi and d."""
    with torch.no_grad():
        z = encoder(obs_history)
    return dreamer.dream(z, horizon)
