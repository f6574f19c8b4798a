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
    "Train/mean_reward": "mean step reward x episode (return)",
}


def read_scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(run_dir.glob("events.out.tfevents.*"))
    if not files:
        raise FileNotFoundError(f"no TensorBoard event files in {run_dir}")
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path)
    p.add_argument("--out", type=Path, default=None, help="PNG path (default: <run_dir>/training_curves.png)")
    args = p.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scalars = read_scalars(args.run_dir)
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
    out = args.out or args.run_dir / "training_curves.png"
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")
    for tag in sorted(scalars):
        steps, values = zip(*scalars[tag], strict=False)
        print(f"{tag:45s} first {values[0]:10.4f}  last {values[-1]:10.4f}  (iteration {steps[-1]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
