#!/usr/bin/env python
"""Train every dynamics variant on transition data and print held-out one-step and H-step errors.

Data: either ``--data transitions.npz`` with arrays ``z`` and ``z_next`` (T, E, 2 nq), ``u``
(T, E, nu), ``done`` (T, E) (``E`` parallel environments of ``T`` consecutive steps, as collected
from Go1Env: ``z = obs["state"]``, ``u = extras["torques"]``; (T, .) is read as one environment),
or ``--system polar_arm|two_link_arm`` to simulate an analytic system. The last ``--holdout`` of the
environments (of the steps, for one environment) is held out.

Errors: MSE over the scored coordinates (all of z; the base state for ``com_lnn``, marked ``*``),
raw and normalised by the held-out variance of each coordinate (``nMSE``); torque MSE of the
inverse map on the held-out transitions (``qddot = (qdot' - qdot) / dt``) and the mean squared
root force. ``onn_inverse`` is the opaque inverse-dynamics reference for the torque column.

Example::

    python benchmarks/eval_dynamics.py --system polar_arm --steps 600 --hidden 64,64 --batch-size 512 --lr 3e-3
    python benchmarks/eval_dynamics.py --data go1_transitions.npz --device cuda --steps 5000
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pepc_warp.models.evaluation import (
    as_dataset,
    rollout_errors,
    scored_state,
    split_episodes,
    torque_error,
    train_dynamics,
    unwrap_transitions,
)
from pepc_warp.models.onn import OnnConfig, OpaqueInverseDynamics
from pepc_warp.models.systems import SYSTEMS, simulate_episodes
from pepc_warp.models.variants import VARIANT_NAMES, make_dynamics

EXTRA = ("onn_inverse",)


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from e


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", type=Path, help=".npz with arrays z, u, z_next, done")
    src.add_argument("--system", choices=sorted(SYSTEMS), help="simulate an analytic system instead")
    p.add_argument("--variants", default=",".join(VARIANT_NAMES + EXTRA), help="comma-separated variant names")
    p.add_argument("--steps", type=int, default=2000, help="Adam steps per model (same budget for all)")
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--hidden", type=_ints, default=(256, 256), help="hidden widths, e.g. 256,256")
    p.add_argument("--activation", default="tanh")
    p.add_argument("--horizon", type=int, default=10)
    p.add_argument("--holdout", type=float, default=0.2, help="fraction of environments held out")
    p.add_argument("--dt", type=float, default=None, help="model step [s] (default: 0.02, or the system's)")
    p.add_argument("--angle-dims", type=_ints, default=None, help="q indices that are angles (default 3,4,5 if nq=18)")
    p.add_argument("--com-base-dims", type=int, default=None, help="com_lnn base coordinates (default nq-nu or 1)")
    p.add_argument("--episodes", type=int, default=320, help="--system: simulated episodes (train + held-out)")
    p.add_argument("--episode-steps", type=int, default=12, help="--system: steps per episode")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, help="also write the results here")
    p.add_argument("--log-every", type=int, default=0)
    args = p.parse_args(argv)
    names = [n.strip() for n in args.variants.split(",") if n.strip()]
    bad = [n for n in names if n not in VARIANT_NAMES + EXTRA]
    if bad:
        p.error(f"unknown variant(s) {bad}; valid: {', '.join(VARIANT_NAMES + EXTRA)}")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        p.error("--device cuda requested but CUDA is not available")
    if args.steps < 1 or args.horizon < 1 or not 0 < args.holdout < 1:
        p.error("--steps and --horizon must be >= 1 and --holdout in (0, 1)")
    args.variants = names
    return args


def load_data(args):
    if args.system:
        system = SYSTEMS[args.system]()
        n_test = max(1, int(round(args.holdout * args.episodes)))
        train = simulate_episodes(system, args.episodes - n_test, args.episode_steps, seed=args.seed + 1)
        # held out: other episodes starting inside the training box (accuracy, not extrapolation)
        test = simulate_episodes(system, n_test, args.episode_steps, seed=args.seed + 2, spread=0.8)
        return as_dataset(train, device=args.device), as_dataset(test, device=args.device), system.dt
    if not args.data.exists():
        sys.exit(f"error: data file {args.data} does not exist")
    try:
        with np.load(args.data) as f:
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError) as e:
        sys.exit(f"error: cannot read {args.data} as .npz: {e}")
    try:
        data = as_dataset(arrays, device=args.device)
    except (KeyError, ValueError) as e:
        sys.exit(f"error: {args.data}: {e.args[0] if e.args else e}")
    train, test = split_episodes(data, args.holdout)
    return train, test, 0.02


def build(name: str, nq: int, nu: int, dt: float, args) -> torch.nn.Module:
    if name == "onn_inverse":
        return OpaqueInverseDynamics(OnnConfig(hidden=args.hidden, activation=args.activation, dt=dt, nq=nq, nu=nu))
    extra = {}
    if name == "com_lnn":
        extra["base_dims"] = args.com_base_dims or (nq - nu if nq > nu else 1)
    return make_dynamics(name, hidden=args.hidden, activation=args.activation, dt=dt, nq=nq, nu=nu, **extra)


def fmt(x: float | None) -> str:
    if x is None:
        return "-"
    return "inf" if not math.isfinite(x) else f"{x:.3e}"


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    train, test, dt = load_data(args)
    dt = args.dt or dt
    nz, nu = train["z"].shape[-1], train["u"].shape[-1]
    nq = nz // 2
    if nu > nq:
        sys.exit(f"error: u has {nu} columns, more than the {nq} coordinates of q")
    angle_dims = args.angle_dims if args.angle_dims is not None else ((3, 4, 5) if nq == 18 else ())
    train, test = unwrap_transitions(train, angle_dims), unwrap_transitions(test, angle_dims)
    var = test["z"].reshape(-1, nz).var(0).clamp_min(1e-12)
    n_train = int((train["done"] == 0).sum())
    print(
        f"data: {n_train} training transitions (T x E = {tuple(train['z'].shape[:2])}),"
        f" held-out T x E = {tuple(test['z'].shape[:2])}, nq={nq}, nu={nu}, dt={dt}, device={args.device};"
        f" budget {args.steps} steps x {args.batch_size}, lr {args.lr}, hidden {args.hidden}",
        flush=True,
    )
    rows = []
    for i, name in enumerate(args.variants):
        torch.manual_seed(args.seed + i)
        model = build(name, nq, nu, dt, args).to(args.device)
        t0 = time.perf_counter()
        losses = train_dynamics(
            model, train, args.steps, args.batch_size, args.lr, seed=args.seed + i, log_every=args.log_every
        )
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        row = {
            "variant": name,
            "planner": model.planner,
            "train_s": time.perf_counter() - t0,
            "loss": losses[-1],
        }
        if name != "onn_inverse":
            e = rollout_errors(model, test, args.horizon, angle_dims=angle_dims)
            ne = rollout_errors(
                model, test, args.horizon, normalize=scored_state(model, var[None])[0], angle_dims=angle_dims
            )
            row.update(mse_1=float(e[0]), mse_h=float(e[-1]), nmse_1=float(ne[0]), nmse_h=float(ne[-1]))
            row["nmse_curve"] = [float(x) for x in ne]
        if hasattr(model, "inverse"):
            row["torque_mse"], row["root_ms"] = torque_error(model, test)
        rows.append(row)
        print(f"  {name}: done in {row['train_s']:.1f} s (final loss {row['loss']:.3g})", flush=True)

    h = args.horizon
    cols = [
        ("MSE 1", 10, "mse_1"),
        (f"MSE {h}", 10, "mse_h"),
        ("nMSE 1", 10, "nmse_1"),
        (f"nMSE {h}", 10, "nmse_h"),
        ("torque MSE", 11, "torque_mse"),
        ("root MS", 10, "root_ms"),
    ]
    header = f"{'variant':<12} {'planner':<8} {'train s':>8} " + " ".join(f"{c:>{w}}" for c, w, _ in cols)
    print("\nheld-out errors (* = scored on the base / CoM state only)")
    print(header)
    print("-" * len(header))
    for r in rows:
        tag = r["variant"] + ("*" if r["variant"] == "com_lnn" else "")
        cells = [f"{tag:<12}", f"{r['planner']:<8}", f"{r['train_s']:>8.1f}"]
        cells += [f"{fmt(r.get(k)):>{w}}" for _, w, k in cols]
        print(" ".join(cells))
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
