"""Terrain curriculum rules on synthetic distances: promotion, demotion, the time-out case, the
top row, batched subsets, spawn points and the checkpoint state."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pepc_warp.terrains import TerrainCurriculum

ROWS, COLS = 10, 4


def _origins() -> np.ndarray:
    i, j = np.meshgrid(np.arange(ROWS), np.arange(COLS), indexing="ij")
    return np.stack([8.0 * i + 4.0, 8.0 * j + 4.0, 0.1 * i], axis=-1).astype(np.float32)


def _curriculum(num_envs: int = 8, level: int = 3, **kwargs) -> TerrainCurriculum:
    cur = TerrainCurriculum(_origins(), num_envs, tile_size=8.0, **kwargs)
    cur.levels[:] = level
    return cur


def _update(cur, walked, commanded, timed_out, env_ids=None):
    n = len(walked)
    ids = torch.arange(n) if env_ids is None else torch.as_tensor(env_ids)
    return cur.update(ids, torch.tensor(walked), torch.tensor(commanded), torch.tensor(timed_out))


def test_promote_after_more_than_half_a_tile():
    cur = _curriculum(3)
    levels = _update(cur, [4.01, 4.0, 7.0], [20.0, 20.0, 20.0], [False, True, True])
    # 4.0 m is not "more than half": with 20 m commanded and no time-out it demotes; here timed out: stays
    assert levels.tolist() == [4, 3, 4]


def test_demote_when_under_half_the_command_but_never_on_time_out():
    cur = _curriculum(4)
    levels = _update(cur, [1.0, 1.0, 2.6, 2.4], [5.0, 5.0, 5.0, 5.0], [False, True, False, False])
    assert levels.tolist() == [2, 3, 3, 2]


def test_bottom_and_top_rows():
    cur = _curriculum(512, level=0)
    assert _update(cur, [0.0] * 512, [10.0] * 512, [False] * 512).eq(0).all()  # never below 0
    cur.levels[:] = ROWS - 1
    levels = _update(cur, [5.0] * 512, [10.0] * 512, [True] * 512)
    assert levels.min() >= 0 and levels.max() < ROWS
    assert len(torch.unique(levels)) == ROWS  # a random row, not clamped to the top


def test_only_the_reset_envs_move():
    cur = _curriculum(6)
    _update(cur, [5.0, 0.0], [1.0, 10.0], [False, False], env_ids=[1, 4])
    assert cur.levels.tolist() == [3, 4, 3, 3, 2, 3]


def test_spawn_origins_and_columns():
    cur = TerrainCurriculum(_origins(), 8, tile_size=8.0, max_init_level=5, seed=3)
    assert cur.types.tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    assert 0 <= int(cur.levels.min()) and int(cur.levels.max()) <= 5
    cur.levels[:] = torch.tensor([0, 1, 2, 3, 4, 5, 6, 9])
    spawn = cur.spawn_origins(torch.tensor([7, 2]))
    np.testing.assert_allclose(spawn.numpy(), _origins()[[9, 2], [3, 1]])
    assert cur.spawn_origins().shape == (8, 3)
    assert TerrainCurriculum(_origins(), 4, max_init_level=None).levels.eq(ROWS - 1).all()


def test_state_dict_round_trip():
    cur = TerrainCurriculum(_origins(), 16, seed=5)
    _update(cur, np.linspace(0, 8, 16).tolist(), [6.0] * 16, [False] * 16)
    state = cur.state_dict()
    restored = TerrainCurriculum(_origins(), 16, seed=99)
    restored.load_state_dict(state)
    assert torch.equal(restored.levels, cur.levels) and torch.equal(restored.types, cur.types)
    # the random rows after the top continue identically
    cur.levels[:] = ROWS - 1
    restored.levels[:] = ROWS - 1
    a = _update(cur, [9.0] * 16, [1.0] * 16, [True] * 16)
    b = _update(restored, [9.0] * 16, [1.0] * 16, [True] * 16)
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="for a \\(10, 4\\) grid"):
        TerrainCurriculum(_origins()[:5], 16).load_state_dict(state)
    with pytest.raises(ValueError, match="has 16 envs, this one 8"):
        TerrainCurriculum(_origins(), 8).load_state_dict(state)
