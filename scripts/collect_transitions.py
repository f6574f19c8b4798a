"""Collect Go1 transitions (z, a, u, z_next, done) from Go1Env into an .npz for dynamics learning.

    python scripts/collect_transitions.py --num-envs 256 --steps 200 --out go1_transitions.npz
    python scripts/collect_transitions.py --checkpoint logs/go1_flat/<run>/model_1499.pt ...

Actions: a trained policy (``--checkpoint``) or smooth random joint offsets around the default
pose (an Ornstein-Uhlenbeck walk of std ``--action-std``). ``z_next`` of a transition that ended
an episode is the terminal state (before the reset), and ``done`` marks it.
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
    p.add_argument("--checkpoint", type=Path, default=None)
    p.add_argument("--action-std", type=float, default=0.5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("go1_transitions.npz"))
    args = p.parse_args(argv)

    import json

    import numpy as np
    import torch
    from tqdm import trange

    from pepc_warp.config import from_dict
    from pepc_warp.envs import Go1Env, Go1EnvConfig
    from pepc_warp.training import Go1Runner, TrainConfig, load_checkpoint_file, to_rsl_rl_dict
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    env = Go1Env(Go1EnvConfig(num_envs=args.num_envs, device=device, seed=args.seed))
    policy = None
    if args.checkpoint is not None:
        load_checkpoint_file(args.checkpoint)
        saved = json.loads((args.checkpoint.parent / "config.json").read_text())
        runner = Go1Runner(env, to_rsl_rl_dict(from_dict(TrainConfig, saved["train"])), device=env.device)
        runner.load(str(args.checkpoint), load_env_state=False)
        policy = runner.get_inference_policy(env.device)
    gen = torch.Generator(device=env.device).manual_seed(args.seed)
    a = torch.zeros(env.num_envs, 12, device=env.device)
    keep = 0.9  # OU walk: a' = keep a + sqrt(1 - keep^2) std noise
    out = {k: [] for k in ("z", "a", "u", "z_next", "done", "obs_history", "reward")}
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in trange(args.steps, desc="collect", unit="step"):
            if policy is not None:
                a = policy(obs)
            else:
                a = keep * a + (1 - keep**2) ** 0.5 * args.action_std * torch.randn(
                    a.shape, generator=gen, device=a.device
                )
            z = obs["state"].clone()
            hist = obs["history"].clone()
            obs, rew, dones, extras = env.step(a)
            out["z"].append(z)
            out["obs_history"].append(hist)
            out["a"].append(a.clone())
            out["u"].append(extras["torques"])
            out["z_next"].append(extras["terminal_state"])
            out["done"].append(dones.clone())
            out["reward"].append(rew.clone())
    arrays = {k: torch.stack(v).cpu().numpy() for k, v in out.items()}  # (T, N, ...)
    arrays["dt"] = np.float32(env.dt)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    print(
        f"wrote {args.out}: {args.steps} steps x {env.num_envs} envs, {int(arrays['done'].sum())} episode ends, "
        f"NaN resets {env.nan_reset_count}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
