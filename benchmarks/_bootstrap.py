"""The one bootstrap of ``benchmarks/``: import pepc_warp from a plain source tree where it is not
installed (a bare GPU machine), and load ``scripts/bench_planner.py``'s timing helpers.

A benchmark imports it first (``import _bootstrap``; the script's folder is on ``sys.path``). The
tree is this checkout, or ``$PEPC_WARP_TREE`` (``aot_cache.py`` sets it for an earlier commit's
tree). Run as a program it runs another script after the same set-up:

  python benchmarks/_bootstrap.py scripts/bench_planner.py --out bench_out
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import runpy
import sys
from pathlib import Path

ROOT = Path(os.environ.get("PEPC_WARP_TREE") or Path(__file__).parents[1]).resolve()
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp_cache"))


def use_tree(tree: Path) -> None:
    """Import ``pepc_warp`` from the source tree ``tree``, whose ``kernels/`` and ``terrains/``
    install as ``pepc_warp.kernels`` and ``pepc_warp.terrains``."""
    sys.path.insert(0, str(tree))
    import pepc_warp

    pepc_warp.__path__.append(str(tree))


if "PEPC_WARP_TREE" in os.environ:
    use_tree(ROOT)
else:
    try:
        import pepc_warp.kernels  # noqa: F401
    except ImportError:
        use_tree(ROOT)


def load_script(path: Path, name: str | None = None):
    """The module of the Python file ``path`` (once per name), e.g. a script of ``scripts/``."""
    name = name or Path(path).stem
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def positive_ints(text: str) -> tuple[int, ...]:
    """argparse type of the studies' network widths: comma-separated positive integers, e.g. ``256,256``."""
    try:
        out = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not out or min(out) < 1:
        raise argparse.ArgumentTypeError(f"widths must be positive, got {text!r}")
    return out


def bench_planner():
    """``scripts/bench_planner.py``: the planner benchmark's timing helpers and sizes."""
    return load_script(ROOT / "scripts" / "bench_planner.py")


if __name__ == "__main__":
    sys.argv = sys.argv[1:]
    runpy.run_path(sys.argv[0], run_name="__main__")
