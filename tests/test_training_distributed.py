"""Multi-process training (``torchrun``, ``--distributed``): what the CPU can check.

Rank, seed and device selection and the CLI's refusals run in process. The synchronisation itself
runs for real in two CPU processes over the gloo backend: each simulates its own robots, and after
training every module (actor, critic, encoder, Dreamer, an extra variant) must be the same on both.
"""

from __future__ import annotations

import json
import socket

import pytest
import torch
import torch.multiprocessing as mp

from pepc_warp.cli.train import main as train_main
from pepc_warp.training.distributed import RankInfo, modules_checksum, rank_device, rank_seed

TORCHRUN = {"WORLD_SIZE": "2", "RANK": "1", "LOCAL_RANK": "1"}


def test_rank_info_comes_from_torchrun_variables():
    assert RankInfo.from_env(TORCHRUN) == RankInfo(rank=1, local_rank=1, world_size=2)
    assert RankInfo.from_env({"WORLD_SIZE": "4", "RANK": "0", "LOCAL_RANK": "0"}).is_main
    with pytest.raises(ValueError, match="RANK, LOCAL_RANK.*torchrun --nproc_per_node"):
        RankInfo.from_env({"WORLD_SIZE": "2"})
    with pytest.raises(ValueError, match="must be integers"):
        RankInfo.from_env({**TORCHRUN, "RANK": "one"})
    with pytest.raises(ValueError, match="RANK=2"):
        RankInfo.from_env({**TORCHRUN, "RANK": "2"})


def test_each_rank_has_its_own_seed_and_gpu():
    assert len({rank_seed(7, r) for r in range(8)}) == 8 and rank_seed(7, 0) == 7
    info = RankInfo(rank=1, local_rank=1, world_size=2)
    assert rank_device(info, None, cuda_count=2) == "cuda:1"
    assert rank_device(info, "cuda", cuda_count=2) == "cuda:1"
    with pytest.raises(ValueError, match="--device cpu is not one"):
        rank_device(info, "cpu", cuda_count=2)
    with pytest.raises(ValueError, match="sees no CUDA device"):
        rank_device(info, None, cuda_count=0)
    with pytest.raises(ValueError, match="sees 1 GPU.*--nproc_per_node <= 1"):
        rank_device(info, None, cuda_count=1)
    with pytest.raises(ValueError, match="--device cuda:0 does not fit local rank 1"):
        rank_device(info, "cuda:0", cuda_count=2)


@pytest.mark.parametrize(
    "environ,args,message",
    [
        ({}, ["--distributed"], "WORLD_SIZE, RANK, LOCAL_RANK in the environment"),
        (TORCHRUN, ["--distributed", "--device", "cpu"], "--device cpu is not one"),
        (TORCHRUN, ["--distributed"] if not torch.cuda.is_available() else None, "sees no CUDA device"),
        (TORCHRUN, [], "WORLD_SIZE=2 (torchrun): add --distributed"),
    ],
)
def test_the_cli_refuses_what_cannot_run_distributed(environ, args, message, monkeypatch, tmp_path, capsys):
    if args is None:
        pytest.skip("this machine has a GPU")
    for key in TORCHRUN:
        monkeypatch.delenv(key, raising=False)
    for key, value in environ.items():
        monkeypatch.setenv(key, value)
    with pytest.raises(SystemExit) as exit_info:
        train_main([*args, "--log-dir", str(tmp_path / "logs")])
    assert message in str(exit_info.value)
    assert not (tmp_path / "logs").exists(), "a refused run leaves no run folder"


def test_modules_checksum_sees_every_tensor():
    a, b = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    b.load_state_dict(a.state_dict())
    assert modules_checksum({"m": a}) == modules_checksum({"m": b})
    with torch.no_grad():
        b.bias[1] += 1e-6
    assert modules_checksum({"m": a}) != modules_checksum({"m": b})


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _train_rank(rank: int, world: int, port: int, out: str) -> None:
    """One rank of a gloo job: its own 4 robots and seed, 3 iterations of the Dreamer loop, then a resume
    from rank 0's checkpoint and one more iteration."""
    import os

    os.environ.update(WORLD_SIZE=str(world), RANK=str(rank), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))  # fmt: skip
    torch.set_num_threads(1)
    from pepc_warp.envs import Go1Env, Go1EnvConfig
    from pepc_warp.training import DreamerConfig, ModelConfig, TrainConfig, make_runner
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    seed = rank_seed(3, rank)
    torch.manual_seed(seed)
    tiny = ModelConfig(hidden_dims=(32, 32))
    dreamer = DreamerConfig(hidden=(32, 32), encoder_hidden=(32, 32), horizon=2, also_train=("onn",))
    cfg = TrainConfig(num_steps_per_env=4, actor=tiny, critic=tiny, dreamer=dreamer)
    runner = make_runner(Go1Env(Go1EnvConfig(num_envs=4, device="cpu", seed=seed)), cfg, backend="gloo")
    before = runner.modules_checksum()
    runner.learn(3, progress=False)
    rollout = float(runner.alg.storage.observations["state"].sum())
    result = {"before": before, "after": runner.modules_checksum(), "gathered": runner.rank_checksums,
              "rollout": rollout, "fitted": runner.alg.normalization_fitted}  # fmt: skip
    # resume as train.py does: rank 0 writes every rank's env state, each rank loads its own back
    runner.logger.log_dir = out if rank == 0 else None
    runner.logger.writer = object() if rank == 0 else None  # checkpoint() writes where a writer logs
    runner.checkpoint(2)
    runner.logger.writer = None
    saved_sim = runner.env.state_dict(sim=True)["sim"]
    runner.env.reset()  # forget the episodes, so that only the checkpoint can bring them back
    torch.distributed.barrier()
    runner.load(os.path.join(out, "model_2.pt"))
    restored = runner.env.state_dict(sim=True)["sim"]
    # (the Dreamer's observation groups are recomputed by the loaded modules)
    sim_keys = [k for k in saved_sim if k not in ("obs.z_hat", "obs.dream")]
    result["own_episodes"] = all(torch.equal(saved_sim[k], restored[k]) for k in sim_keys)
    result["loaded"] = runner.modules_checksum()
    runner.learn(1, progress=False)
    result.update(resumed=runner.modules_checksum(), iteration=runner.current_learning_iteration)
    with open(os.path.join(out, f"rank{rank}.json"), "w") as f:
        json.dump(result, f)
    torch.distributed.destroy_process_group()


def test_two_gloo_ranks_train_different_robots_into_the_same_modules(tmp_path):
    mp.spawn(_train_rank, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    r0, r1 = (json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1))
    assert r0["rollout"] != r1["rollout"], "each rank simulates its own robots"
    assert r0["before"] != r1["before"], "each rank's seed initialises other modules (learn broadcasts rank 0's)"
    assert r0["after"] != r0["before"] and r0["fitted"], "the modules trained"
    assert r0["after"] == r1["after"] == r0["gathered"][0] == r0["gathered"][1], "the modules agree after training"
    assert r0["loaded"] == r1["loaded"] == r0["after"], "both ranks resume rank 0's checkpoint"
    assert r0["own_episodes"] and r1["own_episodes"], "each rank resumes its own episodes"
    assert r0["resumed"] == r1["resumed"] != r0["after"] and r0["iteration"] == r1["iteration"] == 3
