"""What orders the inverse planner's samples: the parts of their returns, per robot.

Runs MPC with ``ours`` (the deployment planner and ``--planner`` overrides, as ``evaluate.py``
does) on an evaluation terrain for ``--ticks`` control steps, then splits the returns of the last
CEM iteration's samples into the learned reward plus terminal value, the root-force penalty and the
command-tracking term, with the PyTorch reference (:func:`pepc_warp.planning.reference.inverse_returns`
with each part's weight set to zero in turn). For each part it reports the median over robots of
its mean, of its spread over the robot's samples (std) and of its correlation with the whole
return: the part with the largest spread picks the elites.

  python benchmarks/return_parts_study.py --terrain flat --num-envs 16 --ticks 40 \\
      --planner noise_integrations=2 --planner tracking_lin_weight=0.3 --out parts.csv
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
import numpy as np
import torch

PARTS = ("total", "reward_value", "root_force", "tracking")


def parse_args(argv=None):
    from pepc_warp.terrains import EVAL_TERRAINS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="a shipped folder or model_<it>.pt (default: the shipped models)")
    p.add_argument("--terrain", default="flat", choices=list(EVAL_TERRAINS))
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--ticks", type=int, default=40, help="control steps before the returns are split")
    p.add_argument("--planner", action="append", default=[], metavar="KEY=VALUE", help="PlannerConfig override")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="CSV file (appended to, one row per part)")
    args = p.parse_args(argv)
    if args.num_envs < 1 or args.ticks < 1:
        p.error("--num-envs and --ticks must be >= 1")
    return args


def return_parts(nets, cfg, samples, z, command) -> dict[str, np.ndarray]:
    """The returns (B, S) of ``samples`` and their parts, from the reference with the weights of
    the other parts set to zero."""
    from pepc_warp.planning import reference as ref
    from pepc_warp.robots import go1

    q0, qdot0 = z[:, : go1.NQ], z[:, go1.NQ :]

    def returns(**fields):
        r, _ = ref.inverse_returns(nets, dataclasses.replace(cfg, **fields), samples, q0, qdot0, command)
        return r.detach().double().numpy()

    total = returns()
    learned = returns(root_force_weight=0.0, tracking_lin_weight=0.0, tracking_ang_weight=0.0)
    no_root = returns(root_force_weight=0.0)
    return {"total": total, "reward_value": learned, "root_force": total - no_root, "tracking": no_root - learned}


def summarize(parts: dict[str, np.ndarray]) -> list[dict]:
    """Median over robots of each part's mean, spread over the samples and correlation with the total."""
    total = parts["total"]
    rows = []
    for name in PARTS:
        x = parts[name]
        spread = x.std(axis=1)
        corr = [np.corrcoef(a, t)[0, 1] if a.std() > 0 else 0.0 for a, t in zip(x, total, strict=True)]
        rows.append({"part": name, "mean": float(np.median(x.mean(axis=1))), "spread": float(np.median(spread)),
                     "corr_with_total": float(np.median(corr))})  # fmt: skip
    return rows


def main(argv=None) -> int:
    args = parse_args(argv)
    from pepc_warp.config import apply_overrides
    from pepc_warp.deploy import Controller, ControllerConfig, deploy_planner, env_policy
    from pepc_warp.envs import Go1Env
    from pepc_warp.evaluation.episodes import eval_env_config
    from pepc_warp.planning import PlannerNetworks
    from pepc_warp.robots import go1
    from pepc_warp.training.shipped import load_trained

    trained = load_trained(args.checkpoint)
    planner_cfg = apply_overrides(deploy_planner("ours"), args.planner)
    env = Go1Env(eval_env_config(trained.env_cfg, args.terrain, args.num_envs, (args.ticks + 1) * go1.CONTROL_DT,
                                 "cpu", args.seed))  # fmt: skip
    controller = Controller(trained, args.num_envs, ControllerConfig(mode="mpc", variant="ours", planner=planner_cfg,
                                                                     budget_s=3600.0))  # fmt: skip
    act = env_policy(controller, env)
    obs = env.get_observations()
    for _ in range(args.ticks):
        obs, *_ = env.step(act(obs))
    planner = controller.planner.planner  # the Warp inverse planner of the last tick
    dreamer = trained.dreamer
    nets = PlannerNetworks.from_models(trained.planning_dynamics("ours"), dreamer.policy_net, dreamer.reward_net,
                                       dreamer.value_net)  # fmt: skip
    samples, z, command = (torch.as_tensor(a.numpy()) for a in (planner.samples, planner.z, planner.command))
    parts = return_parts(nets, planner.config, samples, z, command)
    mismatch = np.abs(parts["total"] - planner.returns.numpy()).max() / np.abs(parts["total"]).max()
    if mismatch > 1e-4:
        raise RuntimeError(f"the reference's returns differ from the planner's by {mismatch:.2e} (relative)")
    settings = {"terrain": args.terrain, "robots": args.num_envs, "ticks": args.ticks, "seed": args.seed,
                "overrides": " ".join(args.planner)}  # fmt: skip
    rows = [{**settings, **row} for row in summarize(parts)]
    new = not args.out.exists()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        if new:
            writer.writeheader()
        writer.writerows(rows)
    print(f"{args.terrain}, {' '.join(args.planner) or 'deployment planner'} (reference within {mismatch:.1e}):")
    for row in rows:
        print(f"  {row['part']:13s} mean {row['mean']:10.3f}  spread {row['spread']:9.4f}  "
              f"corr with total {row['corr_with_total']:5.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
