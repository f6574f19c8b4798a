"""Load a script of ``scripts/`` or ``benchmarks/`` as a module (neither folder is installed)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))  # where benchmarks/ find their one bootstrap


def load(relative: str):
    """The module of ``ROOT / relative`` (e.g. ``"benchmarks/bench_dreamer.py"``), run afresh and
    registered under its file's name (dataclasses look their module up)."""
    path = ROOT / relative
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    return module
