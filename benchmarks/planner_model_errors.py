#!/usr/bin/env python
"""A checkpoint's planner models (``planner_<variant>.pt``) against the dream models they came from, re-scored
on fresh rollouts of its policy (any seed, no training): H-step errors and the inverse map's errors.

    python benchmarks/planner_model_errors.py --num-envs 16 --steps 200 --seed 2 --device cpu --out errors.csv

For every evaluation terrain the policy runs ``--num-envs`` robots for ``--steps`` control steps
(:func:`~pepc_warp.evaluation.policy_log`); each variant that has a planner model is rolled out open loop
1..``--horizon`` steps under the recorded torques (:func:`~pepc_warp.evaluation.prediction_errors`), and
its inverse map gives back the recorded joint torques (:func:`~pepc_warp.evaluation.inverse_map_errors`).
One CSV row per terrain, variant and model; the table printed last gives the H-step ratio planner / dream.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)


def parse_args(argv=None) -> argparse.Namespace:
    from pepc_warp.terrains import EVAL_TERRAINS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="a shipped folder (default: the shipped models)")
    p.add_argument("--terrains", nargs="+", default=list(EVAL_TERRAINS), choices=list(EVAL_TERRAINS))
    p.add_argument("--num-envs", type=int, default=16, help="robots per terrain")
    p.add_argument("--steps", type=int, default=200, help="control steps recorded per robot")
    p.add_argument("--horizon", type=int, default=16, help="largest scored prediction horizon")
    p.add_argument(
        "--seed", type=int, default=2, help="the rollouts' seed (the fine-tune scored on seed + 1 of its own)"
    )
    p.add_argument("--device", default=None, help="torch/Warp device (default: cuda if available, else cpu)")
    p.add_argument("--out", type=Path, required=True, help="CSV path")
    args = p.parse_args(argv)
    if args.num_envs < 1 or args.steps <= args.horizon or args.horizon < 1:
        p.error("need --num-envs >= 1, --horizon >= 1 and --steps > --horizon")
    return args


def rows_for(trained, terrain: str, log: dict, horizon: int) -> list[dict]:
    """CSV rows of every planner model and its dream model on one terrain's ``log``."""
    from pepc_warp.evaluation import error_columns, prediction_errors

    rows = []
    for variant, planner in trained.planner_dynamics.items():
        models = {"dream": trained.dynamics[variant], "planner": planner}
        errs = prediction_errors(models, log, horizon)
        rows += [{"terrain": terrain, "variant": variant, "model": name, **error_columns(errs[name], model, log)}
                 for name, model in models.items()]  # fmt: skip
    return rows


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from pepc_warp.evaluation import policy_log
    from pepc_warp.training.shipped import SHIPPED_DIR, load_trained
    from pepc_warp.warp_logging import quiet_warp

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    quiet_warp()
    source = Path(args.checkpoint) if args.checkpoint else SHIPPED_DIR
    try:
        trained = load_trained(source, device=device)
    except (FileNotFoundError, ValueError, KeyError) as err:
        raise SystemExit(f"planner_model_errors: {err}") from None
    if not trained.planner_dynamics:
        raise SystemExit(f"planner_model_errors: {source} ships no planner models (card 'planner_dynamics'); "
                         "nothing to compare")  # fmt: skip
    rows = []
    for terrain in args.terrains:
        print(f"{terrain}: {args.num_envs} robots x {args.steps} steps, seed {args.seed}", flush=True)
        log = {k: v.cpu().numpy() for k, v in policy_log(trained, terrain, args.num_envs, args.steps, device,
                                                          args.seed).items()}  # fmt: skip
        rows += rows_for(trained, terrain, log, args.horizon)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    h = args.horizon
    print(f"\n| terrain | variant | state H={h}: dream -> planner | ratio | base H={h} | joint-torque error (of RMS) |")
    print("|---|---|---|---|---|---|")
    key = {(r["terrain"], r["variant"], r["model"]): r for r in rows}
    for terrain in args.terrains:
        for variant in trained.planner_dynamics:
            d, p = key[(terrain, variant, "dream")], key[(terrain, variant, "planner")]
            s, b = f"state_h{h}", f"base_h{h}"
            print(f"| {terrain} | {variant} | {d[s]:.3g} -> {p[s]:.3g} | {p[s] / d[s]:.2f} | "
                  f"{d[b]:.3g} -> {p[b]:.3g} | {d['torque_rel_rmse']:.2f} -> {p['torque_rel_rmse']:.2f} |")  # fmt: skip
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
