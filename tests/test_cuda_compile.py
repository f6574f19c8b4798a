"""The kernels' CUDA-only code compiles for sm_90 (H100 / H200) with the NVRTC that Warp ships.

The CPU runs of the tests never compile what sits under ``#if defined(__CUDA_ARCH__)``: the grid
rollout's barriers and flags (inline PTX), the block shuffles and shared rows, the half-vector
loads and stores of the epilogues, the shared torque rows. Here the modules that hold them are
compiled ahead of time for sm_90 (PTX through ptxas to a cubin) into a temporary folder, after
their generic kernels' overloads have been made by running the planner's paths on the CPU, so a
syntax or codegen error in that code fails on the CPU machine rather than on a leased GPU."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from pepc_warp.kernels import (
    cem,
    dense_epilogue,
    dreamer_grid,
    forward_dynamics,
    lagrangian,
    returns,
    torque_layer,
    trajectory,
)
from pepc_warp.planning import InverseDynamicsPlanner, PlannerConfig, random_networks, warp_networks
from pepc_warp.robots import go1

from _scripts import load

ARCH = 90
"""The GPUs the benchmarks run on (H100 / H200)."""

pytestmark = pytest.mark.skipif(
    ARCH not in wp.get_cuda_supported_archs(), reason=f"this Warp build cannot compile for sm_{ARCH} (no NVRTC)"
)

SCRIPT = "benchmarks/bench_eval_kernels.py"


@pytest.fixture(scope="module")
def overloads(tmp_path_factory):
    """Run the planner (TF32 and float16 on the cuBLAS path) and the evaluation-kernel benchmark
    (every torque-layer variant) on the CPU at tiny sizes, which makes the generic kernels'
    overloads that CUDA launches too."""
    nets = warp_networks(random_networks(hidden=(16, 16), mass_kind="full", seed=3), "cpu")
    z = np.zeros((1, 36), np.float32)
    z[:, 2] = go1.NOMINAL_BASE_HEIGHT
    z[:, 6:18] = go1.DEFAULT_JOINT_POS
    for precision in ("tf32", "float16"):
        cfg = dataclasses.replace(PlannerConfig(horizon=2), precision=precision, use_graph=False)
        InverseDynamicsPlanner(nets, cfg, num_robots=1, device="cpu").plan(z)
    script = load(SCRIPT)
    out = tmp_path_factory.mktemp("eval_kernels")
    assert script.main(["--out", str(out), "--device", "cpu", "--quick", "--points", "1", "4", "--hidden", "8"]) == 0


def _compile(module, folder: Path) -> list[Path]:
    paths = wp.compile_aot_module(module, arch=ARCH, module_dir=folder, use_ptx=False)
    assert paths, f"no binary for {module}"
    for p in paths:
        assert p.suffix == ".cubin" and p.stat().st_size > 0, p
    return paths


def test_grid_rollout_kernels_compile_for_sm90(tmp_path):
    """The whole-rollout kernel (grid barriers, factor flags, warp waits) and its stamped variant."""
    for kernel in (dreamer_grid._rollout_kernel(dreamer_grid.BLOCK_DIM),
                   dreamer_grid._stamped_rollout_kernel(dreamer_grid.BLOCK_DIM)):  # fmt: skip
        _compile(kernel.module, tmp_path)


def test_evaluation_modules_compile_for_sm90(overloads, tmp_path):
    """The evaluation's modules with the overloads the planner launches, the sampler and the elite
    kernels, the torque kernels over blocks of points (shared torque rows) and the half-vector
    epilogues among them."""
    assert torque_layer.head_torque_points_kernel.overloads, "the CPU runs made no overload of the points kernel"
    for module in (cem, trajectory, torque_layer, returns, dense_epilogue, lagrangian):
        _compile(module, tmp_path)


def test_forward_dynamics_compiles_for_sm90(tmp_path):
    """The forward step's kernels, the block solve (Warp's tile Cholesky, a module of its own) among them."""
    _compile(forward_dynamics, tmp_path)
    _compile(forward_dynamics.forward_block_solve_kernel.module, tmp_path)
