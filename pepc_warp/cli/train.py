"""Train the Go1: rsl-rl PPO with the encoder and the physics-informed Dreamer (paper III-B).

    python scripts/train.py --num-envs 4096 --dynamics ours --also-train delan onn
    python scripts/train.py --preset paper --max-iterations 1500
    python scripts/train.py --resume logs/go1_flat/<run>/model_200.pt --max-iterations 300
    python scripts/train.py --init-from pepc_warp/assets/checkpoints/go1 --terrain curriculum --max-iterations 500
    torchrun --nproc_per_node=4 scripts/train.py --distributed --num-envs 4096 --terrain curriculum

Without a GPU it runs on the CPU with a small env count (and says so). The run folder
``--log-dir/<timestamp>`` holds ``config.json``, TensorBoard events, ``train.log`` (rsl-rl's
console), checkpoints ``model_<it>.pt`` with every module and optimizer, and at the end ONNX
exports in ``onnx/``. ``--resume`` continues that run in its own folder, with its config.
``--init-from`` starts a new run from trained weights (a shipped folder or a checkpoint): the source
run's config with this command's overrides, every module's weights and normalizers, fresh optimizers.
``--distributed`` (under ``torchrun``) runs one process per GPU, ``--num-envs`` each, rank ``r`` on
``cuda:LOCAL_RANK`` with seed ``--seed + r``; rank 0 alone writes the run folder.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path

from pepc_warp.models.variants import VARIANT_NAMES

CPU_DEFAULT_NUM_ENVS = 16
GPU_DEFAULT_NUM_ENVS = 4096
CPU_DEFAULT_ITERATIONS = 5
GPU_DEFAULT_ITERATIONS = 1500


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0 seconds, got {text}")
    return value


def _checkpoint(text: str) -> Path:
    from pepc_warp.training import load_checkpoint_file

    try:
        load_checkpoint_file(text)
    except (FileNotFoundError, ValueError) as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    if not (Path(text).parent / "config.json").is_file():
        raise argparse.ArgumentTypeError(f"no config.json beside {text}: --resume needs the run folder")
    return Path(text)


def _init_source(text: str) -> Path:
    """A shipped folder (with ``card.json``) or a ``model_<it>.pt`` beside its ``config.json``."""
    path = Path(text)
    if path.is_dir():
        if not (path / "card.json").is_file() or not (path / "config.json").is_file():
            raise argparse.ArgumentTypeError(
                f"{text} is a folder without card.json and config.json: not shipped models"
            )
        return path
    return _checkpoint(text)


def _rank_info(distributed: bool):
    """This process's :class:`~pepc_warp.training.distributed.RankInfo` with ``--distributed``, else None;
    a torchrun job of several processes without ``--distributed`` is refused (it would need NCCL)."""
    import os

    from pepc_warp.training.distributed import RankInfo

    if not distributed:
        world = os.environ.get("WORLD_SIZE", "1").strip() or "1"
        if world != "1":
            raise SystemExit(f"WORLD_SIZE={world} (torchrun): add --distributed, or start one process without torchrun")
        return None
    try:
        return RankInfo.from_env()
    except ValueError as err:
        raise SystemExit(str(err)) from None


def parse_args(argv=None) -> argparse.Namespace:
    from pepc_warp.training import PRESETS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--num-envs",
        type=_positive,
        default=None,
        help=f"parallel envs (default {GPU_DEFAULT_NUM_ENVS} on GPU, {CPU_DEFAULT_NUM_ENVS} on CPU)",
    )
    p.add_argument("--device", default=None, help="cuda, cuda:N or cpu (default: cuda if present)")
    p.add_argument(
        "--max-iterations",
        type=_positive,
        default=None,
        help=f"PPO iterations (default {GPU_DEFAULT_ITERATIONS}; {CPU_DEFAULT_ITERATIONS} on CPU; with --resume: more)",
    )
    p.add_argument("--num-steps-per-env", type=_positive, default=None, help="rollout length per iteration")
    p.add_argument(
        "--preset", choices=PRESETS, default=None, help="PPO/network settings (default legged_gym; paper: Table III)"
    )
    p.add_argument(
        "--dynamics", choices=VARIANT_NAMES, default=None, help="the Dreamer's dynamics variant (default ours)"
    )
    p.add_argument(
        "--also-train",
        nargs="+",
        choices=VARIANT_NAMES,
        default=[],
        metavar="VARIANT",
        help="more dynamics variants fitted to the same rollouts (own optimizers and checkpoint entries)",
    )
    p.add_argument("--no-dreamer", action="store_true", help="plain PPO: no encoder, no Dreamer")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--log-dir", default="logs/go1_flat", help="parent folder of the run folder")
    p.add_argument("--run-name", default="", help="suffix of the run folder")
    p.add_argument("--resume", type=_checkpoint, default=None, help="checkpoint (model_<it>.pt) to continue from")
    p.add_argument(
        "--init-from",
        type=_init_source,
        default=None,
        metavar="PATH",
        help="a new run from these trained weights (shipped folder or model_<it>.pt), with fresh optimizers",
    )
    p.add_argument(
        "--distributed",
        action="store_true",
        help="one process per GPU under torchrun (NCCL); --num-envs per GPU, rank 0 logs and saves",
    )
    p.add_argument("--no-export", action="store_true", help="skip the ONNX exports at the end")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--time-limit",
        type=_positive_seconds,
        default=None,
        metavar="SECONDS",
        help="stop (and save) before this much training wall time has passed; continue with --resume",
    )
    p.add_argument(
        "--terrain",
        default=None,
        help="flat (default), curriculum (legged_gym grid with curriculum) or an evaluation terrain, e.g. stairs_14",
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
    args = p.parse_args(argv)
    if args.init_from is not None:
        if args.resume is not None:
            p.error("--init-from starts a new run and --resume continues one: name only one")
        given = [
            f
            for f, v in (
                ("--preset", args.preset),
                ("--dynamics", args.dynamics),
                ("--also-train", args.also_train),
                ("--no-dreamer", args.no_dreamer),
            )
            if v
        ]
        if given:
            p.error(f"--init-from takes the modules' settings from its source run: drop {' '.join(given)}")
    args.preset = args.preset or "legged_gym"
    args.dynamics = args.dynamics or "ours"
    if args.dynamics in args.also_train or len(set(args.also_train)) != len(args.also_train):
        p.error(f"--also-train {' '.join(args.also_train)} repeats a variant or the Dreamer's {args.dynamics}")
    if args.no_dreamer and args.also_train:
        p.error("--also-train needs the Dreamer (drop --no-dreamer)")
    return args


def build_configs(args: argparse.Namespace, on_cpu: bool, device: str):
    """``(env_cfg, train_cfg)`` from the CLI (a new run) or from the resumed run's ``config.json``."""
    from pepc_warp.config import apply_overrides, from_dict
    from pepc_warp.envs import Go1EnvConfig
    from pepc_warp.envs.go1_env import terrain_from_name
    from pepc_warp.training import preset, train_config_from_saved

    iterations = CPU_DEFAULT_ITERATIONS if on_cpu else GPU_DEFAULT_ITERATIONS
    if args.resume is not None:
        saved = json.loads((args.resume.parent / "config.json").read_text())
        env_cfg = from_dict(Go1EnvConfig, {**saved["env"], "device": device})
        train_cfg = train_config_from_saved(saved["train"])
    elif args.init_from is not None:
        from pepc_warp.training.shipped import config_of

        saved = config_of(args.init_from)
        env_cfg = from_dict(Go1EnvConfig, {**saved["env"], "device": device, "seed": args.seed})
        if args.terrain is not None:
            env_cfg = dataclasses.replace(env_cfg, terrain=terrain_from_name(args.terrain))
        train_cfg = train_config_from_saved(saved["train"])
        train_cfg = dataclasses.replace(train_cfg, max_iterations=iterations, run_name=args.run_name)
    else:
        default_envs = CPU_DEFAULT_NUM_ENVS if on_cpu else GPU_DEFAULT_NUM_ENVS
        env_cfg = Go1EnvConfig(
            num_envs=args.num_envs or default_envs,
            device=device,
            seed=args.seed,
            terrain=terrain_from_name(args.terrain or "flat"),
        )
        train_cfg = preset(args.preset)
        dreamer = dataclasses.replace(
            train_cfg.dreamer, enabled=not args.no_dreamer, dynamics=args.dynamics, also_train=tuple(args.also_train)
        )
        train_cfg = dataclasses.replace(train_cfg, dreamer=dreamer, max_iterations=iterations, run_name=args.run_name)
    if args.num_envs is not None:
        env_cfg = dataclasses.replace(env_cfg, num_envs=args.num_envs)
    if args.max_iterations is not None:
        train_cfg = dataclasses.replace(train_cfg, max_iterations=args.max_iterations)
    if args.num_steps_per_env is not None:
        train_cfg = dataclasses.replace(train_cfg, num_steps_per_env=args.num_steps_per_env)
    return apply_overrides(env_cfg, args.env), apply_overrides(train_cfg, args.train)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from pepc_warp.config import to_dict
    from pepc_warp.envs import Go1Env
    from pepc_warp.models import set_finite_checks
    from pepc_warp.training import make_runner
    from pepc_warp.training.distributed import rank_device, rank_seed
    from pepc_warp.training.export import export_run
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    rank = _rank_info(args.distributed)
    if rank is not None:
        try:
            device = rank_device(rank, args.device)
        except ValueError as err:
            raise SystemExit(str(err)) from None
    else:
        device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit(f"--device {device}: torch sees no CUDA device here (use --device cpu)")
    on_cpu = device == "cpu"
    try:
        env_cfg, train_cfg = build_configs(args, on_cpu, device)
    except (KeyError, ValueError, TypeError) as err:
        raise SystemExit(f"bad configuration: {err}") from None
    main_rank = rank is None or rank.is_main
    seed, run_seed = args.seed, env_cfg.seed
    if rank is not None:  # every rank its own episodes; config.json keeps the run's seed (rank 0's)
        seed = rank_seed(run_seed, rank.rank)
        env_cfg = dataclasses.replace(env_cfg, seed=seed)
    if on_cpu:
        print(
            f"[pepc-warp] no GPU in use: training on the CPU with {env_cfg.num_envs} envs "
            "(slow; for real training run on a CUDA GPU with --num-envs 4096)",
            flush=True,
        )
    if not on_cpu:
        set_finite_checks(False)  # the models' NaN checks read back from the GPU at every call
    torch.manual_seed(seed)

    created = False
    if args.resume is not None:
        run_dir = args.resume.parent
    elif main_rank:
        stamp = time.strftime("%Y-%m-%d_%H-%M-%S") + (f"_{args.run_name}" if args.run_name else "")
        run_dir, created = Path(args.log_dir) / stamp, True
        run_dir.mkdir(parents=True, exist_ok=False)
    else:
        run_dir = None
    try:
        t0 = time.time()
        env = Go1Env(env_cfg)
        print(f"[pepc-warp] {env.num_envs} Go1 envs on {env.device} ready in {time.time() - t0:.1f} s", flush=True)
        runner = make_runner(env, train_cfg, log_dir=str(run_dir) if main_rank else None)
        if args.resume is not None:
            runner.load(str(args.resume))  # each rank its own episodes and random streams, where saved
            print(f"[pepc-warp] resumed {args.resume} at iteration {runner.current_learning_iteration}", flush=True)
        else:
            config = {"env": {**to_dict(env_cfg), "seed": run_seed}, "train": to_dict(train_cfg)}
            if rank is not None:
                config["distributed"] = {"world_size": rank.world_size, "envs_per_rank": env_cfg.num_envs}
            if args.init_from is not None:
                config["init_from"] = runner.init_from(args.init_from)
                print(f"[pepc-warp] weights from {args.init_from} ({config['init_from']})", flush=True)
            if main_rank:
                (run_dir / "config.json").write_text(json.dumps(config, indent=2))
    except BaseException:
        if created:  # a run that fails before training leaves no empty folder behind
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    runner.learn(
        train_cfg.max_iterations,
        init_at_random_ep_len=args.resume is None,
        progress=not args.no_progress,
        time_limit=args.time_limit,
    )
    if runner.interrupted:
        return 130
    if runner.rank_checksums:
        if len(set(runner.rank_checksums)) != 1:
            raise SystemExit(f"[pepc-warp] rank {rank.rank}: the ranks' modules differ: {runner.rank_checksums}")
        print(f"[pepc-warp] rank {rank.rank}: modules identical on all {rank.world_size} ranks "
              f"(sha256 {runner.rank_checksums[0][:16]})", flush=True)  # fmt: skip
    if not main_rank:
        return 0
    if runner.out_of_time:
        last = run_dir / f"model_{runner.current_learning_iteration}.pt"
        print(f"[pepc-warp] time limit of {args.time_limit:g} s reached: saved {last}; continue with --resume {last}")
        return 0
    if not args.no_export:
        manifest = export_run(runner.alg, run_dir / "onnx", seed=args.seed)
        worst = max((m["max_rel_error"] for m in manifest.values() if m.get("file")), default=0.0)
        skipped = [k for k, m in manifest.items() if not m.get("file")]
        print(f"[pepc-warp] ONNX exports in {run_dir / 'onnx'} (onnxruntime vs torch: max rel. error {worst:.2e})")
        if skipped:
            print(f"[pepc-warp] not exportable: {', '.join(skipped)} (see manifest.json)")
    print(f"[pepc-warp] done: {run_dir} (NaN resets during training: {env.nan_reset_count})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
