#!/usr/bin/env python
"""One-step against multi-step training of the dynamics variants on Go1 rollouts (issue 30).

Every row is fitted on the same rollouts of the shipped policy on ``--terrain`` (the first 75% of the
robots) with the same networks and Adam steps, and scored on the rest by
:func:`pepc_warp.evaluation.prediction_errors` (open loop under the recorded torques, 1..H steps).
``train H = 1`` is the one-step loss the package trains with (:func:`train_dynamics`, batches of
1,024 transitions); ``train H = k`` is :func:`pepc_warp.models.multistep.rollout_loss` over k-step
windows, batches of 1,024 / k windows, so every Adam step sees the same 1,024 model steps. The
model, and so the planner's cost per step, is the same in every row of a variant.

    python benchmarks/multistep_study.py --terrain flat --train-horizons 1 4 8 --out multistep.csv
"""

from __future__ import annotations

import argparse
import sys
import time

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
from _go1_transitions import add_rollout_arguments
from integration_study import print_table, row, write_rows

BATCH_STEPS = 1024
"""Model steps per Adam step (transitions for H = 1, windows x H otherwise)."""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_rollout_arguments(p)
    p.add_argument("--variants", nargs="+", default=["delan", "onn"], help="forward-trained variants to fit")
    p.add_argument("--train-horizons", type=int, nargs="+", default=[1, 8], help="rollout lengths of the loss")
    p.add_argument(
        "--ramp-steps",
        type=int,
        default=0,
        help="Adam steps over which the rollout length grows from 1 (0: full length from the start)",
    )
    p.add_argument("--train-steps", type=int, default=1500, help="Adam steps per model")
    p.add_argument("--horizon", type=int, default=16, help="scored prediction horizon")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.num_envs < 4 or args.steps < max(args.horizon, *args.train_horizons) or args.train_steps < 1:
        p.error("need --num-envs >= 4, --steps >= every horizon and --train-steps >= 1")
    if args.ramp_steps < 0:
        p.error("--ramp-steps must be >= 0")
    if min(args.train_horizons) < 1 or max(args.train_horizons) > BATCH_STEPS:
        p.error(f"--train-horizons must lie in [1, {BATCH_STEPS}]")

    import torch
    from _go1_transitions import heading_transitions, shipped_policy_logs

    from pepc_warp.evaluation import prediction_errors
    from pepc_warp.evaluation.prediction import windows
    from pepc_warp.models.evaluation import train_dynamics
    from pepc_warp.models.multistep import train_dynamics_rollouts
    from pepc_warp.models.variants import VARIANT_NAMES, make_dynamics
    from pepc_warp.warp_logging import quiet_warp

    unknown = sorted(set(args.variants) - set(VARIANT_NAMES))
    if unknown or {"lnn_inverse", "com_lnn"} & set(args.variants):
        p.error(f"--variants: forward-trained variants of the whole state only, from {VARIANT_NAMES}; got {unknown}")
    quiet_warp()
    train_log, test_log = shipped_policy_logs(args.terrain, args.num_envs, args.steps, args.device, args.seed)
    test_log = {k: v.numpy() for k, v in test_log.items()}
    one_step = heading_transitions(train_log)
    if args.device == "cpu":
        torch.set_num_threads(1)  # small networks: more threads only contend
    models, seconds, fits = {}, {}, []
    for name in args.variants:
        for h in args.train_horizons:
            key = f"{name} train H={h}"
            torch.manual_seed(args.seed)
            model = make_dynamics(name, hidden=tuple(args.hidden)).to(args.device)
            t0 = time.perf_counter()
            if h == 1:
                train_dynamics(model, one_step, steps=args.train_steps, batch_size=BATCH_STEPS, lr=1e-3, seed=args.seed)
            else:
                z0, us, truth = (t.to(args.device) for t in windows(train_log, h))
                train_dynamics_rollouts(model, z0, us, truth, steps=args.train_steps, batch_size=BATCH_STEPS // h,
                                        lr=1e-3, seed=args.seed, ramp_steps=args.ramp_steps)  # fmt: skip
            seconds[key] = time.perf_counter() - t0
            models[key] = model
            fits.append((name, f"train H={h}", key))
            print(f"{key}: trained in {seconds[key]:.0f} s", flush=True)
    errs = prediction_errors(models, test_log, args.horizon)
    rows = []
    for name, scheme, key in fits:
        r = row(name, scheme, errs[key]["state"], seconds[key])
        r.update({f"base_h{h}": float(v) for h, v in enumerate(errs[key]["base"], start=1)})
        rows.append(r)
    print_table(rows, args.horizon)
    write_rows(args.out, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
