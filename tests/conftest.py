"""Shared fixtures. Warp compiles kernels on first use (minutes on CPU): the cache lives in the
clone (``.warp_cache``) unless ``WARP_CACHE_PATH`` is set, and envs are built once per session."""

import os
from pathlib import Path

os.environ.setdefault("WARP_CACHE_PATH", str(Path(__file__).resolve().parents[1] / ".warp_cache"))

import pytest  # noqa: E402
import warp as wp  # noqa: E402

from pepc_warp.warp_logging import quiet_warp  # noqa: E402

quiet_warp()
wp.init()


@pytest.fixture(scope="session")
def env4():
    """Four Go1s on Warp's CPU device, default config."""
    from pepc_warp.envs import Go1Env, Go1EnvConfig

    return Go1Env(Go1EnvConfig(num_envs=4, device="cpu", seed=1))


@pytest.fixture(scope="session")
def env_fine():
    """Two Go1s stepping one physics step per control step (dt 0.005 s), no randomization."""
    from pepc_warp.envs import Go1Env, Go1EnvConfig, SimConfig
    from pepc_warp.envs.config import DomainRandConfig, NoiseConfig

    cfg = Go1EnvConfig(
        num_envs=2,
        device="cpu",
        seed=2,
        sim=SimConfig(decimation=1),
        domain_rand=DomainRandConfig(enabled=False),
        noise=NoiseConfig(enabled=False),
    )
    return Go1Env(cfg)


TINY_RUN_ARGS = [
    "--device", "cpu", "--num-envs", "4", "--num-steps-per-env", "4", "--max-iterations", "2",
    "--also-train", "onn", "--no-progress", "--no-export",
    "--train", "actor.hidden_dims=(32, 32)", "--train", "critic.hidden_dims=(32, 32)",
    "--train", "dreamer.hidden=(32, 32)", "--train", "dreamer.encoder_hidden=(32, 32)",
]  # fmt: skip
"""A tiny Dreamer run (variant ``ours`` plus ``onn``): 4 envs, 4 steps per env, 2 iterations."""


TINY_TRAIN_ARGS = [
    "--device", "cpu", "--num-envs", "4", "--num-steps-per-env", "4", "--max-iterations", "2", "--no-export",
    "--no-progress", "--also-train", "delan", "onn", "lnn_forward", "lnn_inverse", "com_lnn",
    "--train", "actor.hidden_dims=(32, 32)", "--train", "critic.hidden_dims=(32, 32)",
    "--train", "dreamer.hidden=(32, 32)", "--train", "dreamer.encoder_hidden=(32, 32)",
]  # fmt: skip
"""A tiny run of the training loop with every dynamics variant (seconds on the CPU)."""


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """The run folder of a tiny Dreamer run trained once per session (``config.json``, TensorBoard
    events, ``model_0.pt`` and ``model_1.pt``); copy it before changing anything in it."""
    from pepc_warp.cli.train import main

    logs = tmp_path_factory.mktemp("tiny_run")
    assert main([*TINY_RUN_ARGS, "--log-dir", str(logs)]) == 0
    (run,) = logs.iterdir()
    return run


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory):
    """``(checkpoint, shipped)``: a tiny trained run's ``model_1.pt`` (config.json beside it) and
    the same models as a shipped folder."""
    from pepc_warp.cli.train import main as train_main
    from pepc_warp.training.shipped import ship_checkpoint

    logs = tmp_path_factory.mktemp("tiny_run")
    assert train_main([*TINY_TRAIN_ARGS, "--log-dir", str(logs / "logs")]) == 0
    (run,) = (logs / "logs").iterdir()
    ship_checkpoint(run / "model_1.pt", logs / "shipped")
    return run / "model_1.pt", logs / "shipped"
