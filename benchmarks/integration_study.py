#!/usr/bin/env python
"""Integration inside the 20 ms control step (``LagrangianConfig.integrator`` / ``.substeps``, issue 30)
on an underactuated system with a known mass matrix: a pendulum driven on a free cart
(``pepc_warp.models.systems.CartPendulum``), its episodes integrated finely (the continuous-time
motion, not the models' scheme).

Fits a Lagrangian variant with each scheme (semi-implicit Euler with 1, 2, 4 substeps, the midpoint
rule with 1 and 2) and the opaque MLP (``onn``) on the same random-torque episodes and training
budget, and prints the held-out open-loop error at 1..H steps, normalised by the state's variance,
beside the exact equations of motion advanced by each scheme (the scheme's own error floor).

With ``--go1`` the data are instead the shipped policy's rollouts on ``--terrain`` (heading-frame
transitions of the first 75% of the robots, ``_go1_transitions``; the rest held out, scored by
:func:`pepc_warp.evaluation.prediction_errors` over the whole state and the base state); there are
no exact rows.

    python benchmarks/integration_study.py --out integration_study.csv
    python benchmarks/integration_study.py --go1 --num-envs 64 --steps 200 --hidden 64 64 --out go1.csv
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from the source tree)

SCHEMES = (("euler", 1), ("euler", 2), ("euler", 4), ("midpoint", 1), ("midpoint", 2))
"""(integrator, substeps) of the Lagrangian fits and of the exact rows."""
GO1_SCHEMES = (("euler", 1), ("euler", 2), ("midpoint", 1))
"""The schemes fitted on Go1 rollouts (each costs about its accelerations per step in training)."""
REPORTED = (1, 2, 4, 8, 16)
"""Horizons printed (the CSV has every one up to --horizon)."""
HELD_OUT_SPREAD = 0.8
"""Held-out episodes start inside the training box (accuracy, not extrapolation)."""


class ExactModel:
    """The system's exact equations of motion behind the models' ``step(z, u)`` on torch tensors."""

    def __init__(self, system):
        self.system = system

    def step(self, z, u):
        import torch

        return torch.as_tensor(self.system.step(z.double().numpy(), u.double().numpy()), dtype=z.dtype)


def scheme_name(integrator: str, substeps: int) -> str:
    return f"{integrator} x{substeps}"


def fit(name: str, cfg: dict, train: dict, args, batch_size: int = 512, lr: float = 3e-3) -> tuple[object, float]:
    """A variant trained on ``train``, and its training seconds (``cfg``: the system's sizes and scheme)."""
    import torch

    from pepc_warp.models.evaluation import train_dynamics
    from pepc_warp.models.variants import make_dynamics

    torch.manual_seed(args.seed)
    model = make_dynamics(name, hidden=tuple(args.hidden), dt=args.dt, **cfg)
    t0 = time.perf_counter()
    train_dynamics(model, train, steps=args.train_steps, batch_size=batch_size, lr=lr, seed=args.seed)
    return model, time.perf_counter() - t0


def row(model_name: str, scheme: str, errors, train_s: float, prefix: str = "nmse") -> dict:
    out = {"model": model_name, "scheme": scheme, "train_s": round(train_s, 2)}
    out.update({f"{prefix}_h{h}": float(e) for h, e in enumerate(errors, start=1)})
    return out


def go1_rows(args) -> list[dict]:
    """The schemes and ``onn`` fitted on the shipped policy's rollouts; held-out state and base errors."""
    import torch
    from _go1_transitions import shipped_policy_transitions

    from pepc_warp.evaluation import prediction_errors
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    torch.manual_seed(args.seed)
    data, test = shipped_policy_transitions(args.terrain, args.num_envs, args.steps, "cpu", args.seed)
    torch.set_num_threads(1)  # small networks: more threads only contend
    models, seconds = {}, {}
    for integrator, substeps in GO1_SCHEMES:
        name = f"{args.variant} {scheme_name(integrator, substeps)}"
        models[name], seconds[name] = fit(args.variant, {"integrator": integrator, "substeps": substeps}, data, args,
                                          batch_size=1024, lr=1e-3)  # fmt: skip
        print(f"{name}: trained in {seconds[name]:.0f} s", flush=True)
    models["onn"], seconds["onn"] = fit("onn", {}, data, args, batch_size=1024, lr=1e-3)
    errs = prediction_errors(models, test, args.horizon)
    rows = []
    for name, e in errs.items():
        model_name, _, scheme = name.partition(" ")
        r = row(model_name, scheme or "-", e["state"], seconds[name])
        r.update({f"base_h{h}": float(v) for h, v in enumerate(e["base"], start=1)})
        rows.append(r)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="CSV of the rows")
    p.add_argument("--variant", default="lnn_forward", choices=("lnn_forward", "delan", "ours"))
    p.add_argument("--episodes", type=int, default=64, help="training episodes (16 more are held out)")
    p.add_argument("--episode-steps", type=int, default=50)
    p.add_argument("--hidden", type=int, nargs="+", default=[32, 32])
    p.add_argument("--train-steps", type=int, default=1500)
    p.add_argument("--horizon", type=int, default=16)
    p.add_argument("--dt", type=float, default=0.02, help="control step [s]")
    p.add_argument("--truth-substeps", type=int, default=50, help="midpoint steps per control step of the data")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--go1", action="store_true", help="the shipped policy's Go1 rollouts instead of the cart")
    p.add_argument("--terrain", default="flat", help="--go1: evaluation terrain of the rollouts")
    p.add_argument("--num-envs", type=int, default=64, help="--go1: robots rolled out")
    p.add_argument("--steps", type=int, default=200, help="--go1: recorded control steps per robot")
    args = p.parse_args(argv)
    if args.go1:
        if args.num_envs < 4 or args.steps < args.horizon or args.train_steps < 1:
            p.error("--go1 needs --num-envs >= 4, --steps >= --horizon and --train-steps >= 1")
        rows = go1_rows(args)
        print_table(rows, args.horizon)
        write_rows(args.out, rows)
        return 0
    if args.episodes < 1 or args.episode_steps < args.horizon or args.train_steps < 1 or args.truth_substeps < 1:
        p.error("need --episodes >= 1, --episode-steps >= --horizon, --train-steps >= 1, --truth-substeps >= 1")

    import torch

    from pepc_warp.models.evaluation import as_dataset, rollout_errors
    from pepc_warp.models.systems import CartPendulum, simulate_episodes

    torch.set_num_threads(1)  # a 2-state system: more threads only contend
    truth = CartPendulum(dt=args.dt, substeps=args.truth_substeps, integrator="midpoint")
    train = as_dataset(simulate_episodes(truth, args.episodes, args.episode_steps, seed=args.seed + 1))
    test = as_dataset(simulate_episodes(truth, 16, args.episode_steps, seed=args.seed + 2, spread=HELD_OUT_SPREAD))
    variance = test["z"].reshape(-1, 4).var(0)

    def errors(model):
        return rollout_errors(model, test, args.horizon, normalize=variance, angle_dims=(1,))

    rows = []
    for integrator, substeps in SCHEMES:
        scheme = scheme_name(integrator, substeps)
        exact = ExactModel(CartPendulum(dt=args.dt, substeps=substeps, integrator=integrator))
        rows.append(row("exact", scheme, errors(exact), 0.0))
        cfg = {"nq": 2, "nu": 1, "integrator": integrator, "substeps": substeps}
        model, seconds = fit(args.variant, cfg, train, args)
        rows.append(row(args.variant, scheme, errors(model), seconds))
    model, seconds = fit("onn", {"nq": 2, "nu": 1}, train, args)
    rows.append(row("onn", "-", errors(model), seconds))
    print_table(rows, args.horizon)
    write_rows(args.out, rows)
    return 0


def write_rows(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def print_table(rows: list[dict], horizon: int) -> None:
    shown = [h for h in REPORTED if h <= horizon]
    base = "base_h1" in rows[0]
    head = " ".join(f"{'H=' + str(h):>9s}" for h in shown)
    print(f"{'model':12s} {'scheme':12s} {head}" + (f"  | base {head}" if base else "") + "   train s")
    for r in rows:
        cells = " ".join(f"{r[f'nmse_h{h}']:9.3g}" for h in shown)
        if base:
            cells += "  |      " + " ".join(f"{r[f'base_h{h}']:9.3g}" for h in shown)
        print(f"{r['model']:12s} {r['scheme']:12s} {cells}   {r['train_s']:7.1f}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
