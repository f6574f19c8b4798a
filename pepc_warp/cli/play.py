"""Run a trained policy in :class:`~pepc_warp.envs.Go1Env` and report how well it tracks commands.

    python scripts/play.py logs/go1_flat/<run>/model_1499.pt --num-envs 64 --seconds 20 --record go1.usda

Reads the run's ``config.json`` beside the checkpoint (env settings), turns observation noise
off unless ``--noise``, runs the deterministic policy and prints tracking errors, episode
rewards and falls. ``--record`` writes env 0's rollout as a time-sampled USD stage.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--device", default=None)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--noise", action="store_true", help="keep observation noise on")
    p.add_argument("--record", default=None, help="USD file for env 0's rollout")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE", help="Go1EnvConfig override")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    import dataclasses

    import torch
    from tqdm import trange

    from pepc_warp.config import apply_overrides, from_dict
    from pepc_warp.envs import Go1Env, Go1EnvConfig
    from pepc_warp.training import load_checkpoint_file, make_runner, train_config_from_saved
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    load_checkpoint_file(args.checkpoint)  # clear error for a missing or corrupt file
    cfg_file = args.checkpoint.parent / "config.json"
    if not cfg_file.is_file():
        raise SystemExit(f"{cfg_file} not found: play needs the run's config.json beside the checkpoint")
    saved = json.loads(cfg_file.read_text())
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    env_cfg = from_dict(Go1EnvConfig, {**saved["env"], "num_envs": args.num_envs, "device": device})
    if not args.noise:
        env_cfg = dataclasses.replace(env_cfg, noise=dataclasses.replace(env_cfg.noise, enabled=False))
    env_cfg = apply_overrides(env_cfg, args.env)
    train_cfg = train_config_from_saved(saved["train"])
    runner = make_runner(Go1Env(env_cfg), train_cfg)
    env = runner.env  # with the Dreamer's observation groups where the run had them
    runner.load(str(args.checkpoint), load_env_state=False)
    policy = runner.get_inference_policy(env.device)

    viewer = None
    if args.record:
        viewer = newton_viewer(args.record, env)
    obs = env.get_observations()
    steps = int(args.seconds / env.dt)
    lin_err = torch.zeros((), device=env.device)
    yaw_err = torch.zeros((), device=env.device)
    falls = 0
    with torch.inference_mode():
        for t in trange(steps, desc="play", unit="step"):
            obs, _, dones, extras = env.step(policy(obs))
            lin_err += torch.norm(env.commands[:, :2] - env.base_lin_vel_b[:, :2], dim=1).mean()
            yaw_err += (env.commands[:, 2] - env.base_ang_vel_b[:, 2]).abs().mean()
            falls += int((dones & ~extras["time_outs"]).sum())
            if viewer is not None:
                viewer.begin_frame(t * env.dt)
                viewer.log_state(env.state_0)
                viewer.end_frame()
    if viewer is not None:
        viewer.close()
        print(f"recorded {args.record}")
    print(
        f"{env.num_envs} envs x {args.seconds:g} s: mean |v_cmd - v| = {float(lin_err) / steps:.3f} m/s, "
        f"mean |yaw_cmd - yaw rate| = {float(yaw_err) / steps:.3f} rad/s, falls = {falls}"
    )
    return 0


def newton_viewer(path: str, env):
    import newton

    viewer = newton.viewer.ViewerUSD(output_path=path, fps=int(round(1.0 / env.dt)), num_frames=None)
    viewer.set_model(env.model)
    return viewer


if __name__ == "__main__":
    sys.exit(main())
