"""Seconds per training iteration of PPO + encoder + Dreamer, by dynamics variant, beside plain PPO.

    python benchmarks/bench_training.py --num-envs 4096 --iterations 25 --variants none onn ours lnn_forward

Each variant trains a fresh run of ``scripts/train.py`` with the paper's preset (100 steps per env,
25 mini-batches; ``none`` = plain PPO) in this process and reads its TensorBoard timings back: the
median over iterations after ``--warmup`` of the iteration time and its split into collection
(env + actor + the dream fed to it), PPO's update and the Dreamer's update, and env steps/s.
Writes ``<out>/bench_training.csv`` and prints the table with each variant's ratio to plain PPO.
``--dream-graph both`` times each Dreamer variant with and without the CUDA graph of the actor's
Dreamer inputs (:mod:`pepc_warp.models.graphed`).
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import tempfile
import traceback
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)

TAGS = {
    "iteration_s": "Perf/iteration_time",
    "collection_s": "Perf/collection_time",
    "learn_s": "Perf/learning_time",
    "ppo_s": "Perf/ppo_time",
    "dreamer_s": "Perf/dreamer_time",
    "env_steps_per_s": "Perf/env_steps_per_s",
}


def medians(run: Path, warmup: int) -> dict[str, float]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    out = {}
    for key, tag in TAGS.items():
        if tag in tags:
            values = [e.value for e in acc.Scalars(tag)][warmup:]
            out[key] = statistics.median(values) if values else float("nan")
    return out


def write_csv(rows: list[dict], path: Path) -> list[str]:
    """Write ``rows`` with each variant's ratio to plain PPO (where it was timed); returns the columns."""
    base = next((r["iteration_s"] for r in rows if r["variant"] == "none"), None)
    for r in rows:
        r["vs_plain_ppo"] = r["iteration_s"] / base if base else float("nan")
    keys = ["variant", "num_envs", *TAGS, "vs_plain_ppo"]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, restval=float("nan"))
        w.writeheader()
        w.writerows(rows)
    return keys


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--iterations", type=int, default=25)
    p.add_argument("--warmup", type=int, default=3, help="iterations left out of the medians")
    p.add_argument("--variants", nargs="+", default=["none", "onn", "ours", "lnn_forward"])
    p.add_argument("--preset", default="paper")
    p.add_argument("--num-steps-per-env", type=int, default=None, help="rollout length (default: the preset's)")
    p.add_argument(
        "--dream-graph",
        choices=["on", "off", "both"],
        default="on",
        help="the actor's Dreamer inputs from a CUDA graph (dreamer.cuda_graph); both: a row each",
    )
    p.add_argument("--device", default=None)
    p.add_argument("--out", type=Path, default=Path("bench_training"))
    args = p.parse_args(argv)
    if args.iterations <= args.warmup:
        p.error("--iterations must exceed --warmup")
    from pepc_warp.cli.train import main as train

    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    graphs = {"on": [True], "off": [False], "both": [True, False]}[args.dream_graph]
    runs = [(v, g) for v in args.variants for g in (graphs if v != "none" else [True])]
    for variant, graph in runs:
        with tempfile.TemporaryDirectory() as tmp:
            cli = ["--num-envs", str(args.num_envs), "--max-iterations", str(args.iterations), "--preset", args.preset]
            cli += ["--log-dir", tmp, "--no-export", "--no-progress", "--train", "checkpoint_sim_state=False"]
            cli += ["--no-dreamer"] if variant == "none" else ["--dynamics", variant]
            if not graph:
                cli += ["--train", "dreamer.cuda_graph=False"]
            if args.device:
                cli += ["--device", args.device]
            if args.num_steps_per_env:
                cli += ["--num-steps-per-env", str(args.num_steps_per_env)]
            print(f"[bench_training] {variant}: {' '.join(cli)}", flush=True)
            try:
                if train(cli) != 0:
                    raise RuntimeError("interrupted")
            except Exception:  # noqa: BLE001 - report it and time the other variants
                traceback.print_exc()
                print(f"[bench_training] {variant} failed; going on with the others", flush=True)
                continue
            (run,) = Path(tmp).iterdir()
            name = variant if graph else f"{variant} (eager dream)"  # plain PPO always runs with graph=True
            rows.append({"variant": name, "num_envs": args.num_envs, **medians(run, args.warmup)})
        if rows:
            keys = write_csv(rows, args.out / "bench_training.csv")  # after every variant: a cut-off run keeps its rows
    if not rows:
        print("[bench_training] no variant ran (errors above)", file=sys.stderr)
        return 1
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        cells = [r[k] if k == "variant" else f"{r.get(k, float('nan')):.3g}" for k in keys]
        print("| " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
