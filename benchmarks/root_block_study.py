#!/usr/bin/env python
"""Does ``lnn_inverse``'s root block collapse, and what holds it: a forward-map term, the total-mass
prior, or a force network that reads the torques?

Rolls out the shipped policy (``--num-envs`` robots, ``--steps`` control steps, CPU or CUDA) and
trains, on the same heading-frame transitions of the first 75% of the robots: ``ours``,
``lnn_forward``, ``lnn_inverse``; ``lnn_inverse`` with ``objective="both"`` (inverse plus forward
loss); ``lnn_inverse`` and ``ours`` with the total-mass prior (``LagrangianConfig.mass_prior_weight``,
the Go1's ``go1.TOTAL_MASS``); with a force network of (q, qdot, u) (``force_sees_torques``); and
``lnn_inverse`` with the scale-free root-force term (``root_loss="relative"``); and the arrow mass
matrix (``LagrangianConfig.mass="arrow"``) trained through g, with and without the prior, and through f.
Prints each model's mean root-block diagonal of M (the Go1's true translational entries are its
total mass, 12.74 kg) and its held-out H-step base-state error (``pepc_warp.evaluation.prediction_errors``).

    python benchmarks/root_block_study.py --num-envs 128 --steps 200 --train-steps 1500
    python benchmarks/root_block_study.py --models lnn_inverse "lnn_inverse+H(u)"
"""

from __future__ import annotations

import argparse
import sys
import time

import _bootstrap  # noqa: F401  (pepc_warp from the source tree)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--terrain", default="flat")
    p.add_argument("--num-envs", type=int, default=128)
    p.add_argument("--steps", type=int, default=200, help="recorded control steps per robot")
    p.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    p.add_argument("--train-steps", type=int, default=1500)
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--mass-prior-weight", type=float, default=1.0, help="weight of the total-mass prior rows")
    p.add_argument("--models", nargs="+", default=None, help="rows to train (default: all; names as printed)")
    args = p.parse_args(argv)
    if args.num_envs < 4 or args.steps < 16 or args.train_steps < 1 or not args.mass_prior_weight > 0:
        p.error("need --num-envs >= 4, --steps >= 16, --train-steps >= 1 and --mass-prior-weight > 0")

    import numpy as np
    import torch
    from _go1_transitions import shipped_policy_transitions

    from pepc_warp.evaluation import prediction_errors
    from pepc_warp.models.evaluation import train_dynamics
    from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics
    from pepc_warp.models.variants import make_dynamics
    from pepc_warp.robots import go1
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    torch.manual_seed(args.seed)
    data, test = shipped_policy_transitions(args.terrain, args.num_envs, args.steps, args.device, args.seed)
    cut = data["z"].shape[1]
    hidden = tuple(args.hidden)
    models = {
        "ours": make_dynamics("ours", hidden=hidden),
        "lnn_forward": make_dynamics("lnn_forward", hidden=hidden),
        "lnn_inverse": make_dynamics("lnn_inverse", hidden=hidden),
        "lnn_inverse+forward": LagrangianDynamics(LagrangianConfig(mass="full", objective="both", hidden=hidden)),
    }
    prior = {"total_mass": go1.TOTAL_MASS, "mass_prior_weight": args.mass_prior_weight}
    models["lnn_inverse+mass prior"] = make_dynamics("lnn_inverse", hidden=hidden, **prior)
    models["ours+mass prior"] = make_dynamics("ours", hidden=hidden, **prior)
    sees = {"force_sees_torques": True}  # H(q, qdot, u): the contact forces from what the legs push with
    models["lnn_inverse+H(u)"] = make_dynamics("lnn_inverse", hidden=hidden, **sees)
    models["lnn_inverse+H(u)+mass prior"] = make_dynamics("lnn_inverse", hidden=hidden, **sees, **prior)
    models["ours+H(u)"] = make_dynamics("ours", hidden=hidden, **sees)
    relative = {"root_loss": "relative"}  # a root-force term that shrinking the root rows does not lower
    models["lnn_inverse+relative root"] = make_dynamics("lnn_inverse", hidden=hidden, **relative)
    models["lnn_inverse+relative root+mass prior"] = make_dynamics("lnn_inverse", hidden=hidden, **relative, **prior)
    arrow = {"mass": "arrow", "hidden": hidden}  # dense root rows and columns, diagonal joint block
    models["arrow inverse"] = LagrangianDynamics(LagrangianConfig(objective="inverse", **arrow))
    models["arrow inverse+mass prior"] = LagrangianDynamics(LagrangianConfig(objective="inverse", **arrow, **prior))
    models["arrow forward"] = LagrangianDynamics(LagrangianConfig(objective="forward", **arrow))
    if args.models:
        unknown = sorted(set(args.models) - set(models))
        if unknown:
            raise SystemExit(f"root_block_study: unknown --models {unknown}; known: {sorted(models)}")
        models = {k: v for k, v in models.items() if k in args.models}
    print(f"{args.num_envs} robots x {args.steps} steps on {args.terrain}; trained on {cut} robots, held out "
          f"{args.num_envs - cut}; hidden {hidden}, {args.train_steps} Adam steps of 1024")  # fmt: skip
    for name, model in models.items():
        t0 = time.time()
        losses = train_dynamics(model, data, steps=args.train_steps, batch_size=1024, lr=1e-3, seed=args.seed)
        with torch.no_grad():
            q = data["z"].reshape(-1, data["z"].shape[-1])[:4096, : model.nq]
            root = torch.diagonal(model.mass_matrix(q), dim1=-2, dim2=-1)[:, : model.nb].mean(0)
        print(f"{name:20s} {time.time() - t0:5.0f} s, loss {np.mean(losses[-50:]):.4g}, root diag of M "
              f"{' '.join(f'{float(x):.3g}' for x in root)}", flush=True)  # fmt: skip
    errs = prediction_errors(models, test, 16)
    for name, e in errs.items():
        print(
            f"{name:20s} held-out base error H = 1, 4, 8, 16: "
            + " ".join(f"{e['base'][h - 1]:.3g}" for h in (1, 4, 8, 16))
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
