"""ONNX exports of a trained run (actor, encoder, every Dreamer network and dynamics map), each
checked against PyTorch with onnxruntime on random inputs."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pepc_warp.models._checks import finite_checks_enabled, set_finite_checks
from pepc_warp.robots import go1

NQ, NU, NZ = go1.NQ, go1.NU, go1.NZ
OPSET = 18


class _Call(nn.Module):
    """A module whose forward is ``fn(*inputs)`` (for maps that are methods, e.g. ``dynamics.step``)."""

    def __init__(self, owner: nn.Module, fn):
        super().__init__()
        self.owner, self.fn = owner, fn

    def forward(self, *inputs):
        return self.fn(*inputs)


def export_module(module: nn.Module, inputs: dict[str, torch.Tensor], output: str, path: Path) -> float:
    """Export ``module`` (CPU, float32) to ``path`` with a dynamic batch axis; returns the largest
    relative difference of onnxruntime's output to PyTorch's on ``inputs``."""
    import onnxruntime as ort

    names = list(inputs)
    args = tuple(inputs.values())
    axes = {n: {0: "batch"} for n in [*names, output]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module, args, str(path), input_names=names, output_names=[output],
            dynamic_axes=axes, opset_version=OPSET, dynamo=False,
        )  # fmt: skip
    with torch.no_grad():
        expected = module(*args).numpy()
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {n: t.numpy() for n, t in inputs.items()})[0]
    return float(np.abs(got - expected).max() / max(np.abs(expected).max(), 1e-6))


def export_run(alg, out_dir: str | Path, batch: int = 7, seed: int = 0) -> dict[str, dict]:
    """Write every module of a trained :class:`~pepc_warp.training.dreamer_ppo.DreamerPPO` (or plain
    PPO: the actor only) to ``out_dir`` (see :func:`export_modules`); returns the manifest."""
    has_dreamer = hasattr(alg, "dreamer")
    variants = {}
    if has_dreamer:
        variants = {alg.dreamer_cfg.dynamics: alg.dreamer.dynamics, **dict(alg.extra_dynamics.items())}
    return export_modules(
        alg.get_policy(),
        alg.encoder if has_dreamer else None,
        alg.dreamer if has_dreamer else None,
        variants,
        out_dir,
        dream_horizon=alg.dreamer_cfg.horizon if has_dreamer else 0,
        batch=batch,
        seed=seed,
    )


def export_trained(trained, out_dir: str | Path, batch: int = 7, seed: int = 0) -> dict[str, dict]:
    """Write every module of a :class:`~pepc_warp.training.shipped.TrainedGo1` to ``out_dir`` (see
    :func:`export_modules`); returns the manifest."""
    return export_modules(
        trained.actor,
        trained.encoder,
        trained.dreamer,
        trained.dynamics,
        out_dir,
        dream_horizon=trained.train_cfg.dreamer.horizon if trained.dreamer is not None else 0,
        action_scale=trained.env_cfg.action_scale,
        batch=batch,
        seed=seed,
    )


def export_modules(
    actor: nn.Module,
    encoder: nn.Module | None,
    dreamer: nn.Module | None,
    variants: dict[str, nn.Module],
    out_dir: str | Path,
    dream_horizon: int = 0,
    action_scale: float = go1.ACTION_SCALE,
    batch: int = 7,
    seed: int = 0,
) -> dict[str, dict]:
    """Write the actor (an rsl-rl ``MLPModel``, its normalizer included), the encoder, every Dreamer
    network and each variant's dynamics maps to ``out_dir`` with ``manifest.json`` (per module: file,
    inputs, output, onnxruntime's largest relative error to PyTorch) and ``deploy.json`` (the
    actor's groups, history length, dream horizon, actuator model). A map the exporter cannot
    express (the full mass matrix's Cholesky solve) is listed with the reason, not written."""
    from pepc_warp.deploy import ONNX_DEPLOY_FILE, ONNX_MANIFEST_FILE

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    gen = torch.Generator().manual_seed(seed)

    def rand(*shape):
        return torch.randn(batch, *shape, generator=gen)

    jobs: list[tuple[str, nn.Module, dict[str, torch.Tensor], str]] = []
    actor_onnx = actor.as_onnx().to("cpu").eval()
    (obs,) = actor_onnx.get_dummy_inputs()
    jobs.append(("actor", actor_onnx, {"obs": rand(obs.shape[-1])}, "actions"))
    deploy = {
        "actor_groups": list(actor.obs_groups),
        "actor_input_dim": int(obs.shape[-1]),
        "action_scale": float(action_scale),
        "dream_horizon": int(dream_horizon) if dreamer is not None else 0,
    }
    if dreamer is not None:
        enc = _cpu(encoder)
        jobs.append(("encoder", enc, {"obs_history": rand(enc.net.in_dim)}, "z_hat"))
        dreamer = _cpu(dreamer)
        jobs.append(("dreamer_policy", dreamer.policy_net, {"z": rand(NZ)}, "action"))
        jobs.append(("dreamer_reward", dreamer.reward_net, {"z_u": rand(NZ + NU)}, "reward"))
        jobs.append(("dreamer_value", dreamer.value_net, {"z": rand(NZ)}, "value"))
        for name, dyn in variants.items():
            dyn = _cpu(dyn)
            jobs.append((f"dynamics_{name}_step", _Call(dyn, dyn.step), {"z": rand(NZ), "u": rand(NU)}, "z_next"))
            if hasattr(dyn, "inverse"):
                inputs = {"q": rand(NQ), "qdot": rand(NQ), "qddot": rand(NQ)}
                jobs.append((f"dynamics_{name}_inverse", _Call(dyn, dyn.inverse), inputs, "tau"))
        act = dreamer.actuator
        deploy.update(
            history_length=enc.history_len,
            obs_dim=enc.obs_dim,
            dreamer_dynamics=next(iter(variants)) if variants else None,
            actuator={
                "kp": float(act.kp),
                "kd": float(act.kd),
                "action_scale": float(act.action_scale),
                "default_joint_pos": [float(x) for x in act.default_joint_pos],
                "torque_limit": [float(x) for x in act.torque_limit],
            },
        )
    manifest: dict[str, dict] = {}
    checks = finite_checks_enabled()
    set_finite_checks(False)  # the exporter traces the checks' host reads otherwise
    try:
        for name, module, inputs, output in jobs:
            path = out / f"{name}.onnx"
            try:
                err = export_module(module.eval(), inputs, output, path)
            except Exception as exc:  # noqa: BLE001 - report what the exporter cannot express
                path.unlink(missing_ok=True)
                manifest[name] = {"file": None, "skipped": f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"}
                continue
            manifest[name] = {"file": path.name, "inputs": list(inputs), "output": output, "max_rel_error": err}
    finally:
        set_finite_checks(checks)
    (out / ONNX_MANIFEST_FILE).write_text(json.dumps(manifest, indent=2))
    (out / ONNX_DEPLOY_FILE).write_text(json.dumps(deploy, indent=2))
    return manifest


def _cpu(module: nn.Module) -> nn.Module:
    import copy

    return copy.deepcopy(module).to("cpu").float().eval()
