"""What terrain contact costs under each collision setting, on Newton's bare physics.

    python scripts/bench_terrain.py --num-envs 4096 --out bench_out
    python scripts/bench_terrain.py --variant "fine:terrain.cell_size=0.05" --variant "plane:terrain=flat"

A variant is the env config (default: the curriculum grid) with overrides, ``NAME:KEY=VALUE;...``
(``terrain=NAME`` picks ``flat``, ``curriculum`` or an evaluation terrain). For each: control
steps/s (:mod:`pepc_warp.envs.bare_physics`), relative to the first variant, and what the physics
did: robots below the surface, non-finite states, contacts per world, worlds whose pools overflowed
(``ovf``) and the most constraint rows of a world (``rows``). Writes bench_terrain.csv.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

DEFAULT_VARIANTS = (
    "curriculum:",
    "plane:terrain=flat",
    "cell_5cm:terrain.cell_size=0.05",
    "chunks_4x4:sim.terrain_chunks=4",
    "contacts_32:sim.contacts_per_world=32;sim.constraints_per_world=144",
    "contacts_64:sim.contacts_per_world=64;sim.constraints_per_world=272",
    "gap_5mm:sim.rigid_gap=0.005",
    "newton_pipeline:sim.collision_pipeline=newton;sim.contacts_per_world=128;sim.constraints_per_world=512",
    "njmax_160:sim.constraints_per_world=160",
    "tol_1e-6:sim.solver_tolerance=1e-6",
    "iters_6:sim.solver_iterations=6",
    "ls_10:sim.ls_iterations=10",
)
"""Name and overrides of the default sweep; the first is the reference."""


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``"name:a.b=1;c=2"`` -> ``("name", ["a.b=1", "c=2"])``."""
    if ":" not in text:
        raise ValueError(f"variant {text!r} must look like NAME:KEY=VALUE;KEY=VALUE (overrides may be empty)")
    name, rest = text.split(":", 1)
    if not name:
        raise ValueError(f"variant {text!r} has no name")
    return name, [item.strip() for item in rest.split(";") if item.strip()]


def variant_config(num_envs: int, device: str, overrides: list[str]):
    """The env config of one variant (``terrain=NAME`` first, then the dotted overrides)."""
    from pepc_warp.config import apply_overrides
    from pepc_warp.envs import Go1EnvConfig
    from pepc_warp.envs.go1_env import terrain_from_name

    terrain = "curriculum"
    rest = []
    for item in overrides:
        key, _, value = item.partition("=")
        if key.strip() == "terrain":
            terrain = value.strip()
        else:
            rest.append(item)
    cfg = Go1EnvConfig(num_envs=num_envs, device=device, terrain=terrain_from_name(terrain))
    return apply_overrides(cfg, rest)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--device", default="cuda")
    p.add_argument("--steps", type=int, default=100, help="control steps per timed run")
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default="bench_out", help="folder for bench_terrain.csv")
    p.add_argument(
        "--actions",
        choices=["zero", "random"],
        default="zero",
        help="PD targets: hold the default pose, or the env's targets for N(0, 1) actions",
    )
    p.add_argument(
        "--variant", action="append", default=None, metavar="NAME:KEY=VALUE;...", help="repeatable; default: a sweep"
    )
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from pepc_warp.envs.bare_physics import bare_physics_rate
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    variants = [parse_variant(v) for v in (args.variant or DEFAULT_VARIANTS)]
    configs = [(name, variant_config(args.num_envs, args.device, ov), ov) for name, ov in variants]  # fail early
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    device_name = (
        torch.cuda.get_device_name() if args.device.startswith("cuda") and torch.cuda.is_available() else "cpu"
    )
    rows = []
    for name, cfg, overrides in configs:
        try:
            rate, info = bare_physics_rate(cfg, random_targets=args.actions == "random", steps=args.steps,
                                           warmup=args.warmup, repeats=args.repeats)  # fmt: skip
        except Exception as exc:  # one variant failing (e.g. out of memory) must not lose the others
            print(f"{name}: failed: {type(exc).__name__}: {str(exc).splitlines()[0][:200]}", flush=True)
            continue
        rows.append({"variant": name, "overrides": ";".join(overrides), "steps_per_s": rate, **info})
        print(
            f"{name}: {rate:,.0f} control steps/s; below surface {info['below_surface']}, "
            f"non-finite {info['non_finite']}, contacts/world {info['contacts_per_world']:.1f}, "
            f"pool overflows {info['overflow_worlds']} worlds, most constraint rows {info['max_constraints']}",
            flush=True,
        )
        if torch.cuda.is_available():
            torch.cuda.empty_cache()
    if not rows:
        print("no variant ran")
        return 1
    ref = rows[0]["steps_per_s"]
    for r in rows:
        r["vs_first"] = r["steps_per_s"] / ref
        r["device"] = device_name
        r["num_envs"] = args.num_envs
    with open(out / "bench_terrain.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(
        f"\nBare Newton physics, {args.num_envs} Go1s (actions {args.actions}) on {device_name} "
        f"(median of {args.repeats} x {args.steps})"
    )
    head = f"{'variant':18} {'steps/s':>11} {'vs ' + rows[0]['variant'][:10]:>14} {'below':>6} {'nan':>4} {'con/w':>6}"
    print(head + f" {'ovf':>5} {'rows':>5}")
    for r in rows:
        print(
            f"{r['variant']:18} {r['steps_per_s']:>11,.0f} {r['vs_first']:>14.2f} {r['below_surface']:>6} "
            f"{r['non_finite']:>4} {r['contacts_per_world']:>6.1f} {r['overflow_worlds']:>5} {r['max_constraints']:>5}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
