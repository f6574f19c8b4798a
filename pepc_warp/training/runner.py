"""The rsl-rl runner for pepc-warp: ``OnPolicyRunner`` plus env state in checkpoints."""

from __future__ import annotations

from pathlib import Path

import torch
from rsl_rl.runners import OnPolicyRunner


class Go1Runner(OnPolicyRunner):
    """Saves the env's persistent state (e.g. the terrain curriculum levels) with every checkpoint."""

    def save(self, path: str, infos: dict | None = None) -> None:
        infos = dict(infos or {})
        if hasattr(self.env, "state_dict"):
            infos["env_state"] = self.env.state_dict()
        super().save(path, infos)

    def load(
        self,
        path: str,
        load_cfg: dict | None = None,
        strict: bool = True,
        map_location: str | None = None,
        load_env_state: bool = True,
    ):
        """Load a checkpoint; ``load_env_state=False`` keeps the env's own state (e.g. for play)."""
        file = Path(path)
        if not file.is_file():
            raise FileNotFoundError(f"checkpoint {file} does not exist")
        try:
            infos = super().load(str(file), load_cfg, strict, map_location or self.device)
        except Exception as err:  # noqa: BLE001 - unpickling raises many types for a bad file
            raise ValueError(f"checkpoint {file} could not be loaded (corrupt or from another model): {err}") from err
        if load_env_state and isinstance(infos, dict) and "env_state" in infos and hasattr(self.env, "load_state_dict"):
            self.env.load_state_dict(infos["env_state"])
        return infos


def load_checkpoint_file(path: str | Path) -> dict:
    """Read a training checkpoint with a clear error for missing or corrupt files."""
    file = Path(path)
    if not file.is_file():
        raise FileNotFoundError(f"checkpoint {file} does not exist")
    try:
        data = torch.load(file, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001
        raise ValueError(f"checkpoint {file} is corrupt or not a torch checkpoint: {err}") from err
    if not isinstance(data, dict) or "actor_state_dict" not in data:
        raise ValueError(f"{file} is not an rsl-rl checkpoint (no actor_state_dict)")
    return data
