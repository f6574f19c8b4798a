"""The controller's networks from ONNX exports (``pepc_warp.training.export``), run by onnxruntime:
no checkpoint, no training code, no rsl-rl. Policy mode only: the Warp planners copy the weights
of the PyTorch modules."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from pepc_warp.envs.observations import POLICY_OBS_DIM
from pepc_warp.models.dreamer import PDTorqueModel, actor_inputs, dream_rollout

DEPLOY_FILE = "deploy.json"
"""What a controller needs beside the networks: the actor's groups, history length, dream horizon,
actuator model (written by :func:`~pepc_warp.training.export.export_modules`)."""
MANIFEST_FILE = "manifest.json"
"""Every exported network: file, input names, output name, error to PyTorch, or why it is missing."""


class _Session:
    """One exported network: torch tensors in and out, onnxruntime on the CPU in between."""

    def __init__(self, folder: Path, manifest: dict, name: str):
        import onnxruntime as ort

        entry = manifest.get(name)
        if entry is None or not entry.get("file"):
            why = "not in the manifest" if entry is None else entry.get("skipped", "not exported")
            raise ValueError(f"{folder} has no ONNX export of {name!r} ({why})")
        self.inputs = entry["inputs"]
        self.session = ort.InferenceSession(str(folder / entry["file"]), providers=["CPUExecutionProvider"])

    def __call__(self, *tensors: torch.Tensor) -> torch.Tensor:
        device = tensors[0].device
        feed = {n: t.detach().to("cpu", torch.float32).numpy() for n, t in zip(self.inputs, tensors, strict=True)}
        return torch.from_numpy(np.asarray(self.session.run(None, feed)[0])).to(device)


class _OnnxDreamer:
    """Algorithm 1 over the exported Dreamer policy and dynamics step, with the PD actuator model."""

    def __init__(self, policy: _Session, step: _Session, actuator: PDTorqueModel):
        self.policy, self.step, self.actuator = policy, step, actuator

    def dream_step(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        u = self.actuator(z, a)
        return self.step(z, u), u

    def dream(self, z: torch.Tensor, horizon: int, heading_frame: bool = False):
        return dream_rollout(self.policy, self.dream_step, z, horizon, heading_frame)


class OnnxModels:
    """The expert actor, the encoder and the Dreamer's dream from a folder of ONNX exports
    (``manifest.json`` + ``deploy.json``, as :func:`~pepc_warp.training.export.export_trained` and
    training's ``onnx/`` write them); a :class:`~pepc_warp.deploy.ControllerModels`."""

    def __init__(self, folder: str | Path, device="cpu"):
        self.folder = folder = Path(folder)
        for name in (MANIFEST_FILE, DEPLOY_FILE):
            if not (folder / name).is_file():
                raise FileNotFoundError(f"{folder / name} not found: not a folder of ONNX exports with deploy data")
        manifest = json.loads((folder / MANIFEST_FILE).read_text())
        meta = json.loads((folder / DEPLOY_FILE).read_text())
        self.meta = meta
        self.device = torch.device(device)
        self.groups = tuple(meta["actor_groups"])
        self.action_scale = float(meta["action_scale"])
        self.dream_horizon = int(meta["dream_horizon"])
        self.history_length = int(meta.get("history_length", 1))
        self._actor = _Session(folder, manifest, "actor")
        self._encoder = self._dreamer = None
        if self.dream_horizon > 0:
            if int(meta["obs_dim"]) != POLICY_OBS_DIM:
                raise ValueError(f"the encoder reads {meta['obs_dim']}-wide observations, not {POLICY_OBS_DIM}")
            act = meta["actuator"]
            actuator = PDTorqueModel(kp=act["kp"], kd=act["kd"], default_joint_pos=act["default_joint_pos"],
                                     torque_limit=act["torque_limit"], action_scale=act["action_scale"])  # fmt: skip
            self._encoder = _Session(folder, manifest, "encoder")
            step = _Session(folder, manifest, f"dynamics_{meta['dreamer_dynamics']}_step")
            self._dreamer = _OnnxDreamer(_Session(folder, manifest, "dreamer_policy"), step, actuator)

    @torch.no_grad()
    def dream_groups(self, history: torch.Tensor) -> dict[str, torch.Tensor]:
        if self._dreamer is None:
            return {}
        z_hat, dream = actor_inputs(self._encoder, self._dreamer, history, self.dream_horizon)
        return {"z_hat": z_hat, "dream": dream}

    @torch.no_grad()
    def act(self, groups: dict[str, torch.Tensor]) -> torch.Tensor:
        return self._actor(torch.cat([groups[g] for g in self.groups], dim=-1))
