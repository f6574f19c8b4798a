"""Plot a training run's curves (from its TensorBoard events) to a PNG and print the last values.

python scripts/plot_training.py logs/go1_flat/<run> --out curve.png
python scripts/plot_training.py RUN [RUN ...] --dynamics-out fig4.png    # the paper's Fig. 4 analog

Runs of the Dreamer loop also get the Fig. 4 analog: each dynamics variant's training loss against
env steps (one curve per variant and run) and the seconds each variant's training takes per
iteration (median), written beside as CSV. The losses are normalized as the models train on them:
the forward variants' squared errors per coordinate of z_next divided by that coordinate's spread
of one-step changes (so predicting "no change" scores about 1), CoM-LNN's likewise on its body
state, and LNN-Inverse's joint-torque errors per joint's torque spread plus the root force.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

TAGS = {
    "Episode/rew_tracking_lin_vel": "lin-vel tracking reward (per s)",
    "Episode/rew_tracking_ang_vel": "ang-vel tracking reward (per s)",
    "Train/mean_episode_length": "episode length (steps)",
    "Train/mean_reward": "mean episode return",
    "Episode/terrain_level": "mean terrain level (curriculum)",
}


def read_scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(run_dir.glob("events.out.tfevents.*"))
    if not files:
        raise FileNotFoundError(f"no TensorBoard event files in {run_dir}")
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


LOG_FIELDS = {
    "Mean episode rew_tracking_lin_vel": "Episode/rew_tracking_lin_vel",
    "Mean episode rew_tracking_ang_vel": "Episode/rew_tracking_ang_vel",
    "Mean episode length": "Train/mean_episode_length",
    "Mean reward": "Train/mean_reward",
    "Steps per second": "Perf/total_fps",
    "Collection time": "Perf/collection_time",
}


def read_console_log(path: Path) -> dict[str, list[tuple[int, float]]]:
    """Scalars from rsl-rl's console output (``Learning iteration i/n`` blocks)."""
    import re

    if not path.is_file():
        raise FileNotFoundError(f"log {path} does not exist")
    text = re.sub(r"\x1b\[[0-9;]*m", "", path.read_text(errors="replace"))
    scalars: dict[str, list[tuple[int, float]]] = {}
    it = None
    for line in text.splitlines():
        m = re.search(r"Learning iteration (\d+)/\d+", line)
        if m:
            it = int(m.group(1))
            continue
        if it is None or ":" not in line:
            continue
        key, _, value = line.strip().partition(":")
        tag = LOG_FIELDS.get(key.strip())
        if tag is not None:
            try:
                scalars.setdefault(tag, []).append((it, float(value.strip().rstrip("s"))))
            except ValueError:
                pass
    if not scalars:
        raise ValueError(f"no rsl-rl iteration output found in {path}")
    return scalars


DYNAMICS_LOSS = "Loss/dynamics_"
DYNAMICS_TIME = "Perf/dynamics_{}_time"


def steps_per_iteration(run_dir: Path) -> int:
    """Env steps per PPO iteration, from the run's ``config.json``."""
    import json

    cfg = json.loads((run_dir / "config.json").read_text())
    return int(cfg["train"]["num_steps_per_env"]) * int(cfg["env"]["num_envs"])


def dynamics_curves(run_dirs: list[Path]) -> list[dict]:
    """One entry per (run, variant): env steps, loss, median training seconds per iteration."""
    import statistics

    curves = []
    for run in run_dirs:
        scalars = read_scalars(run)
        per_it = steps_per_iteration(run)
        for tag in sorted(t for t in scalars if t.startswith(DYNAMICS_LOSS)):
            variant = tag[len(DYNAMICS_LOSS) :]
            its, loss = zip(*scalars[tag], strict=True)
            times = [v for _, v in scalars.get(DYNAMICS_TIME.format(variant), [])]
            curves.append({
                "run": run.name,
                "variant": variant,
                "env_steps": [(i + 1) * per_it for i in its],
                "loss": list(loss),
                "seconds_per_iteration": statistics.median(times) if times else float("nan"),
            })  # fmt: skip
    return curves


def plot_dynamics(curves: list[dict], out: Path) -> None:
    """The Fig. 4 analog as PNG (``out``) and CSV (``out`` with suffix ``.csv``)."""
    import matplotlib.pyplot as plt

    several = len({c["run"] for c in curves}) > 1
    label = [f"{c['run']}: {c['variant']}" if several else c["variant"] for c in curves]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 3.8), gridspec_kw={"width_ratios": [2, 1]})
    for c, name in zip(curves, label, strict=True):
        ax.plot(c["env_steps"], c["loss"], label=name + (" (torques)" if c["variant"] == "lnn_inverse" else ""))
    ax.set_xlabel("env steps")
    ax.set_ylabel("normalized dynamics loss")
    ax.set_yscale("log")
    ax.set_title("dynamics training loss (Fig. 4 analog)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    bx.bar(range(len(curves)), [c["seconds_per_iteration"] for c in curves])
    bx.set_xticks(range(len(curves)), label, rotation=45, ha="right", fontsize=8)
    bx.set_ylabel("s per iteration (median)")
    bx.set_title("each variant's training time", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    with open(out.with_suffix(".csv"), "w") as f:
        f.write("run,variant,env_steps,loss,seconds_per_iteration\n")
        for c in curves:
            for steps, loss in zip(c["env_steps"], c["loss"], strict=True):
                f.write(f"{c['run']},{c['variant']},{steps},{loss:.6g},{c['seconds_per_iteration']:.6g}\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dirs", type=Path, nargs="*", default=[], help="run folders (the first gets the curves)")
    p.add_argument("--log", type=Path, default=None, help="rsl-rl console log instead of a run folder")
    p.add_argument("--out", type=Path, default=None, help="PNG path (default: <run_dir>/training_curves.png)")
    p.add_argument("--csv", type=Path, default=None, help="also write the curves as CSV")
    p.add_argument(
        "--dynamics-out", type=Path, default=None, help="Fig. 4 PNG (default: <first run>/dynamics_loss.png)"
    )
    args = p.parse_args(argv)
    if bool(args.run_dirs) == (args.log is not None):
        p.error("give run folders or --log, not both")
    args.run_dir = args.run_dirs[0] if args.run_dirs else None
    for run in args.run_dirs:
        if not run.is_dir():
            p.error(f"run folder {run} does not exist")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scalars = read_scalars(args.run_dir) if args.run_dir is not None else read_console_log(args.log)
    if args.csv is not None:
        tags = sorted(scalars)
        steps = sorted({s for t in tags for s, _ in scalars[t]})
        table = {t: dict(scalars[t]) for t in tags}
        with open(args.csv, "w") as f:
            f.write("iteration," + ",".join(tags) + "\n")
            for s in steps:
                f.write(f"{s}," + ",".join(f"{table[t].get(s, float('nan')):.6g}" for t in tags) + "\n")
    tags = [t for t in TAGS if t in scalars]
    curves = dynamics_curves(args.run_dirs) if args.run_dirs else []
    if not tags and not curves:
        raise SystemExit(f"none of {list(TAGS)} or any dynamics loss logged in {args.run_dir or args.log}")
    if tags:
        fig, axes = plt.subplots(1, len(tags), figsize=(4.2 * len(tags), 3.4))
        for ax, tag in zip(list(axes) if len(tags) > 1 else [axes], tags, strict=False):
            steps, values = zip(*scalars[tag], strict=False)
            ax.plot(steps, values)
            ax.set_title(TAGS[tag], fontsize=10)
            ax.set_xlabel("iteration")
            ax.grid(alpha=0.3)
        fig.tight_layout()
        out = args.out or (args.run_dir or args.log.parent) / "training_curves.png"
        fig.savefig(out, dpi=120)
        print(f"wrote {out}")
    else:
        print(f"no episode ended yet in {args.run_dir}: no reward curves")
    for tag in sorted(scalars):
        steps, values = zip(*scalars[tag], strict=False)
        print(f"{tag:45s} first {values[0]:10.4f}  last {values[-1]:10.4f}  (iteration {steps[-1]})")
    if curves:
        fig4 = args.dynamics_out or args.run_dir / "dynamics_loss.png"
        plot_dynamics(curves, fig4)
        print(f"wrote {fig4} and {fig4.with_suffix('.csv')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
