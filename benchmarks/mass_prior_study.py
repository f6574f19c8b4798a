#!/usr/bin/env python
"""The total-mass prior on an underactuated system with a known mass matrix: a pendulum driven on a
free cart (``pepc_warp.models.systems.CartPendulum``), whose cart mass ``M_xx`` is the total mass.

Trains a Lagrangian model of each mass structure and loss with and without the prior
(``LagrangianConfig.mass_prior_weight``) on the same random-torque episodes, and prints the learned
``M_xx`` against the truth and the held-out open-loop error of the forward map at 1 and 10 steps.

    python benchmarks/mass_prior_study.py --out mass_prior_study.csv
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from the source tree)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="CSV of the rows")
    p.add_argument("--episodes", type=int, default=64, help="training episodes (16 more are held out)")
    p.add_argument("--episode-steps", type=int, default=50)
    p.add_argument("--hidden", type=int, nargs="+", default=[32, 32])
    p.add_argument("--train-steps", type=int, default=600)
    p.add_argument("--prior-weight", type=float, default=1.0)
    p.add_argument("--horizon", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.episodes < 1 or args.episode_steps < args.horizon or args.train_steps < 1 or not args.prior_weight > 0:
        p.error("need --episodes >= 1, --episode-steps >= --horizon, --train-steps >= 1, --prior-weight > 0")

    import torch

    from pepc_warp.models.evaluation import as_dataset, train_dynamics
    from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics
    from pepc_warp.models.systems import CartPendulum, simulate_episodes

    torch.set_num_threads(1)  # a 2-state system: more threads only contend
    system = CartPendulum()
    train = as_dataset(simulate_episodes(system, args.episodes, args.episode_steps, seed=args.seed + 1))
    test = simulate_episodes(system, 16, args.episode_steps, seed=args.seed + 2, spread=0.8)
    z0 = torch.as_tensor(test["z"][0], dtype=torch.float32)
    u = torch.as_tensor(test["u"], dtype=torch.float32)
    z_next = torch.as_tensor(test["z_next"], dtype=torch.float32)
    q_all = torch.as_tensor(test["z"][..., :2], dtype=torch.float32).reshape(-1, 2)
    rows = []
    for mass in ("full", "diagonal"):
        for objective in ("inverse", "forward"):
            for weight in (0.0, args.prior_weight):
                torch.manual_seed(args.seed)
                prior = {"total_mass": system.total_mass, "mass_prior_weight": weight, "translational": 1}
                cfg = LagrangianConfig(mass=mass, objective=objective, hidden=tuple(args.hidden), nq=2, nu=1, **prior)
                model = LagrangianDynamics(cfg)
                t0 = time.time()
                train_dynamics(model, train, steps=args.train_steps, batch_size=512, lr=3e-3, seed=args.seed)
                with torch.no_grad():
                    cart_mass = float(model.mass_matrix(q_all)[:, 0, 0].mean())
                    z, errors = z0, []
                    for k in range(args.horizon):
                        z = model.step(z, u[k])
                        errors.append(float((z - z_next[k]).pow(2).mean()))
                row = {"mass": mass, "objective": objective, "prior_weight": weight, "cart_mass": cart_mass,
                       "true_mass": system.total_mass, "error_h1": errors[0], f"error_h{args.horizon}": errors[-1],
                       "train_s": time.time() - t0}  # fmt: skip
                rows.append(row)
                print(f"{mass:8s} {objective:7s} prior {weight:g}: M_xx {cart_mass:.3f} (true {system.total_mass:g}), "
                      f"error H = 1 {errors[0]:.3g}, H = {args.horizon} {errors[-1]:.3g}", flush=True)  # fmt: skip
    with open(args.out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
