"""Multi-GPU training under ``torchrun``: one process per GPU, rsl-rl's distributed PPO, and the same
synchronisation for the modules rsl-rl does not know (encoder, Dreamer, extra dynamics variants).

rsl-rl broadcasts the actor and critic from rank 0 and averages their gradients; this module does
the same for the Dreamer's modules (:func:`broadcast_modules`; the gradients through rsl-rl's
``reduce_gradients_in_buckets``, see :class:`~pepc_warp.training.dreamer_ppo.DreamerPPO`) and checks
at the end that every rank holds the same modules (:func:`modules_checksum`, :func:`ranks_agree`).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class RankInfo:
    """Where this process sits in a ``torchrun`` job."""

    rank: int
    """Global rank (``RANK``); rank 0 logs, saves and exports."""
    local_rank: int
    """Rank on this host (``LOCAL_RANK``): the GPU ``cuda:<local_rank>``."""
    world_size: int
    """Processes in the job (``WORLD_SIZE``)."""

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> RankInfo:
        """From the variables ``torchrun`` sets; a clear error when they are missing or inconsistent."""
        environ = os.environ if environ is None else environ
        missing = [k for k in ("WORLD_SIZE", "RANK", "LOCAL_RANK") if k not in environ]
        if missing:
            raise ValueError(
                f"distributed training needs {', '.join(missing)} in the environment: start it with "
                "`torchrun --nproc_per_node=K scripts/train.py --distributed ...`"
            )
        try:
            world, rank, local = (int(environ[k]) for k in ("WORLD_SIZE", "RANK", "LOCAL_RANK"))
        except ValueError:
            values = {k: environ[k] for k in ("WORLD_SIZE", "RANK", "LOCAL_RANK")}
            raise ValueError(f"WORLD_SIZE, RANK and LOCAL_RANK must be integers, got {values}") from None
        if world < 1 or not 0 <= rank < world or not 0 <= local < world:
            raise ValueError(f"need WORLD_SIZE >= 1 and 0 <= RANK, LOCAL_RANK < WORLD_SIZE, got "
                             f"WORLD_SIZE={world}, RANK={rank}, LOCAL_RANK={local}")  # fmt: skip
        return cls(rank=rank, local_rank=local, world_size=world)


def rank_seed(seed: int, rank: int) -> int:
    """Each rank's seed, so that ranks simulate different episodes (rsl-rl does not seed per rank)."""
    return seed + rank


def rank_device(info: RankInfo, requested: str | None, cuda_count: int | None = None) -> str:
    """``cuda:<local_rank>``: NCCL needs one CUDA device per rank. Raises on a CPU device, on too few
    GPUs and on a ``--device`` that names another GPU."""
    count = torch.cuda.device_count() if cuda_count is None else cuda_count
    device = f"cuda:{info.local_rank}"
    if requested is not None and requested.startswith("cpu"):
        raise ValueError(f"--distributed runs one process per CUDA GPU (NCCL); --device {requested} is not one. "
                         "Train on the CPU without --distributed and torchrun")  # fmt: skip
    if count == 0:
        raise ValueError("--distributed runs one process per CUDA GPU (NCCL), and torch sees no CUDA device here. "
                         "Train on the CPU without --distributed and torchrun")  # fmt: skip
    if info.local_rank >= count:
        raise ValueError(f"local rank {info.local_rank} needs cuda:{info.local_rank}, but torch sees {count} "
                         f"GPU(s) here: start torchrun with --nproc_per_node <= {count}")  # fmt: skip
    if requested is not None and requested not in ("cuda", device):
        raise ValueError(f"--device {requested} does not fit local rank {info.local_rank}: each rank uses "
                         f"cuda:<LOCAL_RANK> ({device}); leave --device out")  # fmt: skip
    return device


def broadcast_modules(modules: Iterable[nn.Module], src: int = 0) -> None:
    """Every parameter and buffer of ``modules`` from rank ``src``, in place (CUDA graphs stay valid)."""
    for module in modules:
        for tensor in module.state_dict().values():
            torch.distributed.broadcast(tensor, src=src)


def modules_checksum(modules: Mapping[str, nn.Module]) -> str:
    """SHA-256 over every parameter and buffer of ``modules`` (names and float64 values, on the CPU)."""
    digest = hashlib.sha256()
    for name in sorted(modules):
        for key, tensor in sorted(modules[name].state_dict().items()):
            digest.update(f"{name}.{key}".encode())
            digest.update(tensor.detach().to("cpu", torch.float64).contiguous().numpy().tobytes())
    return digest.hexdigest()


def ranks_agree(checksum: str, world_size: int) -> list[str]:
    """Every rank's ``checksum``, gathered on all ranks (the job's modules agree when all are equal)."""
    gathered: list[str | None] = [None] * world_size
    torch.distributed.all_gather_object(gathered, checksum)
    return [str(c) for c in gathered]


def gather_to_main(obj, rank: int, world_size: int) -> list | None:
    """Every rank's ``obj`` (picklable, CPU tensors) on rank 0, in rank order; None on the others."""
    gathered = [None] * world_size if rank == 0 else None
    torch.distributed.gather_object(obj, gathered, dst=0)
    return gathered


def to_cpu(obj):
    """``obj`` with every tensor in its dicts, lists and tuples moved to the CPU (for pickling)."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(to_cpu(v) for v in obj)
    return obj


def any_rank(flag: bool, device: str) -> bool:
    """Whether ``flag`` holds on some rank: ranks must take the same decisions (stop, save) in step."""
    t = torch.tensor([1.0 if flag else 0.0], device=device)
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
    return bool(t.item() > 0.5)
