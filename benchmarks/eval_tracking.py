"""Which joint command tracks the inverse planner's plan better in the simulator (issue 5).

The inverse planner plans joint angles ``q_{1:H}`` and gets their torques from the learned inverse
dynamics. It can hand the robot's PD joints either the planned angles ``q_1``
(``command="joint_position"``) or the exact PD inversion of the planned torque,
``q + (u + Kd qdot) / Kp`` (``"pd_inversion"``), which makes the PD produce ``u`` at the start of
the control step. This script measures which one brings the simulated Go1 closer to the plan:

1. it trains a Dreamer on Go1 transitions from ``collect_transitions.py``: a Lagrangian dynamics
   variant of the inverse planner (``ours``: diagonal M, ``lnn_inverse``: full M), the reward on
   the simulator's reward, the policy on the logged actions and the value on the discounted
   rewards-to-go of the logged episodes (cut at the log's end);
2. it runs ``2 R`` Go1s in Newton (domain randomisation off, so the PD gains match the planner's),
   half of them under each command, in closed loop for ``--control-steps`` steps, one
   :class:`~pepc_warp.planning.InverseDynamicsPlanner` per command with the same networks, config
   and seed;
3. at every step it compares the state the robot reaches with the plan's ``q_1``: RMS over the
   joints [rad] (also relative to the planned joint motion ``|q_1 - q_0|``), over the base
   position [m] and orientation [rad], and the mean applied torque over the step against the
   planned torque ``u_0`` [N m]. Falls (terminations before the time limit) are counted; a fallen
   robot is reset and its planner forgets its previous solution.

  python scripts/collect_transitions.py --num-envs 64 --steps 200 --device cpu --out go1.npz
  python benchmarks/eval_tracking.py --data go1.npz --out docs/results/planner_tracking_sim_cpu
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import _bootstrap  # pepc_warp from a source tree where it is not installed
import numpy as np
import torch
import warp as wp
from tqdm import trange

from pepc_warp.envs import Go1Env, Go1EnvConfig
from pepc_warp.envs.config import DomainRandConfig, NoiseConfig
from pepc_warp.models.dreamer import Dreamer
from pepc_warp.models.dreamer_training import DreamerTrainer
from pepc_warp.models.evaluation import as_dataset, unwrap_transitions
from pepc_warp.models.variants import make_dynamics
from pepc_warp.planning import InverseDynamicsPlanner, PlannerConfig, PlannerNetworks, warp_networks
from pepc_warp.planning.config import COMMANDS
from pepc_warp.robots import go1
from pepc_warp.warp_logging import quiet_warp

VARIANTS = ("ours", "lnn_inverse")
"""Lagrangian variants the inverse planner runs (diagonal and full mass)."""
ANGLES = (3, 4, 5)
"""Base roll, pitch, yaw in q: their errors are wrapped to [-pi, pi)."""
NQ, NROOT = go1.NQ, go1.NROOT
LOG_KEYS = ("z", "a", "u", "z_next", "done", "reward")
"""Arrays of a ``collect_transitions.py`` log that the Dreamer's training reads."""


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, type=Path, help=".npz from collect_transitions.py")
    p.add_argument("--variant", default="ours", choices=VARIANTS)
    p.add_argument("--train-steps", type=int, default=1500, help="Adam steps of every Dreamer module")
    p.add_argument("--batch", type=int, default=1024, help="transitions per training step")
    p.add_argument("--hidden", type=_bootstrap.positive_ints, default=(128, 128), help="hidden widths of every network")
    p.add_argument("--robots", type=int, default=8, help="simulated Go1s per command")
    p.add_argument("--control-steps", type=int, default=100, help="closed-loop control steps (50 Hz)")
    p.add_argument("--first-steps", type=int, default=5, help="also summarise the first steps from the reset "
                   "states alone")  # fmt: skip
    p.add_argument("--horizon", type=int, default=8)
    p.add_argument("--iterations", type=int, default=3, help="CEM iterations per control step")
    p.add_argument("--samples", type=int, default=128, help="M; M_pi is M / 16, the elites (M + M_pi) / 8")
    p.add_argument("--torque-limit-weight", type=float, default=PlannerConfig.torque_limit_weight,
                   help="PlannerConfig.torque_limit_weight: return lost per N m of planned joint torque beyond "
                   "the motors' limits (0: the paper's return)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None, help="Warp/torch device of the planners and the env (default: cuda:0 "
                   "if present)")  # fmt: skip
    p.add_argument("--out", type=Path, default=None, help="write <out>.json (summary and per-step rows) and "
                   "<out>.png")  # fmt: skip
    args = p.parse_args(argv)
    if min(args.train_steps, args.batch, args.robots, args.control_steps, args.iterations, args.first_steps) < 1:
        p.error("--train-steps, --batch, --robots, --control-steps, --first-steps and --iterations must be positive")
    if not 0.0 <= args.torque_limit_weight < math.inf:
        p.error(f"--torque-limit-weight must be finite and >= 0, got {args.torque_limit_weight}")
    if args.horizon < 2 or args.samples < 16:
        p.error("--horizon must be at least 2 and --samples at least 16")
    if not args.data.exists():
        p.error(f"--data {args.data} does not exist")
    return args


def load_log(path: Path) -> dict[str, torch.Tensor]:
    """The log's arrays (T, E, .) as float32 tensors, angles of ``z_next`` continuous with ``z``."""
    try:
        with np.load(path) as f:
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError) as e:
        sys.exit(f"error: cannot read {path} as an .npz: {e}")
    missing = [k for k in LOG_KEYS if k not in arrays]
    if missing:
        sys.exit(f"error: {path} lacks {missing} (a collect_transitions.py log has {list(LOG_KEYS)})")
    try:
        data = as_dataset(arrays)
    except (KeyError, ValueError) as e:
        sys.exit(f"error: {path}: {e}")
    for key, width in (("a", go1.NU), ("reward", None)):
        v = torch.as_tensor(np.asarray(arrays[key]), dtype=torch.float32)
        shape = tuple(data["done"].shape) + ((width,) if width else ())
        if tuple(v.shape) != shape or not bool(torch.isfinite(v).all()):
            sys.exit(f"error: {path}: {key!r} must be finite with shape {shape}, got {tuple(v.shape)}")
        data[key] = v
    if data["z"].shape[-1] != 2 * NQ:
        sys.exit(f"error: {path}: z must hold the Go1's [q, qdot] ({2 * NQ} wide), got {data['z'].shape[-1]}")
    return unwrap_transitions(data, ANGLES)


def rewards_to_go(reward: torch.Tensor, done: torch.Tensor, gamma: float) -> torch.Tensor:
    """Discounted sums of the logged rewards (T, E) up to each episode's end or the log's end."""
    out = torch.zeros_like(reward)
    acc = torch.zeros_like(reward[0])
    for t in range(reward.shape[0] - 1, -1, -1):
        acc = reward[t] + gamma * (1.0 - done[t]) * acc
        out[t] = acc
    return out


def train_dreamer(data: dict, args, gamma: float) -> tuple[Dreamer, dict[str, float]]:
    """A Dreamer with the ``args.variant`` dynamics, each module trained on the log (see above)."""
    torch.manual_seed(args.seed)
    dt = 0.02
    dynamics = make_dynamics(args.variant, hidden=args.hidden, activation="tanh", dt=dt, nq=NQ, nu=go1.NU)
    dreamer = Dreamer(dynamics, hidden=args.hidden)
    flat = {
        "z": data["z"].reshape(-1, 2 * NQ),
        "actions": data["a"].reshape(-1, go1.NU),
        "torques": data["u"].reshape(-1, go1.NU),
        "rewards": data["reward"].reshape(-1),
        "z_next": data["z_next"].reshape(-1, 2 * NQ),
        "value_targets": rewards_to_go(data["reward"], data["done"], gamma).reshape(-1),
        "dones": data["done"].reshape(-1),
    }
    trainer = DreamerTrainer(dreamer)
    trainer.fit_normalization(flat)
    gen = torch.Generator().manual_seed(args.seed)
    n = flat["z"].shape[0]
    losses: dict[str, float] = {}
    for _ in trange(args.train_steps, desc="train dreamer", unit="step"):
        idx = torch.randint(0, n, (min(args.batch, n),), generator=gen)
        losses = trainer.update({k: v[idx] for k, v in flat.items()})
    dreamer.eval()
    return dreamer, losses


def root_mass(dynamics, data: dict, points: int = 512) -> dict[str, float]:
    """The learned mass matrix's translational root block on ``points`` of the log's states: medians
    of its smallest and largest eigenvalue [kg], beside the Go1's mass. A block near the diagonal
    shift means the model prices base motion at almost nothing, so the root-force penalty cannot
    keep planned base motion physical."""
    q = data["z"].reshape(-1, 2 * NQ)[:, :NQ]
    q = q[torch.linspace(0, q.shape[0] - 1, min(points, q.shape[0])).long()]
    with torch.no_grad():
        block = dynamics.mass_matrix(q)[:, :3, :3].double()
    eig = torch.linalg.eigvalsh(0.5 * (block + block.transpose(1, 2)))
    return {"min_eig_kg": float(eig[:, 0].median()), "max_eig_kg": float(eig[:, -1].median()),
            "go1_mass_kg": go1.TOTAL_MASS}  # fmt: skip


def planner_config(args, command: str) -> PlannerConfig:
    m_pi = max(1, args.samples // 16)
    return PlannerConfig(horizon=args.horizon, iterations=args.iterations, samples=args.samples,
                         policy_samples=m_pi, elites=max(2, (args.samples + m_pi) // 8), command=command,
                         torque_limit_weight=args.torque_limit_weight, seed=args.seed)  # fmt: skip


def wrap(x: np.ndarray) -> np.ndarray:
    return np.remainder(x + math.pi, 2 * math.pi) - math.pi


def step_errors(
    q1: np.ndarray, q0: np.ndarray, reached: np.ndarray, u_plan: np.ndarray, u: np.ndarray, limit: np.ndarray
) -> dict:
    """Per-robot tracking errors of one control step: planned ``q1``, start ``q0`` and reached
    ``reached`` (R, 18), planned and applied joint torques (R, 12), and the share of planned joint
    torques beyond the motors' limits ``limit`` (12,)."""
    d = reached - q1
    d[:, list(ANGLES)] = wrap(d[:, list(ANGLES)])
    joints = slice(NROOT, NQ)
    return {
        "joint_rms_rad": np.sqrt(np.mean(d[:, joints] ** 2, axis=1)),
        "planned_joint_motion_rad": np.sqrt(np.mean((q1[:, joints] - q0[:, joints]) ** 2, axis=1)),
        "base_pos_rms_m": np.sqrt(np.mean(d[:, :3] ** 2, axis=1)),
        "base_rot_rms_rad": np.sqrt(np.mean(d[:, 3:NROOT] ** 2, axis=1)),
        "torque_rms_Nm": np.sqrt(np.mean((u - u_plan) ** 2, axis=1)),
        "planned_beyond_limit": np.mean(np.abs(u_plan) > limit, axis=1),
    }


def run_closed_loop(dreamer: Dreamer, args, device: str) -> list[dict]:
    """Per (step, command) rows: robots' errors (:func:`step_errors`, medians over the robots that
    did not fall in that step) and the falls."""
    r = args.robots
    env_cfg = Go1EnvConfig(num_envs=len(COMMANDS) * r, device=device, seed=args.seed,
                           domain_rand=DomainRandConfig(enabled=False), noise=NoiseConfig(enabled=False))  # fmt: skip
    env = Go1Env(env_cfg)
    if env.cfg.actuator.kind != "pd":
        raise ValueError(f"the PD inversion needs the PD actuator, the env has {env.cfg.actuator.kind!r}")
    nets = warp_networks(PlannerNetworks.from_dreamer(dreamer), device)
    planners = {}
    for c in COMMANDS:
        cfg = planner_config(args, c)
        if (cfg.kp, cfg.kd) != (env.cfg.actuator.kp, env.cfg.actuator.kd):
            raise ValueError(f"planner gains {(cfg.kp, cfg.kd)} differ from the env's actuator "
                             f"{(env.cfg.actuator.kp, env.cfg.actuator.kd)}")  # fmt: skip
        planners[c] = InverseDynamicsPlanner(nets, cfg, r, device)
    default = torch.as_tensor(go1.DEFAULT_JOINT_POS, dtype=torch.float32, device=env.device)
    limit = np.asarray(env.cfg.actuator.torque_limits)
    obs = env.get_observations()
    rows = []
    for t in trange(args.control_steps, desc="closed loop", unit="step"):
        z = obs["state"]
        actions = torch.empty(env.num_envs, go1.NU, device=env.device)
        plans = {}
        for i, (c, planner) in enumerate(planners.items()):
            part = slice(i * r, (i + 1) * r)
            target = torch.as_tensor(planner.plan(z[part]).numpy(), device=env.device)
            actions[part] = (target - default) / env.cfg.action_scale
            plans[c] = (part, planner.mu.numpy()[:, 0].copy(), planner.u_cmd.numpy().copy())
        obs, _, dones, extras = env.step(actions)
        reached = extras["terminal_state"][:, :NQ].cpu().numpy()
        applied = extras["torques"].cpu().numpy()
        fell = (dones & ~extras["time_outs"].bool()).cpu().numpy().astype(bool)
        q0 = z[:, :NQ].cpu().numpy()
        for c, (part, q1, u_plan) in plans.items():
            err = step_errors(q1, q0[part], reached[part], u_plan, applied[part], limit)
            kept = ~fell[part]
            row = {"step": t, "command": c, "falls": int(fell[part].sum())}
            row.update({k: float(np.median(v[kept])) if kept.any() else float("nan") for k, v in err.items()})
            rows.append(row)
            if fell[part].any():  # a reset robot starts from the RL rollout again
                planners[c].reset(np.nonzero(fell[part])[0])
    return rows


METRICS = ("joint_rms_rad", "planned_joint_motion_rad", "base_pos_rms_m", "base_rot_rms_rad", "torque_rms_Nm",
           "planned_beyond_limit")  # fmt: skip
"""The per-step medians of :func:`step_errors` that the summary takes medians of."""


def summarize(rows: list[dict], first: int) -> list[dict]:
    """Per command and window (the first ``first`` steps from the reset states, and the whole run):
    medians over the steps of the per-step medians, and the falls in all."""
    out = []
    for window, last in (("first", first), ("all", None)):
        for c in COMMANDS:
            mine = [r for r in rows if r["command"] == c and (last is None or r["step"] < last)]
            s = {"command": c, "window": window, "steps": len(mine), "falls": sum(r["falls"] for r in mine)}
            for k in METRICS:
                vals = [r[k] for r in mine if not math.isnan(r[k])]
                s[k] = float(np.median(vals)) if vals else float("nan")
            s["joint_rms_over_motion"] = s["joint_rms_rad"] / max(s["planned_joint_motion_rad"], 1e-12)
            out.append(s)
    return out


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
    for c in COMMANDS:
        mine = [r for r in rows if r["command"] == c]
        steps = [r["step"] for r in mine]
        axes[0].plot(steps, [r["joint_rms_rad"] for r in mine], label=c)
        axes[1].plot(steps, [r["torque_rms_Nm"] for r in mine], label=c)
        axes[2].plot(steps, [100 * r["planned_beyond_limit"] for r in mine], label=c)
    axes[0].set_ylabel("joints reached - planned q_1, RMS [rad]")
    axes[1].set_ylabel("applied - planned torque, RMS [N m]")
    axes[2].set_ylabel("planned joint torques beyond the limit [%]")
    for i, ax in enumerate(axes):
        ax.set_xlabel("control step (50 Hz)")
        if i < 2:
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    args = parse_args(argv)
    quiet_warp()
    wp.init()
    device = args.device or ("cuda:0" if wp.is_cuda_available() else "cpu")
    wp.get_device(device)  # a device that is not there fails here, by name
    data = load_log(args.data)
    t0 = time.perf_counter()
    dreamer, losses = train_dreamer(data, args, gamma=planner_config(args, COMMANDS[0]).gamma)
    print(f"trained the Dreamer ({args.variant}, hidden {args.hidden}) for {args.train_steps} steps in "
          f"{time.perf_counter() - t0:.0f} s; last losses "
          + ", ".join(f"{k} {v:.3g}" for k, v in losses.items()), flush=True)  # fmt: skip
    mass = root_mass(dreamer.dynamics, data)
    print(f"learned root mass block on the log's states: eigenvalues {mass['min_eig_kg']:.3g}..{mass['max_eig_kg']:.3g}"
          f" kg (medians; the Go1 weighs {go1.TOTAL_MASS:g} kg)", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    rows = run_closed_loop(dreamer, args, device)
    summary = summarize(rows, min(args.first_steps, args.control_steps))
    setup = {"variant": args.variant, "hidden": list(args.hidden), "train_steps": args.train_steps,
             "robots_per_command": args.robots, "control_steps": args.control_steps, "device": device,
             "planner": dataclasses.asdict(planner_config(args, COMMANDS[0])) | {"command": None},
             "seconds": time.perf_counter() - t0, "final_losses": losses, "root_mass": mass}  # fmt: skip
    print(f"=== tracking of the plan's q_1 in the simulator ({device}; {args.variant}; torque-limit weight "
          f"{args.torque_limit_weight:g}; {args.robots} robots per command, {args.control_steps} steps; medians "
          "over steps of the robots' medians) ===")  # fmt: skip
    print(f"{'steps':>9s} {'command':15s} {'joint rad':>10s} {'/ motion':>9s} {'base m':>9s} {'base rad':>9s} "
          f"{'torque Nm':>10s} {'u > limit':>10s} {'falls':>6s}")  # fmt: skip
    for s in summary:
        steps = f"first {s['steps']}" if s["window"] == "first" else f"all {s['steps']}"
        print(f"{steps:>9s} {s['command']:15s} {s['joint_rms_rad']:10.4f} {s['joint_rms_over_motion']:9.3f} "
              f"{s['base_pos_rms_m']:9.4f} {s['base_rot_rms_rad']:9.4f} {s['torque_rms_Nm']:10.3f} "
              f"{100 * s['planned_beyond_limit']:9.0f}% {s['falls']:6d}")  # fmt: skip
    result = {"setup": setup, "summary": summary, "steps": rows}
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.with_suffix(".json").write_text(json.dumps(result, indent=1))
        plot(rows, args.out.with_suffix(".png"),
             f"{args.variant} {args.hidden}, {args.robots} Go1s per command, torque-limit weight "
             f"{args.torque_limit_weight:g}, {device}")  # fmt: skip
    return result


if __name__ == "__main__":
    main()
