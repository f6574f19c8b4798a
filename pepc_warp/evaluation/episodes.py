"""One episode per robot with a controller on a fixed terrain: who survives, what it earns, how it tracks."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import torch
from tqdm import trange

from pepc_warp.envs.observations import Z_BASE_XY
from pepc_warp.envs.step_kernels import TERMINATION_CAUSES

REACH_FACTOR = 1.25
"""An evaluation grid's border is at least this times the fastest planar command times the episode
length, so that no robot walks off the heightfield's edge, where it would fall and count as a fall
(measured with the 5 m training border: docs/results.md)."""

START_STATES = ("trained", "standing")
"""How evaluation episodes start: ``"trained"``, the training's reset distribution (joint angles
scaled by 0.5-1.5, base velocities up to 0.5 m/s and rad/s per axis), or ``"standing"``, the default
pose at rest. Both keep the spawn point's random xy offset."""


def eval_env_config(
    env_cfg,
    terrain: str,
    num_envs: int,
    seconds: float,
    device: str,
    seed: int = 0,
    start: str = "trained",
    cell_size: float | None = None,
):
    """The run's env settings on the evaluation terrain ``terrain`` (any name of
    :func:`~pepc_warp.envs.go1_env.terrain_from_name`): ``num_envs`` robots, episodes of ``seconds``,
    no pushes, starting as ``start`` says (:data:`START_STATES`; observation noise and the other
    randomizations stay as trained). ``cell_size`` [m] replaces the heightfield's spacing (a stair's
    riser is a ramp one cell wide); ``flat`` is a plane and ignores it. The grid's flat border grows
    to :func:`eval_border` so that no robot reaches the map's edge within the episode."""
    from pepc_warp.envs.go1_env import terrain_from_name

    if start not in START_STATES:
        raise ValueError(f"unknown start {start!r}; expected one of {START_STATES}")
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be > 0, got {seconds}")
    grid = terrain_from_name(terrain)
    if cell_size is not None and grid is not None:
        grid = dataclasses.replace(grid, cell_size=cell_size)  # the grid config checks whole cells
    if grid is not None:
        grid = dataclasses.replace(grid, border=eval_border(grid, env_cfg.commands, seconds))
    init = env_cfg.init
    if start == "standing":
        init = dataclasses.replace(init, joint_pos_scale=(1.0, 1.0), base_vel=0.0)
    return dataclasses.replace(
        env_cfg,
        init=init,
        num_envs=num_envs,
        device=device,
        seed=seed,
        terrain=grid,
        sim=dataclasses.replace(env_cfg.sim, episode_length_s=seconds),
        domain_rand=dataclasses.replace(env_cfg.domain_rand, push_interval_s=0.0),
    )


Z95 = 1.959963984540054
"""The standard normal's two-sided 95% quantile."""


def eval_border(grid, commands, seconds: float) -> float:
    """The flat border [m] of an evaluation grid: the grid's own, or :data:`REACH_FACTOR` x the fastest
    planar command of ``commands`` (a ``CommandConfig``) x ``seconds`` where that is more, in whole cells."""
    speed = math.hypot(*(max(abs(lo), abs(hi)) for lo, hi in (commands.lin_vel_x, commands.lin_vel_y)))
    cells = math.ceil(REACH_FACTOR * speed * seconds / grid.cell_size - 1e-9)
    return max(grid.border, cells * grid.cell_size)


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial share (95% by default): unlike share +- z * se, it stays in
    [0, 1] and is not empty at 0% or 100%, which survival over a few dozen robots often is."""
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials >= 1, got {successes} of {trials}")
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclasses.dataclass
class EpisodeStats:
    """Per-robot results of each robot's first episode (tensors on the CPU, shape (N,))."""

    survived: torch.Tensor
    """True where the episode ran to its time limit (no fall or other termination)."""
    returns: torch.Tensor
    """Sum of the env's rewards over the episode."""
    lin_vel_error: torch.Tensor
    """Mean |v_cmd - v| [m/s] (planar, base frame) over the episode's steps."""
    yaw_rate_error: torch.Tensor
    """Mean |yaw_cmd - yaw rate| [rad/s] over the episode's steps."""
    steps: torch.Tensor
    """Control steps the episode lasted."""
    travel: torch.Tensor
    """Largest planar distance [m] of the base from where the episode started (on a tile's central
    platform a robot must travel this far to meet the terrain: 1.5 m for the 3 m platforms)."""
    log: dict | None = None
    """Transitions of the first ``record_steps`` steps (every robot, episodes after a fall too):
    ``z``, ``u``, ``z_next``, ``done`` as NumPy arrays (T, N, ...), for prediction errors."""
    command_abs: torch.Tensor | None = None
    """(N, 3) mean |command| (v_x [m/s], v_y [m/s], yaw rate [rad/s]) over the episode's steps: how
    hard each robot was asked to move (commands are resampled within an episode)."""
    termination_cause: torch.Tensor | None = None
    """(N,) int: the bits of :data:`~pepc_warp.envs.TERMINATION_CAUSES` whose rules ended each robot's
    episode (0 where it survived); :func:`cause_names` reads them."""
    command_end: torch.Tensor | None = None
    """(N, 3) the command (v_x [m/s], v_y [m/s], yaw rate [rad/s], signed) of each robot's last step: the
    one it fell under, or the last one of a survivor."""
    rise: torch.Tensor | None = None
    """(N,) terrain height [m] under the base where the episode ended (its fall or the time limit) less
    that under its start: how far up (or down, negative) the terrain a robot got, e.g. how many steps of
    an evaluation pit it had climbed when it fell."""

    def summary(self) -> dict[str, float]:
        """Survival share (with its 95% Wilson interval), mean, std and standard error of the returns,
        mean tracking errors and episode length."""
        r = self.returns.double()
        n = int(r.numel())
        low, high = wilson_interval(int(self.survived.sum()), n)
        return {
            "robots": n,
            "survival": float(self.survived.double().mean()),
            "survival_ci95_low": low,
            "survival_ci95_high": high,
            "return_mean": float(r.mean()),
            "return_std": float(r.std(unbiased=False)),
            "return_sem": float(r.std(unbiased=True) / math.sqrt(n)) if n > 1 else math.nan,
            "lin_vel_error": float(self.lin_vel_error.double().mean()),
            "yaw_rate_error": float(self.yaw_rate_error.double().mean()),
            "episode_steps": float(self.steps.double().mean()),
            "travel_m": float(self.travel.double().mean()),
        }

    def robot_rows(self) -> list[dict]:
        """One row per robot: outcome and what ended it, return, tracking, travel and mean |command|
        (``robots.csv``)."""
        n = len(self.survived)
        cmd = self.command_abs if self.command_abs is not None else torch.full((n, 3), math.nan)
        end = self.command_end if self.command_end is not None else torch.full((n, 3), math.nan)
        cause = self.termination_cause.tolist() if self.termination_cause is not None else [None] * n
        rise = self.rise.tolist() if self.rise is not None else [math.nan] * n
        columns = zip(self.survived.tolist(), cause, self.steps.tolist(), self.returns.tolist(),
                      self.travel.tolist(), rise, self.lin_vel_error.tolist(), self.yaw_rate_error.tolist(),
                      cmd.tolist(), end.tolist(), strict=True)  # fmt: skip
        return [
            {"robot": i, "survived": int(alive), "fall_cause": "" if bits is None else cause_names(bits),
             "steps": int(steps), "return": ret, "travel_m": travel, "rise_m": up,
             "lin_vel_error": lin, "yaw_rate_error": yaw, "cmd_vx_abs": c[0], "cmd_vy_abs": c[1], "cmd_yaw_abs": c[2],
             "cmd_vx_end": e[0], "cmd_vy_end": e[1], "cmd_yaw_end": e[2]}
            for i, (alive, bits, steps, ret, travel, up, lin, yaw, c, e) in enumerate(columns)
        ]  # fmt: skip


def cause_names(bits: int) -> str:
    """The rules a termination-cause bit set names, joined by ``+`` in
    :data:`~pepc_warp.envs.TERMINATION_CAUSES`' order (``""`` for 0, a survivor)."""
    if not 0 <= int(bits) < 1 << len(TERMINATION_CAUSES):
        raise ValueError(f"termination cause {bits!r} has bits beyond {TERMINATION_CAUSES}")
    return "+".join(name for i, name in enumerate(TERMINATION_CAUSES) if int(bits) >> i & 1)


def terrain_height(env, xy: torch.Tensor) -> torch.Tensor:
    """Terrain height [m] under world points ``xy`` (N, 2) of ``env``'s ground (0 on a flat plane)."""
    if env.scanner is None:
        return torch.zeros(xy.shape[0], device=xy.device)
    return env.scanner.terrain_height(xy.contiguous())


def run_episodes(env, act: Callable, record_steps: int = 0, progress: bool = True) -> EpisodeStats:
    """Run every robot of ``env`` through one full episode with ``act(obs) -> actions``.

    The env must be fresh (every episode starts at step 0). A robot that falls is reset by the env
    and keeps stepping, but only its first episode is counted. ``record_steps`` > 0 also keeps the
    transitions of that many first steps (:attr:`EpisodeStats.log`).
    """
    n, device = env.num_envs, env.device
    if bool((env.episode_length_buf != 0).any()):
        raise ValueError("run_episodes needs a fresh env: every episode must start at step 0")
    steps = int(env.max_episode_length)
    running = torch.ones(n, dtype=torch.bool, device=device)
    survived = torch.zeros(n, dtype=torch.bool, device=device)
    returns = torch.zeros(n, device=device)
    lin_err = torch.zeros(n, device=device)
    yaw_err = torch.zeros(n, device=device)
    length = torch.zeros(n, device=device)
    travel = torch.zeros(n, device=device)
    command_abs = torch.zeros(n, 3, device=device)
    command_end = torch.zeros(n, 3, device=device)
    cause = torch.zeros(n, dtype=torch.int32, device=device)
    record_steps = min(int(record_steps), steps)
    log = {k: [] for k in ("z", "u", "z_next", "done")} if record_steps > 0 else None
    obs = env.get_observations()
    start_xy = obs["state"][:, Z_BASE_XY].clone()
    end_xy = start_xy.clone()
    with torch.inference_mode():
        for t in trange(steps, desc="episodes", unit="step", disable=not progress, leave=False):
            # tracking of the step about to run, on the velocities the last step left
            lin = torch.norm(env.commands[:, :2] - env.base_lin_vel_b[:, :2], dim=1)
            yaw = (env.commands[:, 2] - env.base_ang_vel_b[:, 2]).abs()
            command = env.commands.clone()  # (N, 3): v_x, v_y, yaw rate of the step about to run
            z = obs["state"].clone() if log is not None and t < record_steps else None
            obs, rewards, dones, extras = env.step(act(obs))
            if z is not None:
                for key, value in (("z", z), ("u", extras["torques"]), ("z_next", extras["terminal_state"])):
                    log[key].append(value.clone())
                log["done"].append(dones.reshape(-1).clone())
            live = running.float()
            # where each robot ended the step (the terminal state: a fallen robot is reset inside step)
            away = torch.norm(extras["terminal_state"][:, Z_BASE_XY] - start_xy, dim=1)
            travel = torch.where(running, torch.maximum(travel, away), travel)
            end_xy = torch.where(running[:, None], extras["terminal_state"][:, Z_BASE_XY], end_xy)
            returns += rewards.reshape(-1) * live
            lin_err += lin * live
            yaw_err += yaw * live
            command_abs += command.abs() * live[:, None]
            command_end = torch.where(running[:, None], command, command_end)
            length += live
            ended = running & dones.reshape(-1).bool()
            survived |= ended & extras["time_outs"].reshape(-1).bool()
            cause = torch.where(ended, extras["termination_cause"].reshape(-1), cause)
            running &= ~ended
            if not bool(running.any()) and (log is None or t + 1 >= record_steps):
                break
    survived |= running  # an episode cut short by the loop's end (cannot happen with a fresh env) counts
    denom = length.clamp(min=1.0)
    return EpisodeStats(
        survived=survived.cpu(),
        returns=returns.cpu(),
        lin_vel_error=(lin_err / denom).cpu(),
        yaw_rate_error=(yaw_err / denom).cpu(),
        steps=length.cpu(),
        travel=travel.cpu(),
        command_abs=(command_abs / denom[:, None]).cpu(),
        command_end=command_end.cpu(),
        termination_cause=cause.cpu(),
        rise=(terrain_height(env, end_xy) - terrain_height(env, start_xy)).cpu(),
        log=None if log is None else {k: torch.stack(v).cpu().numpy() for k, v in log.items()},
    )
