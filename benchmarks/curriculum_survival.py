"""Where the policy's frontier lies: survival on every type and row of the training curriculum.

Spreads the robots over the rows of the run's terrain grid (uniform levels, the columns as in
training), runs the expert policy through :class:`~pepc_warp.deploy.Controller` for one episode per
robot (random commands, no pushes, as ``evaluate.py`` does) and groups the first episodes by tile type
and row: the share that survive, the mean return, how far they got, and the share that walked far
enough to be promoted (half a tile). The stairs rows give survival against step height, beside the
evaluation's 12, 14 and 16 cm.

  python benchmarks/curriculum_survival.py --num-envs 4096 --device cuda:0 --out results/frontier
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
import torch

MAIN_PARAM = {
    "slope_up": "slope",
    "slope_down": "slope",
    "rough_slope": "slope",
    "stairs_up": "step_height",
    "stairs_down": "step_height",
    "discrete_obstacles": "obstacle_height",
}
"""The parameter that each tile type's difficulty sets (others have none)."""

FIELDS = [
    "type", "row", "param", "value", "robots", "survival", "survival_ci95_low", "survival_ci95_high",
    "return_mean", "travel_m", "walked_half_tile",
]  # fmt: skip


def parse_args(argv=None):
    from pepc_warp.evaluation import START_STATES

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="shipped folder or model_<it>.pt (default: the shipped models)")
    p.add_argument("--num-envs", type=int, default=4096, help="robots, spread over the grid's columns and rows")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--start", choices=START_STATES, default="trained")
    p.add_argument("--device", default=None, help="default: cuda where there is a GPU, else cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                   help="Go1EnvConfig override after the grid is set, e.g. terrain.num_rows=5")  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="folder for survival.csv and survival.png")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--replot", action="store_true", help="redraw survival.png from the survival.csv in --out")
    args = p.parse_args(argv)
    args.device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    if args.num_envs < 1 or not args.seconds > 0:
        p.error("--num-envs must be >= 1 and --seconds > 0")
    return args


def env_config(trained_cfg, args):
    """The run's env on its own terrain grid (legged_gym's grid for a run on flat ground), every row
    a start level, with the evaluation's settings (no pushes, episodes of ``--seconds``, a border that
    no robot reaches)."""
    from pepc_warp.config import apply_overrides
    from pepc_warp.evaluation import eval_env_config
    from pepc_warp.evaluation.episodes import eval_border
    from pepc_warp.terrains import TerrainGridConfig

    grid = trained_cfg.terrain if trained_cfg.terrain is not None else TerrainGridConfig()
    cfg = apply_overrides(dataclasses.replace(trained_cfg, terrain=grid), args.env)
    grid = dataclasses.replace(cfg.terrain, border=eval_border(cfg.terrain, cfg.commands, args.seconds))
    cfg = eval_env_config(cfg, "flat", args.num_envs, args.seconds, args.device, args.seed, args.start)
    return dataclasses.replace(cfg, terrain=grid, terrain_max_init_level=grid.num_rows - 1)


def group_rows(grid, types: torch.Tensor, levels: torch.Tensor, stats) -> list[dict]:
    """One row per (tile type, grid row) that holds robots, from each robot's column and row."""
    from pepc_warp.evaluation.episodes import wilson_interval

    names = grid.column_types()
    half = 0.5 * grid.tile_size
    out = []
    for name in dict.fromkeys(names):
        of_type = torch.isin(types, torch.tensor([c for c, n in enumerate(names) if n == name]))
        for row in range(grid.num_rows):
            mask = of_type & (levels == row)
            n = int(mask.sum())
            if n == 0:
                continue
            alive = int(stats.survived[mask].sum())
            low, high = wilson_interval(alive, n)
            param = MAIN_PARAM.get(name, "")
            col = names.index(name)
            out.append({
                "type": name, "row": row, "param": param,
                "value": grid.tile_config(row, col).params[param] if param else "",
                "robots": n, "survival": alive / n, "survival_ci95_low": low, "survival_ci95_high": high,
                "return_mean": float(stats.returns[mask].mean()), "travel_m": float(stats.travel[mask].mean()),
                "walked_half_tile": float((stats.travel[mask] > half).float().mean()),
            })  # fmt: skip
    return out


def read_rows(path: Path) -> list[dict]:
    """The rows of a ``survival.csv``, numbers as numbers."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["row"], r["robots"] = int(r["row"]), int(r["robots"])
        for key in FIELDS[5:]:
            r[key] = float(r[key])
        r["value"] = float(r["value"]) if r["value"] else ""
    return rows


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5))
    for name in dict.fromkeys(r["type"] for r in rows):
        rs = [r for r in rows if r["type"] == name]
        x = [r["row"] for r in rs]
        y = [100 * r["survival"] for r in rs]
        err = [[max(0.0, 100 * (r["survival"] - r["survival_ci95_low"])) for r in rs],
               [max(0.0, 100 * (r["survival_ci95_high"] - r["survival"])) for r in rs]]  # fmt: skip
        color = ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=name)[0].get_color()
        if name.startswith("stairs"):
            bx.errorbar([100 * r["value"] for r in rs], y, yerr=err, marker="o", capsize=3, label=name, color=color)
    ax.set(xlabel="curriculum row (difficulty)", ylabel="survive the episode [%]", title=title, ylim=(0, 102))
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    for h in (12, 14, 16):
        bx.axvline(h, color="0.7", ls="--", lw=0.8)
    bx.axhline(90, color="tab:red", ls=":", lw=0.8, label="90%")
    bx.set(xlabel="step height [cm] (dashed: the evaluation's 12, 14, 16)", ylabel="survive the episode [%]",
           title="stairs rows", ylim=(0, 102))  # fmt: skip
    bx.legend(fontsize=8)
    bx.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.replot:
        rows = read_rows(args.out / "survival.csv")
        plot(rows, args.out / "survival.png", f"{sum(r['robots'] for r in rows)} robots")
        return 0
    from pepc_warp.deploy import Controller, env_policy
    from pepc_warp.envs import Go1Env
    from pepc_warp.evaluation import controller_config, parse_method, run_episodes
    from pepc_warp.models import set_finite_checks
    from pepc_warp.training.shipped import load_trained
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    if args.device.startswith("cuda"):
        set_finite_checks(False)
    trained = load_trained(args.checkpoint, device=args.device)
    try:
        cfg = env_config(trained.env_cfg, args)
    except (KeyError, ValueError) as err:
        raise SystemExit(f"curriculum_survival: {err}") from None
    env = Go1Env(cfg)
    types, levels = env.curriculum.types.cpu().clone(), env.curriculum.levels.cpu().clone()
    act = env_policy(Controller(trained, env.num_envs, controller_config(parse_method("policy"))), env)
    stats = run_episodes(env, act, progress=not args.no_progress)
    rows = group_rows(cfg.terrain, types, levels, stats)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "survival.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    head = f"{env.num_envs} robots x {args.seconds:g} s, start {args.start}, seed {args.seed}"
    plot(rows, args.out / "survival.png", head)
    print(f"=== curriculum survival: {head}, overall {float(stats.survived.float().mean()):.1%}")
    print("| type | row | param | robots | survive | return | walked half a tile |\n|---|---|---|---|---|---|---|")
    for r in rows:
        value = f"{r['param']} {r['value']:.3f}" if r["param"] else "-"
        print(f"| {r['type']} | {r['row']} | {value} | {r['robots']} | {r['survival']:.1%} | {r['return_mean']:.2f} "
              f"| {r['walked_half_tile']:.0%} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
