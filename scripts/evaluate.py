"""Evaluate trained Go1 models on the paper's terrains and write a results folder (Markdown, CSV, PNG).

    python scripts/evaluate.py --out results/eval                      # the shipped models, 512 robots
    python scripts/evaluate.py --checkpoint logs/<run>/model_1499.pt --terrains flat stairs_16

For every terrain: each robot runs one episode (``--seconds``, random commands, no pushes) with
the expert policy alone (the non-planning row of Table II): the share that survive to the time
limit, the mean +- std episodic reward, tracking errors. On the first ``--prediction-steps`` of
those rollouts, every trained dynamics variant predicts 1..``--horizon`` steps open loop under the
recorded torques (the Fig. 5 analog; see :mod:`pepc_warp.evaluation.prediction`).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

SURVIVAL_FAIL = 0.5
"""A method "fails" a terrain when fewer than this share of its robots survive the episode."""


def parse_args(argv=None) -> argparse.Namespace:
    from pepc_warp.terrains import EVAL_TERRAINS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="a shipped folder or model_<it>.pt (default: the shipped models)")
    p.add_argument("--terrains", nargs="+", default=list(EVAL_TERRAINS), choices=list(EVAL_TERRAINS))
    p.add_argument("--num-envs", type=int, default=512, help="robots per terrain")
    p.add_argument("--seconds", type=float, default=20.0, help="episode length [s]")
    p.add_argument("--horizon", type=int, default=16, help="largest prediction horizon")
    p.add_argument("--prediction-steps", type=int, default=250, help="recorded steps per robot for predictions")
    p.add_argument("--max-windows", type=int, default=20000, help="prediction windows per terrain (random subset)")
    p.add_argument("--device", default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--replot", action="store_true", help="only redraw the PNGs of --out from its CSV files")
    args = p.parse_args(argv)
    for name in ("num_envs", "horizon", "prediction_steps", "max_windows"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if not args.seconds > 0:
        p.error("--seconds must be > 0")
    if args.prediction_steps < args.horizon:
        p.error("--prediction-steps must be >= --horizon")
    return args


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def plot_predictions(rows: list[dict], path: Path) -> None:
    try:
        import matplotlib
    except ImportError:
        print(f"[evaluate] matplotlib is not installed: no {path.name} (draw it elsewhere with --replot)")
        return

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terrains = list(dict.fromkeys(r["terrain"] for r in rows))
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    fig, axes = plt.subplots(1, len(terrains), figsize=(3.2 * len(terrains), 3.2), squeeze=False, sharey=True)
    for ax, terrain in zip(axes[0], terrains, strict=True):
        for v in variants:
            pts = [(r["horizon"], r["base_error"]) for r in rows if r["terrain"] == terrain and r["variant"] == v]
            ax.plot(*zip(*pts, strict=True), marker=".", label=v)
        ax.set_title(terrain)
        ax.set_xlabel("horizon (steps of 20 ms)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("normalized MSE of the base state")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(out: Path, meta: dict, episodes: list[dict], predictions: list[dict]) -> None:
    lines = [
        "# Evaluation",
        "",
        f"Models: `{meta['checkpoint']}` ({meta['iterations']} iterations). Device: {meta['device']}. "
        f"Commit: {meta['commit']}. {meta['num_envs']} robots per terrain, one episode of {meta['seconds']:g} s "
        f"each, random commands, no pushes, seed {meta['seed']}. A method fails a terrain when fewer than "
        f"{SURVIVAL_FAIL:.0%} of its robots survive.",
        "",
        "## Expert policy alone",
        "",
        "| terrain | survive | episodic reward | lin-vel error [m/s] | yaw-rate error [rad/s] | failed |",
        "|---|---|---|---|---|---|",
    ]
    for r in episodes:
        failed = "yes" if r["survival"] < SURVIVAL_FAIL else "no"
        lines.append(
            f"| {r['terrain']} | {r['survival']:.1%} | {r['return_mean']:.2f} +- {r['return_std']:.2f} | "
            f"{r['lin_vel_error']:.3f} | {r['yaw_rate_error']:.3f} | {failed} |"
        )
    if predictions:
        horizons = sorted({r["horizon"] for r in predictions})
        show = [h for h in (1, 4, 8, 16) if h in horizons] or horizons[-1:]
        lines += [
            "",
            "## H-step prediction error (normalized MSE of the base state; `prediction_errors.png`)",
            "",
            "| terrain | variant | " + " | ".join(f"H = {h}" for h in show) + " |",
            "|---|---|" + "---|" * len(show),
        ]
        for terrain in dict.fromkeys(r["terrain"] for r in predictions):
            for v in dict.fromkeys(r["variant"] for r in predictions):
                mine = [r for r in predictions if r["terrain"] == terrain and r["variant"] == v]
                err = {r["horizon"]: r["base_error"] for r in mine}
                lines.append(f"| {terrain} | {v} | " + " | ".join(f"{err[h]:.3g}" for h in show) + " |")
    (out / "README.md").write_text("\n".join(lines) + "\n")


def write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r.update({k: float(v) for k, v in r.items() if k.endswith("_error")}, horizon=int(r["horizon"]))
    return rows


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.replot:
        plot_predictions(read_csv(args.out / "prediction_errors.csv"), args.out / "prediction_errors.png")
        return 0
    import torch

    from pepc_warp.evaluation import eval_env_config, prediction_errors, run_episodes
    from pepc_warp.models import set_finite_checks
    from pepc_warp.training.shipped import SHIPPED_DIR, load_trained
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise SystemExit(f"--device {device}: torch sees no CUDA device here (use --device cpu)")
        set_finite_checks(False)
    try:
        trained = load_trained(args.checkpoint, device=device)
    except (FileNotFoundError, ValueError) as err:
        raise SystemExit(f"evaluate: {err}") from None
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    episodes, predictions = [], []
    for terrain in args.terrains:
        t0 = time.time()
        cfg = eval_env_config(trained.env_cfg, terrain, args.num_envs, args.seconds, device, args.seed)
        env = trained.make_env(cfg)
        stats = run_episodes(env, trained.actor, record_steps=args.prediction_steps, progress=not args.no_progress)
        row = {"terrain": terrain, "method": "policy", **stats.summary()}
        episodes.append(row)
        errors = prediction_errors(trained.dynamics, stats.log, args.horizon, args.max_windows, args.seed)
        for variant, scores in errors.items():
            for h in range(args.horizon):
                predictions.append(
                    {
                        "terrain": terrain,
                        "variant": variant,
                        "horizon": h + 1,
                        "state_error": scores["state"][h],
                        "base_error": scores["base"][h],
                    }
                )
        print(
            f"[evaluate] {terrain}: survive {row['survival']:.1%}, reward {row['return_mean']:.2f} "
            f"+- {row['return_std']:.2f} ({time.time() - t0:.0f} s)",
            flush=True,
        )
        del env
    write_csv(args.out / "policy_episodes.csv", episodes)
    if predictions:
        write_csv(args.out / "prediction_errors.csv", predictions)
        plot_predictions(predictions, args.out / "prediction_errors.png")
    meta = {
        "checkpoint": str(args.checkpoint or SHIPPED_DIR),
        "iterations": trained.card.get("iterations", "?"),
        "device": torch.cuda.get_device_name(device) if device.startswith("cuda") else "cpu",
        "commit": git_commit(),
        "num_envs": args.num_envs,
        "seconds": args.seconds,
        "seed": args.seed,
        "terrains": args.terrains,
        "horizon": args.horizon,
    }
    (args.out / "settings.json").write_text(json.dumps(meta, indent=2))
    write_report(args.out, meta, episodes, predictions)
    print(f"[evaluate] wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
