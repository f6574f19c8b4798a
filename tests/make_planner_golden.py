"""Golden outputs of the planners' default path on Warp's CPU device.

``tests/test_planner_golden.py`` reruns :func:`planner_outputs` and compares it with
``tests/data/planner_golden_cpu.npz``, so that a change of the kernels or of the dispatch that
should keep the planners' behaviour shows when it does not. Regenerate the file only for a change
that is meant to alter the outputs (and say so in its commit):

    WARP_CACHE_PATH=/path/to/cache python tests/make_planner_golden.py

Setup: random networks with (16, 16) hidden layers (fixed seeds), the default
:class:`~pepc_warp.planning.PlannerConfig` at a small size, two robots, three control steps of
each planner from fixed start states. Written at commit e3c2aeb (the CPU's Dreamer rollout then ran
the fused step of ``kernels/dreamer_step.py``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).resolve().parent / "data" / "planner_golden_cpu.npz"
STEPS = 3
ROBOTS = 2


def start_states(n: int, seed: int) -> np.ndarray:
    """Full states ``[q, qdot]`` (n, 36) near the standing pose."""
    from pepc_warp.robots import go1

    rng = np.random.default_rng(seed)
    z = np.zeros((n, 36), dtype=np.float32)
    z[:, 2] = 0.3
    z[:, 6:18] = go1.DEFAULT_JOINT_POS + 0.05 * rng.standard_normal((n, 12))
    z[:, 18:] = 0.3 * rng.standard_normal((n, 18))
    return z


def planner_outputs(device: str = "cpu") -> dict[str, np.ndarray]:
    """Every public output of both planners after each of :data:`STEPS` control steps, keyed
    ``"<planner>/<step>/<name>"``."""
    from pepc_warp.planning import ForwardDynamicsPlanner, InverseDynamicsPlanner, PlannerConfig, random_networks

    nets = random_networks(hidden=(16, 16), seed=3)
    cfg = PlannerConfig(horizon=4, iterations=2, samples=32, policy_samples=4, elites=4, seed=5)
    names = ("target", "u_cmd", "mu", "sigma", "returns", "elite", "weights", "best", "q_rl", "a_rl")
    out = {}
    for key, cls in (("inverse", InverseDynamicsPlanner), ("forward", ForwardDynamicsPlanner)):
        planner = cls(nets, cfg, num_robots=ROBOTS, device=device)
        extra = ("root_cmd",) if key == "inverse" else ()
        for step in range(STEPS):
            planner.plan(start_states(ROBOTS, seed=10 + step))
            for name in names + extra:
                out[f"{key}/{step}/{name}"] = getattr(planner, name).numpy().copy()
    return out


def main() -> None:
    import warp as wp

    wp.config.quiet = True
    wp.init()
    out = planner_outputs()
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(GOLDEN, **out)
    print(f"wrote {len(out)} arrays to {GOLDEN}")


if __name__ == "__main__":
    main()
