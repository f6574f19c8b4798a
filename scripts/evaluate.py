"""Evaluate trained Go1 models on the paper's terrains and write a results folder (Markdown, CSV, PNG).

    python scripts/evaluate.py --out results/eval                      # the shipped models, 512 robots
    python scripts/evaluate.py --checkpoint logs/<run>/model_1499.pt --terrains flat stairs_16
    python scripts/evaluate.py --out results/eval --methods policy mpc:ours mpc:delan --horizons 4 8 12 16

For every terrain and method (``policy``: the expert policy alone, the non-planning row of Table
II; ``mpc:<variant>``: MPC with that dynamics variant at its evaluation horizon, all robots of the
terrain through the batched planner at once) each robot runs one episode (``--seconds``, random
commands, no pushes) through :class:`~pepc_warp.deploy.Controller`: the share that survive to the
time limit, the mean +- std episodic reward, tracking errors, how far each robot got from its
start (``travel_m``; the evaluation tiles' first step is 1.5 m away), and the controller's and the
planner's median latency per step (``episodes.csv``; every robot's outcome, what ended its fall,
how far up the terrain it got (``rise_m``) and mean |command| in ``robots.csv``, and survival split
by forward speed, falls by cause and the rise in the report). Ticks over the 20 ms budget are
counted; the planner's action is kept unless ``--fallback-on-miss`` (the deployment behaviour).

On the first ``--prediction-steps`` of the first method's rollouts, every trained dynamics variant
predicts 1..``--horizon`` steps open loop under the recorded torques (the Fig. 5 analog; see
:mod:`pepc_warp.evaluation.prediction`). ``--horizons`` adds the Fig. 6 analog: planner latency
and episodic return against the planning horizon for every MPC method, on ``--horizons-terrain``.
``--root-force-weights`` adds the root-force study on the same terrain: return, survival, the
planned root force and the share of discarded samples against the penalty's weight lambda, for
every inverse-planner method (``--planner root_force_limit=...`` sets the limit that discards).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

SURVIVAL_FAIL = 0.5
"""A method "fails" a terrain when fewer than this share of its robots survive the episode."""
FAST_VX = 0.5
"""Mean |v_x command| [m/s] from which the report counts a robot's episode as a fast one."""
LATENCY_KEYS = ("tick_ms_median", "planner_ms_median", "budget_misses", "budget_fallback_robots",
                "nan_fallback_robots", "planner_fallback_robots", "root_force_mean", "discarded_share")  # fmt: skip
"""Columns of the controller's summary kept per row."""
PLOT_CAP = 1e4
"""Largest prediction error drawn in ``prediction_errors.png`` (the CSV keeps every value)."""


def parse_args(argv=None) -> argparse.Namespace:
    from pepc_warp.evaluation import START_STATES, Method, parse_method
    from pepc_warp.models.variants import VARIANT_NAMES
    from pepc_warp.terrains import EVAL_TERRAINS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="a shipped folder or model_<it>.pt (default: the shipped models)")
    p.add_argument("--terrains", nargs="+", default=list(EVAL_TERRAINS), choices=list(EVAL_TERRAINS))
    p.add_argument("--methods", nargs="+", default=["policy"], help="policy and/or mpc:<variant> (e.g. mpc:ours)")
    p.add_argument("--num-envs", type=int, default=512, help="robots per terrain")
    p.add_argument("--seconds", type=float, default=20.0, help="episode length [s]")
    p.add_argument("--horizon", type=int, default=16, help="largest prediction horizon (Fig. 5 analog)")
    p.add_argument("--prediction-steps", type=int, default=250, help="recorded steps per robot for predictions")
    p.add_argument("--max-windows", type=int, default=20000, help="prediction windows per terrain (random subset)")
    p.add_argument("--horizons", type=int, nargs="+", default=None, help="planning horizons of the Fig. 6 analog")
    p.add_argument("--horizons-terrain", default="flat", choices=list(EVAL_TERRAINS),
                   help="terrain of the Fig. 6 analog and of the root-force study")  # fmt: skip
    p.add_argument("--root-force-weights", type=float, nargs="+", default=None, metavar="LAMBDA",
                   help="root-force penalty weights of the root-force study (e.g. 0 0.3 1 3)")  # fmt: skip
    p.add_argument("--planner", action="append", default=[], metavar="KEY=VALUE",
                   help="PlannerConfig override for every MPC method (e.g. samples=64)")  # fmt: skip
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                   help="Go1EnvConfig override, e.g. termination.head_contact=False")  # fmt: skip
    p.add_argument("--budget-ms", type=float, default=None, help="tick budget [ms] (default: 20)")
    p.add_argument("--fallback-on-miss", action="store_true", help="a tick over budget takes the policy's action")
    p.add_argument("--device", default=None)
    p.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch CPU threads (the controller's small batches stall on several threads of a busy CPU)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--start", choices=START_STATES, default="trained",
                   help="episode start: the training's reset distribution, or standing at rest")  # fmt: skip
    p.add_argument("--planner-models", choices=("shipped", "dream"), default="shipped",
                   help="what the planners roll out: the checkpoint's planner models where it ships them "
                   "(planner_<variant>.pt), or every variant's dream model (as trained in the loop)")  # fmt: skip
    p.add_argument("--cell-size", type=float, default=None, metavar="M",
                   help="heightfield spacing of the evaluation terrains [m] (default: the grid's 0.1; a stair's "
                   "riser is a ramp one cell wide, so smaller cells give steeper risers); flat ignores it")  # fmt: skip
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--replot", action="store_true", help="only redraw the PNGs of --out from its CSV files")
    args = p.parse_args(argv)
    for name in ("num_envs", "horizon", "prediction_steps", "max_windows", "torch_threads"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if not args.seconds > 0:
        p.error("--seconds must be > 0")
    if args.cell_size is not None and not (math.isfinite(args.cell_size) and args.cell_size > 0):
        p.error("--cell-size must be a finite number of metres > 0")
    if args.prediction_steps < args.horizon:
        p.error("--prediction-steps must be >= --horizon")
    try:
        args.methods = list(dict.fromkeys(parse_method(m) for m in args.methods))
    except ValueError as err:
        p.error(str(err))
    if args.horizons is not None:
        if min(args.horizons) < 1:
            p.error("--horizons must be >= 1")
        if not any(m.mode == "mpc" for m in args.methods):
            p.error("--horizons needs at least one mpc:<variant> in --methods")
    if args.root_force_weights is not None:
        if not all(math.isfinite(w) and w >= 0 for w in args.root_force_weights):
            p.error("--root-force-weights must be finite and >= 0")
        if not any(m.plans_root_force for m in args.methods):
            every = [Method("mpc", v) for v in VARIANT_NAMES]
            names = " or ".join(m.name for m in every if m.plans_root_force)
            p.error(f"--root-force-weights needs an inverse-planner method in --methods: {names}")
    return args


def _pyplot():
    """matplotlib's pyplot (Agg), or None where matplotlib is not installed (redraw with --replot)."""
    try:
        import matplotlib
    except ImportError:
        print("[evaluate] matplotlib is not installed: no PNG (draw them elsewhere with --replot)")
        return None

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_predictions(rows: list[dict], path: Path) -> None:
    plt = _pyplot()
    if plt is None:
        return
    terrains = list(dict.fromkeys(r["terrain"] for r in rows))
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    # a diverging variant would flatten the others: errors above PLOT_CAP are drawn at the cap
    off = {r["variant"] for r in rows if not r["base_error"] <= PLOT_CAP}
    fig, axes = plt.subplots(1, len(terrains), figsize=(3.2 * len(terrains), 3.2), squeeze=False, sharey=True)
    for ax, terrain in zip(axes[0], terrains, strict=True):
        for v in variants:
            pts = [(r["horizon"], min(r["base_error"], PLOT_CAP)) for r in rows
                   if r["terrain"] == terrain and r["variant"] == v]  # fmt: skip
            ax.plot(*zip(*pts, strict=True), marker=".", label=f"{v} (capped)" if v in off else v)
        ax.set_title(terrain)
        ax.set_xlabel("horizon (steps of 20 ms)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("normalized MSE of the base state")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_horizons(rows: list[dict], path: Path, budget_ms: float) -> None:
    """Fig. 6 analog: planner latency and episodic return against the planning horizon, per variant."""
    plt = _pyplot()
    if plt is None:
        return
    fig, (lat, ret) = plt.subplots(1, 2, figsize=(9, 3.4))
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = sorted((r for r in rows if r["method"] == method), key=lambda r: r["horizon"])
        hs = [r["horizon"] for r in mine]
        lat.plot(hs, [r["planner_ms_median"] for r in mine], marker="o", label=method)
        ret.errorbar(hs, [r["return_mean"] for r in mine], yerr=[r["return_std"] for r in mine], marker="o",
                     capsize=3, label=method)  # fmt: skip
    lat.axhline(budget_ms, color="k", ls="--", lw=0.8, label=f"{budget_ms:g} ms tick")
    lat.set_ylabel("planner latency per step [ms] (median)")
    ret.set_ylabel("episodic reward")
    for ax in (lat, ret):
        ax.set_xlabel("planning horizon H")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_root_force(rows: list[dict], path: Path) -> None:
    """The root-force study: return, survival and planned root force against the penalty weight."""
    plt = _pyplot()
    if plt is None:
        return
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2))
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = sorted((r for r in rows if r["method"] == method), key=lambda r: r["root_force_weight"])
        lam = [r["root_force_weight"] for r in mine]
        axes[0].errorbar(lam, [r["return_mean"] for r in mine], yerr=[r["return_std"] for r in mine], marker="o",
                         capsize=3, label=method)  # fmt: skip
        axes[1].plot(lam, [100 * r["survival"] for r in mine], marker="o", label=method)
        axes[2].plot(lam, [r["root_force_mean"] for r in mine], marker="o", label=method)
    # linear up to the smallest positive weight, logarithmic above: lambda = 0 and decades side by side
    positive = [r["root_force_weight"] for r in rows if r["root_force_weight"] > 0]
    linthresh = min(positive) if positive else 1.0
    for ax, label in zip(axes, ("episodic reward", "survive [%]", "planned root force [N] (mean)"), strict=True):
        ax.set_xscale("symlog", linthresh=linthresh)
        ax.set_xlabel("root-force weight lambda")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


START_TEXT = {
    "trained": "starting from the training's reset distribution",
    "standing": "starting standing at rest",
}
"""How the report names each ``--start`` (:data:`~pepc_warp.evaluation.START_STATES`)."""


def survival_by(robots: list[dict], terrain: str, method: str, key: str, edges: tuple[float, ...]):
    """(robots, survival share) of one terrain and method in each bin ``[edges[i], edges[i + 1])`` of the
    ``robots.csv`` column ``key``."""
    mine = [r for r in robots if r["terrain"] == terrain and r["method"] == method and math.isfinite(r[key])]
    split = []
    for low, high in zip(edges[:-1], edges[1:], strict=True):
        part = [r for r in mine if low <= r[key] < high]
        split.append((len(part), sum(r["survived"] for r in part) / len(part) if part else math.nan))
    return split


def speed_split(robots: list[dict], terrain: str, method: str) -> list[tuple[int, float]]:
    """(robots, survival share) of one terrain and method, below and from :data:`FAST_VX` mean |v_x| command."""
    return survival_by(robots, terrain, method, "cmd_vx_abs", (-math.inf, FAST_VX, math.inf))


def direction_split(robots: list[dict], terrain: str, method: str) -> list[tuple[int, float]]:
    """(robots, survival share) of one terrain and method whose last step's v_x command was backward
    from :data:`FAST_VX`, slower either way, and forward from :data:`FAST_VX`."""
    return survival_by(robots, terrain, method, "cmd_vx_end", (-math.inf, -FAST_VX, FAST_VX, math.inf))


def fall_causes(robots: list[dict], terrain: str, method: str) -> tuple[int, dict[str, int]]:
    """(fallen robots, how many of them each rule of :data:`~pepc_warp.envs.TERMINATION_CAUSES` ended)
    of one terrain and method; a fall under several rules at once counts under each."""
    from pepc_warp.envs import TERMINATION_CAUSES

    fell = [r for r in robots if r["terrain"] == terrain and r["method"] == method and not r["survived"]]
    names = [set(filter(None, r["fall_cause"].split("+"))) for r in fell]
    return len(fell), {cause: sum(cause in n for n in names) for cause in TERMINATION_CAUSES}


def split_cells(split: list[tuple[int, float]]) -> str:
    """Table cells ``robots | survive`` for each bin of :func:`survival_by` (``-`` for an empty bin)."""
    return " | ".join(f"{n} | {share:.1%}" if n else "0 | -" for n, share in split)


def rise_quartiles(robots: list[dict], terrain: str, method: str, survived: bool) -> tuple[int, float, float, float]:
    """How many fallen (or surviving) robots of one terrain and method have a ``rise_m`` (terrain height
    at the episode's end less at its start), and its 25th, 50th and 75th percentile over them (NaN
    where there are none)."""
    rise = [r["rise_m"] for r in robots if r["terrain"] == terrain and r["method"] == method
            and bool(r["survived"]) == survived and math.isfinite(r.get("rise_m", math.nan))]  # fmt: skip
    if not rise:
        return 0, math.nan, math.nan, math.nan
    import numpy as np

    return (len(rise), *(float(q) for q in np.percentile(rise, [25, 50, 75])))


def write_report(
    out: Path,
    meta: dict,
    episodes: list[dict],
    predictions: list[dict],
    horizons: list[dict],
    root_force: list[dict],
    robots: list[dict] = (),
) -> None:
    lines = [
        "# Evaluation",
        "",
        f"Models: `{meta['checkpoint']}` ({meta['iterations']} iterations). Device: {meta['device']}. "
        f"Commit: {meta['commit']}. {meta['num_envs']} robots per terrain, one episode of {meta['seconds']:g} s "
        f"each, random commands, no pushes, {START_TEXT[meta.get('start', 'trained')]}, seed {meta['seed']}. "
        + (f"Heightfield cells of {meta['cell_size']:g} m. " if meta.get("cell_size") else "")
        + (
            f"Planner models (not the dream's) for {', '.join(meta['planner_model_variants'])}. "
            if meta.get("planner_model_variants")
            else ""
        )
        + f"A method fails a terrain when fewer than "
        f"{SURVIVAL_FAIL:.0%} of its robots survive. Latencies are medians per control step; the tick budget "
        f"is {meta['budget_ms']:g} ms (over it: {meta['on_miss']}).",
        "",
        "## Episodic reward (Table II analog)",
        "",
        "| method | " + " | ".join(meta["terrains"]) + " |",
        "|---|" + "---|" * len(meta["terrains"]),
    ]
    for method in dict.fromkeys(r["method"] for r in episodes):
        cells = []
        for terrain in meta["terrains"]:
            r = next(r for r in episodes if r["method"] == method and r["terrain"] == terrain)
            failed = r["survival"] < SURVIVAL_FAIL
            cells.append("failed" if failed else f"{r['return_mean']:.2f} +- {r['return_std']:.2f}")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Every episode row (`episodes.csv`)",
        "",
        "Survival with its 95% Wilson interval; reward as mean +- std over the robots, with the standard "
        "error of the mean (a difference of two such means has about sqrt(2) times it).",
        "",
        "| terrain | method | H | survive (95% interval) | episodic reward (s.e.) | lin-vel error [m/s] | "
        "yaw-rate error [rad/s] | travel [m] | tick [ms] | planner [ms] | missed ticks | failed |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in episodes:
        failed = "yes" if r["survival"] < SURVIVAL_FAIL else "no"
        ci = f" ({r['survival_ci95_low']:.0%}-{r['survival_ci95_high']:.0%})" if "survival_ci95_low" in r else ""
        sem = r.get("return_sem")
        sem = f" ({sem:.2f})" if sem is not None and math.isfinite(sem) else ""
        lines.append(
            f"| {r['terrain']} | {r['method']} | {r['horizon'] or '-'} | {r['survival']:.1%}{ci} | "
            f"{r['return_mean']:.2f} +- {r['return_std']:.2f}{sem} | {r['lin_vel_error']:.3f} | "
            f"{r['yaw_rate_error']:.3f} | "
            f"{r['travel_m']:.2f} | {_ms(r['tick_ms_median'])} | {_ms(r['planner_ms_median'])} | "
            f"{r['budget_misses']} | {failed} |"
        )
    if robots:
        lines += [
            "",
            "## Survival by commanded forward speed (`robots.csv`)",
            "",
            f"Each robot's mean |v_x| command over its episode, below {FAST_VX:g} m/s and from it.",
            "",
            f"| terrain | method | slow: robots | slow: survive | fast (>= {FAST_VX:g} m/s): robots | fast: survive |",
            "|---|---|---|---|---|---|",
        ]
        for r in episodes:
            lines.append(
                f"| {r['terrain']} | {r['method']} | {split_cells(speed_split(robots, r['terrain'], r['method']))} |"
            )
        lines += [
            "",
            "## Survival by the v_x command of the last step (`robots.csv`)",
            "",
            f"The command each robot fell under (a survivor: its last one), backward from {FAST_VX:g} m/s, slower, "
            f"and forward from {FAST_VX:g} m/s. On the stairs a forward robot meets a riser head first.",
            "",
            "| terrain | method | backward: robots | survive | slower: robots | survive | forward: robots | survive |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in episodes:
            split = direction_split(robots, r["terrain"], r["method"])
            lines.append(f"| {r['terrain']} | {r['method']} | {split_cells(split)} |")
        from pepc_warp.envs import TERMINATION_CAUSES

        lines += [
            "",
            "## What ended the falls (`robots.csv`)",
            "",
            "Fallen robots by the termination rule that held at their last step (a fall under several "
            "rules counts under each): the head's or the trunk body's geoms on the ground, the base "
            "tilted past 60 degrees, the base too low over the ground, a non-finite state.",
            "",
            "| terrain | method | fell | " + " | ".join(c.replace("_", " ") for c in TERMINATION_CAUSES) + " |",
            "|---|---|---|" + "---|" * len(TERMINATION_CAUSES),
        ]
        for r in episodes:
            fell, counts = fall_causes(robots, r["terrain"], r["method"])
            lines.append(f"| {r['terrain']} | {r['method']} | {fell} | "
                         + " | ".join(str(counts[c]) for c in TERMINATION_CAUSES) + " |")  # fmt: skip
        lines += [
            "",
            "## How far up the terrain the robots got (`robots.csv`)",
            "",
            "The terrain height under the base where the episode ended less that under its start (`rise_m`): "
            "on an evaluation pit, the steps a robot had climbed when it fell or when its time ran out. "
            "Median (25th-75th percentile).",
            "",
            "| terrain | method | fell | rise at the fall [m] | survived | rise at the end [m] |",
            "|---|---|---|---|---|---|",
        ]
        for r in episodes:
            cells = []
            for survived in (False, True):
                n, low, mid, high = rise_quartiles(robots, r["terrain"], r["method"], survived)
                cells += [str(n), f"{mid:+.2f} ({low:+.2f} to {high:+.2f})" if n else "-"]
            lines.append(f"| {r['terrain']} | {r['method']} | " + " | ".join(cells) + " |")
    if horizons:
        lines += [
            "",
            f"## Latency and return against the planning horizon on {meta['horizons_terrain']} "
            "(Fig. 6 analog; `horizons.csv`, `horizons.png`)",
            "",
            "| method | H | planner [ms] | tick [ms] | episodic reward | survive |",
            "|---|---|---|---|---|---|",
        ]
        for r in horizons:
            lines.append(
                f"| {r['method']} | {r['horizon']} | {_ms(r['planner_ms_median'])} | {_ms(r['tick_ms_median'])} | "
                f"{r['return_mean']:.2f} +- {r['return_std']:.2f} | {r['survival']:.1%} |"
            )
    if root_force:
        lines += [
            "",
            f"## Root-force penalty on {meta['horizons_terrain']} (`root_force.csv`, `root_force.png`)",
            "",
            "| method | lambda | episodic reward | survive | planned root force [N] | discarded samples |",
            "|---|---|---|---|---|---|",
        ]
        for r in root_force:
            share = "-" if r["discarded_share"] is None else f"{r['discarded_share']:.2%}"
            force = "-" if r["root_force_mean"] is None else f"{r['root_force_mean']:.1f}"
            lines.append(
                f"| {r['method']} | {r['root_force_weight']:g} | {r['return_mean']:.2f} +- {r['return_std']:.2f} | "
                f"{r['survival']:.1%} | {force} | {share} |"
            )
    if predictions:
        hs = sorted({r["horizon"] for r in predictions})
        show = [h for h in (1, 4, 8, 16) if h in hs] or hs[-1:]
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


def with_planner_models(trained, which: str):
    """``trained`` as the planners should see it: ``"shipped"`` keeps its planner models
    (``planner_<variant>.pt``), ``"dream"`` drops them so that every variant plans with its dream model."""
    if which == "shipped":
        return trained
    if which == "dream":
        return dataclasses.replace(trained, planner_dynamics={})
    raise ValueError(f"unknown planner models {which!r}; expected 'shipped' or 'dream'")


def write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def read_csv(path: Path) -> list[dict]:
    """A results CSV with every numeric field as a number (empty fields: None; names stay text)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, v in r.items():
            try:
                r[k] = float(v) if v != "" else None
            except ValueError:
                pass
    return rows


def replot(out: Path, budget_ms: float | None) -> None:
    """Redraw every PNG of a results folder whose CSV is there (the tick budget: ``budget_ms``, else
    the folder's ``settings.json``, else 20 ms)."""
    if budget_ms is None:
        settings = out / "settings.json"
        budget_ms = json.loads(settings.read_text()).get("budget_ms", 20.0) if settings.exists() else 20.0
    if (out / "prediction_errors.csv").exists():
        plot_predictions(read_csv(out / "prediction_errors.csv"), out / "prediction_errors.png")
    if (out / "horizons.csv").exists():
        plot_horizons(read_csv(out / "horizons.csv"), out / "horizons.png", budget_ms)
    if (out / "root_force.csv").exists():
        plot_root_force(read_csv(out / "root_force.csv"), out / "root_force.png")


def episode_row(terrain: str, method, horizon, stats, latency: dict) -> dict:
    """A row of ``episodes.csv``; a latency that was not measured (the policy's planner) is left empty."""
    measured = {k: None if isinstance(latency[k], float) and not math.isfinite(latency[k]) else latency[k]
                for k in LATENCY_KEYS}  # fmt: skip
    return {"terrain": terrain, "method": method.name, "horizon": horizon, **stats.summary(), **measured}


def prediction_rows(terrain: str, errors: dict, horizon: int) -> list[dict]:
    """One row per variant and horizon 1..``horizon`` of :func:`~pepc_warp.evaluation.prediction_errors`."""
    return [
        {"terrain": terrain, "variant": v, "horizon": k + 1, "state_error": s["state"][k], "base_error": s["base"][k]}
        for v, s in errors.items()
        for k in range(horizon)
    ]


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.replot:
        replot(args.out, args.budget_ms)
        return 0
    from pepc_warp.provenance import git_commit

    commit = git_commit()  # the code that runs, read before a long run (the checkout may move on meanwhile)
    import torch

    from pepc_warp.config import apply_overrides
    from pepc_warp.deploy import DEPLOY_PLANNER, TICK_BUDGET_S, check_variant, deploy_planner
    from pepc_warp.evaluation import controller_config, eval_env_config, prediction_errors, run_method
    from pepc_warp.models import set_finite_checks
    from pepc_warp.training.shipped import SHIPPED_DIR, load_trained
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cpu":
        torch.set_num_threads(args.torch_threads)
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise SystemExit(f"--device {device}: torch sees no CUDA device here (use --device cpu)")
        set_finite_checks(False)
    try:
        trained = load_trained(args.checkpoint, device=device)
        trained = with_planner_models(trained, args.planner_models)
        for m in args.methods:
            if m.mode == "mpc":
                check_variant(trained, m.variant)
        planner = apply_overrides(DEPLOY_PLANNER, args.planner)  # checked without an MPC method too; fixed_h reads it
        planners = {
            m: apply_overrides(deploy_planner(m.variant), args.planner) for m in args.methods if m.mode == "mpc"
        }
        base_env = apply_overrides(trained.env_cfg, args.env)
        env_cfgs = {  # built before any run, so that a cell size that does not divide the tiles fails here
            t: eval_env_config(base_env, t, args.num_envs, args.seconds, device, args.seed, args.start, args.cell_size)
            for t in dict.fromkeys([*args.terrains, args.horizons_terrain])
        }
    except (FileNotFoundError, ValueError, KeyError) as err:
        raise SystemExit(f"evaluate: {err}") from None
    fixed_h = planner.horizon if any(o.split("=", 1)[0].strip() == "horizon" for o in args.planner) else None
    budget = TICK_BUDGET_S if args.budget_ms is None else args.budget_ms / 1e3
    guard = dict(budget_s=budget, fallback_on_miss=args.fallback_on_miss)
    progress = not args.no_progress
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)

    def run(method, terrain, horizon=None, record_steps=0, planner=None):
        if planner is None and method.mode == "mpc":
            planner = planners[method]  # the variant's deployment planner with the --planner overrides
        cfg = controller_config(method, planner, horizon, **guard)
        stats, latency = run_method(trained, cfg, env_cfgs[terrain], record_steps=record_steps, progress=progress)
        return stats, latency, cfg.planner.horizon if cfg.planner is not None else None

    episodes, predictions, horizons, root_force, robots = [], [], [], [], []
    for terrain in args.terrains:
        for i, method in enumerate(args.methods):
            t0 = time.time()
            stats, latency, h = run(method, terrain, fixed_h, args.prediction_steps if i == 0 else 0)
            row = episode_row(terrain, method, h, stats, latency)
            episodes.append(row)
            print(
                f"[evaluate] {terrain} {method.name}: survive {row['survival']:.1%} ({row['survival_ci95_low']:.0%}-"
                f"{row['survival_ci95_high']:.0%}), reward {row['return_mean']:.2f} "
                f"+- {row['return_std']:.2f}, tick {_ms(row['tick_ms_median'])} ms, planner "
                f"{_ms(row['planner_ms_median'])} ms ({time.time() - t0:.0f} s)",
                flush=True,
            )
            write_csv(args.out / "episodes.csv", episodes)  # after every row: a cut-off run keeps what it measured
            robots += [{"terrain": terrain, "method": method.name, **r} for r in stats.robot_rows()]
            write_csv(args.out / "robots.csv", robots)
            if i == 0:
                planned = {v: trained.planning_dynamics(v) for v in trained.dynamics}  # the models the planners use
                errors = prediction_errors(planned, stats.log, args.horizon, args.max_windows, args.seed)
                predictions += prediction_rows(terrain, errors, args.horizon)
                if predictions:
                    write_csv(args.out / "prediction_errors.csv", predictions)
    for method in (m for m in args.methods if m.mode == "mpc") if args.horizons else ():
        for h in sorted(set(args.horizons)):
            stats, latency, _ = run(method, args.horizons_terrain, h)
            horizons.append(episode_row(args.horizons_terrain, method, h, stats, latency))
            write_csv(args.out / "horizons.csv", horizons)
            print(f"[evaluate] horizons {method.name} H = {h}: planner {_ms(latency['planner_ms_median'])} ms, "
                  f"reward {horizons[-1]['return_mean']:.2f}", flush=True)  # fmt: skip
    inverse = [m for m in args.methods if m.plans_root_force]
    for method in inverse if args.root_force_weights else ():
        for lam in sorted(set(args.root_force_weights)):
            stats, latency, h = run(method, args.horizons_terrain, fixed_h,
                                    planner=dataclasses.replace(planners[method], root_force_weight=lam))  # fmt: skip
            row = episode_row(args.horizons_terrain, method, h, stats, latency)
            root_force.append({"root_force_weight": lam, **row})
            write_csv(args.out / "root_force.csv", root_force)
            print(f"[evaluate] root force {method.name} lambda = {lam:g}: reward {row['return_mean']:.2f}, survive "
                  f"{row['survival']:.1%}, planned root force {row['root_force_mean']} N, discarded "
                  f"{row['discarded_share']}", flush=True)  # fmt: skip
    if predictions:  # the CSVs are written as their rows come in (above)
        plot_predictions(predictions, args.out / "prediction_errors.png")
    if horizons:
        plot_horizons(horizons, args.out / "horizons.png", 1e3 * budget)
    if root_force:
        plot_root_force(root_force, args.out / "root_force.png")
    meta = {
        "checkpoint": str(args.checkpoint or SHIPPED_DIR),
        "iterations": trained.card.get("iterations", "?"),
        "device": torch.cuda.get_device_name(device) if device.startswith("cuda") else "cpu",
        "commit": commit,
        "num_envs": args.num_envs,
        "seconds": args.seconds,
        "seed": args.seed,
        "start": args.start,
        "cell_size": args.cell_size,
        "planner_models": args.planner_models,
        "planner_model_variants": list(trained.planner_dynamics),
        "env_overrides": args.env,
        "terrains": args.terrains,
        "methods": [m.name for m in args.methods],
        "horizon": args.horizon,
        "horizons": args.horizons,
        "horizons_terrain": args.horizons_terrain,
        "root_force_weights": args.root_force_weights,
        "planner_overrides": args.planner,
        "planners": {m.name: dataclasses.asdict(cfg) for m, cfg in planners.items()},
        "planner_horizon": fixed_h if fixed_h is not None else "per variant (pepc_warp.deploy.EVAL_HORIZONS)",
        "budget_ms": 1e3 * budget,
        "on_miss": "the policy's action" if args.fallback_on_miss else "the planner's action, counted",
    }
    (args.out / "settings.json").write_text(json.dumps(meta, indent=2))
    write_report(args.out, meta, episodes, predictions, horizons, root_force, robots)
    print(f"[evaluate] wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
