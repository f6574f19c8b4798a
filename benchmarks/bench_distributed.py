#!/usr/bin/env python
"""Env steps/s of ``scripts/train.py`` on one GPU and under ``torchrun --distributed`` on K GPUs of this
host, side by side in one call, and whether every rank ended with the same modules.

    python benchmarks/bench_distributed.py --gpus 1 2 4 --num-envs 4096 --iterations 30 --out bench_dist

Each row trains a fresh run with ``--num-envs`` robots per GPU (the Dreamer with ``--dynamics`` and
``--also-train``, the ``--preset``'s settings) for ``--iterations``, one process per GPU
(``NCCL_NVLS_ENABLE=0``: NVLink multicast stays off). From rank 0's TensorBoard it reads the median
over the iterations after ``--warmup`` of the job's env steps/s (every rank's robots) and of the
iteration time; from the ranks' output, their module checksums. Writes ``<out>/bench_distributed.csv``
and prints the table with the scaling against the one-GPU row.
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
from bench_training import medians

ROOT = Path(__file__).resolve().parents[1]
CHECKSUM = re.compile(r"rank (\d+): modules identical on all (\d+) ranks \(sha256 ([0-9a-f]+)\)")


def command(gpus: int, args, log_dir: str) -> list[str]:
    train = [str(ROOT / "benchmarks" / "_bootstrap.py"), str(ROOT / "scripts" / "train.py")]
    cli = ["--num-envs", str(args.num_envs), "--max-iterations", str(args.iterations), "--preset", args.preset,
           "--dynamics", args.dynamics, "--log-dir", log_dir, "--no-export", "--no-progress",
           "--train", "checkpoint_sim_state=False", "--terrain", args.terrain]  # fmt: skip
    if args.also_train:
        cli += ["--also-train", *args.also_train]
    for override in args.train:
        cli += ["--train", override]
    if gpus == 1:
        return [sys.executable, *train, *cli, *(["--device", args.device] if args.device else [])]
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={gpus}"]
    return [*launcher, *train, "--distributed", *cli]


def run_row(gpus: int, args) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "NCCL_NVLS_ENABLE": "0"}
        cmd = command(gpus, args, tmp)
        print(f"[bench_distributed] {gpus} GPU(s): {' '.join(cmd)}", flush=True)
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=args.timeout)
        log = done.stdout + done.stderr
        (args.out / f"train_{gpus}gpu.log").write_text(log)
        if done.returncode != 0:
            raise RuntimeError(
                f"{gpus} GPU(s): exit {done.returncode}; last lines:\n" + "\n".join(log.splitlines()[-15:])
            )
        (run,) = Path(tmp).iterdir()
        row = {"gpus": gpus, "envs_per_gpu": args.num_envs, **medians(run, args.warmup)}
    sums = {int(m.group(1)): m.group(3) for m in CHECKSUM.finditer(log)}
    row["ranks_reporting"] = len(sums)
    row["modules_identical"] = gpus == 1 or (len(sums) == gpus and len(set(sums.values())) == 1)
    row["checksum"] = next(iter(sums.values()), "")
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--gpus", type=int, nargs="+", default=[1, 2], help="GPU counts, one row each (1: no torchrun)")
    p.add_argument("--num-envs", type=int, default=4096, help="robots per GPU")
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--warmup", type=int, default=5, help="iterations left out of the medians")
    p.add_argument("--preset", default="legged_gym")
    p.add_argument("--dynamics", default="ours")
    p.add_argument("--also-train", nargs="*", default=[])
    p.add_argument("--terrain", default="flat")
    p.add_argument("--train", action="append", default=[], help="train.py --train override (repeatable)")
    p.add_argument("--device", default=None, help="device of the one-GPU row only (cpu: a check of the script)")
    p.add_argument("--timeout", type=float, default=540.0, help="seconds per row")
    p.add_argument("--out", type=Path, default=Path("bench_distributed"))
    args = p.parse_args(argv)
    if args.iterations <= args.warmup or args.num_envs < 1 or min(args.gpus) < 1:
        p.error("need --iterations > --warmup, --num-envs >= 1 and --gpus >= 1")
    import torch

    if max(args.gpus) > 1 and torch.cuda.device_count() < max(args.gpus):
        p.error(f"--gpus {max(args.gpus)} needs that many CUDA GPUs; torch sees {torch.cuda.device_count()}")
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for gpus in args.gpus:
        rows.append(run_row(gpus, args))
        base = next((r["env_steps_per_s"] for r in rows if r["gpus"] == 1), None)
        for r in rows:
            r["scaling"] = r["env_steps_per_s"] / base if base else float("nan")
            r["efficiency"] = r["scaling"] / r["gpus"] if base else float("nan")
        keys = ["gpus", "envs_per_gpu", "env_steps_per_s", "iteration_s", "scaling", "efficiency",
                "ranks_reporting", "modules_identical", "checksum"]  # fmt: skip
        with open(args.out / "bench_distributed.csv", "w", newline="") as f:  # after every row
            w = csv.DictWriter(f, fieldnames=keys, restval=float("nan"), extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(str(r[k]) if isinstance(r.get(k), str | bool | int) else f"{r.get(k, float('nan')):.4g}"
                               for k in keys) + " |")  # fmt: skip
    return 0 if all(r["modules_identical"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
