"""The actor's Dreamer inputs from a CUDA graph: eager on the CPU, equal to the eager result on CUDA,
recaptured when a parameter is replaced."""

from __future__ import annotations

import copy

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from pepc_warp.models._checks import finite_checks_enabled, set_finite_checks
from pepc_warp.models.dreamer import actor_inputs
from pepc_warp.models.graphed import GraphedActorInputs
from pepc_warp.training.shipped import load_trained

from _host_sync import HostSyncSpy


@pytest.fixture(scope="module")
def trained(tiny_models):
    return load_trained(tiny_models[1])


def histories(trained, n: int, seed: int, device="cpu") -> torch.Tensor:
    width = trained.encoder.net.in_dim
    return torch.randn(n, width, generator=torch.Generator().manual_seed(seed)).to(device)


def test_cpu_runs_eagerly_and_matches_actor_inputs(trained):
    horizon = trained.train_cfg.dreamer.horizon
    inputs = GraphedActorInputs(trained.encoder, trained.dreamer, horizon)
    h = histories(trained, 5, seed=int(torch.seed() % 2**31))
    got, want = inputs(h), actor_inputs(trained.encoder, trained.dreamer, h, horizon)
    assert not inputs.graphed and inputs.captures == 0
    for a, b in zip(got, want, strict=True):
        assert torch.equal(a, b)
    assert got[1].shape == (5, horizon * got[0].shape[1])


def test_pointers_change_only_when_a_tensor_is_replaced(trained):
    inputs = GraphedActorInputs(trained.encoder, trained.dreamer, trained.train_cfg.dreamer.horizon)
    before = inputs.tensor_pointers()
    param = next(trained.encoder.parameters())
    with torch.no_grad():
        param.add_(0.0)  # an optimizer's in-place update: the capture stays valid
    assert inputs.tensor_pointers() == before
    old = param.data
    param.data = old.clone()  # e.g. .to(device) or a reassigned tensor: the capture would read freed memory
    try:
        assert inputs.tensor_pointers() != before
    finally:
        param.data = old


class HostTensorSpy(TorchDispatchMode):
    """Records every op that reads a CPU tensor (a host-to-device copy, once the models live elsewhere)."""

    def __init__(self):
        super().__init__()
        self.ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        leaves = torch.utils._pytree.tree_leaves((args, kwargs))
        if any(isinstance(a, torch.Tensor) and a.device.type == "cpu" for a in leaves):
            self.ops.append(str(func))
        return func(*args, **kwargs)


def test_actor_inputs_make_no_host_copy_once_the_models_are_moved(trained):
    """A CUDA graph capture fails on any host-to-device copy: on the meta device (shapes only), the
    encoder and the dream must read no CPU tensor after the first call."""
    encoder, dreamer = copy.deepcopy(trained.encoder).to("meta"), copy.deepcopy(trained.dreamer).to("meta")
    horizon = trained.train_cfg.dreamer.horizon
    history = torch.empty(3, encoder.net.in_dim, device="meta")
    checks = finite_checks_enabled()
    set_finite_checks(False)  # as during a capture (the check reads a value back)
    try:
        actor_inputs(encoder, dreamer, history, horizon)  # constants may be moved once, before a capture
        spy = HostTensorSpy()
        with spy:
            z_hat, dream = actor_inputs(encoder, dreamer, history, horizon)
    finally:
        set_finite_checks(checks)
    assert spy.ops == []
    assert z_hat.shape == (3, 36) and dream.shape == (3, horizon * 36)


@pytest.mark.parametrize("variant", ["ours", "delan", "onn", "lnn_forward", "lnn_inverse", "com_lnn"])
def test_the_dream_of_every_variant_reads_nothing_back(trained, variant):
    """Every variant's dream must be capturable (the full mass matrix's Cholesky factor once
    checked its result on the host, and the training loop's capture with ``lnn_forward`` failed)."""
    dreamer = copy.deepcopy(trained.dreamer)
    dreamer.dynamics = copy.deepcopy(trained.dynamics[variant])
    horizon = trained.train_cfg.dreamer.horizon
    history = histories(trained, 3, seed=int(torch.seed() % 2**31))
    checks = finite_checks_enabled()
    set_finite_checks(False)  # as during a capture
    try:
        spy = HostSyncSpy()
        with spy, torch.no_grad():
            z_hat, dream = actor_inputs(trained.encoder, dreamer, history, horizon)
    finally:
        set_finite_checks(checks)
    assert spy.ops == [], variant
    assert bool(torch.isfinite(dream).all()) and dream.shape == (3, horizon * z_hat.shape[1])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a CUDA device")
def test_cuda_replay_matches_eager_and_recaptures(trained):
    trained.to("cuda")
    try:
        horizon = trained.train_cfg.dreamer.horizon
        inputs = GraphedActorInputs(trained.encoder, trained.dreamer, horizon)
        for seed in (1, 2):  # the second call replays the first capture with new inputs
            h = histories(trained, 64, seed, "cuda")
            got, want = inputs(h), inputs.eager(h)
            assert inputs.graphed and inputs.captures == 1
            for a, b in zip(got, want, strict=True):
                torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
        inputs(histories(trained, 32, 3, "cuda"))
        assert inputs.captures == 2, "a new batch size is a new capture"
        param = next(trained.dreamer.parameters())
        param.data = param.data.clone() * 1.01
        h = histories(trained, 32, 4, "cuda")
        got, want = inputs(h), inputs.eager(h)
        assert inputs.captures == 3, "a replaced parameter is a new capture"
        torch.testing.assert_close(got[1], want[1], rtol=1e-4, atol=1e-5)
    finally:
        trained.to("cpu")


def test_disabled_runs_eagerly(trained):
    inputs = GraphedActorInputs(trained.encoder, trained.dreamer, 2, enabled=False)
    inputs(histories(trained, 3, seed=5))
    assert not inputs.graphed and inputs.captures == 0
