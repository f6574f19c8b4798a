"""Plot a training run's curves (from its TensorBoard events) to a PNG and print the last values.

python scripts/plot_training.py logs/go1_flat/<run> --out curve.png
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path, nargs="?", default=None)
    p.add_argument("--log", type=Path, default=None, help="rsl-rl console log instead of a run folder")
    p.add_argument("--out", type=Path, default=None, help="PNG path (default: <run_dir>/training_curves.png)")
    p.add_argument("--csv", type=Path, default=None, help="also write the curves as CSV")
    args = p.parse_args(argv)
    if (args.run_dir is None) == (args.log is None):
        p.error("give a run folder or --log, not both")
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
    if not tags:
        raise SystemExit(f"none of {list(TAGS)} logged in {args.run_dir}")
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
    for tag in sorted(scalars):
        steps, values = zip(*scalars[tag], strict=False)
        print(f"{tag:45s} first {values[0]:10.4f}  last {values[-1]:10.4f}  (iteration {steps[-1]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
