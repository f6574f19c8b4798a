"""Which code produced a result: the git commit of the checkout, flagged where its files differ."""

from __future__ import annotations

import subprocess
from pathlib import Path

_ROOT = Path(__file__).resolve().parent


def git_commit(cwd: Path | str | None = None) -> str:
    """Short commit of the checkout at ``cwd`` (default: the package's own), with ``-dirty`` when tracked
    files differ from it (a copy whose history lags its files reads so); ``"unknown"`` outside git."""
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=7", "--exclude=*"],  # a hash, never a tag name
            capture_output=True,
            text=True,
            check=True,
            cwd=_ROOT if cwd is None else cwd,
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return out.stdout.strip() or "unknown"
