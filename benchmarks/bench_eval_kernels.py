"""Latency of the inverse evaluation's two last kernels at the planner's sizes, with their checks.

- ``head_torque_layer`` (the inverse dynamics' head and the reward's torque layer in one launch) at
  each ``--points`` per block, reading the state part as a float32 buffer with its bias or as the
  bare half product of the float16 cuBLAS path, against the two launches it replaces
  (``inverse_head_kernel`` then ``torque_layer``). Every variant must equal them bit for bit.
- ``feature_returns`` (the reward's and value's last layers applied to pending float16 features,
  the discounted return and the root-force penalty), against a float64 NumPy reference.

Sizes are trajectory points per CEM iteration, H * B * S with the paper's S = 530 at B = 1 and the
2^19-point cap at B = 4096 (``bench_planner.py``): 8480 (B = 1, H = 16) and 524288 (B = 4096,
H = 8, S = 16). Inputs are random, with a [256, 256] tanh reward and value network. CUDA times are
device events, the median of --repeats launches after one warm-up; the CPU times are wall time.
Writes <out>/eval_kernels.csv and prints a short table last; exits 1 if a check fails.

  python benchmarks/bench_eval_kernels.py --out bench_out                 # GPU
  python benchmarks/bench_eval_kernels.py --out /tmp/e --quick            # CPU smoke test
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
import numpy as np
import torch
import warp as wp

from pepc_warp.kernels import returns, torque_layer
from pepc_warp.kernels.lagrangian import NQ, input_stats, inverse_head_kernel
from pepc_warp.kernels.mlp import mlp_weights_from_torch
from pepc_warp.models.mlp import MLP
from pepc_warp.planning import random_networks, warp_networks

SIZES = {"B=1 H=16": (16, 530), "B=4096 H=8": (8, 4096 * 16)}
"""Label -> (steps H, trajectories B * S) of the planner's evaluations that are timed."""

QUICK_SIZES = {"quick H=3": (3, 11)}
"""``--quick``: one small size (CPU smoke test)."""

GAMMA, ROOT_WEIGHT = 0.99, 1.0
"""The paper's discount and root-force weight (Table III)."""

RETURNS_TOL = 1e-4
"""Largest relative error of the float32 returns against float64 (the kernels' test tolerance)."""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="folder for eval_kernels.csv")
    p.add_argument("--points", type=int, nargs="+", default=[1, 2, 4, 8], help="head_torque_layer points per block")
    p.add_argument("--hidden", type=int, default=256, help="width of the reward's and value's hidden layers")
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--device", default=None, help="Warp device (default: cuda:0 if present, else cpu)")
    p.add_argument("--quick", action="store_true", help="one small size, 2 repeats (CPU smoke test)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    bad = [n for n in args.points if not 1 <= n <= torque_layer.TORQUE_MAX_POINTS]
    if bad:
        p.error(f"--points must be 1..{torque_layer.TORQUE_MAX_POINTS}, got {bad}")
    if args.repeats < 1 or args.hidden < 1:
        p.error("--repeats and --hidden must be >= 1")
    return args


def open_device(name: str | None, script: str):
    """The Warp device ``name`` (default: cuda:0 if present, else the CPU); exits naming ``script``
    and the device when there is none."""
    name = name or ("cuda:0" if wp.get_cuda_device_count() > 0 else "cpu")
    try:
        return wp.get_device(name)
    except (RuntimeError, ValueError) as exc:
        raise SystemExit(f"{script}: no device {name!r} ({exc})") from exc


def write_table(path: Path, device, rows: list[dict]) -> None:
    """``rows`` as a CSV file, the device's name first on every line."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["device", *rows[0]])
        w.writeheader()
        w.writerows({"device": device.name, **r} for r in rows)


def timer(device):
    """``time(fn) -> us``: device events on CUDA, wall time on the CPU."""

    def run(fn, repeats: int) -> float:
        fn()
        wp.synchronize_device(device)
        times = []
        for _ in range(repeats):
            if device.is_cuda:
                a, b = wp.Event(device=device, enable_timing=True), wp.Event(device=device, enable_timing=True)
                wp.record_event(a)
                fn()
                wp.record_event(b)
                wp.synchronize_device(device)
                times.append(1e3 * wp.get_event_elapsed_time(a, b))
            else:
                t0 = time.perf_counter()
                fn()
                times.append(1e6 * (time.perf_counter() - t0))
        return statistics.median(times)

    return run


def bench_head_torque_layer(rows: int, points: list[int], width: int, rng, device, timed, repeats) -> list[dict]:
    """Rows of the table for ``head_torque_layer`` over ``rows`` points (full mass, half adjoints
    and features)."""
    torch.manual_seed(int(rng.integers(1 << 30)))
    split = torque_layer.split_input_layer(mlp_weights_from_torch(MLP(48, 1, [width, width], "tanh"), device))
    st = input_stats(warp_networks(random_networks(hidden=(8,), seed=int(rng.integers(1 << 30))), device).dynamics)

    def r(*shape, dt=float, scale=1.0):
        return wp.array((scale * rng.standard_normal(shape)).astype(np.float32), dtype=dt, device=device)

    terms = [r(rows, NQ * (NQ + 1) // 2), r(rows, NQ), r(rows, NQ), r(rows, NQ), r(rows, NQ, dt=wp.float16),
             r(rows, scale=0.3), r(rows, NQ, dt=wp.float16), r(rows, NQ), st, 1, 0.01]  # fmt: skip
    # the state part as the float16 cuBLAS path leaves it (a bare half product) and as the float32
    # buffer with the bias that the two launches read: the same values
    prod = rng.standard_normal((rows, width)).astype(np.float16)
    pre = torque_layer.torque_layer_pre(split, rows, device)
    base = np.zeros(pre._pre_base.shape, np.float32)
    base[:, :width] = prod.astype(np.float32) + split.bias4.numpy().reshape(-1)[:width]
    pre._pre_base.assign(base)
    prod = wp.array(prod, dtype=wp.float16, device=device)
    tau_ref = wp.zeros((rows, NQ), dtype=float, device=device)
    y_ref = wp.zeros((rows, width), dtype=wp.float16, device=device)

    def separate():
        wp.launch(inverse_head_kernel, dim=(rows, NQ), inputs=terms, outputs=[tau_ref], device=device)
        torque_layer.torque_layer(split, pre, tau_ref, y_ref)

    out = [{"kernel": "inverse_head + torque_layer", "points": rows, "variant": "two launches",
            "us": timed(separate, repeats), "error": 0.0, "check": "reference"}]  # fmt: skip
    tau, y = wp.zeros_like(tau_ref), wp.zeros_like(y_ref)
    for n in points:
        for what, state, product in (("float32 pre", pre, False), ("half product", prod, True)):
            us = timed(lambda n=n, a=state, b=product: torque_layer.head_torque_layer(split, a, terms, tau, y, points=n,
                                                                                       product=b), repeats)  # fmt: skip
            err = max(float(np.abs(tau.numpy() - tau_ref.numpy()).max()),
                      float(np.abs(y.numpy().astype(np.float32) - y_ref.numpy().astype(np.float32)).max()))  # fmt: skip
            out.append({"kernel": "head_torque_layer", "points": rows, "variant": f"{n} points, {what}", "us": us,
                        "error": err, "check": "bit-equal" if err == 0.0 else "MISMATCH"})  # fmt: skip
    return out


def bench_feature_returns(steps: int, trajs: int, width: int, rng, device, timed, repeats) -> dict:
    """The row of the table for ``feature_returns`` over ``steps`` x ``trajs`` pending features."""
    torch.manual_seed(int(rng.integers(1 << 30)))
    reward = mlp_weights_from_torch(MLP(48, 1, [width, width], "tanh"), device)
    value = mlp_weights_from_torch(MLP(36, 1, [width, width], "tanh"), device)
    rows = steps * trajs
    z_r = rng.uniform(-1.5, 1.5, (rows, width)).astype(np.float16)
    z_v = rng.uniform(-1.5, 1.5, (trajs, width)).astype(np.float16)
    tau = (0.3 * rng.standard_normal((rows, NQ))).astype(np.float32)
    ret = wp.zeros((1, trajs), dtype=float, device=device)
    args = (wp.array(z_r, dtype=wp.float16, device=device), reward, wp.array(z_v, dtype=wp.float16, device=device),
            value, wp.array(tau, device=device), returns.ReturnTerms(steps, GAMMA, ROOT_WEIGHT), ret)  # fmt: skip
    us = timed(lambda: returns.feature_returns(*args, reward_pending=True, value_pending=True), repeats)

    def head(net, z):
        hidden, last = net.layers[-2], net.layers[-1]
        f = np.tanh(z.astype(np.float64) + hidden.bias.numpy().astype(np.float64))
        return f @ last.weight.numpy()[0].astype(np.float64) + float(last.bias.numpy()[0])

    r = head(reward, z_r).reshape(steps, trajs)
    pen = np.linalg.norm(tau[:, :6].astype(np.float64), axis=1).reshape(steps, trajs).sum(0)
    ref = (GAMMA ** np.arange(steps))[:, None].__mul__(r).sum(0) - ROOT_WEIGHT * pen + GAMMA**steps * head(value, z_v)
    err = float(np.abs(ret.numpy()[0] - ref).max() / np.abs(ref).max())
    check = f"max rel err {err:.1e} vs float64" + ("" if err < RETURNS_TOL else " MISMATCH")
    return {"kernel": "feature_returns", "points": rows, "variant": "pending float16 features", "us": us,
            "error": err, "check": check}  # fmt: skip


def main(argv=None) -> int:
    args = parse_args(argv)
    device = open_device(args.device, "bench_eval_kernels")
    sizes = QUICK_SIZES if args.quick else SIZES
    repeats = 2 if args.quick else args.repeats
    rng = np.random.default_rng(args.seed)
    timed = timer(device)
    rows = []
    for label, (steps, trajs) in sizes.items():
        for row in bench_head_torque_layer(steps * trajs, args.points, args.hidden, rng, device, timed, repeats):
            rows.append({"size": label, **row})
        rows.append({"size": label, **bench_feature_returns(steps, trajs, args.hidden, rng, device, timed, repeats)})
    write_table(args.out / "eval_kernels.csv", device, rows)
    print(f"=== evaluation kernels, median us ({device.name}, width {args.hidden}) ===")
    for r in rows:
        what = f"{r['size']:11s} {r['points']:7d} pts  {r['kernel']:28s} {r['variant']:26s}"
        print(f"  {what} {r['us']:10.1f}  {r['check']}")
    return 1 if any("MISMATCH" in r["check"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
