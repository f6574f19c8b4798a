"""Trained Go1 models as small float32 files with a card, and one loader for them and for run checkpoints.

:func:`ship_checkpoint` writes a training checkpoint (``model_<it>.pt`` with ``config.json``
beside it) as ``policy.pt`` (actor, critic, their normalizers), ``encoder.pt``, ``dreamer.pt``
(the Dreamer: dynamics, policy, reward, value), ``dynamics_<variant>.pt`` for every extra variant,
``config.json`` and ``card.json``, without optimizer state. :func:`load_trained` builds every
module from either form (a shipped file must match its SHA-256 on the card); with no path it loads
the checkpoint shipped in the package. :func:`save_trained` writes loaded (and changed) modules in
the same form, with ``planner_<variant>.pt`` for each planner model trained apart from the dream.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import time
from pathlib import Path

import torch
from torch import nn

from pepc_warp.envs.observations import POLICY_OBS_DIM
from pepc_warp.robots import go1

SHIPPED_DIR = Path(__file__).resolve().parents[1] / "assets" / "checkpoints" / "go1"
"""The trained models that ship with the package (``load_trained()`` with no path)."""
CARD = "card.json"
POLICY_FILE = "policy.pt"
ENCODER_FILE = "encoder.pt"
DREAMER_FILE = "dreamer.pt"


def _float32_cpu(state: dict) -> dict:
    """A state dict with floating tensors as float32, every tensor on the CPU and owning its storage."""
    return {
        k: (v.detach().to("cpu", torch.float32) if v.is_floating_point() else v.detach().cpu()).clone()
        for k, v in state.items()
    }


def _obs_dims(data: dict, rsl: dict, history_length: int) -> dict[str, int]:
    """Width of every observation group the models read (from the checkpoint, else from the weights)."""
    infos = data.get("infos") or {}
    if "obs_dims" in infos:
        return {k: int(v) for k, v in infos["obs_dims"].items()}
    dims: dict[str, int] = {"history": history_length * POLICY_OBS_DIM}
    for model, key in (("actor", "actor_state_dict"), ("critic", "critic_state_dict")):
        groups = rsl["obs_groups"][model]
        total = int(data[key]["mlp.0.weight"].shape[1])
        known = {
            "z_hat": go1.NZ,
            "dream": go1.NZ * rsl["algorithm"].get("dreamer", {}).get("config", {}).get("horizon", 0),
        }
        rest = [g for g in groups if g not in known]
        if len(rest) != 1:
            raise ValueError(f"cannot tell the widths of the {model}'s groups {groups} from its weights")
        dims.update({g: known[g] for g in groups if g in known})
        dims[rest[0]] = total - sum(known[g] for g in groups if g in known)
    return dims


@dataclasses.dataclass
class TrainedGo1:
    """Every trained module of one run, in eval mode, with the run's configuration."""

    card: dict
    """What the models are: iterations, env steps, terrain level, losses, device, commit, files."""
    env_cfg: object
    """The run's :class:`~pepc_warp.envs.Go1EnvConfig`."""
    train_cfg: object
    """The run's :class:`~pepc_warp.training.TrainConfig`."""
    actor: nn.Module
    """rsl-rl ``MLPModel``: ``actor(obs)`` is the deterministic action for a TensorDict of groups."""
    critic: nn.Module
    encoder: nn.Module | None
    dreamer: nn.Module | None
    """The :class:`~pepc_warp.models.dreamer.Dreamer` whose dreams fed the actor (``None``: plain PPO)."""
    dynamics: dict[str, nn.Module]
    """Every trained dynamics variant by name, the Dreamer's own first."""
    planner_dynamics: dict[str, nn.Module] = dataclasses.field(default_factory=dict)
    """Models the planners use in place of ``dynamics[v]``: trained further apart from the Dreamer,
    whose dream feeds the actor and so stays as the actor was trained with it
    (``scripts/finetune_dynamics.py``); empty for a training run's models."""

    @property
    def variants(self) -> tuple[str, ...]:
        return tuple(self.dynamics)

    def planning_dynamics(self, variant: str) -> nn.Module:
        """The model the planner of ``variant`` rolls out and inverts."""
        return self.planner_dynamics.get(variant, self.dynamics[variant])

    def make_env(self, env_cfg=None, **overrides):
        """A :class:`~pepc_warp.envs.Go1Env` of ``env_cfg`` (default: the run's settings; ``overrides``
        replace fields, e.g. ``num_envs``, ``device``), wrapped so that its observations carry the
        Dreamer's groups computed by these modules."""
        from pepc_warp.envs import Go1Env
        from pepc_warp.training.dream_observations import DreamObservations

        env = Go1Env(dataclasses.replace(env_cfg or self.env_cfg, **overrides))
        if self.dreamer is None:
            return env
        wrapped = DreamObservations(env, self.train_cfg.dreamer.horizon, cuda_graph=self.train_cfg.dreamer.cuda_graph)
        wrapped.attach(self.encoder.to(env.device), self.dreamer.to(env.device))
        return wrapped

    def to(self, device) -> TrainedGo1:
        for m in (self.actor, self.critic, self.encoder, self.dreamer, *self.dynamics.values(),
                  *self.planner_dynamics.values()):  # fmt: skip
            if m is not None:
                m.to(device)
        return self


def config_of(path: Path) -> dict:
    """The run's ``config.json`` beside a checkpoint or in a shipped folder."""
    cfg_file = path / "config.json" if path.is_dir() else path.parent / "config.json"
    if not cfg_file.is_file():
        raise FileNotFoundError(f"{cfg_file} not found: the models need their run's config.json")
    return json.loads(cfg_file.read_text())


def read_checkpoint(path: Path) -> dict:
    """The module state dicts of a shipped folder or of a training checkpoint, as one dict."""
    from pepc_warp.training.runner import load_checkpoint_file

    if path.is_file():
        return load_checkpoint_file(path)
    if not (path / CARD).is_file():
        raise FileNotFoundError(f"{path} holds no {CARD}: not a shipped checkpoint (name a model_<it>.pt instead)")

    card = json.loads((path / CARD).read_text())

    def read(name: str):
        file = path / name
        if not file.is_file():
            raise FileNotFoundError(f"{file} is missing from the shipped checkpoint")
        want = card.get("files", {}).get(name, {}).get("sha256")
        if want is not None and hashlib.sha256(file.read_bytes()).hexdigest() != want:
            raise ValueError(f"{file} does not match its SHA-256 in {CARD}: changed or corrupt since it was shipped")
        try:
            return torch.load(file, map_location="cpu", weights_only=True)
        except Exception as err:  # noqa: BLE001 - unpickling raises many types for a bad file
            raise ValueError(f"{file} is corrupt or not a state dict: {err}") from err

    data = read(POLICY_FILE)
    data["infos"] = {"obs_dims": card["obs_dims"]}
    if card.get("variants"):
        data["encoder_state_dict"] = read(ENCODER_FILE)
        data["dreamer_state_dict"] = read(DREAMER_FILE)
        data["extra_dynamics_state_dict"] = {
            f"{v}.{k}": t for v in card["variants"][1:] for k, t in read(f"dynamics_{v}.pt").items()
        }
        data["planner_dynamics_state_dict"] = {v: read(planner_file(v)) for v in card.get("planner_dynamics", [])}
    return data


def planner_file(variant: str) -> str:
    """The shipped file of ``variant``'s planner model (:attr:`TrainedGo1.planner_dynamics`)."""
    return f"planner_{variant}.pt"


def load_trained(path: str | Path | None = None, device: str = "cpu") -> TrainedGo1:
    """Every trained module of a shipped folder (default: the package's) or of a ``model_<it>.pt``."""
    from tensordict import TensorDict

    from pepc_warp.config import from_dict
    from pepc_warp.envs import Go1EnvConfig
    from pepc_warp.models.frames import ignore_heading_inputs
    from pepc_warp.training.dreamer_ppo import build_modules
    from pepc_warp.training.ppo_config import to_rsl_rl_dict
    from pepc_warp.training.runner import train_config_from_saved

    path = Path(path) if path is not None else SHIPPED_DIR
    if not path.exists():
        raise FileNotFoundError(f"trained models {path} do not exist")
    saved = config_of(path)
    env_cfg = from_dict(Go1EnvConfig, {**saved["env"], "device": device})
    train_cfg = train_config_from_saved(saved["train"])
    rsl = to_rsl_rl_dict(train_cfg, env_cfg)
    data = read_checkpoint(path)
    dims = _obs_dims(data, rsl, env_cfg.history_length)
    obs = TensorDict({k: torch.zeros(1, d) for k, d in dims.items()}, batch_size=[1])

    def mlp(cfg: dict, model: str, out_dim: int) -> nn.Module:
        from rsl_rl.utils import resolve_callable

        kw = {k: v for k, v in cfg.items() if k != "class_name"}
        return resolve_callable(f"rsl_rl.models:{cfg['class_name']}")(obs, rsl["obs_groups"], model, out_dim, **kw)

    actor, critic = mlp(rsl["actor"], "actor", go1.NU), mlp(rsl["critic"], "critic", 1)
    try:
        actor.load_state_dict(data["actor_state_dict"])
        critic.load_state_dict(data["critic_state_dict"])
        encoder = dreamer = None
        dynamics: dict[str, nn.Module] = {}
        planner_dynamics: dict[str, nn.Module] = {}
        if train_cfg.dreamer.enabled:
            encoder, dreamer, extra = build_modules(rsl["algorithm"]["dreamer"], dims["history"])
            encoder.load_state_dict(data["encoder_state_dict"])
            dreamer.load_state_dict(data["dreamer_state_dict"])
            extra.load_state_dict(data["extra_dynamics_state_dict"])
            dynamics = {train_cfg.dreamer.dynamics: dreamer.dynamics, **dict(extra.items())}
            ignore_heading_inputs(dreamer, *extra.values())  # runs fit before constant inputs were ignored
            for v, state in data.get("planner_dynamics_state_dict", {}).items():
                if v not in dynamics:
                    raise KeyError(f"a planner model for {v!r}, which the run did not train")
                planner_dynamics[v] = copy.deepcopy(dynamics[v])
                planner_dynamics[v].load_state_dict(state)
    except (KeyError, RuntimeError) as err:
        raise ValueError(f"{path} does not match its config.json: {err}") from err
    if path.is_dir():
        card = json.loads((path / CARD).read_text())
    else:  # a run checkpoint: its iteration count as a shipped card would give it
        card = {"source": str(path), "obs_dims": dims}
        if "iter" in data:
            card["iterations"] = int(data["iter"]) + 1
    trained = TrainedGo1(card, env_cfg, train_cfg, actor, critic, encoder, dreamer, dynamics, planner_dynamics)
    trained.to(device)
    for m in (actor, critic, encoder, dreamer, *dynamics.values(), *planner_dynamics.values()):
        if m is not None:
            m.eval()
    return trained


def _write_files(out: Path, files: dict[str, dict], saved: dict) -> dict[str, dict]:
    """Save each state dict of ``files`` under its name in ``out`` and the run's config as
    ``config.json``; returns each file's size and SHA-256 for the card."""
    written = {}
    for name, state in files.items():
        torch.save(state, out / name)
        blob = (out / name).read_bytes()
        written[name] = {"bytes": len(blob), "sha256": hashlib.sha256(blob).hexdigest()}
    (out / "config.json").write_text(json.dumps(saved, indent=2))
    return written


def ship_checkpoint(checkpoint: str | Path, out_dir: str | Path, card: dict | None = None) -> dict:
    """Write ``checkpoint`` (a training ``model_<it>.pt``) as shipped files in ``out_dir``; returns the card.

    ``card`` adds fields to the card (e.g. terrain level reached, losses, device); the card always
    holds the iteration, env steps, variants, observation widths, and each file's size and SHA-256.
    """
    from pepc_warp.training.ppo_config import to_rsl_rl_dict
    from pepc_warp.training.runner import load_checkpoint_file, train_config_from_saved

    checkpoint, out = Path(checkpoint), Path(out_dir)
    data = load_checkpoint_file(checkpoint)
    saved = config_of(checkpoint)
    train_cfg = train_config_from_saved(saved["train"])
    from pepc_warp.config import from_dict
    from pepc_warp.envs import Go1EnvConfig

    env_cfg = from_dict(Go1EnvConfig, saved["env"])
    rsl = to_rsl_rl_dict(train_cfg, env_cfg)
    out.mkdir(parents=True, exist_ok=True)
    files = {POLICY_FILE: {k: _float32_cpu(data[k]) for k in ("actor_state_dict", "critic_state_dict")}}
    variants: list[str] = []
    if train_cfg.dreamer.enabled:
        variants = list(train_cfg.dreamer.variants)
        files[ENCODER_FILE] = _float32_cpu(data["encoder_state_dict"])
        files[DREAMER_FILE] = _float32_cpu(data["dreamer_state_dict"])
        extra = data["extra_dynamics_state_dict"]
        for v in variants[1:]:
            own = {k[len(v) + 1 :]: t for k, t in extra.items() if k.startswith(v + ".")}
            files[f"dynamics_{v}.pt"] = _float32_cpu(own)
    written = _write_files(out, files, saved)
    iteration = int(data.get("iter", 0))
    full = {
        "robot": "go1",
        "iterations": iteration + 1,
        "env_steps": (iteration + 1) * train_cfg.num_steps_per_env * env_cfg.num_envs,
        "num_envs": env_cfg.num_envs,
        "terrain": "flat" if env_cfg.terrain is None else "grid",
        "variants": variants,
        "obs_dims": _obs_dims(data, rsl, env_cfg.history_length),
        "source_checkpoint": checkpoint.name,
        **({"init_from": saved["init_from"]} if "init_from" in saved else {}),
        "shipped": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        **(card or {}),
        "files": written,
    }
    (out / CARD).write_text(json.dumps(full, indent=2))
    return full


def save_trained(
    trained: TrainedGo1, out_dir: str | Path, source: str | Path | None = None, card: dict | None = None
) -> dict:
    """Write ``trained``'s modules as a shipped folder (the files of :func:`ship_checkpoint`); returns the card.

    ``source`` is the folder or checkpoint the models were loaded from (its ``config.json`` is
    copied; default: the shipped models). The card keeps ``trained.card``'s fields, adds
    ``card`` (e.g. what was changed and how) and records each written file's size and SHA-256.
    """
    out = Path(out_dir)
    src = Path(source) if source is not None else SHIPPED_DIR
    saved = config_of(src)
    if out.resolve() == (src if src.is_dir() else src.parent).resolve():
        raise ValueError(f"save_trained: {out} is the source folder; write the models elsewhere")
    out.mkdir(parents=True, exist_ok=True)
    files = {POLICY_FILE: {"actor_state_dict": _float32_cpu(trained.actor.state_dict()),
                           "critic_state_dict": _float32_cpu(trained.critic.state_dict())}}  # fmt: skip
    variants = list(trained.dynamics) if trained.dreamer is not None else []
    if trained.dreamer is not None:
        files[ENCODER_FILE] = _float32_cpu(trained.encoder.state_dict())
        files[DREAMER_FILE] = _float32_cpu(trained.dreamer.state_dict())
        for v in variants[1:]:
            files[f"dynamics_{v}.pt"] = _float32_cpu(trained.dynamics[v].state_dict())
        for v, model in trained.planner_dynamics.items():
            files[planner_file(v)] = _float32_cpu(model.state_dict())
    written = _write_files(out, files, saved)
    full = {**{k: v for k, v in trained.card.items() if k != "files"}, "variants": variants, **(card or {}),
            "planner_dynamics": list(trained.planner_dynamics), "files": written}  # fmt: skip
    (out / CARD).write_text(json.dumps(full, indent=2))
    return full
