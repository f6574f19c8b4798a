"""Run trained Go1 models in :class:`~pepc_warp.envs.Go1Env`: the expert policy or MPC with a dynamics variant.

    python scripts/play.py                                   # the shipped models, policy, 64 robots
    python scripts/play.py --controller mpc --dynamics ours --terrain stairs_16 --num-envs 16
    python scripts/play.py logs/go1_flat/<run>/model_1499.pt --command 0.8 0 0 --record go1.usda
    python scripts/play.py --terrain stairs_16 --num-envs 4 --seconds 8 --animation go1.gif

CHECKPOINT is a shipped folder or a run's ``model_<it>.pt`` (its ``config.json`` beside it; default:
the shipped models). The robots run on the run's env settings (``--terrain`` replaces the ground by
an evaluation terrain) with observation noise off unless ``--noise``, under random commands or the
fixed ``--command``. Control goes through :class:`~pepc_warp.deploy.Controller`: it keeps its own
observation history and estimates the state with the encoder. Every ``--print-every`` steps it
prints the controller's latency (and the planner's), the tracking errors and the falls so far
(at the end with the termination rules that ended them);
``--record`` writes env 0's rollout as a time-sampled USD stage, ``--animation`` as a GIF or MP4 of
its links over the terrain (matplotlib: no OpenGL needed).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import sys
from pathlib import Path


def parse_args(argv=None):
    from pepc_warp.deploy import MODES
    from pepc_warp.models import VARIANT_NAMES

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, nargs="?", default=None, help="shipped folder or model_<it>.pt")
    p.add_argument("--controller", choices=MODES, default="policy", help="the expert policy or MPC")
    p.add_argument("--dynamics", choices=VARIANT_NAMES, default=None,
                   help="variant the MPC plans with (default: the Dreamer's)")  # fmt: skip
    p.add_argument("--terrain", default=None, help="flat, curriculum or an evaluation terrain (default: the run's)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--command", type=float, nargs=3, default=None, metavar=("VX", "VY", "YAW"),
                   help="fixed command [m/s, m/s, rad/s] for every robot (default: random)")  # fmt: skip
    p.add_argument("--device", default=None)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--noise", action="store_true", help="keep observation noise on")
    p.add_argument("--record", default=None, help="USD file for env 0's rollout")
    p.add_argument("--animation", default=None, metavar="FILE",
                   help="GIF or MP4 of env 0's rollout (a stick figure over the terrain)")  # fmt: skip
    p.add_argument("--print-every", type=int, default=50, help="steps between progress lines")
    p.add_argument("--horizon", type=int, default=None, help="planning horizon (default: the paper's for the variant)")
    p.add_argument("--budget-ms", type=float, default=None, help="tick budget [ms] (default: 20)")
    p.add_argument("--planner", action="append", default=[], metavar="KEY=VALUE", help="PlannerConfig override")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE", help="Go1EnvConfig override")
    p.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch CPU threads (the controller's small batches stall on several threads of a busy CPU)",
    )
    args = p.parse_args(argv)
    if min(args.num_envs, args.print_every, args.torch_threads) < 1:
        p.error("--num-envs, --print-every and --torch-threads must be >= 1")
    if not args.seconds > 0:
        p.error("--seconds must be > 0")
    if args.animation is not None:
        from pepc_warp.envs.animation import check_movie_path

        try:
            check_movie_path(args.animation)
        except ValueError as err:
            p.error(str(err))
    return args


def play_env_config(trained_cfg, args, device: str):
    """The run's env settings for playing: robots, device, terrain, noise, command, overrides."""
    from pepc_warp.config import apply_overrides
    from pepc_warp.envs.go1_env import terrain_from_name

    cfg = dataclasses.replace(trained_cfg, num_envs=args.num_envs, device=device)
    if args.terrain is not None:
        cfg = dataclasses.replace(cfg, terrain=terrain_from_name(args.terrain))
    if not args.noise:
        cfg = dataclasses.replace(cfg, noise=dataclasses.replace(cfg.noise, enabled=False))
    if args.command is not None:
        vx, vy, yaw = args.command
        fixed = dict(lin_vel_x=(vx, vx), lin_vel_y=(vy, vy), ang_vel_yaw=(yaw, yaw), min_norm=0.0)
        cfg = dataclasses.replace(cfg, commands=dataclasses.replace(cfg.commands, **fixed))
    return apply_overrides(cfg, args.env)


def controller_config(trained, args):
    """The controller's settings from the command line (mode, variant, planner, budget)."""
    from pepc_warp.config import apply_overrides
    from pepc_warp.deploy import TICK_BUDGET_S, ControllerConfig, deploy_planner, planner_config

    variant = args.dynamics or (trained.train_cfg.dreamer.dynamics if trained.dreamer is not None else "ours")
    base = apply_overrides(deploy_planner(variant), args.planner)
    horizon = args.horizon if args.horizon is not None else (base.horizon if _sets(args.planner, "horizon") else None)
    budget = TICK_BUDGET_S if args.budget_ms is None else args.budget_ms / 1e3
    return ControllerConfig(mode=args.controller, variant=variant, planner=planner_config(variant, base, horizon),
                            budget_s=budget)  # fmt: skip


def _sets(overrides: list[str], key: str) -> bool:
    return any(o.split("=", 1)[0].strip() == key for o in overrides)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from pepc_warp.deploy import Controller, env_policy
    from pepc_warp.envs import Go1Env
    from pepc_warp.evaluation import cause_names
    from pepc_warp.models import set_finite_checks
    from pepc_warp.training.shipped import load_trained
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cpu":
        torch.set_num_threads(args.torch_threads)
    if device.startswith("cuda"):
        set_finite_checks(False)
    try:
        trained = load_trained(args.checkpoint, device=device)
        env = Go1Env(play_env_config(trained.env_cfg, args, device))
        controller = Controller(trained, env.num_envs, controller_config(trained, args))
    except (FileNotFoundError, ValueError, KeyError) as err:
        raise SystemExit(f"play: {err}") from None
    planner = controller.planner
    what = "policy" if planner is None else f"mpc ({planner.variant}, {planner.backend}, H = {planner.config.horizon})"
    print(f"[play] {env.num_envs} robots, {what}, {device}", flush=True)
    viewer = newton_viewer(args.record, env) if args.record else None
    movie = None
    if args.animation:
        from pepc_warp.envs.animation import RolloutAnimation

        movie = RolloutAnimation(env)
    act = env_policy(controller, env)
    obs = env.get_observations()
    steps = max(1, int(round(args.seconds / env.dt)))
    totals = {"lin": 0.0, "yaw": 0.0, "falls": 0}
    causes = collections.Counter()  # termination rule -> falls it ended
    window = {"lin": 0.0, "yaw": 0.0, "n": 0}
    with torch.inference_mode():
        for t in range(steps):
            obs, _, dones, extras = env.step(act(obs))
            lin = float(torch.norm(env.commands[:, :2] - env.base_lin_vel_b[:, :2], dim=1).mean())
            yaw = float((env.commands[:, 2] - env.base_ang_vel_b[:, 2]).abs().mean())
            totals["lin"] += lin
            totals["yaw"] += yaw
            fell = dones & ~extras["time_outs"]
            n_fell = int(fell.sum())  # the one host sync of the step's fall count
            if n_fell:
                totals["falls"] += n_fell
                causes.update(
                    n for bits in extras["termination_cause"][fell].tolist() for n in cause_names(bits).split("+")
                )
            window = {"lin": window["lin"] + lin, "yaw": window["yaw"] + yaw, "n": window["n"] + 1}
            if movie is not None:
                movie.capture()
            if viewer is not None:
                viewer.begin_frame(t * env.dt)
                viewer.log_state(env.state_0)
                viewer.end_frame()
            if (t + 1) % args.print_every == 0 or t + 1 == steps:
                print_progress(t + 1, controller, window, totals["falls"])
                window = {"lin": 0.0, "yaw": 0.0, "n": 0}
    if viewer is not None:
        viewer.close()
        print(f"recorded {args.record}")
    if movie is not None:
        try:
            movie.save(args.animation, title=what)
        except ValueError as err:
            raise SystemExit(f"play: {err}") from None
        print(f"animation {args.animation} ({len(movie.frames)} frames)")
    s = controller.log.summary()
    print(
        f"{env.num_envs} envs x {steps * env.dt:g} s: mean |v_cmd - v| = {totals['lin'] / steps:.3f} m/s, "
        f"mean |yaw_cmd - yaw rate| = {totals['yaw'] / steps:.3f} rad/s, falls = {totals['falls']}"
        + (f" ({', '.join(f'{rule} {count}' for rule, count in causes.most_common())})" if causes else "")
        + "; "
        f"tick {s['tick_ms_median']:.2f} ms median (p95 {s['tick_ms_p95']:.2f}), planner "
        f"{s['planner_ms_median']:.2f} ms; budget {s['budget_ms']:g} ms missed {s['budget_misses']} times; "
        f"fallbacks: budget {s['budget_fallback_robots']}, NaN {s['nan_fallback_robots']}, "
        f"planner {s['planner_fallback_robots']}"
    )
    return 0


def print_progress(step: int, controller, window: dict, falls: int) -> None:
    """One line: the window's median latencies, mean tracking errors, and the falls so far."""
    import statistics

    n = window["n"]
    ticks, plans = controller.log.tick_s[-n:], controller.log.planner_s[-n:]
    plan = f", planner {1e3 * statistics.median(plans):.2f} ms" if plans else ""
    print(
        f"[play] step {step}: tick {1e3 * statistics.median(ticks):.2f} ms{plan}, |v_cmd - v| "
        f"{window['lin'] / n:.3f} m/s, |yaw_cmd - yaw rate| {window['yaw'] / n:.3f} rad/s, falls {falls}",
        flush=True,
    )


def newton_viewer(path: str, env):
    import newton

    viewer = newton.viewer.ViewerUSD(output_path=path, fps=int(round(1.0 / env.dt)), num_frames=None)
    viewer.set_model(env.model)
    return viewer


if __name__ == "__main__":
    sys.exit(main())
