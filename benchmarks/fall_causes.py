"""Why the policy's robots fall on an evaluation terrain: every termination with its causes.

Runs the expert policy (through :class:`~pepc_warp.deploy.Controller`, as ``evaluate.py`` does) for
one episode per robot and, for each robot that terminates before the time limit, records which of
the env's rules ended it (its ``termination_cause``, named as in
:data:`~pepc_warp.envs.TERMINATION_CAUSES`: a non-finite state, the trunk body's or the head's geoms on
the ground, the base tilted past ``termination.max_tilt_cos``, the base below
``termination.min_base_height`` over the ground under it) and which of the trunk's collision geoms
touched (the Go1's trunk has a body box and cylinders and, 25 cm ahead, the head's box and capsules).
Contacts are read in every physics substep, as the env flags them.

  python benchmarks/fall_causes.py --terrain stairs_16 --num-envs 64 --start standing --out falls
"""

from __future__ import annotations

import argparse
import collections
import csv
import dataclasses
import sys
from pathlib import Path
from unittest import mock

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
import numpy as np
import torch

from pepc_warp.robots import go1

GEOM_TYPES = {2: "sphere", 3: "capsule", 5: "cylinder", 6: "box"}
"""MuJoCo geom type ids of the Go1's collision primitives."""


def parse_args(argv=None):
    from pepc_warp.evaluation import START_STATES
    from pepc_warp.terrains import EVAL_TERRAINS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--terrain", default="stairs_16", choices=list(EVAL_TERRAINS))
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--start", choices=START_STATES, default="trained")
    p.add_argument("--checkpoint", default=None, help="shipped folder or model_<it>.pt (default: the shipped models)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE", help="Go1EnvConfig override")
    p.add_argument("--out", type=Path, required=True, help="folder for falls.csv")
    args = p.parse_args(argv)
    if args.num_envs < 1 or not args.seconds > 0:
        p.error("--num-envs must be >= 1 and --seconds > 0")
    return args


def trunk_geom_names(env) -> dict[int, str]:
    """MuJoCo geom id -> the name of each trunk geom: its shape label where it has one (the head's,
    :data:`~pepc_warp.robots.go1.HEAD_SHAPES`), else its type and position in the trunk frame."""
    m = env.solver.mjw_model
    body = m.geom_bodyid.numpy()
    to_newton = env.solver.mjc_body_to_newton.numpy()[0]
    to_shape = env.solver.mjc_geom_to_newton_shape.numpy()[0]
    kinds, pos = m.geom_type.numpy(), m.geom_pos.numpy()
    pos = pos.reshape(-1, pos.shape[-2], 3)[0]
    names = {}
    for g, b in enumerate(body):
        if b > 0 and to_newton[b] >= 0 and int(to_newton[b]) % env.bodies_per_world == env.trunk_link:
            label = env.model.shape_label[int(to_shape[g])].rsplit("/", 1)[-1] if to_shape[g] >= 0 else ""
            x, _, zc = (float(v) for v in pos[g])
            names[g] = (
                label
                if label in go1.HEAD_SHAPES
                else f"{GEOM_TYPES.get(int(kinds[g]), int(kinds[g]))} at x={x:+.3f} z={zc:+.3f}"
            )
    return names


def main(argv=None) -> int:
    args = parse_args(argv)
    import pepc_warp.envs.go1_env as go1_env
    from pepc_warp.config import apply_overrides
    from pepc_warp.deploy import Controller, env_policy
    from pepc_warp.evaluation import cause_names, controller_config, eval_env_config, parse_method
    from pepc_warp.evaluation.episodes import terrain_height
    from pepc_warp.models import set_finite_checks
    from pepc_warp.training.shipped import load_trained
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    if args.device.startswith("cuda"):
        set_finite_checks(False)
    trained = load_trained(args.checkpoint, device=args.device)
    try:
        env_cfg = apply_overrides(trained.env_cfg, args.env)
    except ValueError as err:
        raise SystemExit(f"fall_causes: {err}") from None
    cfg = eval_env_config(env_cfg, args.terrain, args.num_envs, args.seconds, args.device, args.seed, args.start)
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, use_cuda_graph=False))  # contacts read per substep
    touching: dict[int, set[str]] = collections.defaultdict(set)
    names: dict[int, str] = {}
    flags = go1_env.launch_contact_flags

    def recording_flags(mjw_data, geom_link, geom_foot, contact_distance, *rest, **kwargs):
        flags(mjw_data, geom_link, geom_foot, contact_distance, *rest, **kwargs)
        n = int(mjw_data.nacon.numpy()[0])
        geoms, dist, world = (
            a.numpy()[:n] for a in (mjw_data.contact.geom, mjw_data.contact.dist, mjw_data.contact.worldid)
        )
        for c in np.nonzero(dist < contact_distance)[0]:
            for g in geoms[c]:
                if int(g) in names:
                    touching[int(world[c])].add(names[int(g)])

    rows = []
    with mock.patch.object(go1_env, "launch_contact_flags", recording_flags):
        env = go1_env.Go1Env(cfg)
        names.update(trunk_geom_names(env))
        act = env_policy(Controller(trained, env.num_envs, controller_config(parse_method("policy"))), env)
        obs = env.get_observations()
        start = obs["state"][:, :2].clone()
        running = torch.ones(env.num_envs, dtype=torch.bool, device=env.device)
        with torch.inference_mode():
            for t in range(env.max_episode_length):
                touching.clear()
                command = env.commands.clone()
                obs, _, dones, extras = env.step(act(obs))
                ended = running & dones.bool() & ~extras["time_outs"].bool()
                if bool(ended.any()):
                    z, cause = extras["terminal_state"], extras["termination_cause"]
                    ground = terrain_height(env, z[:, :2])
                    for i in torch.nonzero(ended).flatten().tolist():
                        g = float(ground[i])
                        rows.append({
                            "robot": i, "time_s": (t + 1) * env.dt,
                            "causes": cause_names(int(cause[i])),
                            "trunk_geoms": "; ".join(sorted(touching[i])),
                            "base_above_ground_m": float(z[i, 2]) - g,
                            "travel_m": float(torch.norm(z[i, :2] - start[i])),
                            "cmd_vx": float(command[i, 0]), "cmd_vy": float(command[i, 1]),
                            "cmd_yaw": float(command[i, 2]),
                        })  # fmt: skip
                running &= ~dones.bool()
                if not bool(running.any()):
                    break
    args.out.mkdir(parents=True, exist_ok=True)
    keys = [
        "robot",
        "time_s",
        "causes",
        "trunk_geoms",
        "base_above_ground_m",
        "travel_m",
        "cmd_vx",
        "cmd_vy",
        "cmd_yaw",
    ]
    with open(args.out / "falls.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    n = env.num_envs
    head = f"=== {args.terrain}, {n} robots x {args.seconds:g} s, start {args.start}"
    print(f"{head}: {len(rows)} fell ({len(rows) / n:.1%})")
    print("| causes | trunk geoms touching | robots |\n|---|---|---|")
    for (c, g), k in collections.Counter((r["causes"], r["trunk_geoms"] or "-") for r in rows).most_common():
        print(f"| {c} | {g} | {k} |")
    if rows:
        times = sorted(r["time_s"] for r in rows)
        print(f"fall time: median {times[len(times) // 2]:.1f} s; first 2 s: {sum(t <= 2.0 for t in times)} robots")
    return 0


if __name__ == "__main__":
    sys.exit(main())
