"""The Go1 env's whole simulation state as CPU tensors, so that a resumed training run continues
the very episodes it left (bitwise, on one device): the env's own buffers, Newton's states and
control, the actuator's history, MuJoCo-Warp's solver warm start, the torch random stream and the
last observations. The in-kernel random streams follow the env's step counter (in its
``state_dict``). The model itself is rebuilt from the config and seed, as at start-up."""

from __future__ import annotations

import torch
import warp as wp
from tensordict import TensorDict

SOLVER_FIELDS = ("qacc_warmstart", "time", "act")
"""MuJoCo-Warp data that carries from one step to the next (the rest is recomputed from Newton's state)."""


def _holders(env) -> dict:
    return {
        "env": env,
        "state_0": env.state_0,
        "state_1": env.state_1,
        "control": env.control,
        "actuator": env.actuator,
    }


def _solver_data(env):
    return getattr(env.solver, "mjw_data", None)


def capture(env) -> dict[str, torch.Tensor]:
    """Every array and tensor that the env's future depends on, copied to the CPU."""
    out: dict[str, torch.Tensor] = {}
    for group, obj in _holders(env).items():
        for name, value in vars(obj).items():
            if isinstance(value, wp.array):
                out[f"{group}.{name}"] = torch.from_numpy(value.numpy().copy())
            elif isinstance(value, torch.Tensor):
                out[f"{group}.{name}"] = value.detach().cpu().clone()
    data = _solver_data(env)
    for name in SOLVER_FIELDS:
        value = getattr(data, name, None)
        if isinstance(value, wp.array):
            out[f"solver.{name}"] = torch.from_numpy(value.numpy().copy())
    for key, value in env.get_observations().items():
        out[f"obs.{key}"] = value.detach().cpu().clone()
    out["rng.env"] = env._gen.get_state()
    return out


def restore(env, snapshot: dict[str, torch.Tensor]) -> None:
    """Write a :func:`capture` of an env of the same config back into ``env`` (in place, so CUDA
    graphs that read these arrays stay valid). Raises ``ValueError`` naming a mismatch."""
    holders = _holders(env)
    holders["solver"] = _solver_data(env)
    obs = {k: v.clone() for k, v in env.get_observations().items()}  # plain tensors (not inference ones)
    for key, value in snapshot.items():
        group, name = key.split(".", 1)
        if group == "rng":
            env._gen.set_state(value.cpu())  # a generator state is a CPU ByteTensor, whatever map_location did
            continue
        if group == "counter":  # older snapshots' seed counter: the seeds now follow the env's step counter
            continue
        if group == "obs":
            target = obs[name]
        else:
            target = getattr(holders.get(group), name, None)
        if isinstance(target, wp.array):
            if tuple(target.numpy().shape) != tuple(value.shape):
                raise ValueError(f"simulation state {key}: shape {tuple(value.shape)} does not fit {target.shape}")
            target.assign(value.detach().cpu().numpy())  # a checkpoint loaded to the GPU holds CUDA tensors
        elif isinstance(target, torch.Tensor):
            if target.shape != value.shape:
                raise ValueError(
                    f"simulation state {key}: shape {tuple(value.shape)} does not fit {tuple(target.shape)}"
                )
            target.copy_(value.to(target.device))
        else:
            raise ValueError(f"simulation state {key} has no counterpart in this env")
    env._obs = TensorDict(obs, batch_size=[env.num_envs], device=env.device)
