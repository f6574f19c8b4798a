"""quiet_warp silences Warp's module messages on the installed Warp (whose switch changed in 1.20)."""

import warp as wp

from pepc_warp.warp_logging import quiet_warp


@wp.kernel(module="unique")
def _double(x: wp.array[float], y: wp.array[float]):
    i = wp.tid()
    y[i] = 2.0 * x[i]


def test_module_loads_print_nothing_after_quiet_warp(capfd, monkeypatch):
    monkeypatch.delenv("PEPC_WARP_LOG_MODULES", raising=False)
    quiet_warp()  # conftest already did; calling it again must be harmless
    x = wp.array([1.0, 2.0], dtype=float, device="cpu")
    y = wp.zeros(2, dtype=float, device="cpu")
    wp.launch(_double, dim=2, inputs=[x], outputs=[y], device="cpu")
    assert y.numpy().tolist() == [2.0, 4.0]
    out, err = capfd.readouterr()
    assert "Module" not in out + err, out + err


def test_log_modules_env_leaves_warp_as_it_is(monkeypatch):
    monkeypatch.setattr(wp.config, "log_level", wp.LOG_INFO)
    monkeypatch.setenv("PEPC_WARP_LOG_MODULES", "1")
    quiet_warp()
    assert wp.config.log_level == wp.LOG_INFO
