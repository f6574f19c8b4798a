"""The planner's timeline analysis: busy time, idle time and time alone per kernel from GPU spans."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from _scripts import load

SCRIPT = "benchmarks/trace_planner.py"


@pytest.fixture(scope="module")
def tp():
    module = load(SCRIPT)
    yield module
    sys.modules.pop("trace_planner", None)


def test_summary_of_two_streams(tp):
    spans = [tp.Span("a", 1, 0.0, 10.0), tp.Span("b", 2, 5.0, 3.0), tp.Span("c", 1, 12.0, 8.0)]
    s = tp.summarize(spans)
    assert s.span_us == pytest.approx(20.0) and s.busy_us == pytest.approx(18.0) and s.idle_us == pytest.approx(2.0)
    assert s.kernel_us == pytest.approx(21.0) and s.kernels == 3
    assert s.alone_us == pytest.approx({"a": 7.0, "c": 8.0})  # b always ran beside a
    with pytest.raises(ValueError, match="no GPU spans"):
        tp.summarize([])


def test_summary_matches_a_sampled_timeline(tp):
    """Busy time and time alone equal those of the timeline sampled on a fine grid (fresh intervals)."""
    rng = np.random.default_rng()
    starts = np.sort(rng.uniform(0, 100, 40))
    spans = [tp.Span(f"k{i % 5}", int(i % 3), float(t), float(rng.uniform(0.5, 6.0))) for i, t in enumerate(starts)]
    s = tp.summarize(spans)
    t = np.arange(0.0, 110.0, 1e-3) + 5e-4
    running = np.array([(t >= x.start_us) & (t < x.end_us) for x in spans])
    n = running.sum(0)
    assert s.busy_us == pytest.approx((n > 0).sum() * 1e-3, abs=0.05)
    for name in {x.name for x in spans}:
        mine = np.array([x.name == name for x in spans])
        alone = ((n == 1) & running[mine].any(0)).sum() * 1e-3
        assert s.alone_us.get(name, 0.0) == pytest.approx(alone, abs=0.05)


def test_steps_split_at_the_longest_gaps(tp):
    long = tp.Span("long", 1, 0.0, 50.0)  # covers the short kernels after it: no gap inside
    first = [long, tp.Span("x", 2, 10.0, 1.0), tp.Span("y", 2, 30.0, 1.0)]
    second = [tp.Span("x", 1, 200.0, 5.0), tp.Span("y", 1, 215.0, 5.0)]
    third = [tp.Span("x", 1, 400.0, 5.0)]
    steps = tp.split_steps(first + second + third, 3)
    assert steps == [first, second, third]
    with pytest.raises(ValueError, match="cannot split"):
        tp.split_steps(third, 2)


def test_trace_spans_read_gpu_events_only(tp):
    trace = {
        "traceEvents": [
            {"ph": "X", "cat": "cpu_op", "name": "aten::mm", "ts": 0.0, "dur": 9.0},
            {"ph": "X", "cat": "kernel", "name": "dense_kernel_1a2b3c4d_cuda_kernel_forward", "ts": 5.0, "dur": 2.0,
             "args": {"stream": 7}},
            {"ph": "X", "cat": "kernel", "name": "void nvjet_hsh(int, float*)", "ts": 1.0, "dur": 3.0,
             "args": {"stream": 13}},
            {"ph": "X", "cat": "gpu_memcpy", "name": "Memcpy HtoD", "ts": 0.5, "dur": 0.2, "args": {"stream": 7}},
        ]
    }  # fmt: skip
    spans = tp.trace_spans(trace)
    assert [(s.name, s.stream) for s in spans] == [("Memcpy HtoD", 7), ("nvjet_hsh", 13), ("warp dense_kernel", 7)]
    assert [s.category for s in spans] == ["gpu_memcpy", "kernel", "kernel"]


def test_needs_a_cuda_device(tp, tmp_path):
    with pytest.raises(SystemExit, match="needs a CUDA device"):
        tp.main(["--out", str(tmp_path), "--device", "cpu"])
