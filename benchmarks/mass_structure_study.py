#!/usr/bin/env python
"""Mass-matrix structure of the forward-trained Lagrangian model on Go1 rollouts (issue 30): diagonal
(``delan``; ``ours`` is the same model planned through g), arrow (dense root rows and columns, diagonal
joint block: ``LagrangianConfig.mass="arrow"``) and full (``lnn_forward``), beside ``onn``.

Every row is fitted on the same heading-frame transitions of the shipped policy's rollouts on
``--terrain`` (the first 75% of the robots, ``_go1_transitions``) with the same networks and training
budget, and scored on the rest by :func:`pepc_warp.evaluation.prediction_errors` (open loop under the
recorded torques, whole state and base state, 1..H steps). The cost columns time one forward step and
one inverse call of a model of each structure at ``--cost-batch`` states with [256, 256] networks (the
paper's Dreamer size) on the device the study runs on, median of ``--cost-repeats``.

    python benchmarks/mass_structure_study.py --terrain flat --num-envs 64 --steps 200 --out mass.csv
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import _bootstrap  # pepc_warp from the source tree; the planner benchmark's timer
from _go1_transitions import add_rollout_arguments
from integration_study import print_table, row, write_rows

STRUCTURES = (("delan", "diagonal"), ("arrow", "arrow"), ("lnn_forward", "full"))
"""(row name, ``LagrangianConfig.mass``) of the Lagrangian rows, all trained through the forward map."""
COST_HIDDEN = (256, 256)
"""Network widths of the cost columns (paper Table III, the Dreamer's)."""


def lagrangian(mass: str, hidden: tuple[int, ...], integrator: str = "euler"):
    from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics

    return LagrangianDynamics(LagrangianConfig(mass=mass, hidden=hidden, objective="forward", integrator=integrator))


def step_costs(mass: str, batch: int, repeats: int, device: str) -> tuple[float, float]:
    """Median seconds of one ``step`` and of one ``inverse`` call of a [256, 256] model, no autograd."""
    import torch

    model = lagrangian(mass, COST_HIDDEN).to(device)
    z = torch.randn(batch, 36, device=device)
    u = torch.randn(batch, 12, device=device)

    timer = _bootstrap.bench_planner().DeviceTimer("torch_cuda" if device.startswith("cuda") else "cpu")

    def timed(fn) -> float:
        times = [timer(fn) for _ in range(repeats + 1)][1:]  # the first call warms up
        return 1e-3 * statistics.median(times)

    with torch.no_grad():
        return timed(lambda: model.step(z, u)), timed(lambda: model.inverse(z[:, :18], z[:, 18:], z[:, 18:]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_rollout_arguments(p)
    p.add_argument("--train-steps", type=int, default=1500, help="Adam steps of 1,024 transitions per model")
    p.add_argument("--horizon", type=int, default=16)
    p.add_argument("--midpoint", action="store_true", help="also fit arrow M with one midpoint step")
    p.add_argument("--cost-batch", type=int, default=4096, help="states per timed call (0: no cost columns)")
    p.add_argument("--cost-repeats", type=int, default=10)
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.num_envs < 4 or args.steps < args.horizon or args.train_steps < 1 or args.cost_repeats < 1:
        p.error("need --num-envs >= 4, --steps >= --horizon, --train-steps >= 1 and --cost-repeats >= 1")

    import torch
    from _go1_transitions import shipped_policy_transitions

    from pepc_warp.evaluation import prediction_errors
    from pepc_warp.models.evaluation import train_dynamics
    from pepc_warp.models.variants import make_dynamics
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    torch.manual_seed(args.seed)
    data, test = shipped_policy_transitions(args.terrain, args.num_envs, args.steps, args.device, args.seed)
    if args.device == "cpu":
        torch.set_num_threads(1)  # small networks: more threads only contend
    hidden = tuple(args.hidden)
    fits = [(name, "euler x1", lambda m=mass: lagrangian(m, hidden)) for name, mass in STRUCTURES]
    if args.midpoint:
        fits.insert(2, ("arrow", "midpoint x1", lambda: lagrangian("arrow", hidden, "midpoint")))
    fits.append(("onn", "-", lambda: make_dynamics("onn", hidden=hidden)))
    models, seconds = {}, {}
    for name, scheme, build in fits:
        torch.manual_seed(args.seed)
        key = f"{name} {scheme}"
        models[key] = build().to(args.device)
        t0 = time.perf_counter()
        train_dynamics(models[key], data, steps=args.train_steps, batch_size=1024, lr=1e-3, seed=args.seed)
        seconds[key] = time.perf_counter() - t0
        print(f"{key}: trained in {seconds[key]:.0f} s", flush=True)
    errs = prediction_errors(models, test, args.horizon)
    costs = {}
    if args.cost_batch > 0:
        costs = {mass: step_costs(mass, args.cost_batch, args.cost_repeats, args.device) for _, mass in STRUCTURES}
    rows = []
    for name, scheme, _ in fits:
        key = f"{name} {scheme}"
        e = errs[key]
        r = row(name, scheme, e["state"], seconds[key])
        r.update({f"base_h{h}": float(v) for h, v in enumerate(e["base"], start=1)})
        mass = dict(STRUCTURES).get(name)
        if mass in costs and scheme == "euler x1":
            r["step_ms"], r["inverse_ms"] = (1e3 * c for c in costs[mass])
        rows.append(r)
    print_table(rows, args.horizon)
    for mass, (step_s, inverse_s) in costs.items():
        print(f"cost ({args.device}, B={args.cost_batch}, {list(COST_HIDDEN)}): {mass:8s} step {1e3 * step_s:8.2f} ms"
              f"  inverse {1e3 * inverse_s:8.2f} ms", flush=True)  # fmt: skip
    write_rows(args.out, [{**dict.fromkeys(("step_ms", "inverse_ms"), ""), **r} for r in rows])
    return 0


if __name__ == "__main__":
    sys.exit(main())
