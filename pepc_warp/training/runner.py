"""The rsl-rl runner for pepc-warp: ``OnPolicyRunner`` plus env state in checkpoints, the Dreamer's
modules attached to the actor's observations, a progress bar, split timings, Ctrl-C handling and
``torchrun`` jobs whose ranks stop together and end with the same modules."""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from pathlib import Path

import torch
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils import check_nan
from tqdm import tqdm

from pepc_warp.training.distributed import RankInfo, any_rank, gather_to_main, modules_checksum, ranks_agree, to_cpu
from pepc_warp.training.dream_observations import DreamObservations

BACKENDS = ("nccl", "gloo")
"""``torch.distributed`` backends of a multi-process run: NCCL on CUDA devices, gloo on the CPU."""


class Go1Runner(OnPolicyRunner):
    """Saves the env's persistent state (e.g. the terrain curriculum levels) with every checkpoint.

    With a :class:`~pepc_warp.training.dreamer_ppo.DreamerPPO` algorithm and a
    :class:`~pepc_warp.training.dream_observations.DreamObservations` env, the env's Dreamer groups
    are computed by the algorithm's encoder and Dreamer.

    Under ``torchrun`` (``WORLD_SIZE`` > 1) it joins the process group with ``backend``: ``"nccl"``
    (the default; ``device`` must be ``cuda:<LOCAL_RANK>``) or ``"gloo"`` (CPU tensors, for testing the
    synchronisation without GPUs).
    """

    def __init__(self, env, train_cfg: dict, log_dir: str | None = None, device: str = "cpu", backend: str = "nccl"):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.backend = backend  # read by _configure_multi_gpu inside OnPolicyRunner.__init__
        self.rank_checksums: list[str] = []
        """After a multi-process :meth:`learn`: every rank's :meth:`modules_checksum` (all equal)."""
        super().__init__(env, train_cfg, log_dir, device)
        if isinstance(env, DreamObservations) and hasattr(self.alg, "dreamer"):
            env.attach(self.alg.encoder, self.alg.dreamer)
        self.interrupted = False
        """Whether the last :meth:`learn` stopped on Ctrl-C (after saving a checkpoint)."""
        self.out_of_time = False
        """Whether the last :meth:`learn` stopped at its ``time_limit`` (after saving a checkpoint)."""

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's set-up with clear errors, the backend of :attr:`backend`, and an existing group reused."""
        self.gpu_world_size = int(os.getenv("WORLD_SIZE", "1"))
        self.is_distributed = self.gpu_world_size > 1
        if not self.is_distributed:
            self.gpu_local_rank = self.gpu_global_rank = 0
            self.cfg["multi_gpu"] = None
            return
        info = RankInfo.from_env()
        self.gpu_local_rank, self.gpu_global_rank = info.local_rank, info.rank
        self.cfg["multi_gpu"] = {"global_rank": info.rank, "local_rank": info.local_rank, "world_size": info.world_size}
        expected = f"cuda:{info.local_rank}" if self.backend == "nccl" else "cpu"
        if str(self.device) != expected:
            raise ValueError(f"rank {info.rank} with the {self.backend} backend runs on {expected}, not {self.device}")
        if not torch.distributed.is_initialized():
            torch.distributed.init_process_group(backend=self.backend, rank=info.rank, world_size=info.world_size)
        if self.backend == "nccl":
            torch.cuda.set_device(info.local_rank)

    def modules_checksum(self) -> str:
        """SHA-256 of every trained module (actor, critic, and the Dreamer's where present)."""
        modules = {"actor": self.alg.actor, "critic": self.alg.critic}
        if hasattr(self.alg, "dreamer_modules"):
            modules.update(zip(("encoder", "dreamer", "extra_dynamics"), self.alg.dreamer_modules(), strict=True))
        return modules_checksum(modules)

    def save(self, path: str, infos: dict | None = None) -> None:
        """Write a checkpoint with this process's env state and random streams (``infos`` may add
        ``rank_states``: those of the other ranks of a multi-process run, see :meth:`checkpoint`)."""
        infos = {**(infos or {}), **self._rank_state()}
        infos["obs_dims"] = {k: int(v.shape[-1]) for k, v in self.env.get_observations().items()}
        super().save(path, infos)

    def _rank_state(self) -> dict:
        """This process's env state and random streams, as a checkpoint stores them."""
        state = {"torch_rng_state": torch.get_rng_state()}
        if hasattr(self.env, "state_dict"):
            state["env_state"] = self.env.state_dict(sim=bool(self.cfg.get("checkpoint_sim_state", False)))
        if torch.cuda.is_available() and str(self.device).startswith("cuda"):
            state["cuda_rng_state"] = torch.cuda.get_rng_state(self.device)
        return state

    def checkpoint(self, it: int) -> None:
        """``model_<it>.pt`` in the run folder, written by the process that logs. In a multi-process
        run every rank must call it at the same iterations: the other ranks' env states and random
        streams go into it too (``infos["rank_states"]``, ranks 1..K-1), so that each resumes its own."""
        infos = None
        if self.is_distributed:
            gathered = gather_to_main(to_cpu(self._rank_state()), self.gpu_global_rank, self.gpu_world_size)
            infos = None if gathered is None else {"rank_states": gathered[1:]}
        if self.logger.writer is not None:
            self.save(os.path.join(self.logger.log_dir, f"model_{it}.pt"), infos)

    def load(
        self,
        path: str,
        load_cfg: dict | None = None,
        strict: bool = True,
        map_location: str | None = None,
        load_env_state: bool = True,
    ):
        """Load a checkpoint; ``load_env_state=False`` keeps the env's own state (e.g. for play)."""
        file = Path(path)
        if not file.is_file():
            raise FileNotFoundError(f"checkpoint {file} does not exist")
        try:
            infos = super().load(str(file), load_cfg, strict, map_location or self.device)
        except (KeyError, ValueError) as err:
            raise ValueError(f"checkpoint {file} does not fit this run: {err}") from err
        except Exception as err:  # noqa: BLE001 - unpickling raises many types for a bad file
            raise ValueError(f"checkpoint {file} could not be loaded (corrupt or from another model): {err}") from err
        if load_cfg is None or load_cfg.get("iteration"):
            self.current_learning_iteration += 1  # the checkpoint's iteration is done: continue after it
        if load_env_state and isinstance(infos, dict):
            own = infos
            if self.is_distributed and self.gpu_global_rank > 0:  # this rank's entry, if the run had as many
                others = infos.get("rank_states") or []
                own = others[self.gpu_global_rank - 1] if len(others) == self.gpu_world_size - 1 else {}
            if "env_state" in own and hasattr(self.env, "load_state_dict"):
                self.env.load_state_dict(own["env_state"])
            if "torch_rng_state" in own:
                torch.set_rng_state(own["torch_rng_state"].cpu())  # map_location moved it; RNG states live on the CPU
            if "cuda_rng_state" in own and str(self.device).startswith("cuda"):
                torch.cuda.set_rng_state(own["cuda_rng_state"].cpu(), self.device)
            if isinstance(self.env, DreamObservations) and hasattr(self.alg, "dreamer"):
                self.env.attach(self.alg.encoder, self.alg.dreamer)  # observations from the loaded modules
        return infos

    def init_from(self, path: str | Path) -> dict:
        """Every module's weights and normalizers from a shipped folder or a checkpoint, for a new run
        (fresh optimizers, iteration 0, the env's own state); returns what was loaded, for the config."""
        from pepc_warp.models.frames import ignore_heading_inputs
        from pepc_warp.training.shipped import CARD, read_checkpoint

        path = Path(path)
        data = read_checkpoint(path)
        parts = {"actor": True, "critic": True, "optimizer": False, "iteration": False}
        with_dreamer = hasattr(self.alg, "dreamer")
        if with_dreamer != ("encoder_state_dict" in data):
            raise ValueError(
                f"{path}: a {'Dreamer' if with_dreamer else 'plain PPO'} run cannot start from "
                f"{'plain PPO' if with_dreamer else 'Dreamer'} weights"
            )
        try:
            self.alg.load({k: v for k, v in data.items() if k != "infos"}, {**parts, "dreamer": with_dreamer}, True)
        except (KeyError, RuntimeError) as err:
            raise ValueError(f"{path} does not fit this run's modules: {err}") from err
        if with_dreamer:
            ignore_heading_inputs(self.alg.dreamer, *self.alg.extra_dynamics.values())
            if isinstance(self.env, DreamObservations):
                self.env.attach(self.alg.encoder, self.alg.dreamer)
        if path.is_dir():
            card = json.loads((path / CARD).read_text())
            iterations, env_steps = card.get("iterations"), card.get("env_steps")
        else:
            iterations, env_steps = int(data.get("iter", -1)) + 1, None
        return {"path": str(path), "source_iterations": iterations, "source_env_steps": env_steps}

    def learn(
        self,
        num_learning_iterations: int,
        init_at_random_ep_len: bool = False,
        progress: bool = True,
        time_limit: float | None = None,
    ) -> None:
        """rsl-rl's learning loop, with a progress bar (stderr), the console log in ``train.log`` of
        the run folder, collection / PPO / Dreamer times and env steps/s logged, and Ctrl-C saving a
        checkpoint before returning (``self.interrupted``).

        ``time_limit`` [s]: stop after the last iteration that is expected to end within this wall
        time (judged by the slowest iteration so far), save and return (``self.out_of_time``), so that
        a run fits a bounded machine lease and continues with ``--resume``.
        """
        if init_at_random_ep_len:
            self.env.episode_length_buf = torch.randint_like(
                self.env.episode_length_buf, high=int(self.env.max_episode_length)
            )
        obs = self.env.get_observations().to(self.device)
        self.alg.train_mode()
        if self.is_distributed:
            self.alg.broadcast_parameters()
        self.logger.init_logging_writer()
        start_it = self.current_learning_iteration
        total_it = start_it + num_learning_iterations
        log_dir = self.logger.log_dir
        console = open(os.path.join(log_dir, "train.log"), "a") if log_dir else None  # noqa: SIM115
        bar = tqdm(total=num_learning_iterations, desc="train", unit="it", disable=not progress, file=sys.stderr)
        steps = self.cfg["num_steps_per_env"] * self.env.num_envs * self.gpu_world_size  # env steps of the job
        self.interrupted = self.out_of_time = False
        it = start_it
        t_begin, slowest = time.time(), 0.0
        try:
            for it in range(start_it, total_it):
                if time_limit is not None and it > start_it:
                    late = time.time() - t_begin + slowest > time_limit
                    if any_rank(late, self.device) if self.is_distributed else late:  # ranks stop together
                        self.out_of_time = True
                        break
                start = time.time()
                if isinstance(self.env, DreamObservations):  # dream with the modules the last update left
                    obs = self.env.refresh().to(self.device)
                with torch.inference_mode():
                    for _ in range(self.cfg["num_steps_per_env"]):
                        actions = self.alg.act(obs)
                        obs, rewards, dones, extras = self.env.step(actions.to(self.env.device))
                        if self.cfg.get("check_for_nan", True):
                            check_nan(obs, rewards, dones)
                        obs, rewards, dones = (obs.to(self.device), rewards.to(self.device), dones.to(self.device))
                        self.alg.process_env_step(obs, rewards, dones, extras)
                        self.logger.process_env_step(rewards, dones, extras, None)
                    collect_time = time.time() - start
                    self.alg.compute_returns(obs)
                start = time.time()
                loss_dict = self.alg.update()
                learn_time = time.time() - start
                self.current_learning_iteration = it
                with contextlib.redirect_stdout(console) if console else contextlib.nullcontext():
                    self.logger.log(
                        it=it,
                        start_it=start_it,
                        total_it=total_it,
                        collect_time=collect_time,
                        learn_time=learn_time,
                        loss_dict=loss_dict,
                        learning_rate=self.alg.learning_rate,
                        action_std=self.alg.get_policy().output_std,
                        rnd_weight=None,
                    )
                self._log_timings(it, collect_time, learn_time, steps)
                bar.set_postfix(self._postfix(loss_dict, collect_time + learn_time), refresh=False)
                bar.update(1)
                slowest = max(slowest, collect_time + learn_time)
                if it % self.cfg["save_interval"] == 0:
                    self.checkpoint(it)
            self.checkpoint(self.current_learning_iteration)
        except KeyboardInterrupt:
            self.interrupted = True
            if self.logger.writer is not None:  # no collective here: the other ranks may be anywhere
                path = os.path.join(log_dir, f"model_{self.current_learning_iteration}.pt")
                self.save(path)
                print(f"\n[pepc-warp] interrupted: saved {path}", file=sys.stderr)
        except BaseException:
            self.logger.abort_logging_writer()
            raise
        finally:
            bar.close()
            if console:
                console.close()
        self.logger.stop_logging_writer()
        if self.is_distributed and not self.interrupted:
            self.rank_checksums = ranks_agree(self.modules_checksum(), self.gpu_world_size)

    def _log_timings(self, it: int, collect_time: float, learn_time: float, steps: int) -> None:
        writer = self.logger.writer
        if writer is None:
            return
        timings = getattr(self.alg, "timings", {})
        writer.add_scalar("Perf/iteration_time", collect_time + learn_time, it)
        writer.add_scalar("Perf/env_steps_per_s", steps / max(collect_time + learn_time, 1e-9), it)
        for key, seconds in timings.items():
            writer.add_scalar(f"Perf/{key}_time", seconds, it)

    def _postfix(self, loss_dict: dict, seconds: float) -> dict:
        post = {"s/it": f"{seconds:.2f}"}
        if self.logger.rewbuffer:
            post["reward"] = f"{sum(self.logger.rewbuffer) / len(self.logger.rewbuffer):.2f}"
            post["len"] = f"{sum(self.logger.lenbuffer) / len(self.logger.lenbuffer):.0f}"
        for key, value in loss_dict.items():
            if key.startswith("dynamics_"):
                post[key] = f"{value:.3g}"
        return post


def make_runner(env, train_cfg, log_dir: str | None = None, backend: str = "nccl") -> Go1Runner:
    """A :class:`Go1Runner` for ``env`` (a :class:`~pepc_warp.envs.Go1Env`) and a
    :class:`~pepc_warp.training.TrainConfig`; with the Dreamer on, the env is wrapped in
    :class:`~pepc_warp.training.dream_observations.DreamObservations` first. ``backend``: that of a
    ``torchrun`` job (see :class:`Go1Runner`)."""
    from pepc_warp.training.ppo_config import to_rsl_rl_dict

    if train_cfg.dreamer.enabled:
        env = DreamObservations(env, train_cfg.dreamer.horizon, cuda_graph=train_cfg.dreamer.cuda_graph)
    return Go1Runner(env, to_rsl_rl_dict(train_cfg, env.cfg), log_dir=log_dir, device=env.device, backend=backend)


def train_config_from_saved(saved: dict):
    """The :class:`~pepc_warp.training.TrainConfig` of a run's ``config.json`` ``train`` entry; runs
    written before the Dreamer existed (no ``dreamer`` key) were plain PPO."""
    from pepc_warp.config import from_dict
    from pepc_warp.training.ppo_config import TrainConfig

    if "dreamer" not in saved:
        saved = {**saved, "dreamer": {"enabled": False}}
    return from_dict(TrainConfig, saved)


def load_checkpoint_file(path: str | Path) -> dict:
    """Read a training checkpoint with a clear error for missing or corrupt files."""
    file = Path(path)
    if not file.is_file():
        raise FileNotFoundError(f"checkpoint {file} does not exist")
    try:
        data = torch.load(file, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001
        raise ValueError(f"checkpoint {file} is corrupt or not a torch checkpoint: {err}") from err
    if not isinstance(data, dict) or "actor_state_dict" not in data:
        raise ValueError(f"{file} is not an rsl-rl checkpoint (no actor_state_dict)")
    return data
