"""How much the planner's GEMM precisions change its numbers on a *trained* dynamics model.

``bench_planner.py`` compares precisions on random networks; whether half precision is accurate
enough depends on the trained networks' value ranges (tangents and adjoints in half storage must
stay far below float16's 65504). This script trains the Lagrangian variants (``ours``: diagonal
M; ``lnn_inverse``: full M) on Go1 transitions (``collect_transitions.py``), copies each into the
Warp kernels and, per precision (cuBLAS path, the planner's default GEMM backend), measures:

- inverse-dynamics torques on held-out transitions (qddot by finite differences) against the
  float64 PyTorch model: relative error, median and max over points (max |error| / max |tau|);
- the inverse planner's returns on the same sampled trajectories from held-out states (around
  each state's constant-velocity path, ``--sample-std`` noise), against float32: error relative
  to the returns' spread, the share of float32's elites also ranked as elites, whether the best
  trajectory is the same, and the share discarded (non-finite or over the root-force limit).

The Dreamer networks (policy, reward, value) are random ones of the same size; the dynamics are
what half storage could break. On the CPU, ``tf32`` computes float32 and ``float16`` rounds as on
CUDA (half operands and storage, float32 sums).

  python scripts/collect_transitions.py --num-envs 64 --steps 200 --device cpu --out go1.npz
  python benchmarks/eval_planner_precision.py --data go1.npz --steps 1500 --out precision.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import _bootstrap  # pepc_warp from a source tree where it is not installed
import numpy as np
import torch
import warp as wp

from pepc_warp.kernels.cem import DISCARDED
from pepc_warp.kernels.lagrangian import NQ, LagrangianWorkspace, inverse_dynamics
from pepc_warp.kernels.mlp import PRECISIONS, SMALL_BATCH_ROWS
from pepc_warp.models.evaluation import as_dataset, split_episodes, train_dynamics, unwrap_transitions
from pepc_warp.models.variants import make_dynamics
from pepc_warp.planning import (
    InverseDynamicsPlanner,
    PlannerConfig,
    PlannerNetworks,
    random_networks,
    warp_networks,
)
from pepc_warp.planning import reference as ref

VARIANTS = ("ours", "lnn_inverse")
"""Lagrangian variants the inverse planner runs (diagonal and full mass)."""


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, type=Path, help=".npz from collect_transitions.py")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--precisions", nargs="+", default=["tf32", "float16"], choices=PRECISIONS,
                   help="compared against float32")  # fmt: skip
    p.add_argument("--steps", type=int, default=1500, help="Adam steps per model")
    p.add_argument("--hidden", type=_bootstrap.positive_ints, default=(256, 256), help="hidden widths of every network")
    p.add_argument("--points", type=int, default=2048, help="held-out transitions for the torque check")
    p.add_argument("--robots", type=int, default=4, help="held-out states the planner starts from")
    p.add_argument("--horizon", type=int, default=8)
    p.add_argument("--samples", type=int, default=128, help="sampled trajectories per robot (elites: 1/8)")
    p.add_argument("--sample-std", type=float, default=0.05, help="joint-space noise of the samples [rad]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None, help="Warp device (default: cuda:0 if present)")
    p.add_argument("--out", type=Path, default=None, help="write the rows as JSON")
    args = p.parse_args(argv)
    if min(args.steps, args.points, args.robots) < 1 or args.horizon < 2 or args.samples < 8:
        p.error("--steps, --points and --robots must be positive, --horizon at least 2, --samples at least 8")
    if not args.data.exists():
        p.error(f"--data {args.data} does not exist")
    return args


def load(path: Path) -> tuple[dict, dict]:
    try:
        with np.load(path) as f:
            arrays = {k: f[k] for k in f.files}
        data = as_dataset(arrays)
    except (OSError, ValueError, KeyError) as e:
        sys.exit(f"error: cannot read {path} as transition data: {e}")
    train, test = split_episodes(data, 0.2)
    return unwrap_transitions(train, (3, 4, 5)), unwrap_transitions(test, (3, 4, 5))


def held_out_points(test: dict, n: int, dt: float, seed: int) -> tuple[torch.Tensor, ...]:
    """(q, qdot, qddot) of ``n`` held-out transitions that did not end an episode, float64."""
    z, zn = test["z"].reshape(-1, 2 * NQ).double(), test["z_next"].reshape(-1, 2 * NQ).double()
    keep = torch.nonzero(test["done"].reshape(-1) == 0)[:, 0]
    idx = keep[torch.randperm(keep.numel(), generator=torch.Generator().manual_seed(seed))[:n]]
    q, qd = z[idx, :NQ], z[idx, NQ:]
    return q, qd, (zn[idx, NQ:] - qd) / dt


def torque_errors(nets: PlannerNetworks, q, qd, qdd, precision: str, device) -> tuple[float, float]:
    """(median, max) over points of ``|tau - tau_64|_inf / max |tau_64|`` on the cuBLAS path."""
    wn = warp_networks(nets, device)
    ws = LagrangianWorkspace(wn.dynamics, q.shape[0], device)

    def w(x):
        return wp.array(x.float().numpy(), dtype=float, device=device)

    tau = inverse_dynamics(ws, w(q), w(qd), w(qdd), precision=precision).numpy().astype(np.float64)
    with torch.no_grad():
        tau_ref = ref.inverse_dynamics(nets.to(torch.float64), q, qd, qdd).numpy()
    per_point = np.abs(tau - tau_ref).max(axis=1) / np.abs(tau_ref).max()
    return float(np.median(per_point)), float(per_point.max())


def planner_agreement(nets: PlannerNetworks, z: np.ndarray, precision: str, args, device) -> dict:
    """Returns of ``precision`` against float32 on the same samples, from states ``z`` (R, 36)."""
    wn = warp_networks(nets, device)
    m_pi = max(1, args.samples // 16)
    base = PlannerConfig(horizon=args.horizon, samples=args.samples, policy_samples=m_pi,
                         elites=max(2, (args.samples + m_pi) // 8), iterations=1, use_graph=False)  # fmt: skip
    reference = InverseDynamicsPlanner(wn, dataclasses.replace(base, precision="float32"), z.shape[0], device)
    reference.plan(z)
    # Samples around the constant-velocity path from each state (the planner's own samples centre on
    # the random Dreamer policy's rollout, which diverges through a learned model, e.g. lnn_inverse's).
    b, n_s, h, dim = reference.samples.shape
    rng = np.random.default_rng(args.seed)
    steps = (np.arange(1, h + 1) * nets.dt)[None, None, :, None]
    path = z[:, None, None, :NQ] + steps * z[:, None, None, NQ:]
    samples = (path + args.sample_std * rng.standard_normal((b, n_s, h, dim))).astype(np.float32)
    wp.copy(reference.samples, wp.array(samples, dtype=float, device=device))
    reference._evaluate()
    other = InverseDynamicsPlanner(wn, dataclasses.replace(base, precision=precision), z.shape[0], device)
    other.plan(z)
    wp.copy(other.samples, reference.samples)
    other._evaluate()
    r_ref, r = (p.returns.numpy().astype(np.float64) for p in (reference, other))
    k = base.elites
    top_ref, top = np.argsort(-r_ref, axis=1)[:, :k], np.argsort(-r, axis=1)[:, :k]
    spread = max(float(r_ref.std()), 1e-12)
    return {
        "return_err_median_over_std": float(np.median(np.abs(r - r_ref)) / spread),
        "return_err_max_over_std": float(np.abs(r - r_ref).max() / spread),
        "elite_overlap": float(np.mean([len(set(a) & set(b)) / k for a, b in zip(top_ref, top, strict=True)])),
        "same_best": float(np.mean(top[:, 0] == top_ref[:, 0])),
        "finite": bool(np.isfinite(r).all()),
        "discarded": float(np.mean(r <= DISCARDED / 2)),
        "discarded_float32": float(np.mean(r_ref <= DISCARDED / 2)),
    }


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    wp.init()
    device = wp.get_device(args.device) if args.device else wp.get_device("cuda:0" if wp.is_cuda_available() else "cpu")
    train, test = load(args.data)
    dreamer = random_networks(hidden=args.hidden, mass_kind="diagonal", seed=args.seed)
    rows = []
    for i, name in enumerate(args.variants):
        torch.manual_seed(args.seed + i)
        model = make_dynamics(name, hidden=args.hidden, activation="tanh", dt=0.02, nq=NQ, nu=12)
        t0 = time.perf_counter()
        losses = train_dynamics(model, train, args.steps, 1024, 1e-3, seed=args.seed + i)
        print(f"{name}: trained {args.steps} steps in {time.perf_counter() - t0:.1f} s, loss {losses[-1]:.4g}",
              flush=True)  # fmt: skip
        nets = PlannerNetworks.from_models(model, dreamer.policy_net, dreamer.reward_net, dreamer.value_net)
        q, qd, qdd = held_out_points(test, args.points, nets.dt, args.seed)
        if q.shape[0] <= SMALL_BATCH_ROWS:
            print(f"warning: {q.shape[0]} held-out points run the float32 SIMT kernels (<= {SMALL_BATCH_ROWS} rows); "
                  "the torque check does not exercise half storage", flush=True)  # fmt: skip
        z = test["z"].reshape(-1, 2 * NQ)[:: max(1, test["z"].reshape(-1, 2 * NQ).shape[0] // args.robots)]
        z = z[: args.robots].numpy().astype(np.float32)
        for precision in ["float32", *args.precisions]:
            med, mx = torque_errors(nets, q, qd, qdd, precision, device)
            row = {"variant": name, "mass": nets.mass_kind, "precision": precision, "device": device.name,
                   "torque_err_median": med, "torque_err_max": mx}  # fmt: skip
            if precision != "float32":
                row.update(planner_agreement(nets, z, precision, args, device))
            rows.append(row)
    print(f"=== planner precisions on trained dynamics ({device.name}; hidden {args.hidden}, {args.steps} steps) ===")
    print(f"{'variant':12s} {'precision':9s} {'tau err med':>11s} {'tau err max':>11s} {'ret err med':>11s} "
          f"{'ret err max':>11s} {'elites':>7s} {'best':>5s} {'discarded (float32)':>20s}")  # fmt: skip
    for r in rows:
        extra = ""
        if "elite_overlap" in r:
            extra = (f"{r['return_err_median_over_std']:11.2e} {r['return_err_max_over_std']:11.2e} "
                     f"{100 * r['elite_overlap']:6.0f}% {100 * r['same_best']:4.0f}% "
                     f"{100 * r['discarded']:10.1f}% ({100 * r['discarded_float32']:.1f}%)")  # fmt: skip
        print(f"{r['variant']:12s} {r['precision']:9s} {r['torque_err_median']:11.2e} {r['torque_err_max']:11.2e} "
              f"{extra}")  # fmt: skip
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
