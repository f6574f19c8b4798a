"""pepc_warp.evaluation (episodes, H-step prediction errors) and scripts/evaluate.py end to end."""

import csv
import json
import math

import numpy as np
import pytest
import torch
from torch import nn

from pepc_warp.envs import TERMINATION_CAUSES, Go1Env, Go1EnvConfig
from pepc_warp.envs.go1_env import terrain_from_name
from pepc_warp.evaluation import EpisodeStats, cause_names, eval_env_config, prediction_errors, run_episodes
from pepc_warp.evaluation.prediction import BASE_COORDS, windows
from pepc_warp.robots import go1
from pepc_warp.training.shipped import SHIPPED_DIR, ship_checkpoint

from _scripts import load

NQ, NU, NZ = go1.NQ, go1.NU, go1.NZ
BASE = Go1EnvConfig(num_envs=4, device="cpu", seed=1)


# ---------------------------------------------------------------------------------------- episodes
def test_eval_env_config_keeps_the_run_settings_but_the_terrain_length_and_pushes():
    base = Go1EnvConfig(num_envs=64, device="cpu", seed=1)
    cfg = eval_env_config(base, "stairs_16", 4, 0.5, "cpu", seed=3)
    assert (cfg.num_envs, cfg.seed, cfg.device) == (4, 3, "cpu")
    assert cfg.terrain == terrain_from_name("stairs_16") and cfg.terrain is not None
    assert cfg.sim.episode_length_s == 0.5 and cfg.domain_rand.push_interval_s == 0.0
    assert base.domain_rand.push_interval_s > 0, "the default run pushes: the evaluation must not"
    assert cfg.noise == base.noise and cfg.rewards == base.rewards and cfg.sim.decimation == base.sim.decimation
    assert eval_env_config(base, "flat", 2, 1.0, "cpu").terrain is None
    for bad in ({"num_envs": 0}, {"seconds": 0.0}, {"seconds": -1.0}, {"seconds": math.nan}, {"seconds": math.inf}):
        kw = {"terrain": "flat", "num_envs": 2, "seconds": 1.0, "device": "cpu", **bad}
        with pytest.raises(ValueError, match="must be > 0|must be >= 1"):
            eval_env_config(base, **kw)
    with pytest.raises(ValueError, match="unknown terrain"):
        eval_env_config(base, "lava", 2, 1.0, "cpu")


def test_eval_border_keeps_every_robot_on_the_map():
    """The flat border outgrows the fastest command's reach over long episodes, in whole cells; short
    ones keep the grid's own."""
    from pepc_warp.evaluation.episodes import REACH_FACTOR

    cmd = BASE.commands
    reach = REACH_FACTOR * math.hypot(max(map(abs, cmd.lin_vel_x)), max(map(abs, cmd.lin_vel_y))) * 20.0
    long = eval_env_config(BASE, "stairs_16", 2, 20.0, "cpu").terrain
    assert reach <= long.border < reach + long.cell_size and long.border > terrain_from_name("stairs_16").border
    assert abs(long.border / long.cell_size - round(long.border / long.cell_size)) < 1e-6
    assert eval_env_config(BASE, "stairs_16", 2, 0.5, "cpu").terrain.border == terrain_from_name("stairs_16").border
    fine = eval_env_config(BASE, "stairs_16", 2, 20.0, "cpu", cell_size=0.05).terrain
    assert reach <= fine.border < reach + 0.05


def test_eval_env_config_sets_the_heightfield_cell_size():
    cfg = eval_env_config(BASE, "stairs_16", 2, 1.0, "cpu", cell_size=0.05)
    assert cfg.terrain.cell_size == 0.05 and terrain_from_name("stairs_16").cell_size == 0.1
    assert cfg.terrain.tiles == terrain_from_name("stairs_16").tiles
    assert eval_env_config(BASE, "flat", 2, 1.0, "cpu", cell_size=0.05).terrain is None  # a plane
    with pytest.raises(ValueError, match="whole number of cells"):
        eval_env_config(BASE, "stairs_16", 2, 1.0, "cpu", cell_size=0.07)


def test_finer_cells_give_steeper_risers():
    """A riser is a ramp one cell wide: at 2.5 cm cells the 16 cm step rises within 2.5 cm."""
    from pepc_warp.terrains import TerrainGrid

    for cell in (0.1, 0.025):
        grid = TerrainGrid.from_config(eval_env_config(BASE, "stairs_16", 2, 1.0, "cpu", cell_size=cell).terrain)
        row = grid.heights[round((grid.border + 0.5 * grid.tile_size) / cell)]  # through the first tiles' centres
        rises = np.abs(np.diff(row))
        assert rises.max() == pytest.approx(0.16, abs=1e-5), "one step per cell at most"
        steps = np.flatnonzero(rises > 1e-6)
        assert len(steps) > 0 and np.all(np.diff(steps) * cell > 0.25), "treads of about 0.3 m between risers"


def test_wilson_interval_matches_known_values_and_covers():
    from pepc_warp.evaluation.episodes import wilson_interval

    for (k, n), (lo, hi) in {(5, 10): (0.2366, 0.7634), (0, 10): (0.0, 0.2775), (10, 10): (0.7225, 1.0)}.items():
        got = wilson_interval(k, n)
        assert got == pytest.approx((lo, hi), abs=1e-4), (k, n, got)
    rng = np.random.default_rng()
    n, p = 64, float(rng.uniform(0.55, 0.85))
    draws = rng.binomial(n, p, size=4000)
    covered = np.mean([lo <= p <= hi for lo, hi in (wilson_interval(int(k), n) for k in draws)])
    assert 0.92 < covered < 0.975, (p, covered)
    for bad in ((3, 2), (-1, 4), (0, 0)):
        with pytest.raises(ValueError, match="successes"):
            wilson_interval(*bad)


def test_summary_reports_the_survival_interval_and_the_return_standard_error():
    g = torch.Generator().manual_seed(int(np.random.default_rng().integers(1 << 30)))
    n = 50
    survived = torch.rand(n, generator=g) < 0.7
    returns = torch.randn(n, generator=g) * 3 + 5
    z = torch.zeros(n)
    s = EpisodeStats(survived, returns, z, z, z + 10, z).summary()
    assert s["survival_ci95_low"] <= s["survival"] <= s["survival_ci95_high"]
    assert s["return_sem"] == pytest.approx(float(returns.double().std() / math.sqrt(n)), rel=1e-9)


def test_standing_start_begins_at_rest_in_the_default_pose():
    from pepc_warp.envs.observations import Z_JOINT_POS

    trained_cfg = eval_env_config(BASE, "flat", 4, 1.0, "cpu", seed=3)
    standing_cfg = eval_env_config(BASE, "flat", 4, 1.0, "cpu", seed=3, start="standing")
    assert trained_cfg.init == BASE.init, "the default start is the training's reset distribution"
    standing = Go1Env(standing_cfg).get_observations()["state"]
    randomized = Go1Env(trained_cfg).get_observations()["state"]
    default = torch.as_tensor(go1.DEFAULT_JOINT_POS, dtype=standing.dtype)
    assert torch.allclose(standing[:, Z_JOINT_POS], default.expand(4, -1), atol=1e-5)
    assert float(standing[:, NQ:].abs().max()) < 1e-5, "at rest: every velocity zero"
    assert float((randomized[:, Z_JOINT_POS] - default).abs().max()) > 0.05
    assert float(randomized[:, NQ : NQ + 6].abs().max()) > 0.05
    with pytest.raises(ValueError, match="unknown start"):
        eval_env_config(BASE, "flat", 2, 1.0, "cpu", start="sitting")


@pytest.fixture(scope="module")
def flat_env():
    """Four robots on flat ground, episodes of 1 s (50 control steps), no pushes."""
    return Go1Env(eval_env_config(BASE, "flat", 4, 1.0, "cpu", seed=3))


def zeros(obs):
    """The default pose: the PD targets stay at the nominal standing joint angles."""
    return torch.zeros(obs.batch_size[0], NU)


def bang_bang(seed):
    g = torch.Generator().manual_seed(seed)
    return lambda obs: 100.0 * torch.sign(torch.randn(obs.batch_size[0], NU, generator=g))


def test_standing_survives_and_flailing_falls(flat_env):
    env = flat_env
    env.reset()
    commanded = env.commands.abs().clone()  # held for the 1 s episode (resampled every 10 s)
    still = run_episodes(env, zeros, record_steps=5, progress=False)
    env.reset()
    flail_commands = env.commands.clone()
    flail = run_episodes(env, bang_bang(0), record_steps=1000, progress=False)
    env.reset()
    n, steps = 4, env.max_episode_length
    assert steps == 50
    for stats in (still, flail):
        assert isinstance(stats, EpisodeStats)
        for t in (stats.survived, stats.returns, stats.lin_vel_error, stats.yaw_rate_error, stats.steps, stats.travel):
            assert t.shape == (n,) and t.device.type == "cpu"
        assert bool(torch.isfinite(stats.returns).all()) and bool((stats.lin_vel_error >= 0).all())
        s = stats.summary()
        assert s["robots"] == n and 0.0 <= s["survival"] <= 1.0
        assert all(math.isfinite(v) for v in s.values())
        # a robot survives exactly when its first episode ran every step
        assert torch.equal(stats.survived, stats.steps == steps)
    assert still.summary()["survival"] == 1.0 and still.summary()["episode_steps"] == steps
    # every robot stood the whole episode, so its mean |command| is the command it got at the reset
    assert float(commanded.max()) > 0.05, "the reset samples nonzero commands"
    torch.testing.assert_close(still.command_abs, commanded, rtol=1e-6, atol=1e-6)
    # the last step's command, signed: a fallen robot's is the one it fell under, not its reset's new one
    torch.testing.assert_close(flail.command_end, flail_commands)
    assert bool((flail_commands < 0).any()), "the check needs a backward or rightward command"
    rows = flail.robot_rows()
    assert [r["robot"] for r in rows] == list(range(n))
    assert [r["survived"] for r in rows] == flail.survived.int().tolist()
    assert [r["steps"] for r in rows] == flail.steps.int().tolist()
    assert all(0.0 <= r[k] <= 1.0 + 1e-6 for r in rows for k in ("cmd_vx_abs", "cmd_vy_abs", "cmd_yaw_abs"))
    assert [r["cmd_vx_end"] for r in rows] == flail.command_end[:, 0].tolist()
    assert flail.summary()["survival"] <= 0.5 < still.summary()["survival"]
    # what ended each fall: some rule for every fallen robot, none for a survivor
    for stats in (still, flail):
        assert torch.equal(stats.termination_cause != 0, ~stats.survived)
        assert [r["fall_cause"] == "" for r in stats.robot_rows()] == stats.survived.tolist()
    assert all(set(r["fall_cause"].split("+")) <= set(TERMINATION_CAUSES) for r in rows if r["fall_cause"])
    assert flail.summary()["episode_steps"] < 0.8 * steps
    for stats in (still, flail):  # flat ground: no robot gets up or down the terrain
        assert torch.equal(stats.rise, torch.zeros(n)) and all(r["rise_m"] == 0.0 for r in stats.robot_rows())
    # travel: a robot standing still stays near its start (reset velocities move it a little); a flailing
    # robot's is the farthest its base got from its start over its first episode, read from the log
    assert bool((still.travel >= 0).all()) and float(still.travel.max()) < 0.25
    xy0, xy = flail.log["z"][0, :, :2], flail.log["z_next"][..., :2]
    far = [np.linalg.norm(xy[: int(k), i] - xy0[i], axis=-1).max() for i, k in enumerate(flail.steps.tolist())]
    torch.testing.assert_close(flail.travel, torch.tensor(far, dtype=torch.float32), rtol=1e-5, atol=1e-6)
    # the log: the first record_steps steps of every robot, past their falls too (record_steps is capped)
    assert {k: v.shape for k, v in still.log.items()} == {
        "z": (5, n, NZ), "u": (5, n, NU), "z_next": (5, n, NZ), "done": (5, n)
    }  # fmt: skip
    assert flail.log["z"].shape == (steps, n, NZ) and flail.log["done"].dtype == np.bool_
    assert bool(flail.log["done"].any(0)[~flail.survived.numpy()].all()), "every fall is a done in the log"
    for log in (still.log, flail.log):
        assert all(np.isfinite(v).all() for v in log.values())
        # without a reset, a step starts where the last one ended (up to float32 rounding of the
        # state, which is recomputed for every robot when another one resets)
        same = ~log["done"][:-1]
        np.testing.assert_allclose(log["z"][1:][same], log["z_next"][:-1][same], rtol=1e-5, atol=1e-4)
    assert float(np.abs(flail.log["u"][:5]).mean()) > 3 * float(np.abs(still.log["u"]).mean()), "the torques logged"


def test_cause_names_reads_the_termination_bits():
    assert cause_names(0) == ""
    bits = 1 << TERMINATION_CAUSES.index("head_contact") | 1 << TERMINATION_CAUSES.index("tilt")
    assert cause_names(bits) == "head_contact+tilt"
    with pytest.raises(ValueError, match="bits beyond"):
        cause_names(1 << len(TERMINATION_CAUSES))


def test_rise_is_the_terrain_height_at_the_end_less_at_the_start():
    """On rough ground, each robot's rise is the terrain height under its last recorded base position
    (its fall or the time limit) less that under its first, by the NumPy height reference."""
    from pepc_warp.terrains import interpolate_heights

    env = Go1Env(eval_env_config(BASE, "rough", 4, 0.4, "cpu", seed=5))
    stats = run_episodes(env, bang_bang(1), record_steps=env.max_episode_length, progress=False)
    z0, z1 = stats.log["z"][0], stats.log["z_next"]
    last = stats.steps.long().numpy() - 1
    end_xy = z1[last, np.arange(4)][:, :2]
    grid = env.terrain
    expected = interpolate_heights(grid.heights, grid.origin, grid.cell_size, end_xy) - interpolate_heights(
        grid.heights, grid.origin, grid.cell_size, z0[:, :2]
    )
    np.testing.assert_allclose(stats.rise.numpy(), expected, atol=1e-5)
    assert float(np.abs(expected).max()) > 1e-3, "the robots must cross some of the rough ground's bumps"
    assert [r["rise_m"] for r in stats.robot_rows()] == stats.rise.tolist()


def test_run_episodes_needs_a_fresh_env(flat_env):
    flat_env.reset()
    flat_env.step(torch.zeros(4, NU))
    with pytest.raises(ValueError, match="fresh env"):
        run_episodes(flat_env, zeros, progress=False)
    flat_env.reset()
    assert int(flat_env.episode_length_buf.abs().sum()) == 0


# ------------------------------------------------------------------------------ prediction errors
DT = 0.02


class LinearSystem(nn.Module):
    """``qd' = a qd (+ b u on the joints)``, ``q' = q + dt qd'``: a system whose step commutes with
    the heading frame (the base's xy velocity does not depend on u), so that the windows' truth,
    taken in the heading frame, is exactly what the same system predicts there."""

    def __init__(self, a: float = 0.9, b: float = 0.05):
        super().__init__()
        self.a, self.b = a, b
        self.anchor = nn.Parameter(torch.zeros(()))  # prediction_errors reads the device off a parameter

    def step(self, z, u):
        qd = self.a * z[..., NQ:]
        qd[..., NQ - NU :] += self.b * u
        return torch.cat([z[..., :NQ] + DT * qd, qd], dim=-1)


class BaseOnly(LinearSystem):
    """Scored on the base only, like CoM-LNN (``reduce``)."""

    def reduce(self, z):
        return z[..., list(BASE_COORDS)]


class NoChange(LinearSystem):
    """Predicts that nothing moves."""

    def step(self, z, u):
        return z.clone()


class HeadingFrameOnly(LinearSystem):
    """Exact on states in their own heading frame (x = y = yaw = 0, what the Dreamer is trained on), NaN elsewhere."""

    def step(self, z, u):
        out = super().step(z, u)
        off = z[..., [0, 1, 5]].abs().amax(-1, keepdim=True) > 0
        return torch.where(off, torch.full_like(out, math.nan), out)


class DivergesAfterOneStep(LinearSystem):
    def __init__(self):
        super().__init__()
        self.calls = 0

    def step(self, z, u):
        self.calls += 1
        return super().step(z, u) if self.calls == 1 else torch.full_like(z, math.inf)


T, E, H = 10, 4, 3
RESETS = {1: [4], 2: [0, 9]}
"""Done steps per robot; robot 3's state turns non-finite at step 2 (no done flag)."""
EXPECTED_WINDOWS = 8 + 5 + 6 + 5
"""Starts 0..7 for robot 0; robot 1 not 2..4; robot 2 not 0 and not 7; robot 3 not 0..2."""


def synthetic_log(seed: int = 0) -> dict:
    """A transition log of LinearSystem() in the world frame (random xy, yaw), with resets."""
    g = torch.Generator().manual_seed(seed)
    system = LinearSystem()

    def fresh(n):
        z = torch.randn(n, NZ, generator=g) * 0.3
        z[:, 0:2] = torch.randn(n, 2, generator=g) * 5.0
        z[:, 5] = (torch.rand(n, generator=g) * 2 - 1) * math.pi
        return z

    z = fresh(E)
    log = {k: [] for k in ("z", "u", "z_next", "done")}
    for t in range(T):
        u = torch.randn(E, NU, generator=g) * 3.0
        nxt = system.step(z, u)
        done = torch.tensor([t in RESETS.get(e, []) for e in range(E)])
        if t == 2:
            nxt[3, 7] = math.nan
        for k, v in (("z", z), ("u", u), ("z_next", nxt), ("done", done)):
            log[k].append(v.clone())
        restart = done.clone()
        restart[3] |= t == 2
        z = torch.where(restart[:, None], fresh(E), nxt)
    return {k: torch.stack(v).numpy() for k, v in log.items()}


def test_windows_never_cross_a_reset_or_a_non_finite_state():
    log = synthetic_log()
    z0, us, truth = windows(log, H)
    assert z0.shape == (EXPECTED_WINDOWS, NZ) and us.shape == (EXPECTED_WINDOWS, H, NU)
    assert truth.shape == (EXPECTED_WINDOWS, H, NZ) and bool(torch.isfinite(truth).all())
    assert float(z0[:, [0, 1, 5]].abs().max()) == 0.0, "states are in the heading frame of z0"
    assert windows(log, 1)[0].shape[0] == T * E - 3 - 1
    assert windows(log, T)[0].shape[0] == 1, "only robot 0 runs all ten steps"
    for bad in (0, T + 1):
        with pytest.raises(ValueError, match="horizon"):
            windows(log, bad)
    every = {**log, "done": np.ones_like(log["done"])}
    with pytest.raises(ValueError, match="no 3-step window"):
        windows(every, H)


EXACT_NMSE = 1e-7
"""Largest normalized error of a model that is exact up to float32 round-off (seen: 2.2e-9 on 3 of
150 random logs); the wrong models score above 1e-3."""


def test_the_true_model_scores_zero_and_worse_models_more():
    log = synthetic_log()
    truth = windows(log, H)[2].reshape(-1, NZ)
    models = {
        "true": LinearSystem(),
        "slow": LinearSystem(a=0.5),
        "no_torque": LinearSystem(b=0.0),
        "base_only": BaseOnly(a=0.5),
        "no_change": NoChange(),
        "heading_frame_only": HeadingFrameOnly(),
        "diverges": DivergesAfterOneStep(),
    }
    errs = prediction_errors(models, log, H)
    assert set(errs) == set(models)
    assert all(len(e["state"]) == len(e["base"]) == H for e in errs.values())
    assert max(errs["true"]["state"] + errs["true"]["base"]) < EXACT_NMSE
    for k in range(H):
        assert errs["slow"]["state"][k] > 1e-3 and errs["slow"]["base"][k] > 1e-3
    assert errs["slow"]["base"] == sorted(errs["slow"]["base"]), "open-loop errors grow with the horizon"
    # the base does not feel the torques: a model without them is exact there, wrong on the joints
    assert max(errs["no_torque"]["base"]) < EXACT_NMSE and min(errs["no_torque"]["state"]) > 1e-3
    assert errs["base_only"]["state"] == pytest.approx(errs["base_only"]["base"], rel=1e-6)
    assert errs["base_only"]["base"] == pytest.approx(errs["slow"]["base"], rel=1e-6)
    # each step is taken in the heading frame of the state it starts from, as the Dreamer dreams
    assert max(errs["heading_frame_only"]["state"] + errs["heading_frame_only"]["base"]) < EXACT_NMSE
    # the normalization: squared errors over each coordinate's variance of the windows' states
    z0, _, truth_h = windows(log, H)
    var = truth.var(0).clamp(min=1e-8)
    for k in range(H):
        expected = float(((z0 - truth_h[:, k]).pow(2) / var).mean())
        assert errs["no_change"]["state"][k] == pytest.approx(expected, rel=1e-4)
        assert errs["no_change"]["state"][k] > 1e-3
    assert errs["diverges"]["state"][0] < EXACT_NMSE and errs["diverges"]["state"][1:] == [math.inf] * (H - 1)
    assert errs["diverges"]["base"][1:] == [math.inf] * (H - 1)


def test_planner_style_rollouts_step_in_the_first_frame():
    """``reframe=False``: every step in the window's first frame, as the planners roll out; a model
    exact only at x = y = yaw = 0 breaks after the first step there, the true one does not."""
    log = synthetic_log(seed=int(np.random.default_rng().integers(1 << 30)))
    models = {"true": LinearSystem(), "heading_frame_only": HeadingFrameOnly()}
    errs = prediction_errors(models, log, H, reframe=False)
    assert max(errs["true"]["state"] + errs["true"]["base"]) < EXACT_NMSE
    assert errs["heading_frame_only"]["base"][0] < EXACT_NMSE
    assert errs["heading_frame_only"]["base"][1:] == [math.inf] * (H - 1)


def test_max_windows_takes_a_fixed_random_subset():
    log = synthetic_log()
    slow = {"slow": LinearSystem(a=0.5)}
    a = prediction_errors(slow, log, H, max_windows=6, seed=1)
    assert a == prediction_errors(slow, log, H, max_windows=6, seed=1)
    assert a != prediction_errors(slow, log, H, max_windows=6, seed=2)
    assert prediction_errors(slow, log, H, max_windows=EXPECTED_WINDOWS) == prediction_errors(slow, log, H, None)


# ------------------------------------------------------------------------------ scripts/evaluate.py
def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_evaluate_script_end_to_end(tiny_run, tmp_path):
    script = load("scripts/evaluate.py")
    shipped = tmp_path / "shipped"
    ship_checkpoint(tiny_run / "model_1.pt", shipped)
    out = tmp_path / "eval"
    argv = ["--checkpoint", str(shipped), "--terrains", "flat", "stairs_16", "--num-envs", "4", "--seconds", "0.2"]
    argv += ["--horizon", "2", "--prediction-steps", "5", "--device", "cpu", "--out", str(out), "--no-progress"]
    assert script.main(argv) == 0
    assert {p.name for p in out.iterdir()} == {
        "episodes.csv", "robots.csv", "prediction_errors.csv", "prediction_errors.png", "README.md", "settings.json"
    }  # fmt: skip
    robots = read_csv(out / "robots.csv")
    expected = [(t, i) for t in ("flat", "stairs_16") for i in range(4)]
    assert [(r["terrain"], int(r["robot"])) for r in robots] == expected
    for r in robots:
        assert r["method"] == "policy" and r["survived"] in ("0", "1") and 1 <= int(r["steps"]) <= 10
        assert all(0.0 <= float(r[k]) <= 1.0 + 1e-6 for k in ("cmd_vx_abs", "cmd_vy_abs", "cmd_yaw_abs"))
    episodes = read_csv(out / "episodes.csv")
    assert [r["terrain"] for r in episodes] == ["flat", "stairs_16"]
    for r in episodes:
        assert r["method"] == "policy" and int(r["robots"]) == 4
        assert 0.0 <= float(r["survival"]) <= 1.0 and 1 <= float(r["episode_steps"]) <= 10
        for key in ("return_mean", "return_std", "lin_vel_error", "yaw_rate_error"):
            assert math.isfinite(float(r[key])), (r["terrain"], key)
    predictions = read_csv(out / "prediction_errors.csv")
    keys = [(r["terrain"], r["variant"], int(r["horizon"])) for r in predictions]
    assert keys == [(t, v, h) for t in ("flat", "stairs_16") for v in ("ours", "onn") for h in (1, 2)]
    for r in predictions:
        assert 0 < float(r["base_error"]) < math.inf and 0 < float(r["state_error"]) < math.inf
    assert (out / "prediction_errors.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    settings = json.loads((out / "settings.json").read_text())
    assert settings["checkpoint"] == str(shipped) and settings["iterations"] == 2
    assert settings["terrains"] == ["flat", "stairs_16"] and settings["num_envs"] == 4
    assert settings["seconds"] == 0.2 and settings["horizon"] == 2 and settings["device"] == "cpu"
    report = (out / "README.md").read_text()
    assert "(2 iterations)" in report
    assert "Survival by commanded forward speed" in report and "What ended the falls" in report
    for terrain in ("flat", "stairs_16"):  # the fall table counts the fallen robots of robots.csv
        fell = [r for r in robots if r["terrain"] == terrain and r["method"] == "policy" and r["survived"] == "0"]
        line = next(x for x in report.splitlines() if x.startswith(f"| {terrain} | policy | {len(fell)} | "))
        assert len(line.split("|")) == len(TERMINATION_CAUSES) + 5, line
        assert all(bool(r["fall_cause"]) for r in fell)
    assert all(math.isfinite(float(r["rise_m"])) for r in robots)
    assert all(float(r["rise_m"]) == 0.0 for r in robots if r["terrain"] == "flat")
    by_end = report.split("## Survival by the v_x command of the last step")[1].split("\n## ")[0]
    for terrain in ("flat", "stairs_16"):  # the three bins count every robot once, by its last command
        line = next(x for x in by_end.splitlines() if x.startswith(f"| {terrain} | policy | "))
        counts = [int(line.split("|")[k]) for k in (3, 5, 7)]
        vx = [float(r["cmd_vx_end"]) for r in robots if r["terrain"] == terrain]
        assert counts == [sum(v < -script.FAST_VX for v in vx), sum(abs(v) < script.FAST_VX for v in vx),
                          sum(v >= script.FAST_VX for v in vx)], line  # fmt: skip
    rise_table = report.split("## How far up the terrain the robots got")[1].split("\n## ")[0]
    for terrain in ("flat", "stairs_16"):  # the rise table counts the fallen and surviving robots
        fell = sum(r["terrain"] == terrain and r["survived"] == "0" for r in robots)
        line = next(x for x in rise_table.splitlines() if x.startswith(f"| {terrain} | policy | "))
        assert [line.split("|")[k].strip() for k in (3, 5)] == [str(fell), str(4 - fell)], line
    for terrain in ("flat", "stairs_16"):  # the split counts every robot once
        mine = [r for r in robots if r["terrain"] == terrain]
        fast = sum(float(r["cmd_vx_abs"]) >= script.FAST_VX for r in mine)
        line = next(x for x in report.splitlines() if x.startswith(f"| {terrain} | policy | {4 - fast} | "))
        assert line.split("|")[5].strip() == str(fast), line
    for terrain in ("flat", "stairs_16"):
        assert f"| {terrain} | " in report and f"| {terrain} | onn | " in report
    (out / "prediction_errors.png").unlink()
    assert script.main(["--replot", "--out", str(out)]) == 0, "--replot redraws the PNG from the CSV"
    assert (out / "prediction_errors.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluate_script_rejects_bad_input(tmp_path, capsys):
    script = load("scripts/evaluate.py")
    out = ["--out", str(tmp_path / "eval")]
    for bad, message in (
        (["--horizon", "4", "--prediction-steps", "3"], "--prediction-steps must be >= --horizon"),
        (["--num-envs", "0"], "--num-envs must be >= 1"),
        (["--seconds", "0"], "--seconds must be > 0"),
        (["--terrains", "lava"], "invalid choice"),
    ):
        with pytest.raises(SystemExit) as exc:
            script.main([*bad, *out])
        assert exc.value.code == 2 and message in capsys.readouterr().err
    with pytest.raises(SystemExit, match="evaluate: .*do not exist"):
        script.main(["--checkpoint", str(tmp_path / "nowhere"), "--device", "cpu", *out])
    if not SHIPPED_DIR.exists():
        with pytest.raises(SystemExit, match="evaluate: .*do not exist"):
            script.main(["--device", "cpu", *out])
    assert not (tmp_path / "eval").exists()
