"""Fine-tune trained dynamics variants on multi-step rollouts of the trained policy; write new models.

    python scripts/finetune_dynamics.py --out results/ft16                   # the shipped models
    python scripts/finetune_dynamics.py --out results/ft1 --rollout-horizon 1 # the one-step control
    python scripts/evaluate.py --checkpoint results/ft16/models --methods policy mpc:ours --out ...

The trained policy (``--checkpoint``, default the shipped models) runs ``--num-envs`` robots for
``--steps`` control steps on each of ``--train-terrains`` (default the training curriculum's grid,
robots over all its rows), and every ``--variants`` model, starting from its trained weights and input
standardisation, takes ``--train-steps`` Adam steps on the open-loop ``--rollout-horizon``-step
rollout loss (:func:`pepc_warp.models.multistep.rollout_loss`, the length ramped up from one step
over ``--ramp-steps``; ``--rollout-horizon 1`` is the one-step loss the training loop uses), plus
``--inverse-weight`` times the inverse objective on the same windows (the joint torques through g,
which the inverse planner applies, and ``--inverse-root-weight`` times its root force;
:func:`~pepc_warp.models.multistep.window_inverse_loss`). ``--rollouts FILE`` keeps the recorded
rollouts for a later run with other losses. The
policy, encoder and the Dreamer's other heads are not touched, so the new folder differs from the
source in those variants only. The 1..``--horizon``-step prediction errors of every variant, before
and after, are scored on fresh rollouts of the same policy on each evaluation terrain
(``--test-terrains``; other robots, another seed): ``errors.csv``, ``errors.png``, ``summary.md``;
the models go to ``<out>/models`` (a shipped folder that every script takes as ``--checkpoint``).
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import sys
import time
from pathlib import Path

FINETUNED_VARIANTS = ("ours", "delan", "lnn_forward", "onn")
"""Variants trained through their forward map on the whole state: those the rollout loss applies to."""


def parse_args(argv=None) -> argparse.Namespace:
    from pepc_warp.terrains import EVAL_TERRAINS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="a shipped folder or model_<it>.pt (default: the shipped models)")
    p.add_argument("--out", type=Path, required=True, help="results folder (the models go to <out>/models)")
    p.add_argument("--variants", nargs="+", default=["ours"], choices=FINETUNED_VARIANTS)
    p.add_argument("--rollout-horizon", type=int, default=16, help="steps of the open-loop rollout loss")
    p.add_argument("--ramp-steps", type=int, default=500, help="Adam steps over which the rollout length ramps up")
    p.add_argument("--train-steps", type=int, default=1500, help="Adam steps per variant")
    p.add_argument("--batch-steps", type=int, default=1024, help="model steps per Adam step (windows x horizon)")
    p.add_argument(
        "--inverse-weight",
        type=float,
        default=0.0,
        help="weight of the inverse objective (the joint torques through g) beside the rollout loss; it keeps "
        "the inverse map that the inverse planner applies (0: off; Lagrangian variants only)",
    )
    p.add_argument(
        "--inverse-root-weight",
        type=float,
        default=0.0,
        help="weight of the root-force term inside the inverse objective (0: joint torques only; a root term "
        "lets the root rows of M and the force network shrink together, which cuts the root force and "
        "spoils the forward map)",
    )
    p.add_argument(
        "--rollouts",
        type=Path,
        default=None,
        help="file of the recorded rollouts: written after recording, reused by a later run with the same "
        "checkpoint and rollout settings (other --variants, losses or training steps)",
    )
    p.add_argument("--lr", type=float, default=3e-4, help="Adam's learning rate (cosine-annealed to 5%%)")
    p.add_argument(
        "--train-terrains",
        nargs="+",
        default=["curriculum"],
        help="'curriculum', 'flat' or evaluation terrains: where the training rollouts run",
    )
    p.add_argument("--num-envs", type=int, default=256, help="robots per training terrain")
    p.add_argument("--steps", type=int, default=200, help="control steps recorded per training robot")
    p.add_argument("--test-terrains", nargs="+", default=list(EVAL_TERRAINS), choices=list(EVAL_TERRAINS))
    p.add_argument("--test-envs", type=int, default=32, help="robots per evaluation terrain for the errors")
    p.add_argument("--test-steps", type=int, default=200, help="control steps recorded per test robot")
    p.add_argument("--horizon", type=int, default=16, help="largest scored prediction horizon")
    p.add_argument("--device", default=None, help="torch/Warp device (default: cuda if available, else cpu)")
    p.add_argument("--seed", type=int, default=0, help="training rollouts' seed (the test rollouts take seed + 1)")
    args = p.parse_args(argv)
    if args.rollout_horizon < 1 or args.horizon < 1 or args.train_steps < 1 or args.ramp_steps < 0:
        p.error("--rollout-horizon, --horizon and --train-steps must be >= 1, --ramp-steps >= 0")
    if args.steps < args.rollout_horizon or args.test_steps < args.horizon:
        p.error("--steps must be >= --rollout-horizon and --test-steps >= --horizon")
    if args.num_envs < 1 or args.test_envs < 1 or not (args.lr > 0 and math.isfinite(args.lr)):
        p.error("--num-envs and --test-envs must be >= 1, --lr > 0")
    if not (args.inverse_weight >= 0 and math.isfinite(args.inverse_weight)):
        p.error("--inverse-weight must be finite and >= 0")
    if not (args.inverse_root_weight >= 0 and math.isfinite(args.inverse_root_weight)):
        p.error("--inverse-root-weight must be finite and >= 0")
    if args.inverse_weight > 0 and "onn" in args.variants:
        p.error("--inverse-weight needs Lagrangian variants; onn has no inverse map")
    if args.batch_steps < args.rollout_horizon:
        p.error("--batch-steps must be >= --rollout-horizon")
    return args


def error_rows(errs: dict, terrain: str, stage: str, models: dict, log: dict) -> list[dict]:
    """One CSV row per variant: its prediction errors ``errs`` on ``log`` and its inverse map's."""
    from pepc_warp.evaluation import error_columns

    return [
        {"terrain": terrain, "variant": variant, "stage": stage, **error_columns(e, models[variant], log)}
        for variant, e in errs.items()
    ]


def plot(rows: list[dict], horizon: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terrains = list(dict.fromkeys(r["terrain"] for r in rows))
    cols = min(len(terrains), 3)
    grid = (math.ceil(len(terrains) / cols), cols)
    fig, axes = plt.subplots(*grid, figsize=(3.6 * cols, 3.0 * grid[0]), squeeze=False, sharey=True)
    hs = list(range(1, horizon + 1))
    for ax in axes.flat[len(terrains) :]:
        ax.set_visible(False)
    for ax, terrain in zip(axes.flat, terrains, strict=False):
        for r in (r for r in rows if r["terrain"] == terrain):
            ys = [min(r[f"state_h{h}"], 1e4) for h in hs]
            ax.plot(hs, ys, "-" if r["stage"] == "after" else "--", label=f"{r['variant']} {r['stage']}")
        ax.set_title(terrain)
        ax.set_xlabel("prediction steps")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    for row in axes:
        row[0].set_ylabel("normalized MSE of the state")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


ROLLOUT_KEYS = ("train_terrains", "num_envs", "steps", "rollout_horizon", "test_terrains", "test_envs", "test_steps",
                "seed")  # fmt: skip
"""The settings that decide the recorded rollouts (with the checkpoint): a ``--rollouts`` file is reused
only where they match."""


def collect_rollouts(args, trained, source: Path, device: str):
    """The training windows ``(z0, us, truth)`` on ``device`` and the held-out logs per test terrain:
    recorded with the policy, or read from ``--rollouts`` when that file holds the same settings (a new
    file is written there after recording)."""
    import torch

    from pepc_warp.evaluation import policy_log
    from pepc_warp.models.multistep import windows

    key = {"checkpoint": str(source.resolve()), **{k: getattr(args, k) for k in ROLLOUT_KEYS}}
    if args.rollouts is not None and args.rollouts.is_file():
        try:
            saved = torch.load(args.rollouts, map_location="cpu", weights_only=True)
        except Exception as e:
            raise SystemExit(f"--rollouts {args.rollouts}: not a rollout file of this script ({e})") from e
        if not isinstance(saved, dict) or saved.get("settings") != key:
            found = saved.get("settings") if isinstance(saved, dict) else None
            raise SystemExit(f"--rollouts {args.rollouts} was recorded with other settings: {found}, need {key}")
        print(f"rollouts: read from {args.rollouts}", flush=True)
        z0, us, truth, tests = (saved[k] for k in ("z0", "us", "truth", "tests"))
    else:
        parts = []
        for terrain in args.train_terrains:
            print(f"rollouts: {args.num_envs} robots x {args.steps} steps on {terrain}", flush=True)
            parts.append(windows(policy_log(trained, terrain, args.num_envs, args.steps, device, args.seed),
                                 args.rollout_horizon))  # fmt: skip
        z0, us, truth = (torch.cat(t).cpu() for t in zip(*parts, strict=True))
        tests = {}
        for terrain in args.test_terrains:
            print(f"held-out rollouts: {args.test_envs} robots x {args.test_steps} steps on {terrain}", flush=True)
            log = policy_log(trained, terrain, args.test_envs, args.test_steps, device, args.seed + 1)
            tests[terrain] = {k: v.cpu() for k, v in log.items()}
        if args.rollouts is not None:
            args.rollouts.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"settings": key, "z0": z0, "us": us, "truth": truth, "tests": tests}, args.rollouts)
    tests = {t: {k: v.numpy() for k, v in log.items()} for t, log in tests.items()}
    return z0.to(device), us.to(device), truth.to(device), tests


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from pepc_warp.envs.go1_env import terrain_from_name
    from pepc_warp.evaluation import prediction_errors
    from pepc_warp.models.multistep import train_dynamics_rollouts
    from pepc_warp.provenance import git_commit
    from pepc_warp.training.shipped import SHIPPED_DIR, load_trained, save_trained
    from pepc_warp.warp_logging import quiet_warp

    for name in args.train_terrains:
        terrain_from_name(name)  # a clear error for an unknown name before any work
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    quiet_warp()
    source = Path(args.checkpoint) if args.checkpoint else SHIPPED_DIR
    trained = load_trained(source, device=device)
    missing = [v for v in args.variants if v not in trained.dynamics]
    if missing:
        raise SystemExit(f"the checkpoint has no {missing} dynamics; it has {', '.join(trained.dynamics)}")
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    z0, us, truth, tests = collect_rollouts(args, trained, source, device)
    collect_s = time.perf_counter() - t0
    models = {v: copy.deepcopy(trained.dynamics[v]) for v in args.variants}  # the dream's own model stays
    rows = []
    for terrain, log in tests.items():
        rows += error_rows(prediction_errors(models, log, args.horizon), terrain, "before", models, log)
    losses, train_s = {}, {}
    batch = max(args.batch_steps // args.rollout_horizon, 1)
    for v, model in models.items():
        print(f"{v}: {args.train_steps} Adam steps of {batch} windows ({z0.shape[0]} windows of "
              f"{args.rollout_horizon} steps)", flush=True)  # fmt: skip
        torch.manual_seed(args.seed)
        t1 = time.perf_counter()
        with torch.enable_grad():
            losses[v] = train_dynamics_rollouts(
                model, z0, us, truth, steps=args.train_steps, batch_size=batch, lr=args.lr, seed=args.seed,
                ramp_steps=args.ramp_steps, fit_normalization=False, log_every=max(args.train_steps // 10, 1),
                inverse_weight=args.inverse_weight, inverse_root_weight=args.inverse_root_weight,
            )  # fmt: skip
        train_s[v] = time.perf_counter() - t1
        if not all(math.isfinite(x) for x in losses[v][-10:]):
            raise SystemExit(f"{v}: the rollout loss is not finite at the end of training; nothing written")
    for terrain, log in tests.items():
        rows += error_rows(prediction_errors(models, log, args.horizon), terrain, "after", models, log)
    trained.planner_dynamics.update(models)
    with (args.out / "errors.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot(rows, args.horizon, args.out / "errors.png")
    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    device_name = torch.cuda.get_device_name() if device.startswith("cuda") else "cpu"
    final = {v: float(torch.tensor(ls[-10:]).median()) for v, ls in losses.items()}
    card = {"finetune": {"variants": args.variants, "source": str(source), "settings": settings,
                         "windows": int(z0.shape[0]), "final_rollout_losses": final, "train_s": train_s,
                         "device": device_name, "commit": git_commit()}}  # fmt: skip
    save_trained(trained, args.out / "models", source, card)
    lines = [f"# Dynamics fine-tune ({device_name}, commit {card['finetune']['commit']})", "",
             f"Settings: `{json.dumps(settings)}`", "",
             f"{z0.shape[0]} training windows; rollouts {collect_s:.0f} s; training "
             + ", ".join(f"{v} {s:.0f} s (final loss {final[v]:.4g})" for v, s in train_s.items()), "",
             f"| terrain | variant | state H=1 before / after | H={args.horizon} before / after | "
             f"base H={args.horizon} before / after | inverse map: torque error (of RMS) | root force RMS [N] |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    key = {(r["terrain"], r["variant"], r["stage"]): r for r in rows}
    h = args.horizon
    for terrain in tests:
        for v in args.variants:
            b, a = key[(terrain, v, "before")], key[(terrain, v, "after")]
            cols = ("state_h1", f"state_h{h}", f"base_h{h}", "torque_rel_rmse", "root_force_rms")
            cells = [f"{b[c]:.3g} / {a[c]:.3g}" for c in cols]
            lines.append(f"| {terrain} | {v} | " + " | ".join(cells) + " |")
    (args.out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
