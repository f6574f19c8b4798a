"""Collect Go1 transitions (z, a, u, z_next, done) from Go1Env into an .npz for dynamics learning.

    python scripts/collect_transitions.py --num-envs 256 --steps 200 --out go1_transitions.npz
    python scripts/collect_transitions.py --checkpoint logs/go1_flat/<run>/model_1499.pt --action-std 0.1 ...

Actions: a trained policy (``--checkpoint``; the env is then built from the run's ``config.json``)
with optional exploration noise, or smooth random joint offsets around the default pose. The noise
is an Ornstein-Uhlenbeck walk of std ``--action-std`` (default 0.5 without a policy, 0 with one);
see :mod:`pepc_warp.training.transitions`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=200, help="control steps per env")
    p.add_argument("--device", default=None)
    p.add_argument("--checkpoint", type=Path, default=None, help="rsl-rl checkpoint with config.json beside it")
    p.add_argument("--action-std", type=float, default=None, help="exploration walk std (0.5 / 0 with a policy)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("go1_transitions.npz"))
    args = p.parse_args(argv)

    import dataclasses
    import json

    import numpy as np
    import torch

    from pepc_warp.config import from_dict
    from pepc_warp.envs import Go1Env, Go1EnvConfig
    from pepc_warp.training import load_checkpoint_file, make_runner, train_config_from_saved
    from pepc_warp.training.transitions import collect_transitions
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    env_cfg = Go1EnvConfig(num_envs=args.num_envs, device=device, seed=args.seed)
    saved = None
    if args.checkpoint is not None:
        load_checkpoint_file(args.checkpoint)  # clear error for a missing or corrupt file
        cfg_file = args.checkpoint.parent / "config.json"
        if not cfg_file.is_file():
            raise SystemExit(f"{cfg_file} not found: a policy needs its run's config.json beside the checkpoint")
        saved = json.loads(cfg_file.read_text())
        env_cfg = dataclasses.replace(
            from_dict(Go1EnvConfig, saved["env"]), **{"num_envs": args.num_envs, "device": device, "seed": args.seed}
        )
    env = Go1Env(env_cfg)
    policy = None
    if saved is not None:
        runner = make_runner(env, train_config_from_saved(saved["train"]))
        runner.load(str(args.checkpoint), load_env_state=False)
        env = runner.env  # with the Dreamer's observation groups where the run had them
        policy = runner.get_inference_policy(env.device)
    std = args.action_std if args.action_std is not None else (0.5 if policy is None else 0.0)
    log = collect_transitions(env, args.steps, policy=policy, action_std=std, seed=args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **log)
    source = "random walk" if policy is None else f"policy {args.checkpoint}"
    print(
        f"wrote {args.out}: {args.steps} steps x {env.num_envs} envs ({source}, action std {std:g}), "
        f"{int(log['done'].sum())} episode ends, mean reward {float(log['reward'].mean()):.4f}, "
        f"NaN resets {env.nan_reset_count}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
