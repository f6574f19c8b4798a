"""How high the policy's feet swing over the terrain: the swing apex of every step.

Runs the expert policy (through :class:`~pepc_warp.deploy.Controller`, as ``evaluate.py`` does) of
each ``--checkpoint`` for one episode per robot on an evaluation terrain. Over each robot's first
episode, every swing of a foot (the policy steps between lift-off and touchdown, by the env's foot
contacts) gives its apex: the highest clearance of the foot sphere's bottom over the terrain under
it. The base's median height over the terrain under it comes beside (a swing-height term set in the
trunk frame is met by a lower trunk as well as by higher feet). A blind robot whose front feet swing
lower than a stair's riser stubs them on it. (Contact normals do not tell a riser strike on the
heightfield: a foot standing on a flat tread also gets contacts with 40-50 degree normals at the
cells' edges.) Writes ``swing.csv`` (one row per checkpoint and leg pair) and ``swing_apex.png``
(the front feet's apex distribution).

  python benchmarks/swing_height.py --terrain stairs_16 --num-envs 64 --seconds 10 \\
      --checkpoint shipped=pepc_warp/assets/checkpoints/go1 --checkpoint ft=run/model_292.pt --out swing
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
import numpy as np
import torch

from pepc_warp.robots import go1

FRONT, REAR = (0, 1), (2, 3)
"""Foot indices of the front and the rear legs (:data:`~pepc_warp.robots.go1.FOOT_SHAPES` order)."""
MIN_SWING_STEPS = 2
"""A swing shorter than this many policy steps is contact chatter, not a step."""


def parse_args(argv=None):
    from pepc_warp.evaluation import START_STATES
    from pepc_warp.terrains import EVAL_TERRAINS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--terrain", default="stairs_16", choices=list(EVAL_TERRAINS))
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--start", choices=START_STATES, default="trained")
    p.add_argument("--checkpoint", action="append", default=[], metavar="LABEL=PATH",
                   help="models to measure (a shipped folder or model_<it>.pt); default: the shipped ones")  # fmt: skip
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE", help="Go1EnvConfig override")
    p.add_argument("--out", type=Path, required=True, help="folder for swing.csv and swing_apex.png")
    args = p.parse_args(argv)
    if args.num_envs < 1 or not args.seconds > 0:
        p.error("--num-envs must be >= 1 and --seconds > 0")
    args.checkpoint = [parse_checkpoint(p, c) for c in args.checkpoint] or [("shipped", None)]
    return args


def parse_checkpoint(p: argparse.ArgumentParser, text: str) -> tuple[str, str]:
    label, sep, path = text.partition("=")
    if not sep or not label or not path:
        p.error(f"--checkpoint {text!r}: expected LABEL=PATH")
    if not Path(path).exists():
        p.error(f"--checkpoint {text!r}: {path} does not exist")
    return label, path


class SwingTracker:
    """Per robot and foot: the running swing's highest clearance, closed into an apex at touchdown."""

    def __init__(self, n: int):
        self.peak = np.full((n, 4), -np.inf)
        self.steps = np.zeros((n, 4), dtype=np.int64)
        self.apex: list[list[float]] = [[] for _ in range(4)]

    def update(self, clearance: np.ndarray, contact: np.ndarray, counted: np.ndarray) -> None:
        """One policy step: ``clearance`` (N, 4) [m], ``contact`` (N, 4) bool, ``counted`` (N,) bool (the
        robot's first episode still runs); a robot no longer counted drops its open swings."""
        swinging = ~contact & counted[:, None]
        self.peak = np.where(swinging, np.maximum(self.peak, clearance), self.peak)
        self.steps += swinging
        landed = contact & counted[:, None] & (self.steps >= MIN_SWING_STEPS)
        for f in range(4):
            self.apex[f].extend(self.peak[landed[:, f], f].tolist())
        closed = contact | ~counted[:, None]
        self.peak[closed] = -np.inf
        self.steps[closed] = 0


def measure(trained, args) -> dict:
    """One episode per robot with ``trained``'s policy: every foot's swing apexes and who survived."""
    from pepc_warp.config import apply_overrides
    from pepc_warp.deploy import Controller, env_policy
    from pepc_warp.envs import Go1Env
    from pepc_warp.envs.observations import Z_BASE_POS
    from pepc_warp.envs.rewards import feet_world
    from pepc_warp.evaluation import controller_config, eval_env_config, parse_method
    from pepc_warp.evaluation.episodes import terrain_height

    try:
        env_cfg = apply_overrides(trained.env_cfg, args.env)
    except ValueError as err:
        raise SystemExit(f"swing_height: {err}") from None
    env = Go1Env(
        eval_env_config(env_cfg, args.terrain, args.num_envs, args.seconds, args.device, args.seed, args.start)
    )
    act = env_policy(Controller(trained, env.num_envs, controller_config(parse_method("policy"))), env)
    obs = env.get_observations()
    n = env.num_envs
    swings = SwingTracker(n)
    running = np.ones(n, dtype=bool)
    fell = np.zeros(n, dtype=bool)
    base_height: list[np.ndarray] = []
    with torch.inference_mode():
        for _ in range(env.max_episode_length):
            obs, _, dones, extras = env.step(act(obs))
            done = dones.bool().cpu().numpy()
            fell |= running & done & ~extras["time_outs"].bool().cpu().numpy()
            counted = running & ~done  # the state after this step is still the first episode's
            feet = feet_world(obs["state"], env.base_ang_vel_b)[0].cpu().numpy()
            xy = torch.as_tensor(feet[..., :2].reshape(-1, 2), dtype=torch.float32, device=env.device)
            clearance = feet[..., 2] - go1.FOOT_RADIUS - terrain_height(env, xy).cpu().numpy().reshape(n, 4)
            swings.update(clearance, env.foot_contact.cpu().numpy() != 0, counted)
            base = obs["state"][:, Z_BASE_POS]
            base_height.append((base[:, 2] - terrain_height(env, base[:, :2])).cpu().numpy()[counted])
            running &= ~done
            if not running.any():
                break
    heights = np.concatenate(base_height)
    return {"apex": swings.apex, "survived": int((~fell).sum()), "robots": n,
            "base_height": float(np.median(heights)) if heights.size else float("nan")}  # fmt: skip


def step_height(terrain: str) -> float:
    """The riser height [m] of evaluation terrain ``terrain`` (0 where it has no steps)."""
    from pepc_warp.terrains import eval_terrain_config

    return eval_terrain_config(terrain).resolved().step_height or 0.0


def rows_of(label: str, m: dict, terrain: str) -> list[dict]:
    """Per leg pair: the apex quantiles and the share of swings lower than the terrain's step height."""
    riser = step_height(terrain)
    rows = []
    for legs, feet in (("front", FRONT), ("rear", REAR)):
        apex = np.array([a for f in feet for a in m["apex"][f]])
        q10, q50, q90 = np.quantile(apex, (0.1, 0.5, 0.9)) if apex.size else (np.nan,) * 3
        rows.append({
            "models": label, "terrain": terrain, "legs": legs, "robots": m["robots"],
            "survived": m["survived"], "base_height_median_m": round(m["base_height"], 4),
            "swings": int(apex.size), "step_height_m": riser,
            "apex_p10_m": round(float(q10), 4), "apex_median_m": round(float(q50), 4),
            "apex_p90_m": round(float(q90), 4),
            "below_step_share": round(float(np.mean(apex < riser)), 4) if apex.size and riser > 0 else None,
        })  # fmt: skip
    return rows


def plot(results: dict[str, dict], path: Path, terrain: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    bins = np.linspace(0.0, 0.30, 61)
    for label, m in results.items():
        apex = [a for f in FRONT for a in m["apex"][f]]
        ax.hist(apex, bins=bins, histtype="step", density=True, label=f"{label} ({len(apex)} swings)")
    riser = step_height(terrain)
    if riser > 0:
        ax.axvline(riser, color="k", lw=0.8, ls="--", label=f"step height {riser:g} m")
    ax.set_xlabel("front foot swing apex over the terrain under it [m]")
    ax.set_ylabel("density")
    ax.set_title(f"{terrain}: front-foot swing apex")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    from pepc_warp.models import set_finite_checks
    from pepc_warp.training.shipped import load_trained
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    if args.device.startswith("cuda"):
        set_finite_checks(False)
    results, rows = {}, []
    for label, path in args.checkpoint:
        results[label] = measure(load_trained(path, device=args.device), args)
        rows += rows_of(label, results[label], args.terrain)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "swing.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot(results, args.out / "swing_apex.png", args.terrain)
    print(f"=== {args.terrain}, {args.num_envs} robots x {args.seconds:g} s, start {args.start}, seed {args.seed}")
    print(
        "| models | legs | survived | base height [m] | swings | apex p10 / median / p90 [m] | swings below the step |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['models']} | {r['legs']} | {r['survived']}/{r['robots']} | {r['base_height_median_m']:.3f} | "
              f"{r['swings']} | "
              f"{r['apex_p10_m']:.3f} / {r['apex_median_m']:.3f} / {r['apex_p90_m']:.3f} | "
              f"{'-' if r['below_step_share'] is None else format(r['below_step_share'], '.1%')} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
