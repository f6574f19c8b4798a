"""Variant registry, contracts, bad input, Dreamer / encoder / training helpers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pepc_warp.models import (
    VARIANT_NAMES,
    Dreamer,
    DreamerTrainer,
    Encoder,
    LagrangianConfig,
    PDTorqueModel,
    dream,
    make_dynamics,
    set_finite_checks,
)
from pepc_warp.models.mlp import MLP
from pepc_warp.robots import go1

SMALL = (16, 16)


def batch(n=32, seed=0, m=3, p=45):
    g = torch.Generator().manual_seed(seed)
    return {
        "obs_history": torch.randn(n, m, p, generator=g),
        "actions": torch.randn(n, 12, generator=g),
        "torques": 5 * torch.randn(n, 12, generator=g),
        "rewards": torch.randn(n, generator=g),
        "z": torch.randn(n, 36, generator=g),
        "z_next": torch.randn(n, 36, generator=g),
        "value_targets": torch.randn(n, generator=g),
        "dones": (torch.arange(n) % 4 == 0).float(),
    }


def test_registry_names_and_planners():
    assert VARIANT_NAMES == ("onn", "lnn_forward", "delan", "lnn_inverse", "com_lnn", "ours")
    planners = {n: make_dynamics(n, hidden=SMALL).planner for n in VARIANT_NAMES}
    assert planners == {
        "onn": "forward",
        "lnn_forward": "forward",
        "delan": "forward",
        "lnn_inverse": "inverse",
        "com_lnn": "forward",
        "ours": "inverse",
    }
    assert make_dynamics("delan", hidden=SMALL).cfg.mass == "diagonal"
    assert make_dynamics("ours", hidden=SMALL).cfg.objective == "forward"
    assert make_dynamics("lnn_inverse", hidden=SMALL).cfg.objective == "inverse"
    assert make_dynamics("lnn_forward", hidden=SMALL).cfg.mass == "full"


def test_registry_errors():
    with pytest.raises(ValueError, match="valid names: onn, lnn_forward, delan, lnn_inverse, com_lnn, ours"):
        make_dynamics("lnn")
    with pytest.raises(TypeError, match="unknown dynamics config field"):
        make_dynamics("delan", hiden=(8,))
    with pytest.raises(ValueError, match="fixes"):
        make_dynamics("delan", mass="full")
    with pytest.raises(ValueError, match="mass must be one of"):
        LagrangianConfig(mass="block")


@pytest.mark.parametrize("mass,n_out", [("diagonal", 18), ("full", 18 + 153)])
def test_submodule_names_and_widths(mass, n_out):
    name = {"diagonal": "delan", "full": "lnn_forward"}[mass]
    m = make_dynamics(name)
    assert isinstance(m.mass_net, MLP) and (m.mass_net.in_dim, m.mass_net.out_dim) == (18, n_out)
    assert (m.potential_net.in_dim, m.potential_net.out_dim) == (18, 1)
    assert (m.force_net.in_dim, m.force_net.out_dim) == (36, 18)
    assert m.mass_net.hidden == (256, 256) and m.mass_net.activation == "tanh"
    assert m.cfg.dt == 0.02 and m.cfg.eps == 1e-3
    keys = set(m.state_dict())
    assert {
        "mass_net.layers.0.weight",
        "mass_net.in_mean",
        "potential_net.layers.2.bias",
        "force_net.in_std",
    } <= keys


@pytest.mark.parametrize("name", VARIANT_NAMES)
def test_shapes_and_bad_input(name):
    m = make_dynamics(name, hidden=SMALL)
    z, u = torch.randn(7, 36), torch.randn(7, 12)
    assert m.step(z, u).shape == (7, 36)
    b = batch()
    loss = m.loss(b)
    assert loss.ndim == 0 and torch.isfinite(loss)
    with pytest.raises(ValueError, match=r"z must have shape \(\.\.\., 36\)"):
        m.step(torch.randn(7, 35), u)
    with pytest.raises(ValueError, match=r"u must have shape \(\.\.\., 12\)"):
        m.step(z, torch.randn(7, 13))
    with pytest.raises(ValueError, match="leading"):
        m.step(z, torch.randn(6, 12))
    bad = z.clone()
    bad[3, 5] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        m.step(bad, u)
    with pytest.raises(TypeError, match="floating-point"):
        m.step(z.long(), u)
    with pytest.raises(KeyError, match="missing"):
        m.loss({"z": z, "torques": u})
    if hasattr(m, "inverse"):
        q = torch.randn(7, 18)
        assert m.inverse(q, q, q).shape == (7, 18)
        with pytest.raises(ValueError, match="qddot"):
            m.inverse(q, q, torch.randn(7, 17))
        inf = q.clone()
        inf[0, 0] = float("inf")
        with pytest.raises(ValueError, match="non-finite"):
            m.inverse(q, inf, q)


def test_finite_checks_can_be_turned_off():
    m = make_dynamics("delan", hidden=SMALL)
    z = torch.full((2, 36), float("nan"))
    set_finite_checks(False)
    try:
        assert torch.isnan(m.step(z, torch.zeros(2, 12))).all()
    finally:
        set_finite_checks(True)
    with pytest.raises(ValueError):
        m.step(z, torch.zeros(2, 12))


@pytest.mark.parametrize("name", VARIANT_NAMES)
def test_dynamics_loss_masks_done_transitions(name):
    torch.manual_seed(0)
    m = make_dynamics(name, hidden=SMALL)
    b = batch()
    b2 = dict(b)
    b2["z_next"] = b["z_next"].clone()
    b2["z_next"][b["dones"] > 0] += 100.0
    torch.testing.assert_close(m.loss(b), m.loss(b2))
    b3 = dict(b)
    b3["z_next"] = b["z_next"].clone()
    b3["z_next"][1] += 1.0  # not done
    assert not torch.allclose(m.loss(b), m.loss(b3))


def test_root_force_loss_of_lnn_inverse():
    torch.manual_seed(0)
    m = make_dynamics("lnn_inverse", hidden=SMALL)
    b = batch()
    z, zn = b["z"], b["z_next"]
    tau = m.inverse(z[:, :18], z[:, 18:], m.accelerations_from_transition(z, zn))
    keep = b["dones"] == 0
    expect = ((m.joint_torques(tau) - b["torques"]).pow(2).mean(-1) + m.root_force(tau).pow(2).mean(-1))[keep]
    torch.testing.assert_close(m.loss(b), expect.mean())


def test_com_lnn_reduces_to_the_base_state():
    m = make_dynamics("com_lnn", hidden=SMALL)
    z, u = torch.randn(5, 36), torch.randn(5, 12)
    c = m.reduce(z)
    torch.testing.assert_close(c, torch.cat([z[:, :6], z[:, 18:24]], -1))
    zn = m.step(z, u)
    torch.testing.assert_close(m.reduce(zn), m.step_reduced(c, u))
    torch.testing.assert_close(zn[:, 6:18], z[:, 6:18] + 0.02 * z[:, 24:])  # joints: constant velocity
    torch.testing.assert_close(zn[:, 24:], z[:, 24:])


def test_pd_actuator_matches_formula_and_clips():
    act = PDTorqueModel()
    z = torch.zeros(3, 36)
    z[:, 6:18] = torch.as_tensor(go1.DEFAULT_JOINT_POS)
    z[1, 24:] = 2.0
    a = torch.zeros(3, 12)
    a[2] = 100.0
    u = act(z, a)
    torch.testing.assert_close(u[0], torch.zeros(12))
    torch.testing.assert_close(u[1], torch.full((12,), -go1.DEFAULT_KD * 2.0))
    torch.testing.assert_close(u[2], torch.as_tensor(go1.TORQUE_LIMIT))  # 40 * 25 rad: clipped
    a_small = torch.full((1, 12), 0.1)
    expect = go1.DEFAULT_KP * go1.ACTION_SCALE * 0.1
    torch.testing.assert_close(act(z[:1], a_small), torch.full((1, 12), expect))
    with pytest.raises(ValueError, match="a must have shape"):
        act(z, torch.zeros(3, 11))


def test_dreamer_shapes_and_algorithm_1():
    torch.manual_seed(0)
    calls = []

    def actuator(z, a):
        calls.append(1)
        return 3.0 * a

    d = Dreamer(make_dynamics("ours", hidden=SMALL), actuator=actuator, hidden=SMALL)
    assert (d.policy_net.in_dim, d.policy_net.out_dim) == (36, 12)
    assert (d.reward_net.in_dim, d.reward_net.out_dim) == (48, 1)
    assert (d.value_net.in_dim, d.value_net.out_dim) == (36, 1)
    z = torch.randn(6, 36)
    roll = d.dream(z, horizon=4)
    assert roll.states.shape == (6, 4, 36) and roll.actions.shape == (6, 4, 12) and roll.torques.shape == (6, 4, 12)
    assert len(calls) == 4 and not roll.states.requires_grad
    zk = z
    for k in range(4):  # Algorithm 1 by hand
        a = d.policy(zk)
        zk = d.dynamics.step(zk, 3.0 * a)
        torch.testing.assert_close(roll.states[:, k], zk.detach())
        torch.testing.assert_close(roll.torques[:, k], 3.0 * a.detach())
    assert d.reward(z, torch.zeros(6, 12)).shape == (6,) and d.value(z).shape == (6,)
    with pytest.raises(ValueError, match="horizon"):
        d.dream(z, 0)
    enc = Encoder(history_len=3, obs_dim=45, hidden=SMALL)
    obs = torch.randn(6, 3, 45)
    assert enc(obs).shape == (6, 36)
    torch.testing.assert_close(enc(obs), enc(obs.flatten(1)))
    with pytest.raises(ValueError, match="obs_history"):
        enc(torch.randn(6, 4, 45))
    roll2 = dream(enc, d, obs, horizon=2)
    torch.testing.assert_close(roll2.states, d.dream(enc(obs).detach(), 2).states)


def test_default_dreamer_uses_the_pd_actuator():
    d = Dreamer(make_dynamics("onn", hidden=SMALL), hidden=SMALL)
    z, a = torch.randn(4, 36), torch.randn(4, 12)
    torch.testing.assert_close(d.dream_step(z, a)[1], PDTorqueModel()(z, a))


def test_trainer_one_step_per_module_and_no_cross_gradients():
    torch.manual_seed(0)
    d = Dreamer(make_dynamics("delan", hidden=SMALL), hidden=SMALL)
    enc = Encoder(3, 45, hidden=SMALL)
    trainer = DreamerTrainer(d, enc)
    b = batch(64)
    trainer.fit_normalization(b)
    assert set(trainer.optimizers) == {"encoder", "dynamics", "policy", "reward", "value"}
    params = {k: [p.detach().clone() for p in m.parameters()] for k, m in trainer.modules.items()}
    # each loss touches only its own module's parameters
    for key, loss in trainer.losses(b).items():
        grads = torch.autograd.grad(
            loss, [p for m in trainer.modules.values() for p in m.parameters()], allow_unused=True
        )
        owned = {id(p) for p in trainer.modules[key].parameters()}
        for p, g in zip([p for m in trainer.modules.values() for p in m.parameters()], grads, strict=True):
            if id(p) not in owned:
                assert g is None or not g.any(), f"{key} loss reaches another module"
    first = trainer.update(b)
    for k, m in trainer.modules.items():
        changed = any(not torch.equal(p0, p) for p0, p in zip(params[k], m.parameters(), strict=True))
        assert changed, f"{k} not updated"
    for _ in range(30):
        last = trainer.update(b)
    assert all(last[k] < first[k] for k in first), (first, last)
    with pytest.raises(KeyError, match="value_targets"):
        trainer.update({k: v for k, v in b.items() if k != "value_targets"})


def test_eval_helpers_validate_data():
    from pepc_warp.models.evaluation import as_dataset

    good = {
        "z": np.zeros((5, 2, 4)),
        "u": np.zeros((5, 2, 2)),
        "z_next": np.zeros((5, 2, 4)),
        "done": np.zeros((5, 2)),
    }
    assert as_dataset(good)["z"].shape == (5, 2, 4)
    with pytest.raises(KeyError, match="missing"):
        as_dataset({k: v for k, v in good.items() if k != "u"})
    with pytest.raises(ValueError, match="z_next must have shape"):
        as_dataset({**good, "z_next": np.zeros((5, 2, 3))})
    with pytest.raises(ValueError, match="non-finite"):
        as_dataset({**good, "u": np.full((5, 2, 2), np.nan)})


def test_objective_both_is_the_sum_of_forward_and_inverse():
    b = batch()
    models = {}
    for objective in ("forward", "inverse", "both"):
        torch.manual_seed(0)
        models[objective] = make_dynamics("lnn_forward", hidden=SMALL).__class__(
            LagrangianConfig(mass="full", hidden=SMALL, objective=objective)
        )
    torch.testing.assert_close(models["both"].loss(b), models["forward"].loss(b) + models["inverse"].loss(b))


def test_inputs_constant_in_the_data_are_ignored():
    """Heading-frame data has base x, y and yaw at 0: every variant's networks ignore those inputs
    (a planner's rollout moves the base), and on the data itself nothing changes."""
    from pepc_warp.models.frames import HEADING_COORDS
    from pepc_warp.models.mlp import IGNORED_INPUT_STD

    g = torch.Generator().manual_seed(int(np.random.default_rng().integers(1 << 30)))
    n = 256
    z = torch.randn(n, go1.NZ, generator=g)
    z[:, list(HEADING_COORDS)] = 0.0
    u = torch.randn(n, go1.NU, generator=g)
    z_next = z + 0.01 * torch.randn(n, go1.NZ, generator=g)
    moved = z.clone()
    moved[:, list(HEADING_COORDS)] = 0.2 * torch.randn(n, len(HEADING_COORDS), generator=g)
    for name in VARIANT_NAMES:
        model = make_dynamics(name, hidden=(16,))
        model.fit_normalization(z, u, z_next)
        nets = [m for m in model.modules() if isinstance(m, MLP)]
        assert all(float(m.in_std[c]) == np.float32(IGNORED_INPUT_STD) for m in nets for c in HEADING_COORDS), name
        assert all(float(m.in_std[2]) < 10.0 for m in nets), f"{name}: the base height is an informative input"
        with torch.no_grad():
            expected, got = model.step(z, u), model.step(moved, u)
        # the step's output moves with the base (x' = x + dt vx); what the networks add does not
        delta = (got - moved) - (expected - z)
        assert float(delta.abs().max()) < 1e-4, f"{name}: {float(delta.abs().max())}"


def test_old_runs_get_their_heading_inputs_ignored_on_load():
    from pepc_warp.models.frames import HEADING_COORDS, ignore_heading_inputs
    from pepc_warp.models.mlp import IGNORED_INPUT_STD

    net = MLP(go1.NZ, 4, (8,))
    mean, std = torch.zeros(go1.NZ), torch.full((go1.NZ,), 0.5)
    std[list(HEADING_COORDS)] = 1e-3  # how a fit clamped them before constant inputs were ignored
    mean[1] = 0.3  # not a heading-frame column: kept
    net.set_input_normalization(mean, std)
    assert ignore_heading_inputs(net) == len(HEADING_COORDS) - 1
    big, clamped = float(np.float32(IGNORED_INPUT_STD)), float(np.float32(1e-3))
    assert [float(net.in_std[c]) for c in HEADING_COORDS] == [big, clamped, big]
    assert ignore_heading_inputs(net) == 0
