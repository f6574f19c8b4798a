"""Train a Go1 locomotion policy with rsl-rl PPO on :class:`~pepc_warp.envs.Go1Env`.

    python scripts/train.py --num-envs 4096 --max-iterations 1500

Without a GPU it runs on the CPU with a small env count (and says so). Logs (TensorBoard),
checkpoints ``model_<it>.pt`` and ``config.json`` go to ``--log-dir/<timestamp>``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

CPU_DEFAULT_NUM_ENVS = 16
GPU_DEFAULT_NUM_ENVS = 4096


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--num-envs",
        type=int,
        default=None,
        help=f"parallel envs (default {GPU_DEFAULT_NUM_ENVS} on GPU, {CPU_DEFAULT_NUM_ENVS} on CPU)",
    )
    p.add_argument("--device", default=None, help="cuda, cuda:N or cpu (default: cuda if present)")
    p.add_argument("--max-iterations", type=int, default=None, help="PPO iterations (default 1500; 5 on CPU)")
    p.add_argument("--num-steps-per-env", type=int, default=None, help="rollout length per iteration (default 24)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--log-dir", default="logs/go1_flat", help="parent folder of the run folder")
    p.add_argument("--run-name", default="", help="suffix of the run folder")
    p.add_argument("--resume", default=None, help="checkpoint (model_<it>.pt) to continue from")
    p.add_argument(
        "--terrain",
        default="flat",
        help="flat, curriculum (legged_gym grid with curriculum) or an evaluation terrain, e.g. stairs_14",
    )
    p.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="Go1EnvConfig override, e.g. --env rewards.feet_air_time=1.5 (repeatable)",
    )
    p.add_argument(
        "--train",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="TrainConfig override, e.g. --train algorithm.entropy_coef=0.005 (repeatable)",
    )
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from pepc_warp.config import apply_overrides, to_dict
    from pepc_warp.envs import Go1Env, Go1EnvConfig
    from pepc_warp.training import Go1Runner, TrainConfig, to_rsl_rl_dict
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    device = args.device
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    on_cpu = device == "cpu"
    num_envs = args.num_envs or (CPU_DEFAULT_NUM_ENVS if on_cpu else GPU_DEFAULT_NUM_ENVS)
    if on_cpu:
        print(
            f"[pepc-warp] no GPU in use: training on the CPU with {num_envs} envs "
            "(slow; for real training run on a CUDA GPU with --num-envs 4096)",
            flush=True,
        )

    from pepc_warp.envs.go1_env import terrain_from_name

    env_cfg = Go1EnvConfig(num_envs=num_envs, device=device, seed=args.seed, terrain=terrain_from_name(args.terrain))
    env_cfg = apply_overrides(env_cfg, args.env)
    train_cfg = TrainConfig(max_iterations=5 if on_cpu else 1500, run_name=args.run_name)
    if args.max_iterations is not None:
        train_cfg = dataclasses.replace(train_cfg, max_iterations=args.max_iterations)
    if args.num_steps_per_env is not None:
        train_cfg = dataclasses.replace(train_cfg, num_steps_per_env=args.num_steps_per_env)
    train_cfg = apply_overrides(train_cfg, args.train)
    torch.manual_seed(args.seed)

    run_dir = Path(args.log_dir) / (time.strftime("%Y-%m-%d_%H-%M-%S") + (f"_{args.run_name}" if args.run_name else ""))
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps({"env": to_dict(env_cfg), "train": to_dict(train_cfg)}, indent=2))

    t0 = time.time()
    env = Go1Env(env_cfg)
    print(f"[pepc-warp] {num_envs} Go1 envs on {env.device} ready in {time.time() - t0:.1f} s", flush=True)
    runner = Go1Runner(env, to_rsl_rl_dict(train_cfg), log_dir=str(run_dir), device=env.device)
    if args.resume:
        runner.load(args.resume)
        print(f"[pepc-warp] resumed from {args.resume} (iteration {runner.current_learning_iteration})")
    runner.learn(train_cfg.max_iterations, init_at_random_ep_len=True)
    print(f"[pepc-warp] done: {run_dir} (NaN resets during training: {env.nan_reset_count})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
