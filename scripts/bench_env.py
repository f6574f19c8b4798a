"""Go1Env control steps per second against Newton's bare physics on the same model and contacts.

    python scripts/bench_env.py --num-envs 1024 4096 8192 --out bench_out
    python scripts/bench_env.py --terrain curriculum --num-envs 4096

For each N: the env's full step (actuators, physics graph, state, rewards, resets, observations)
and :mod:`pepc_warp.envs.bare_physics` (Newton's PD drive, the substeps in one CUDA graph). With
``--actions random`` both track the same kind of random joint targets, with ``zero`` both hold the
default pose; ``--bare-targets hold`` keeps the bare robots standing whatever the env does. Median
of ``--repeats`` runs of ``--steps`` control steps; writes bench_env.csv and prints a table.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
from pathlib import Path


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[1024, 4096, 8192])
    p.add_argument("--device", default="cuda")
    p.add_argument("--steps", type=int, default=200, help="control steps per timed run")
    p.add_argument("--warmup", type=int, default=30)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default="bench_out", help="folder for bench_env.csv")
    p.add_argument("--terrain", default="flat", help="flat, curriculum or an evaluation terrain (e.g. stairs_14)")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE", help="Go1EnvConfig override")
    p.add_argument("--actions", choices=["random", "zero"], default="random", help="env actions / bare PD targets")
    p.add_argument(
        "--bare-targets", choices=["same", "hold"], default="same", help="bare PD targets: as --actions, or hold"
    )
    return p.parse_args(argv)


def bench_env(cfg, args) -> tuple[float, int, int]:
    """Our env: control steps/s, NaN resets and worlds whose contact/constraint pools overflowed."""
    import torch

    from pepc_warp.envs import Go1Env
    from pepc_warp.envs.bare_physics import step_timer

    env = Go1Env(cfg)
    gen = torch.Generator(device=env.device).manual_seed(0)
    actions = torch.zeros(env.num_envs, 12, device=env.device)
    random = args.actions == "random"

    def step():
        if random:
            actions.normal_(generator=gen)
        env.step(actions)

    timer = step_timer(env.device)
    timer(step, args.warmup)
    times = [timer(step, args.steps) for _ in range(args.repeats)]
    n_nan = env.nan_reset_count
    overflow = int((env.physics.mjw_data.overflow.numpy() != 0).sum())
    del step
    return cfg.num_envs * args.steps / statistics.median(times), n_nan, overflow


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from pepc_warp.config import apply_overrides
    from pepc_warp.envs import Go1EnvConfig
    from pepc_warp.envs.bare_physics import bare_physics_rate
    from pepc_warp.envs.go1_env import terrain_from_name
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    device_name = (
        torch.cuda.get_device_name() if args.device.startswith("cuda") and torch.cuda.is_available() else "cpu"
    )
    rows = []
    for n in args.num_envs:
        cfg = Go1EnvConfig(num_envs=n, device=args.device, terrain=terrain_from_name(args.terrain))
        cfg = apply_overrides(cfg, args.env)
        bare, info = bare_physics_rate(cfg, random_targets=args.actions == "random" and args.bare_targets == "same",
                                       steps=args.steps, warmup=args.warmup, repeats=args.repeats)  # fmt: skip
        env_rate, n_nan, overflow = bench_env(cfg, args)
        rows.append(
            {
                "num_envs": n,
                "env_steps_per_s": env_rate,
                "bare_steps_per_s": bare,
                "ratio": env_rate / bare,
                "nan_resets": n_nan,
                "env_overflow_worlds": overflow,
                "bare_overflow_worlds": info["overflow_worlds"],
                "device": device_name,
                "terrain": args.terrain,
                "actions": args.actions,
                "bare_targets": args.bare_targets,
            }
        )
        print(
            f"N={n}: env {env_rate:,.0f} control steps/s, bare {bare:,.0f} ({env_rate / bare:.0%}); NaN resets "
            f"{n_nan}, worlds with pool overflows: env {overflow}, bare {info['overflow_worlds']}",
            flush=True,
        )
    with open(out / "bench_env.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(
        f"\nGo1Env vs bare Newton physics ({args.terrain}; actions {args.actions}, bare targets "
        f"{args.bare_targets}) on {device_name} (control steps/s, median of {args.repeats} x {args.steps})"
    )
    print(f"{'N':>6} {'env':>12} {'bare':>12} {'env/bare':>9}")
    for r in rows:
        print(f"{r['num_envs']:>6} {r['env_steps_per_s']:>12,.0f} {r['bare_steps_per_s']:>12,.0f} {r['ratio']:>9.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
