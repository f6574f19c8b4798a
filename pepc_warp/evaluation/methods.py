"""The controllers an evaluation compares: the expert policy alone and MPC with each dynamics variant,
each run through :class:`~pepc_warp.deploy.Controller` for one episode per robot."""

from __future__ import annotations

import dataclasses

from pepc_warp.models.variants import VARIANT_NAMES, VARIANTS

POLICY = "policy"
MPC_PREFIX = "mpc:"


@dataclasses.dataclass(frozen=True)
class Method:
    """One evaluated controller: ``policy`` or ``mpc:<variant>``."""

    mode: str
    """``"policy"`` or ``"mpc"``."""
    variant: str | None = None
    """The planner's dynamics variant (mpc)."""

    @property
    def name(self) -> str:
        return POLICY if self.mode == POLICY else f"{MPC_PREFIX}{self.variant}"

    @property
    def plans_root_force(self) -> bool:
        """MPC through the inverse dynamics (``ours``, ``lnn_inverse``), which plans a root force."""
        return self.mode == "mpc" and VARIANTS[self.variant].planner == "inverse"


def parse_method(text: str) -> Method:
    """``"policy"`` or ``"mpc:<variant>"`` (e.g. ``mpc:ours``) as a :class:`Method`."""
    if text == POLICY:
        return Method(POLICY)
    if text.startswith(MPC_PREFIX) and text[len(MPC_PREFIX) :] in VARIANT_NAMES:
        return Method("mpc", text[len(MPC_PREFIX) :])
    choices = ", ".join([POLICY, *(MPC_PREFIX + v for v in VARIANT_NAMES)])
    raise ValueError(f"unknown method {text!r}; expected one of {choices}")


def controller_config(method: Method, planner=None, horizon: int | None = None, **fields):
    """The :class:`~pepc_warp.deploy.ControllerConfig` of ``method``: for MPC, ``planner`` (default
    Table III) with ``horizon`` (default the variant's evaluation horizon,
    :data:`~pepc_warp.deploy.EVAL_HORIZONS`); ``fields`` set the budget and the fallback."""
    from pepc_warp.deploy import ControllerConfig, planner_config

    if method.mode == POLICY:
        return ControllerConfig(mode=POLICY, **fields)
    planner = planner_config(method.variant, planner, horizon)
    return ControllerConfig(mode="mpc", variant=method.variant, planner=planner, **fields)


def run_method(trained, controller_cfg, env_cfg, record_steps: int = 0, progress: bool = True):
    """One episode per robot of ``env_cfg`` under the controller of ``controller_cfg`` (a
    :class:`~pepc_warp.deploy.ControllerConfig`); returns the
    :class:`~pepc_warp.evaluation.EpisodeStats` and the controller's latency summary
    (:meth:`~pepc_warp.deploy.LatencyLog.summary`). All robots go through the controller, and so
    through the batched planner, at once."""
    from pepc_warp.deploy import Controller, env_policy
    from pepc_warp.envs import Go1Env

    from .episodes import run_episodes

    env = Go1Env(env_cfg)
    controller = Controller(trained, env.num_envs, controller_cfg)
    stats = run_episodes(env, env_policy(controller, env), record_steps=record_steps, progress=progress)
    return stats, controller.log.summary()


def policy_log(trained, terrain: str, num_envs: int, steps: int, device: str, seed: int) -> dict:
    """The transition log (``z``, ``u``, ``z_next``, ``done``: torch, (T, robots, ...)) of
    ``trained``'s policy on ``terrain`` (``"curriculum"``: robots spread over all the grid's rows),
    one episode of ``steps`` control steps per robot."""
    import torch

    from pepc_warp.robots import go1

    from .episodes import eval_env_config

    env_cfg = eval_env_config(trained.env_cfg, terrain, num_envs, steps * go1.CONTROL_DT, device, seed)
    if terrain == "curriculum":
        env_cfg = dataclasses.replace(env_cfg, terrain_max_init_level=env_cfg.terrain.num_rows - 1)
    stats, _ = run_method(trained, controller_config(Method(POLICY)), env_cfg, record_steps=steps,
                          progress=False)  # fmt: skip
    return {k: torch.as_tensor(v) for k, v in stats.log.items()}
