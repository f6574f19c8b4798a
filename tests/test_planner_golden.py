"""The planners' default path on the CPU gives the outputs stored in tests/data (see
``tests/make_planner_golden.py``): refactors of the kernels and their dispatch keep behaviour."""

import numpy as np
import pytest
from make_planner_golden import GOLDEN, planner_outputs

from pepc_warp.kernels.cem import DISCARDED

RTOL = 1e-4
"""Relative to each array's largest magnitude: the same computation in another summation order
(float32) stays far inside it; a changed formula, seed or sample does not."""


@pytest.fixture(scope="module")
def outputs():
    return planner_outputs()


def _golden():
    with np.load(GOLDEN) as data:
        return {k: data[k] for k in data.files}


def test_golden_file_covers_every_output(outputs):
    assert sorted(outputs) == sorted(_golden())


@pytest.mark.parametrize("key", sorted(_golden()))
def test_matches_golden(outputs, key):
    got, want = outputs[key], _golden()[key]
    assert got.shape == want.shape and got.dtype == want.dtype
    if key.endswith("/elite"):  # the elites of each robot, as a set (ties may reorder them)
        assert [sorted(r) for r in got.reshape(got.shape[0], -1)] == [
            sorted(r) for r in want.reshape(want.shape[0], -1)
        ]
        return
    kept = want > 0.5 * DISCARDED
    np.testing.assert_array_equal(got > 0.5 * DISCARDED, kept)
    scale = max(float(np.abs(want[kept]).max(initial=0.0)), 1e-6)
    np.testing.assert_allclose(got[kept], want[kept], rtol=0, atol=RTOL * scale, err_msg=key)
