"""How much of the Dreamer's reward and policy targets the velocity command explains.

    python benchmarks/dreamer_command_study.py --terrain flat --num-envs 64 --seconds 10
    python benchmarks/dreamer_command_study.py --checkpoint logs/<run>/model_1499.pt --terrain stairs_16

The Dreamer's policy ``pi(z)`` and reward ``r(z, u)`` see the full state z = [q, qdot] (and the
torques) but not the commanded velocity, while the env's reward is velocity tracking and the expert
policy follows the command. This study rolls the expert policy out (random commands, as in the
evaluation), then fits, on the same robots and steps, one network with and one without the
command (3 columns, base-frame vx, vy, yaw rate) for each target, and reports their held-out error
on robots that were not fitted, as a fraction of the target's variance (1 - R^2), beside the
trained Dreamer's own head. Then each policy head (fitted with and without the command, and the
trained one) drives fresh robots closed loop from the encoder's estimate z_hat, beside the expert
policy: what the planners' RL rollout and warm start would do if executed. Writes
``dreamer_command_study.csv`` and ``dreamer_command_closed_loop.csv`` into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

FIELDS = ("terrain", "target", "inputs", "heldout_fraction", "train_fraction", "samples")
LOOP_FIELDS = (
    "terrain", "driver", "robots", "survival", "return_mean", "return_std", "lin_vel_error", "yaw_rate_error"
)  # fmt: skip


def rollout(trained, terrain: str, num_envs: int, seconds: float, device: str, seed: int) -> dict:
    """The expert policy on ``terrain``: per step and robot the heading-frame state, torques,
    command, expert action and the env's reward, with a mask of transitions inside a robot's
    first episode (later ones restart from a reset and are kept as well; none crosses a reset)."""
    import torch

    from pepc_warp.deploy import Controller, ControllerConfig, env_policy
    from pepc_warp.envs import Go1Env
    from pepc_warp.evaluation import eval_env_config
    from pepc_warp.models.frames import to_heading_frame

    env_cfg = eval_env_config(trained.env_cfg, terrain, num_envs, seconds, device, seed)
    env = Go1Env(env_cfg)
    controller = Controller(trained, env.num_envs, ControllerConfig(mode="policy"))
    act = env_policy(controller, env)
    keys = ("z", "u", "command", "action", "reward")
    log = {k: [] for k in keys}
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(int(env.max_episode_length)):
            z = obs["state"].clone()
            command = env.commands.clone()
            action = act(obs)
            obs, rewards, _, extras = env.step(action)
            log["z"].append(to_heading_frame(z, z))
            log["u"].append(extras["torques"].clone())
            log["command"].append(command)
            log["action"].append(action.clone())
            log["reward"].append(rewards.reshape(-1).clone())
    return {k: torch.stack(v).cpu() for k, v in log.items()}  # (T, N, ...)


def fit(x_train, y_train, hidden: tuple[int, ...], epochs: int, seed: int):
    """A tanh MLP fitted to (x, y) by Adam on full-batch MSE; returns the network."""
    import torch

    from pepc_warp.models.mlp import MLP

    torch.manual_seed(seed)
    net = MLP(x_train.shape[1], y_train.shape[1], hidden, "tanh")
    net.set_input_normalization(x_train.mean(0), x_train.std(0))
    y_mean, y_std = y_train.mean(0), y_train.std(0).clamp(min=1e-6)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    target = (y_train - y_mean) / y_std
    generator = torch.Generator().manual_seed(seed)
    batch = min(4096, x_train.shape[0])
    for _ in range(epochs):
        for idx in torch.randperm(x_train.shape[0], generator=generator).split(batch):
            opt.zero_grad()
            (net(x_train[idx]) - target[idx]).pow(2).mean().backward()
            opt.step()
    return lambda x: net(x) * y_std + y_mean


def unexplained(pred, y) -> float:
    """Mean squared error over the target's variance, averaged over its columns (1 - R^2)."""
    return float(((pred - y).pow(2).mean(0) / y.var(0, unbiased=False).clamp(min=1e-12)).mean())


def study(trained, data: dict, hidden: tuple[int, ...], epochs: int, seed: int) -> list[dict]:
    """Held-out 1 - R^2 of the reward and the action with and without the command, and of the
    trained Dreamer's heads; robots split in halves (even fitted, odd held out)."""
    import torch

    n = data["z"].shape[1]
    if n < 2:
        raise ValueError("the study needs at least 2 robots (half are held out)")
    parts = {"train": torch.arange(0, n, 2), "heldout": torch.arange(1, n, 2)}

    def flat(key, robots):
        v = data[key][:, robots]
        return v.reshape(-1, v.shape[-1]) if v.dim() == 3 else v.reshape(-1, 1)

    rows, heads = [], {}
    dreamer = trained.dreamer
    for target, base in (("reward", ("z", "u")), ("action", ("z",))):
        for with_command in (False, True):
            keys = base + (("command",) if with_command else ())
            x = {p: torch.cat([flat(k, r) for k in keys], dim=1) for p, r in parts.items()}
            y = {p: flat(target, r) for p, r in parts.items()}
            predict = fit(x["train"], y["train"], hidden, epochs, seed)
            if target == "action":
                heads["+".join(keys)] = predict
            with torch.no_grad():
                rows.append({
                    "target": target,
                    "inputs": "+".join(keys),
                    "heldout_fraction": unexplained(predict(x["heldout"]), y["heldout"]),
                    "train_fraction": unexplained(predict(x["train"]), y["train"]),
                    "samples": int(x["train"].shape[0]),
                })  # fmt: skip
        if dreamer is not None:
            with torch.no_grad():
                z, y = flat("z", parts["heldout"]), flat(target, parts["heldout"])
                if target == "reward":
                    pred = dreamer.reward(z, flat("u", parts["heldout"]))[:, None]
                else:
                    pred = dreamer.policy(z)
                rows.append({"target": target, "inputs": "trained Dreamer head (" + "+".join(base) + ")",
                             "heldout_fraction": unexplained(pred, y), "train_fraction": math.nan,
                             "samples": 0})  # fmt: skip
    if dreamer is not None:
        heads["trained Dreamer head (z)"] = dreamer.policy
    return rows, heads


def closed_loop(trained, heads: dict, terrain: str, num_envs: int, seconds: float, device: str, seed: int):
    """One episode per fresh robot driven by each head ``a = head(z_hat[, command])`` (z_hat in
    its own heading frame, as the heads were fitted) and by the expert policy; EpisodeStats summaries."""
    import torch

    from pepc_warp.deploy import Controller, ControllerConfig, env_policy
    from pepc_warp.envs import Go1Env
    from pepc_warp.evaluation import eval_env_config, run_episodes
    from pepc_warp.models.frames import to_heading_frame

    out = {}
    for name, head in {"expert policy": None, **heads}.items():
        env = Go1Env(eval_env_config(trained.env_cfg, terrain, num_envs, seconds, device, seed))
        controller = Controller(trained, env.num_envs, ControllerConfig(mode="policy"))
        expert_act = env_policy(controller, env)

        def act(obs, head=head, name=name, env=env, controller=controller, expert_act=expert_act):
            expert = expert_act(obs)  # also the encoder's z_hat, in controller.last_groups
            if head is None:
                return expert
            z = controller.last_groups["z_hat"]
            x = to_heading_frame(z, z)
            if "command" in name:
                x = torch.cat([x, env.commands], dim=1)
            return head(x)

        with torch.no_grad():
            out[name] = run_episodes(env, act, progress=False).summary()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, default=None, help="a shipped folder or model_<it>.pt (default: shipped)")
    p.add_argument("--terrain", nargs="+", default=["flat"], help="evaluation terrain names")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--seconds", type=float, default=10.0, help="rollout length [s]")
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256], help="fitted networks' hidden widths")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if args.num_envs < 2 or args.epochs < 1 or args.seconds <= 0 or min(args.hidden) < 1:
        p.error("--num-envs must be >= 2, --epochs and --hidden >= 1, --seconds > 0")

    from pepc_warp.training.shipped import load_trained
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    trained = load_trained(args.checkpoint, device=args.device)
    rows, loops = [], []
    for terrain in args.terrain:
        data = rollout(trained, terrain, args.num_envs, args.seconds, args.device, args.seed)
        fitted, heads = study(trained, data, tuple(args.hidden), args.epochs, args.seed)
        for row in fitted:
            rows.append({"terrain": terrain, **row})
            print(f"[command study] {terrain:9s} {row['target']:6s} {row['inputs']:40s} "
                  f"held-out 1-R^2 {row['heldout_fraction']:.3f}")  # fmt: skip
        # fresh robots: another seed than the fitted rollouts
        for name, s in closed_loop(trained, heads, terrain, args.num_envs, args.seconds, args.device,
                                   args.seed + 1).items():  # fmt: skip
            loops.append({"terrain": terrain, "driver": name, **{k: s[k] for k in LOOP_FIELDS[2:]}})
            print(f"[closed loop]   {terrain:9s} {name:28s} survive {s['survival']:.1%} return {s['return_mean']:.2f} "
                  f"lin-vel err {s['lin_vel_error']:.3f} yaw-rate err {s['yaw_rate_error']:.3f}")  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    for name, fields, table in (("dreamer_command_study.csv", FIELDS, rows),
                                ("dreamer_command_closed_loop.csv", LOOP_FIELDS, loops)):  # fmt: skip
        with open(args.out / name, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            w.writerows(table)
        print(f"wrote {args.out / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
