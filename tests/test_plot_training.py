"""plot_training.py parses rsl-rl's console log into curves."""

import pytest

from _scripts import load

SCRIPT = "scripts/plot_training.py"


def _module():
    return load(SCRIPT)


def test_console_log_parsing_and_plot(tmp_path):
    log = tmp_path / "train.log"
    blocks = []
    for it, (length, lin) in enumerate([(13.2, 0.002), (430.8, 0.07), (990.6, 0.91)]):
        blocks.append(
            f"\x1b[1m  Learning iteration {it}/3  \x1b[0m\n  Collection time: 0.236s\n"
            f"  Mean reward: {it * 10.0:.2f}\n  Mean episode length: {length:.2f}\n"
            f"  Mean episode rew_tracking_lin_vel: {lin:.4f}\n"
        )
    log.write_text("Warp initialized\n" + "".join(blocks))
    mod = _module()
    scalars = mod.read_console_log(log)
    assert scalars["Train/mean_episode_length"] == [(0, 13.2), (1, 430.8), (2, 990.6)]
    assert scalars["Perf/collection_time"][0] == (0, 0.236)
    out, csv = tmp_path / "c.png", tmp_path / "c.csv"
    assert mod.main(["--log", str(log), "--out", str(out), "--csv", str(csv)]) == 0
    assert out.stat().st_size > 1000
    assert csv.read_text().splitlines()[0].startswith("iteration,")
    with pytest.raises(ValueError, match="no rsl-rl"):
        empty = tmp_path / "empty.log"
        empty.write_text("nothing here\n")
        mod.read_console_log(empty)


def test_dynamics_loss_figure_from_a_dreamer_run(tmp_path):
    """The Fig. 4 analog: one normalized loss curve and one training time per variant."""
    from pepc_warp.cli.train import main as train_main

    logs = tmp_path / "logs"
    args = ["--device", "cpu", "--num-envs", "4", "--max-iterations", "3", "--num-steps-per-env", "5"]
    args += ["--log-dir", str(logs), "--no-progress", "--no-export", "--also-train", "onn", "delan"]
    args += ["--train", "dreamer.hidden=(16, 16)", "--train", "dreamer.encoder_hidden=(16, 16)"]
    assert train_main(args) == 0
    (run,) = logs.iterdir()
    out = tmp_path / "fig4.png"
    assert _module().main([str(run), "--dynamics-out", str(out)]) == 0
    assert out.stat().st_size > 1000
    rows = [line.split(",") for line in out.with_suffix(".csv").read_text().splitlines()[1:]]
    assert {r[1] for r in rows} == {"ours", "onn", "delan"} and len(rows) == 9
    for r in rows:
        assert int(r[2]) in (20, 40, 60) and float(r[3]) > 0 and float(r[4]) > 0  # env steps, loss, seconds
    with pytest.raises(SystemExit):
        _module().main([str(tmp_path / "no_such_run")])
