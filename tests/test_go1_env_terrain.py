"""Go1Env on a terrain grid: heightfield collision, height scan in the critic, curriculum state."""

import pytest
import torch

from pepc_warp.envs import POLICY_OBS_DIM, Go1Env, Go1EnvConfig
from pepc_warp.envs.config import DomainRandConfig
from pepc_warp.terrains import TerrainGridConfig


@pytest.fixture(scope="module")
def terrain_env():
    grid = TerrainGridConfig(num_rows=2, num_cols=2, tile_size=4.0, border=1.0, seed=3)
    cfg = Go1EnvConfig(
        num_envs=4,
        device="cpu",
        seed=5,
        terrain=grid,
        terrain_max_init_level=1,
        domain_rand=DomainRandConfig(push_interval_s=0.0),
    )
    return Go1Env(cfg)


def test_critic_has_height_scan(terrain_env):
    obs = terrain_env.get_observations()
    assert obs["critic"].shape == (4, POLICY_OBS_DIM + 23 + 187)
    scan = obs["critic"][:, -187:]
    # standing robots: base ~0.35 m above the ground at reset -> scaled scan clip(h - 0.5) * 5 < 0
    assert torch.isfinite(scan).all() and (scan.abs() <= 5.0).all()


def test_heightfield_has_a_solid_base(terrain_env):
    """MuJoCo's heightfield gets ``sim.terrain_base`` of solid under its lowest point, not Newton's 1e-4
    (prisms 0.1 mm thick at the lowest cells, where the feet lose their footing)."""
    size = terrain_env.solver.mjw_model.hfield_size.numpy()
    assert size.shape[0] == 1 and size[0, 3] == pytest.approx(terrain_env.cfg.sim.terrain_base)
    assert terrain_env.cfg.sim.terrain_base == 1.0


def test_robots_stand_on_terrain(terrain_env):
    env = terrain_env
    env.reset()
    for _ in range(50):
        _, _, dones, _ = env.step(torch.zeros(4, 12))
    height_above = env.z[:, 2] - env._ground_height()
    assert torch.isfinite(env.z).all()
    assert (height_above > 0.18).all() and (height_above < 0.45).all(), height_above


def test_curriculum_in_checkpoint_state(terrain_env):
    env = terrain_env
    state = env.state_dict()
    assert "terrain_curriculum" in state
    levels = env.curriculum.levels.clone()
    env.curriculum.levels[:] = 0
    env.load_state_dict(state)
    assert torch.equal(env.curriculum.levels, levels)
    # a robot that timed out is never demoted
    env.reset()
    env.curriculum.levels[:] = 1
    env.episode_length_buf = torch.full((4,), env.max_episode_length - 1)
    _, _, dones, extras = env.step(torch.zeros(4, 12))
    assert extras["time_outs"].all()
    assert (env.curriculum.levels == 1).all(), "standing still on a time-out must not demote"
    assert "terrain_level" in extras["episode"]


def test_terrain_names():
    from pepc_warp.envs.go1_env import terrain_from_name

    assert terrain_from_name("flat") is None
    assert terrain_from_name("curriculum").num_rows == 10
    assert terrain_from_name("stairs_14").tiles[0].step_height == pytest.approx(0.14)
    with pytest.raises(ValueError, match="unknown terrain"):
        terrain_from_name("lava")
