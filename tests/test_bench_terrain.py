"""The terrain benchmark's variant parsing and the collision settings it sweeps (no simulation)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from pepc_warp.envs import SimConfig

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_terrain.py"


def _script():
    spec = importlib.util.spec_from_file_location("bench_terrain", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_variant_overrides_reach_the_config():
    bench = _script()
    name, overrides = bench.parse_variant("coarse:terrain.cell_size=0.2; sim.terrain_chunks=4")
    assert name == "coarse" and overrides == ["terrain.cell_size=0.2", "sim.terrain_chunks=4"]
    cfg = bench.variant_config(8, "cpu", overrides)
    assert cfg.terrain.cell_size == 0.2 and cfg.sim.terrain_chunks == 4 and cfg.num_envs == 8
    assert bench.variant_config(8, "cpu", ["terrain=flat"]).terrain is None
    stairs = bench.variant_config(8, "cpu", ["terrain=stairs_14", "sim.collision_pipeline=newton"])
    assert stairs.terrain.tiles[0].step_height == pytest.approx(0.14)
    assert stairs.sim.collision_pipeline == "newton"
    for text in bench.DEFAULT_VARIANTS:  # the default sweep parses and builds
        bench.variant_config(8, "cpu", bench.parse_variant(text)[1])


def test_bad_variants_name_the_problem():
    bench = _script()
    with pytest.raises(ValueError, match="NAME:KEY=VALUE"):
        bench.parse_variant("no_colon")
    with pytest.raises(ValueError, match="no name"):
        bench.parse_variant(":sim.dt=0.01")
    with pytest.raises(KeyError, match="sim.bogus"):
        bench.variant_config(8, "cpu", ["sim.bogus=1"])
    with pytest.raises(ValueError, match="unknown terrain"):
        bench.variant_config(8, "cpu", ["terrain=lava"])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"collision_pipeline": "physx"}, "collision_pipeline"),
        ({"newton_broad_phase": "bvh"}, "newton_broad_phase"),
        ({"terrain_chunks": 0}, "terrain_chunks"),
        ({"contacts_per_world": 0}, "contacts_per_world"),
    ],
)
def test_sim_config_rejects_bad_collision_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SimConfig(**kwargs)
