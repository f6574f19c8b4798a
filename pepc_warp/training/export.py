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
    PPO: the actor only) to ``out_dir`` and a ``manifest.json``; returns it. A map the exporter
    cannot express (the full mass matrix's Cholesky solve) is listed with the reason, not written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    gen = torch.Generator().manual_seed(seed)

    def rand(*shape):
        return torch.randn(batch, *shape, generator=gen)

    jobs: list[tuple[str, nn.Module, dict[str, torch.Tensor], str]] = []
    actor = alg.get_policy().as_onnx().to("cpu").eval()
    (obs,) = actor.get_dummy_inputs()
    jobs.append(("actor", actor, {"obs": rand(obs.shape[-1])}, "actions"))
    if hasattr(alg, "dreamer"):
        enc = _cpu(alg.encoder)
        jobs.append(("encoder", enc, {"obs_history": rand(enc.net.in_dim)}, "z_hat"))
        dreamer = _cpu(alg.dreamer)
        jobs.append(("dreamer_policy", dreamer.policy_net, {"z": rand(NZ)}, "action"))
        jobs.append(("dreamer_reward", dreamer.reward_net, {"z_u": rand(NZ + NU)}, "reward"))
        jobs.append(("dreamer_value", dreamer.value_net, {"z": rand(NZ)}, "value"))
        variants = {alg.dreamer_cfg.dynamics: dreamer.dynamics}
        variants.update({k: _cpu(m) for k, m in alg.extra_dynamics.items()})
        for name, dyn in variants.items():
            jobs.append((f"dynamics_{name}_step", _Call(dyn, dyn.step), {"z": rand(NZ), "u": rand(NU)}, "z_next"))
            if hasattr(dyn, "inverse"):
                inputs = {"q": rand(NQ), "qdot": rand(NQ), "qddot": rand(NQ)}
                jobs.append((f"dynamics_{name}_inverse", _Call(dyn, dyn.inverse), inputs, "tau"))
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
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return manifest


def _cpu(module: nn.Module) -> nn.Module:
    import copy

    return copy.deepcopy(module).to("cpu").float().eval()
