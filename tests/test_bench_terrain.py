"""The terrain benchmark's variant parsing and the collision settings it sweeps (no simulation)."""

from __future__ import annotations

import pytest

from pepc_warp.envs import SimConfig

from _scripts import load

SCRIPT = "scripts/bench_terrain.py"


def _script():
    return load(SCRIPT)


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
        ({"terrain_base": 0.0}, "terrain_base"),
        ({"contacts_per_world": 0}, "contacts_per_world"),
        ({"solver_iterations": 0}, "solver_iterations"),
        ({"solver_tolerance": -1.0}, "solver_tolerance"),
        ({"ls_tolerance": float("nan")}, "ls_tolerance"),
    ],
)
def test_sim_config_rejects_bad_collision_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SimConfig(**kwargs)


@pytest.mark.slow
def test_benchmarks_run_on_cpu(tmp_path):
    """Both benchmarks run end to end on Warp's CPU device and write their tables."""
    import csv

    small = ["--device", "cpu", "--num-envs", "2", "--steps", "2", "--warmup", "1", "--repeats", "1"]
    bench_env = load("scripts/bench_env.py")
    for actions in ("random", "zero"):
        assert bench_env.main([*small, "--out", str(tmp_path / actions), "--actions", actions]) == 0
        (row,) = list(csv.DictReader(open(tmp_path / actions / "bench_env.csv")))
        assert row["actions"] == actions and float(row["env_steps_per_s"]) > 0 and float(row["bare_steps_per_s"]) > 0
    out = tmp_path / "terrain"
    variants = ["--variant", "stairs:terrain=stairs_14", "--variant", "chunks:terrain=stairs_14;sim.terrain_chunks=2"]
    assert _script().main([*small, "--out", str(out), *variants]) == 0
    rows = list(csv.DictReader(open(out / "bench_terrain.csv")))
    assert [r["variant"] for r in rows] == ["stairs", "chunks"]
    assert all(int(r["below_surface"]) == 0 and int(r["non_finite"]) == 0 for r in rows)
    assert all(int(r["overflow_worlds"]) == 0 and 0 < int(r["max_constraints"]) <= 208 for r in rows)
    assert float(rows[0]["vs_first"]) == 1.0
