"""Launches of one evaluation of the inverse planner (one CEM iteration's samples and returns), by kernel.

Counts every Warp launch and every PyTorch product or copy (the cuBLAS path's GEMMs run through
``torch.mm``/``torch.addmm``) while ``InverseDynamicsPlanner._sample_and_evaluate`` runs once (it
draws the samples inside F), after one whole control step has compiled everything. On the CPU the
cuBLAS path's launch sequence is the one CUDA runs (only the streams differ), so launch cuts can be
counted without a GPU; on a GPU, ``bench_planner.py --kernel-profile`` gives the kernels' times.

  python scripts/count_launches.py                                   # paper sizes, CPU
  python scripts/count_launches.py --hidden 16 16 --horizon 3        # small and quick
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp_cache"))
try:  # a plain source checkout (no `pip install -e .`)
    import pepc_warp.kernels  # noqa: F401
except ImportError:
    sys.path.insert(0, str(ROOT))
    import pepc_warp

    pepc_warp.__path__.append(str(ROOT))  # kernels/ installs as pepc_warp.kernels

import torch  # noqa: E402
import warp as wp  # noqa: E402

from pepc_warp.kernels.mlp import PRECISIONS  # noqa: E402
from pepc_warp.planning import InverseDynamicsPlanner, PlannerConfig, random_networks, warp_networks  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--horizon", type=int, default=16)
    p.add_argument("--robots", type=int, default=1)
    p.add_argument("--precision", default="float16", choices=PRECISIONS)
    p.add_argument("--gemm", default="cublas", choices=("cublas", "tile"))
    p.add_argument("--device", default="cpu", help="Warp device (default: cpu)")
    return p.parse_args(argv)


def count_evaluation(planner: InverseDynamicsPlanner) -> collections.Counter:
    """Launches of one ``planner._sample_and_evaluate()`` (iteration 0's draw) by name
    (``warp:<kernel>``, ``torch.mm``, ...)."""
    counts = collections.Counter()
    real = {"launch": wp.launch, "launch_tiled": wp.launch_tiled}
    real_torch = {"mm": torch.mm, "addmm": torch.addmm}
    real_copy = torch.Tensor.copy_

    def warp_counter(name):
        def launch(kernel, *args, **kwargs):
            counts["warp:" + kernel.key] += 1
            return real[name](kernel, *args, **kwargs)

        return launch

    def torch_counter(name):
        def op(*args, **kwargs):
            counts["torch." + name] += 1
            return real_torch[name](*args, **kwargs)

        return op

    def copy_(self, *args, **kwargs):
        counts["torch.copy_"] += 1
        return real_copy(self, *args, **kwargs)

    try:
        wp.launch, wp.launch_tiled = warp_counter("launch"), warp_counter("launch_tiled")
        torch.mm, torch.addmm = torch_counter("mm"), torch_counter("addmm")
        torch.Tensor.copy_ = copy_
        planner._sample_and_evaluate(planner._draw(0))
    finally:
        wp.launch, wp.launch_tiled = real["launch"], real["launch_tiled"]
        torch.mm, torch.addmm = real_torch["mm"], real_torch["addmm"]
        torch.Tensor.copy_ = real_copy
    return counts


def main(argv=None) -> int:
    args = parse_args(argv)
    device = wp.get_device(args.device)
    nets = warp_networks(random_networks(hidden=tuple(args.hidden), mass_kind="full", seed=0), device)
    cfg = PlannerConfig(horizon=args.horizon, precision=args.precision, gemm=args.gemm, use_graph=False)
    planner = InverseDynamicsPlanner(nets, cfg, args.robots, device)
    z = np.zeros((args.robots, 36), dtype=np.float32)
    z[:, 2] = 0.3
    planner.plan(z)  # compiles every module and sizes every temporary
    counts = count_evaluation(planner)
    print(f"launches of one evaluation: {sum(counts.values())} (H={args.horizon}, B={args.robots}, "
          f"{planner.points} points, hidden {args.hidden}, {args.precision} on {args.gemm}, {device})")  # fmt: skip
    for name, n in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])):
        print(f"  {n:4d}  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
