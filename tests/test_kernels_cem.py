"""Sampling, elite selection, refit, warm start and shift kernels against NumPy/PyTorch float64."""

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels import cem
from pepc_warp.planning.reference import integrated_noise

DEV = "cpu"
TOL = 1e-4


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def warr(x, dtype=float):
    return wp.array(np.asarray(x), dtype=dtype, device=DEV)


def test_sample_statistics_and_groups():
    rng = np.random.default_rng(0)
    b, m, m_pi, h, d = 2, 3000, 1000, 3, 5
    mu = rng.standard_normal((b, h, d)).astype(np.float32)
    sigma = (0.1 + rng.random((b, h, d))).astype(np.float32)
    mu_rl = rng.standard_normal((b, h, d)).astype(np.float32)
    seed = warr([7], dtype=int)
    out = wp.zeros((b, m + m_pi, h, d), dtype=float, device=DEV)
    cem.sample(seed, warr(mu), warr(sigma), warr(mu_rl), 0.3, m, True, out)
    x = out.numpy()
    assert seed.numpy()[0] == 8  # advanced on the device
    np.testing.assert_array_equal(x[:, 0], mu)  # the mean itself
    np.testing.assert_array_equal(x[:, m], mu_rl)
    main, pol = x[:, 1:m], x[:, m + 1 :]
    assert np.abs(main.mean(1) - mu).max() < 5 * sigma.max() / np.sqrt(m)
    assert np.abs(main.std(1) / sigma - 1).max() < 0.08
    assert np.abs(pol.mean(1) - mu_rl).max() < 5 * 0.3 / np.sqrt(m_pi)
    assert np.abs(pol.std(1) / 0.3 - 1).max() < 0.12
    # fresh noise after the seed advanced, identical for the same seed
    x2 = wp.clone(out)
    cem.sample(seed, warr(mu), warr(sigma), warr(mu_rl), 0.3, m, True, x2)
    assert np.abs(x2.numpy()[:, 1:m] - main).max() > 0.1
    cem.sample(warr([7], dtype=int), warr(mu), warr(sigma), warr(mu_rl), 0.3, m, True, x2)
    np.testing.assert_array_equal(x2.numpy(), x)
    # an offset draws as the seed that far ahead would, and leaves the seed alone without advance
    seed5 = warr([5], dtype=int)
    cem.sample(seed5, warr(mu), warr(sigma), warr(mu_rl), 0.3, m, True, x2, seed_offset=2, advance=False)
    np.testing.assert_array_equal(x2.numpy(), x)
    assert seed5.numpy()[0] == 5
    cem.advance_seed(seed5, 6)
    assert seed5.numpy()[0] == 11


@pytest.mark.parametrize("integrations", [1, 2])
def test_integrated_noise_matches_reference(integrations):
    """Integrated draws are the reference's integration of the white draws of the same seed, with unit
    variance per step and the reference's correlation along the horizon."""
    rng = np.random.default_rng()
    b, m, m_pi, h, d = 2, 1500, 500, 6, 3
    zero, one = np.zeros((b, h, d), np.float32), np.ones((b, h, d), np.float32)
    mu = rng.standard_normal((b, h, d)).astype(np.float32)
    sigma = (0.1 + rng.random((b, h, d))).astype(np.float32)
    mu_rl = rng.standard_normal((b, h, d)).astype(np.float32)
    seed0 = int(rng.integers(1 << 20))

    def draw(mean, std, mean_rl, sigma_rl, order):
        out = wp.zeros((b, m + m_pi, h, d), dtype=float, device=DEV)
        cem.sample(warr([seed0], dtype=int), warr(mean), warr(std), warr(mean_rl), sigma_rl, m, True, out,
                   integrations=order)  # fmt: skip
        return out.numpy()

    white = torch.as_tensor(draw(zero, one, zero, 1.0, 0), dtype=torch.float64)
    unit = integrated_noise(white, integrations).numpy()
    x = draw(mu, sigma, mu_rl, 0.3, integrations)
    ref = np.concatenate([mu[:, None] + sigma[:, None] * unit[:, :m], mu_rl[:, None] + 0.3 * unit[:, m:]], axis=1)
    assert rel_err(x, ref) < TOL
    np.testing.assert_array_equal(x[:, 0], mu)  # the means themselves
    np.testing.assert_array_equal(x[:, m], mu_rl)
    noise = unit[:, 1:m].reshape(-1, h, d)
    assert np.abs(noise.std(0) - 1).max() < 0.08
    # the correlation along the horizon: c_kj (1 or k - j + 1) for j <= k, normalised
    c = np.tril(np.ones((h, h))) if integrations == 1 else np.tril(np.arange(h)[:, None] - np.arange(h)[None] + 1.0)
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    corr = np.mean([np.corrcoef(noise[:, :, j].T) for j in range(d)], axis=0)
    assert np.abs(corr - c @ c.T).max() < 0.06
    # smoother: the second differences shrink
    second = np.diff(noise, n=2, axis=1).std()
    assert second < (0.45 if integrations == 1 else 0.15) * np.sqrt(6.0)  # white: sqrt(6)
    with pytest.raises(ValueError, match="integrations must be one of"):
        draw(mu, sigma, mu_rl, 0.3, 3)


@pytest.mark.parametrize("split", [0, 1], ids=["thread_per_item", "split_lanes"])
@pytest.mark.parametrize("mppi", [False, True])
def test_elites_and_refit_match_torch(mppi, split):
    """The rank (a thread per sample or split lanes), the weights and the plain refit against torch."""
    rng = np.random.default_rng(1)
    b, s, h, d, e = 3, 47, 4, 6, 9
    returns = rng.standard_normal((b, s)).astype(np.float32)
    returns[0, 5] = returns[0, 6]  # a tie: the lower index ranks first
    samples = rng.standard_normal((b, s, h, d)).astype(np.float32)
    mu0 = rng.standard_normal((b, h, d)).astype(np.float32)
    sig0 = (0.2 + rng.random((b, h, d))).astype(np.float32)
    elite = wp.zeros((b, e), dtype=int, device=DEV)
    weights = wp.zeros((b, e), dtype=float, device=DEV)
    best = wp.zeros((b, 2), dtype=float, device=DEV)
    temp = 0.7
    cem.rank_elites(warr(returns), 1, elite, best, split=split)
    cem.elite_weights(warr(returns), elite, temp, mppi, weights)
    r64 = torch.as_tensor(returns, dtype=torch.float64)
    top_r, top_i = torch.sort(r64, dim=1, descending=True, stable=True)
    top_r, top_i = top_r[:, :e], top_i[:, :e]
    np.testing.assert_array_equal(elite.numpy(), top_i.numpy())
    np.testing.assert_allclose(best.numpy()[:, 1], top_r[:, 0].numpy(), rtol=1e-6)
    w = torch.softmax((top_r - top_r[:, :1]) / temp, 1) if mppi else torch.full_like(top_r, 1.0 / e)
    assert rel_err(weights.numpy(), w) < TOL
    mu, sig = warr(mu0), warr(sig0)
    beta = 0.8
    cem.refit(warr(samples), elite, weights, beta, 0.25, 0.9, mu, sig)
    x = torch.as_tensor(samples, dtype=torch.float64)
    el = torch.gather(x, 1, top_i[:, :, None, None].expand(-1, -1, h, d))
    wb = w[:, :, None, None]
    m = (wb * el).sum(1)
    std = (wb * (el - m[:, None]) ** 2).sum(1).sqrt()
    mu_ref = beta * m + (1 - beta) * torch.as_tensor(mu0, dtype=torch.float64)
    sig_ref = (beta * std + (1 - beta) * torch.as_tensor(sig0, dtype=torch.float64)).clamp(0.25, 0.9)
    assert rel_err(mu.numpy(), mu_ref) < TOL
    assert rel_err(sig.numpy(), sig_ref) < TOL


@pytest.mark.parametrize("mppi", [False, True])
def test_refit_elites_in_one_launch_equals_weights_then_refit(mppi):
    """The fused weights + refit (split lanes) gives the two-launch path's weights, mu and sigma
    bit for bit, and so does its thread-per-item fallback."""
    rng = np.random.default_rng()
    b, s, h, d, e = 2, 41, 5, 7, 8
    returns = warr(rng.standard_normal((b, s)).astype(np.float32))
    samples = warr(rng.standard_normal((b, s, h, d)).astype(np.float32))
    mu0 = rng.standard_normal((b, h, d)).astype(np.float32)
    sig0 = (0.2 + rng.random((b, h, d))).astype(np.float32)
    elite, best = wp.zeros((b, e), dtype=int, device=DEV), wp.zeros((b, 1), dtype=float, device=DEV)
    cem.rank_elites(returns, 0, elite, best, split=1)
    fit = cem.RefitSettings(temperature=0.6, mppi=mppi, momentum=0.9, sigma_min=0.25, sigma_max=0.9)
    out = {}
    for path in ("two", "fused", "fallback"):
        weights, mu, sig = wp.zeros((b, e), dtype=float, device=DEV), warr(mu0), warr(sig0)
        if path == "two":
            cem.elite_weights(returns, elite, fit.temperature, fit.mppi, weights)
            cem.refit(samples, elite, weights, fit.momentum, fit.sigma_min, fit.sigma_max, mu, sig)
        else:
            cem.refit_elites(samples, returns, elite, fit, weights, mu, sig, split=1 if path == "fused" else 0)
        out[path] = [a.numpy() for a in (weights, mu, sig)]
    for path in ("fused", "fallback"):
        for a, ref_ in zip(out[path], out["two"], strict=True):
            np.testing.assert_array_equal(a, ref_)
    assert np.abs(out["two"][1] - mu0).max() > 0.01 and np.isclose(out["two"][0].sum(1), 1.0).all()
    with pytest.raises(ValueError, match="weights must have the elites' shape"):
        cem.refit_elites(samples, returns, elite, fit, wp.zeros((b, e + 1), dtype=float, device=DEV), mu, sig, 1)


def test_warm_start_and_shift():
    rng = np.random.default_rng(2)
    b, h, d = 2, 5, 3
    mu_prev = rng.standard_normal((b, h, d)).astype(np.float32)
    sig_prev = rng.random((b, h, d)).astype(np.float32)
    mu_rl = rng.standard_normal((b, h, d)).astype(np.float32)
    has_prev = warr([1, 0], dtype=int)
    mu, sig = wp.zeros((b, h, d), dtype=float, device=DEV), wp.zeros((b, h, d), dtype=float, device=DEV)
    cem.warm_start(warr(mu_prev), warr(sig_prev), warr(mu_rl), has_prev, 0.3, 0.05, mu, sig)
    np.testing.assert_allclose(mu.numpy()[0], 0.3 * mu_prev[0] + 0.7 * mu_rl[0], rtol=1e-6)
    np.testing.assert_allclose(sig.numpy()[0], 0.3 * sig_prev[0] + 0.7 * 0.05, rtol=1e-6)
    np.testing.assert_allclose(mu.numpy()[1], mu_rl[1])
    np.testing.assert_allclose(sig.numpy()[1], 0.05)
    out_mu, out_sig = wp.zeros_like(mu), wp.zeros_like(sig)
    cem.shift(warr(mu_prev), warr(sig_prev), True, out_mu, out_sig, has_prev)
    np.testing.assert_array_equal(has_prev.numpy(), [1, 1])
    np.testing.assert_array_equal(out_mu.numpy()[:, :-1], mu_prev[:, 1:])
    np.testing.assert_allclose(out_mu.numpy()[:, -1], 2 * mu_prev[:, -1] - mu_prev[:, -2], rtol=1e-6)
    np.testing.assert_array_equal(out_sig.numpy()[:, -1], sig_prev[:, -1])
    cem.shift(warr(mu_prev), warr(sig_prev), False, out_mu, out_sig, has_prev)
    np.testing.assert_array_equal(out_mu.numpy()[:, -1], mu_prev[:, -1])
