"""Write a training run's checkpoint as the small shipped files (float32, no optimizer) with a card.

    python scripts/ship_checkpoint.py logs/<run> --out pepc_warp/assets/checkpoints/go1 --card device="NVIDIA H100"

RUN is a run folder (its newest ``model_<it>.pt``) or one checkpoint. The card records the
iteration, env steps, variants and file hashes, and from the run's TensorBoard events the wall
time, the median seconds per iteration, and the final terrain level, reward and losses (each the
median of the last 10 iterations, so that one batch with an exploded sim state does not set it);
``--card KEY=VALUE`` adds fields (device, commit, notes).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path


def run_summary(run_dir: Path) -> dict:
    """Wall time, seconds per iteration, final terrain level and final losses from TensorBoard."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    if not any(run_dir.glob("events.out.tfevents.*")):
        return {}
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])

    def values(tag: str) -> list[float]:
        return [e.value for e in acc.Scalars(tag)] if tag in tags else []

    def last_median(tag: str, n: int = 10) -> float | None:
        v = values(tag)[-n:]
        return round(statistics.median(v), 6) if v else None

    it_times = values("Perf/iteration_time")
    out = {
        "train_wall_time_s": round(sum(it_times), 1) if it_times else None,
        "seconds_per_iteration_median": round(statistics.median(it_times), 4) if it_times else None,
        "terrain_level_final": last_median("Episode/terrain_level"),
        "mean_reward_final": last_median("Train/mean_reward"),
        "episode_length_final": last_median("Train/mean_episode_length"),
        "final_losses": {t.split("/", 1)[1]: last_median(t) for t in sorted(tags) if t.startswith("Loss/")},
    }
    return {k: v for k, v in out.items() if v is not None}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="run folder or model_<it>.pt")
    p.add_argument("--out", type=Path, required=True, help="folder for the shipped files")
    p.add_argument("--card", action="append", default=[], metavar="KEY=VALUE", help="extra card field")
    args = p.parse_args(argv)

    from pepc_warp.training.shipped import ship_checkpoint

    sys.path.insert(0, str(Path(__file__).parent))
    from train_chunk import newest_checkpoint

    checkpoint = newest_checkpoint(args.run) if args.run.is_dir() else args.run
    if checkpoint is None:
        raise SystemExit(f"ship_checkpoint: no model_<it>.pt in {args.run}")
    extra = run_summary(checkpoint.parent)
    for item in args.card:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"ship_checkpoint: --card expects KEY=VALUE, got {item!r}")
        extra[key] = value
    try:
        card = ship_checkpoint(checkpoint, args.out, extra)
    except (FileNotFoundError, ValueError) as err:
        raise SystemExit(f"ship_checkpoint: {err}") from None
    sizes = ", ".join(f"{k} {v['bytes'] / 2**20:.1f} MiB" for k, v in card["files"].items())
    steps = f"{card['iterations']} iterations, {card['env_steps']:,} env steps"
    print(f"shipped {checkpoint} ({steps}) to {args.out}: {sizes}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
