"""Fill a Warp kernel cache with sm_90 cubins (H100 / H200) on a machine without a GPU.

Runs one benchmark script (in ``benchmarks/`` or ``scripts/``) of a source tree (this checkout, or
an earlier commit's tree from ``benchmarks/gpu_ab.sh prepare``) on the CPU, so that its generic
kernels get the overloads a GPU run makes, builds the grid rollout kernels (CUDA only), then
compiles every loaded Warp module for sm_90 with the NVRTC in Warp's wheel into ``WARP_CACHE_PATH``.
A GPU run that finds a module there with the same hash loads the cubin instead of compiling it.
Modules whose overloads a CUDA run makes in another order or set hash differently and still compile
there.

  WARP_CACHE_PATH=.ab/wc python benchmarks/aot_cache.py --tree . bench_dreamer.py --robots 1 --horizons 16
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

ARCH = 90
"""The benchmarks' GPUs (H100 / H200)."""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tree", type=Path, default=Path("."), help="source tree holding pepc_warp/, kernels/, ...")
    p.add_argument("script", help="benchmark in <tree>/benchmarks/ or <tree>/scripts/ to run on the CPU (--device cpu)")
    p.add_argument("--all-modules", action="store_true", help="also compile imported modules the run never launched")
    p.add_argument("args", nargs=argparse.REMAINDER, help="the benchmark's arguments (--out defaults to a temp folder)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    tree = args.tree.resolve()
    script = next(
        (tree / d / args.script for d in ("benchmarks", "scripts") if (tree / d / args.script).is_file()), None
    )
    if script is None:
        raise SystemExit(f"aot_cache: no benchmark {args.script} in {tree}/benchmarks or {tree}/scripts")
    os.environ["PEPC_WARP_TREE"] = str(tree)
    import _bootstrap

    import pepc_warp

    if Path(pepc_warp.__file__).resolve().parent != tree / "pepc_warp":
        raise SystemExit(f"aot_cache: imported {pepc_warp.__file__}, not the tree's pepc_warp")
    import tempfile

    import warp as wp
    from warp._src import context

    if ARCH not in wp.get_cuda_supported_archs():
        raise SystemExit(f"aot_cache: this Warp build cannot compile for sm_{ARCH}")
    bench_args = list(args.args)
    if "--out" not in bench_args and '"--out"' in script.read_text():  # scripts without --out (train.py) go as given
        bench_args += ["--out", tempfile.mkdtemp(prefix="aot_cache_")]
    bench = _bootstrap.load_script(script, "aot_bench")
    rc = bench.main(bench_args + ["--device", "cpu"])
    if rc not in (0, None):
        raise SystemExit(f"aot_cache: {args.script} returned {rc}")

    from pepc_warp.kernels import dreamer_grid

    grid = set()  # the CUDA default's kernels, which a CPU run never launches
    for name in ("_rollout_kernel", "_stamped_rollout_kernel"):
        if hasattr(dreamer_grid, name):
            grid.add(getattr(dreamer_grid, name)(dreamer_grid.BLOCK_DIM).module.name)
    t0, compiled = time.perf_counter(), 0
    for name, module in list(context.user_modules.items()):
        if not module.kernels or name.startswith("warp."):
            continue
        if not module.execs and name not in grid and not args.all_modules:  # imported but never launched by the run
            continue
        try:
            paths = wp.compile_aot_module(module, arch=ARCH, use_ptx=False)
        except RuntimeError as e:  # a module of generic kernels that the CPU run made no overload of
            print(f"skipped {name}: {str(e).splitlines()[0]}", flush=True)
            continue
        compiled += 1
        print(f"{name}: {', '.join(p.name for p in paths)} ({time.perf_counter() - t0:.0f} s)", flush=True)
    print(f"compiled {compiled} modules for sm_{ARCH} into {wp.config.kernel_cache_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
