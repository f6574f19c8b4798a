"""Launches of one evaluation of the inverse planner (one CEM iteration's samples and returns), by kernel
(and with --step those of one whole control step, stage by stage).

Counts every Warp launch and every PyTorch product or copy (the cuBLAS path's GEMMs run through
``torch.mm``/``torch.addmm``) while ``InverseDynamicsPlanner._sample_and_evaluate`` runs once (it
draws the samples inside F), after one whole control step has compiled everything. On the CPU the
cuBLAS path's launch sequence is the one CUDA runs (only the streams differ), so launch cuts can be
counted without a GPU; on a GPU, ``planner_studies.py --studies kernels`` gives the kernels' times.

  python benchmarks/count_launches.py                                   # paper sizes, CPU
  python benchmarks/count_launches.py --hidden 16 16 --horizon 3        # small and quick
  python benchmarks/count_launches.py --step                            # and one whole control step
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import sys

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
import numpy as np
import torch
import warp as wp

from pepc_warp.kernels.mlp import PRECISIONS
from pepc_warp.planning import InverseDynamicsPlanner, PlannerConfig, random_networks, warp_networks


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--horizon", type=int, default=16)
    p.add_argument("--robots", type=int, default=1)
    p.add_argument("--precision", default="float16", choices=PRECISIONS)
    p.add_argument("--device", default="cpu", help="Warp device (default: cpu)")
    p.add_argument("--step", action="store_true", help="also count one whole control step, stage by stage")
    return p.parse_args(argv)


@contextlib.contextmanager
def _counting(record):
    """Every Warp launch and PyTorch product or copy calls ``record(name)`` inside the block."""
    real = {"launch": wp.launch, "launch_tiled": wp.launch_tiled}
    real_torch = {"mm": torch.mm, "addmm": torch.addmm}
    real_copy = torch.Tensor.copy_

    def warp_counter(name):
        def launch(kernel, *args, **kwargs):
            record("warp:" + kernel.key)
            return real[name](kernel, *args, **kwargs)

        return launch

    def torch_counter(name):
        def op(*args, **kwargs):
            record("torch." + name)
            return real_torch[name](*args, **kwargs)

        return op

    def copy_(self, *args, **kwargs):
        record("torch.copy_")
        return real_copy(self, *args, **kwargs)

    try:
        wp.launch, wp.launch_tiled = warp_counter("launch"), warp_counter("launch_tiled")
        torch.mm, torch.addmm = torch_counter("mm"), torch_counter("addmm")
        torch.Tensor.copy_ = copy_
        yield
    finally:
        wp.launch, wp.launch_tiled = real["launch"], real["launch_tiled"]
        torch.mm, torch.addmm = real_torch["mm"], real_torch["addmm"]
        torch.Tensor.copy_ = real_copy


def count_evaluation(planner: InverseDynamicsPlanner) -> collections.Counter:
    """Launches of one ``planner._sample_and_evaluate()`` (iteration 0's draw) by name
    (``warp:<kernel>``, ``torch.mm``, ...)."""
    counts = collections.Counter()
    with _counting(lambda name: counts.update((name,))):
        planner._sample_and_evaluate(planner._draw(0))
    return counts


STAGES = ("_dreamer_rollout", "_sample_and_evaluate", "_refit", "_command")
"""The planner's stages counted apart by :func:`count_step` (the rest of a step counts as ``other``)."""


def count_step(planner: InverseDynamicsPlanner) -> dict[str, collections.Counter]:
    """Launches of one whole control step (``planner._control_step()``), by stage (the
    :data:`STAGES` without their underscore, summed over the CEM iterations, and ``other``), then by
    name. Two stages launch differently on CUDA: the Dreamer rollout (one grid launch for up to 64
    robots) and the elites (below 2^14 items the weights are computed inside the refit: two
    launches per iteration, where the CPU's thread-per-item kernels take three)."""
    stages = collections.defaultdict(collections.Counter)
    current = ["other"]
    for name in STAGES:
        real, stage = getattr(planner, name), name.strip("_")

        def staged(*args, _real=real, _name=stage, **kwargs):
            before, current[0] = current[0], _name
            try:
                return _real(*args, **kwargs)
            finally:
                current[0] = before

        setattr(planner, name, staged)  # on the instance, removed below
    try:
        with _counting(lambda name: stages[current[0]].update((name,))):
            planner._control_step()
    finally:
        for name in STAGES:
            delattr(planner, name)
    return dict(stages)


def main(argv=None) -> int:
    args = parse_args(argv)
    device = wp.get_device(args.device)
    nets = warp_networks(random_networks(hidden=tuple(args.hidden), mass_kind="full", seed=0), device)
    cfg = PlannerConfig(horizon=args.horizon, precision=args.precision, use_graph=False)
    planner = InverseDynamicsPlanner(nets, cfg, args.robots, device)
    z = np.zeros((args.robots, 36), dtype=np.float32)
    z[:, 2] = 0.3
    planner.plan(z)  # compiles every module and sizes every temporary
    counts = count_evaluation(planner)
    print(f"launches of one evaluation: {sum(counts.values())} (H={args.horizon}, B={args.robots}, "
          f"{planner.points} points, hidden {args.hidden}, {args.precision}, {device})")  # fmt: skip
    for name, n in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])):
        print(f"  {n:4d}  {name}")
    if args.step:
        stages = count_step(planner)
        total = sum(sum(c.values()) for c in stages.values())
        mode = "the grid rollout" if planner._grid else "layer by layer"
        print(f"launches of one control step: {total} ({planner.config.iterations} CEM iterations; the Dreamer "
              f"rollout as {mode} on {device}, one grid launch on CUDA for up to 64 robots)")  # fmt: skip
        for stage, c in stages.items():
            print(f"  {sum(c.values()):4d}  {stage}: " + ", ".join(f"{n} {k}" for k, n in c.most_common()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
