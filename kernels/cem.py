"""Sampling-based optimiser kernels: Gaussian sampling, top-k elites, refit with momentum.

Decision variables are trajectories of ``D`` values over ``H`` steps (joint-space ``q_{1:H}``,
D = 18, for the inverse planner; actions ``a_{0:H-1}``, D = 12, for the forward planner).
Shapes: mean/std ``(B, H, D)``; samples ``(B, S, H, D)`` with ``S = M + M_pi``: the first ``M``
around the current mean, the last ``M_pi`` around the Dreamer (RL) rollout; returns ``(B, S)``.
The noise is white along the horizon, or integrated once or twice over it (:data:`INTEGRATIONS`).
"""

from __future__ import annotations

import dataclasses

import warp as wp

DISCARDED = -1.0e30
"""Return given to trajectories that are discarded (root force over the limit)."""

INTEGRATIONS = (0, 1, 2)
"""How often the white noise of a sample is summed along the horizon before it is scaled by sigma:
0 white (the paper), 1 a random walk (white in the first difference), 2 white in the second
difference (for joint-space samples, in acceleration); each normalised to unit variance per step,
so that sigma stays the per-step std that the refit estimates. The reference is
:func:`pepc_warp.planning.reference.integrated_noise`."""


@wp.struct
class GaussianDraw:
    """One draw of the samples (B, S, H, D) (see :func:`gaussian_draw`): ``N(mu, sigma)`` for
    ``s < n_main``, else ``N(mu_rl, sigma_rl)``, from the device-side seed plus ``seed_offset``."""

    seed: wp.array[int]
    mu: wp.array3d[float]
    sigma: wp.array3d[float]
    mu_rl: wp.array3d[float]
    sigma_rl: float
    n_main: int
    n_samples: int
    include_mean: int
    """With it the first sample of each group is its mean itself."""
    seed_offset: int
    integrations: int
    """:data:`INTEGRATIONS` of the noise along the horizon."""


@wp.func
def _white(g: GaussianDraw, b: int, s: int, k: int, d: int) -> float:
    """The standard normal draw of value ``(b, s, k, d)``: one counter-based draw per value."""
    counter = ((b * g.n_samples + s) * g.mu.shape[1] + k) * g.mu.shape[2] + d
    return wp.randn(wp.rand_init(g.seed[0] + g.seed_offset, counter))


@wp.func
def _unit_noise3(g: GaussianDraw, b: int, s: int, k: int, d: int, first: int) -> wp.vec3:
    """Unit-variance noise of steps ``k - 2``, ``k - 1`` and ``k`` (0 for negative steps and for the
    entries below ``first``, which are skipped), in one pass over the white draws ``w_j`` of steps
    ``j <= k``: the white draw itself, or ``sum_j c_tj w_j / sqrt(sum_j c_tj^2)`` with ``c_tj = 1``
    (one integration) or ``t - j + 1`` (two) for ``j <= t``. Each entry is summed in the same order
    whichever entries are computed, so a window and a single value agree bit for bit."""
    out = wp.vec3(0.0)
    if g.integrations == 0:
        for i in range(first, 3):
            if k - 2 + i >= 0:
                out[i] = _white(g, b, s, k - 2 + i, d)
        return out
    for j in range(k + 1):
        w = _white(g, b, s, j, d)
        for i in range(first, 3):
            t = k - 2 + i
            if j <= t:
                c = wp.float32(1.0)
                if g.integrations == 2:
                    c = wp.float32(t - j + 1)
                out[i] = out[i] + c * w
    for i in range(first, 3):
        n = wp.float32(k - 1 + i)  # t + 1 terms
        if g.integrations == 2:
            n = n * (n + 1.0) * (2.0 * n + 1.0) / 6.0  # sum of their squared weights, 1^2 + ... + (t + 1)^2
        if n > 0.0:
            out[i] = out[i] / wp.sqrt(n)
    return out


@wp.func
def _place(g: GaussianDraw, b: int, s: int, k: int, d: int, noise: float) -> float:
    """Sample ``s`` at step ``k`` from its unit noise: around ``mu`` for ``s < n_main``, else around
    the RL rollout; a group's first is its mean itself with ``include_mean``."""
    n = noise
    if g.include_mean != 0 and (s == 0 or s == g.n_main):
        n = 0.0
    if s < g.n_main:
        return g.mu[b, k, d] + g.sigma[b, k, d] * n
    return g.mu_rl[b, k, d] + g.sigma_rl * n


@wp.func
def draw_sample(g: GaussianDraw, b: int, s: int, k: int, d: int) -> float:
    """Sample ``s`` of robot ``b`` at step ``k``, coordinate ``d``, from counter-based draws, so that
    any kernel can draw the values it reads (and get the same ones)."""
    return _place(g, b, s, k, d, _unit_noise3(g, b, s, k, d, 2)[2])


@wp.func
def draw_window(g: GaussianDraw, b: int, s: int, k: int, d: int) -> wp.vec3:
    """The samples of steps ``k - 2``, ``k - 1`` and ``k`` (0 for negative steps), equal to
    :func:`draw_sample`'s, from one pass over the white draws."""
    noise = _unit_noise3(g, b, s, k, d, 0)
    out = wp.vec3(0.0)
    for i in range(3):
        if k - 2 + i >= 0:
            out[i] = _place(g, b, s, k - 2 + i, d, noise[i])
    return out


@wp.kernel(enable_backward=False)
def sample_kernel(
    g: GaussianDraw,
    # outputs
    samples_out: wp.array4d[float],
):
    """``samples[b, s, k, d]`` of draw ``g`` (:func:`draw_sample`)."""
    b, s, k, d = wp.tid()
    samples_out[b, s, k, d] = draw_sample(g, b, s, k, d)


@wp.kernel(enable_backward=False)
def advance_seed_kernel(
    by: int,
    # outputs
    seed_out: wp.array[int],
):
    seed_out[0] = seed_out[0] + by


@wp.kernel(enable_backward=False)
def elite_rank_kernel(
    returns_in: wp.array2d[float],
    iteration: int,
    # outputs
    elite_out: wp.array2d[int],
    best_out: wp.array2d[float],
):
    """Rank of each sample by return (ties by index); the top ``E`` go to ``elite_out[b, rank]``
    (best first), the best return to ``best_out[b, iteration]``."""
    b, s = wp.tid()
    r = returns_in[b, s]
    rank = wp.int32(0)
    for j in range(returns_in.shape[1]):
        rj = returns_in[b, j]
        if rj > r or (rj == r and j < s):
            rank += 1
    if rank < elite_out.shape[1]:
        elite_out[b, rank] = s
    if rank == 0:
        best_out[b, iteration] = r


@wp.kernel(enable_backward=False)
def elite_rank_split_kernel(
    returns_in: wp.array2d[float],
    iteration: int,
    lanes: int,
    # outputs
    elite_out: wp.array2d[int],
    best_out: wp.array2d[float],
):
    """:func:`elite_rank_kernel` with ``lanes`` threads (one block) per sample, each counting a
    strided slice of the other samples."""
    b, s, lane = wp.tid()
    r = returns_in[b, s]
    part = wp.int32(0)
    j = lane
    while j < returns_in.shape[1]:
        rj = returns_in[b, j]
        if rj > r or (rj == r and j < s):
            part += 1
        j += lanes
    rank = wp.tile_extract(wp.tile_sum(wp.tile(part)), 0)
    if lane == 0:
        if rank < elite_out.shape[1]:
            elite_out[b, rank] = s
        if rank == 0:
            best_out[b, iteration] = r


ELITE_LANES = 32
"""Threads sharing one robot's elite weights on CUDA (each weighs a strided slice of the elites,
then the block sums them; one thread walking them serially is latency-bound); 1 on the CPU."""


@wp.func
def _elite_weight(returns_in: wp.array2d[float], elite_in: wp.array2d[int], b: int, e: int, best: float,
                  temperature: float, mppi: int):  # fmt: skip
    if mppi != 0:
        return wp.exp((returns_in[b, elite_in[b, e]] - best) / temperature)
    return 1.0


@wp.kernel(enable_backward=False)
def elite_weights_kernel(
    returns_in: wp.array2d[float],
    elite_in: wp.array2d[int],
    temperature: float,
    mppi: int,
    lanes: int,
    # outputs
    weights_out: wp.array2d[float],
):
    """Uniform weights over the elites, or MPPI weights ``exp((R - R_best) / temperature)``,
    normalised; one block of ``lanes`` threads per robot."""
    b, lane = wp.tid()
    n_e = elite_in.shape[1]
    best = returns_in[b, elite_in[b, 0]]
    part = wp.float32(0.0)
    e = lane
    while e < n_e:
        part += _elite_weight(returns_in, elite_in, b, e, best, temperature, mppi)
        e += lanes
    total = wp.tile_extract(wp.tile_sum(wp.tile(part)), 0)
    e = lane
    while e < n_e:
        weights_out[b, e] = _elite_weight(returns_in, elite_in, b, e, best, temperature, mppi) / total
        e += lanes


@wp.kernel(enable_backward=False)
def refit_kernel(
    samples_in: wp.array4d[float],
    elite_in: wp.array2d[int],
    weights_in: wp.array2d[float],
    momentum: float,
    sigma_min: float,
    sigma_max: float,
    # outputs
    mu_out: wp.array3d[float],
    sigma_out: wp.array3d[float],
):
    """Weighted Gaussian fit to the elites, blended in: ``mu = beta mu_elite + (1 - beta) mu``
    (same for sigma, then clipped to [sigma_min, sigma_max])."""
    b, k, d = wp.tid()
    n_e = elite_in.shape[1]
    m = wp.float32(0.0)
    for e in range(n_e):
        m += weights_in[b, e] * samples_in[b, elite_in[b, e], k, d]
    var = wp.float32(0.0)
    for e in range(n_e):
        x = samples_in[b, elite_in[b, e], k, d] - m
        var += weights_in[b, e] * x * x
    mu_out[b, k, d] = momentum * m + (1.0 - momentum) * mu_out[b, k, d]
    sig = momentum * wp.sqrt(var) + (1.0 - momentum) * sigma_out[b, k, d]
    sigma_out[b, k, d] = wp.clamp(sig, sigma_min, sigma_max)


@wp.kernel(enable_backward=False)
def refit_elites_split_kernel(
    samples_in: wp.array4d[float],
    returns_in: wp.array2d[float],
    elite_in: wp.array2d[int],
    temperature: float,
    mppi: int,
    momentum: float,
    sigma_min: float,
    sigma_max: float,
    lanes: int,
    # outputs
    weights_out: wp.array2d[float],
    mu_out: wp.array3d[float],
    sigma_out: wp.array3d[float],
):
    """:func:`elite_weights_kernel` and :func:`refit_kernel` in one launch, with ``lanes`` threads
    (one block) per (robot, step, coordinate) each summing a strided slice of the elites: each block
    weighs the elites itself (the same sums in the
    same order as the weights kernel with as many lanes), the first block of each robot writes the
    weights."""
    b, k, d, lane = wp.tid()
    n_e = elite_in.shape[1]
    best = returns_in[b, elite_in[b, 0]]
    part = wp.float32(0.0)
    e = lane
    while e < n_e:
        part += _elite_weight(returns_in, elite_in, b, e, best, temperature, mppi)
        e += lanes
    total = wp.tile_extract(wp.tile_sum(wp.tile(part)), 0)
    part = wp.float32(0.0)
    e = lane
    while e < n_e:
        w = _elite_weight(returns_in, elite_in, b, e, best, temperature, mppi) / total
        part += w * samples_in[b, elite_in[b, e], k, d]
        if k == 0 and d == 0:
            weights_out[b, e] = w
        e += lanes
    m = wp.tile_extract(wp.tile_sum(wp.tile(part)), 0)
    part = wp.float32(0.0)
    e = lane
    while e < n_e:
        x = samples_in[b, elite_in[b, e], k, d] - m
        part += _elite_weight(returns_in, elite_in, b, e, best, temperature, mppi) / total * x * x
        e += lanes
    var = wp.tile_extract(wp.tile_sum(wp.tile(part)), 0)
    if lane == 0:
        mu_out[b, k, d] = momentum * m + (1.0 - momentum) * mu_out[b, k, d]
        sig = momentum * wp.sqrt(var) + (1.0 - momentum) * sigma_out[b, k, d]
        sigma_out[b, k, d] = wp.clamp(sig, sigma_min, sigma_max)


@wp.kernel(enable_backward=False)
def warm_start_kernel(
    mu_prev_in: wp.array3d[float],
    sigma_prev_in: wp.array3d[float],
    mu_rl_in: wp.array3d[float],
    has_prev_in: wp.array[int],
    alpha: float,
    sigma_rl: float,
    # outputs
    mu_out: wp.array3d[float],
    sigma_out: wp.array3d[float],
):
    """``(mu_0, sigma_0) = alpha (mu_prev, sigma_prev) + (1 - alpha)(mu_RL, sigma_RL)``; without a
    previous solution, ``(mu_RL, sigma_RL)``."""
    b, k, d = wp.tid()
    if has_prev_in[b] != 0:
        mu_out[b, k, d] = alpha * mu_prev_in[b, k, d] + (1.0 - alpha) * mu_rl_in[b, k, d]
        sigma_out[b, k, d] = alpha * sigma_prev_in[b, k, d] + (1.0 - alpha) * sigma_rl
    else:
        mu_out[b, k, d] = mu_rl_in[b, k, d]
        sigma_out[b, k, d] = sigma_rl


@wp.kernel(enable_backward=False)
def shift_kernel(
    mu_in: wp.array3d[float],
    sigma_in: wp.array3d[float],
    extrapolate: int,
    # outputs
    mu_prev_out: wp.array3d[float],
    sigma_prev_out: wp.array3d[float],
    has_prev_out: wp.array[int],
):
    """Receding-horizon shift of the solution by one step, kept for the next warm start; the new
    last step repeats the old one, or (``extrapolate``, for positions) continues it linearly."""
    b, k, d = wp.tid()
    n_h = mu_in.shape[1]
    if k < n_h - 1:
        mu_prev_out[b, k, d] = mu_in[b, k + 1, d]
        sigma_prev_out[b, k, d] = sigma_in[b, k + 1, d]
    else:
        last = mu_in[b, n_h - 1, d]
        if extrapolate != 0 and n_h > 1:
            last = 2.0 * last - mu_in[b, n_h - 2, d]
        mu_prev_out[b, k, d] = last
        sigma_prev_out[b, k, d] = sigma_in[b, n_h - 1, d]
    if k == 0 and d == 0:
        has_prev_out[b] = 1


# --------------------------------------------------------------------------------------------
# Launchers


def gaussian_draw(
    seed: wp.array[int],
    mu: wp.array3d[float],
    sigma: wp.array3d[float],
    mu_rl: wp.array3d[float],
    sigma_rl: float,
    n_main: int,
    include_mean: bool,
    n_samples: int,
    seed_offset: int = 0,
    integrations: int = 0,
) -> GaussianDraw:
    """The :class:`GaussianDraw` of ``n_samples`` samples per robot (the first ``n_main`` around
    ``mu``), with noise integrated ``integrations`` times along the horizon, checking the shapes."""
    if mu.ndim != 3 or sigma.shape != mu.shape or mu_rl.shape != mu.shape:
        raise ValueError(f"mu, sigma, mu_rl must be equal (B, H, D); got {mu.shape}, {sigma.shape}, {mu_rl.shape}")
    if seed.shape != (1,) or seed.dtype != wp.int32:
        raise ValueError(f"seed must be a (1,) int32 array, got {seed.shape} {seed.dtype.__name__}")
    if not 0 <= n_main <= n_samples:
        raise ValueError(f"n_main must be in [0, n_samples={n_samples}], got {n_main}")
    if integrations not in INTEGRATIONS:
        raise ValueError(f"integrations must be one of {INTEGRATIONS}, got {integrations!r}")
    g = GaussianDraw()
    g.seed, g.mu, g.sigma, g.mu_rl = seed, mu, sigma, mu_rl
    g.sigma_rl, g.n_main, g.n_samples = float(sigma_rl), int(n_main), int(n_samples)
    g.include_mean, g.seed_offset, g.integrations = int(include_mean), int(seed_offset), int(integrations)
    return g


def sample(
    seed: wp.array[int],
    mu: wp.array3d[float],
    sigma: wp.array3d[float],
    mu_rl: wp.array3d[float],
    sigma_rl: float,
    n_main: int,
    include_mean: bool,
    samples: wp.array4d[float],
    seed_offset: int = 0,
    advance: bool = True,
    integrations: int = 0,
) -> None:
    """Draw ``samples`` (B, S, H, D) from the device-side seed plus ``seed_offset`` (noise
    integrated ``integrations`` times along the horizon) and, with ``advance``, add one to the seed
    (graph-safe). A loop of N draws may pass offsets 0..N-1 without advancing and
    :func:`advance_seed` by N once: the same distinct seeds, N launches fewer."""
    b, s, h, d = samples.shape
    if mu.shape != (b, h, d):
        raise ValueError(f"mu, sigma, mu_rl must be {(b, h, d)}; got {mu.shape}, {sigma.shape}, {mu_rl.shape}")
    draw_samples(gaussian_draw(seed, mu, sigma, mu_rl, sigma_rl, n_main, include_mean, s, seed_offset, integrations),
                 samples)  # fmt: skip
    if advance:
        advance_seed(seed, 1)


def draw_samples(g: GaussianDraw, samples: wp.array4d[float]) -> None:
    """``samples`` (B, S, H, D) of draw ``g`` (the seed is left alone)."""
    b, s, h, d = samples.shape
    if g.mu.shape != (b, h, d) or g.n_samples != s:
        raise ValueError(f"samples {samples.shape} do not match the draw's {g.n_samples} samples of {g.mu.shape}")
    wp.launch(sample_kernel, dim=samples.shape, inputs=[g], outputs=[samples], device=samples.device)


def advance_seed(seed: wp.array[int], by: int) -> None:
    """``seed[0] += by`` on the device (graph-safe)."""
    wp.launch(advance_seed_kernel, dim=1, inputs=[int(by)], outputs=[seed], device=seed.device)


def rank_elites(
    returns: wp.array2d[float],
    iteration: int,
    elite: wp.array2d[int],
    best: wp.array2d[float],
    split: int | None = None,
) -> None:
    """Top-``E`` samples by return into ``elite`` (B, E), best first (ties by index); the best
    return of this iteration into ``best[:, iteration]``. ``split``: lanes per sample (0: a
    thread per sample; default :func:`split_lanes`)."""
    b, s = returns.shape
    if elite.shape[0] != b or elite.shape[1] > s:
        raise ValueError(f"elite must be (B={b}, E<={s}); got {elite.shape}")
    lanes = split_lanes(b * s, returns.device) if split is None else int(split)
    if lanes > 0:
        wp.launch(elite_rank_split_kernel, dim=(b, s, lanes), inputs=[returns, int(iteration), lanes],
                  outputs=[elite, best], block_dim=lanes, device=returns.device)  # fmt: skip
    else:
        wp.launch(elite_rank_kernel, dim=(b, s), inputs=[returns, int(iteration)], outputs=[elite, best],
                  device=returns.device)  # fmt: skip


def elite_weights(
    returns: wp.array2d[float], elite: wp.array2d[int], temperature: float, mppi: bool, weights: wp.array2d[float]
) -> None:
    """Normalised weights (B, E) of the ranked elites: uniform, or MPPI's
    ``exp((R - R_best) / temperature)``."""
    if weights.shape != elite.shape:
        raise ValueError(f"weights must have the elites' shape {elite.shape}, got {weights.shape}")
    lanes = ELITE_LANES if returns.device.is_cuda else 1
    wp.launch(elite_weights_kernel, dim=(elite.shape[0], lanes),
              inputs=[returns, elite, float(temperature), int(mppi), lanes], outputs=[weights], block_dim=lanes,
              device=returns.device)  # fmt: skip


def refit(
    samples: wp.array4d[float],
    elite: wp.array2d[int],
    weights: wp.array2d[float],
    momentum: float,
    sigma_min: float,
    sigma_max: float,
    mu: wp.array3d[float],
    sigma: wp.array3d[float],
) -> None:
    """Blend the elites' weighted Gaussian into (mu, sigma), in place, a thread per (robot, step,
    coordinate)."""
    wp.launch(refit_kernel, dim=mu.shape,
              inputs=[samples, elite, weights, float(momentum), float(sigma_min), float(sigma_max)],
              outputs=[mu, sigma], device=mu.device)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class RefitSettings:
    """How ranked elites become the next (mu, sigma)."""

    temperature: float
    """MPPI temperature of the weights ``exp((R - R_best) / temperature)``."""
    mppi: bool
    """MPPI weights; otherwise uniform over the elites."""
    momentum: float
    """``beta`` of ``mu = beta mu_elite + (1 - beta) mu`` (and sigma)."""
    sigma_min: float
    sigma_max: float
    """Bounds sigma is clipped to."""


def refit_elites(
    samples: wp.array4d[float],
    returns: wp.array2d[float],
    elite: wp.array2d[int],
    fit: RefitSettings,
    weights: wp.array2d[float],
    mu: wp.array3d[float],
    sigma: wp.array3d[float],
    split: int | None = None,
) -> None:
    """:func:`elite_weights` (into ``weights``) and :func:`refit` of the ranked ``elite``: one
    launch where the refit splits its items over lanes (``split``, default :func:`split_lanes`),
    else the two launches."""
    lanes = split_lanes(mu.size, mu.device) if split is None else int(split)
    if lanes == 0:
        elite_weights(returns, elite, fit.temperature, fit.mppi, weights)
        refit(samples, elite, weights, fit.momentum, fit.sigma_min, fit.sigma_max, mu, sigma)
        return
    if weights.shape != elite.shape:
        raise ValueError(f"weights must have the elites' shape {elite.shape}, got {weights.shape}")
    b, h, d = mu.shape
    wp.launch(refit_elites_split_kernel, dim=(b, h, d, lanes),
              inputs=[samples, returns, elite, float(fit.temperature), int(fit.mppi), float(fit.momentum)]
              + [float(fit.sigma_min), float(fit.sigma_max), lanes],
              outputs=[weights, mu, sigma], block_dim=lanes, device=mu.device)  # fmt: skip


SPLIT_BELOW = 1 << 14
"""Items (robot x sample for the rank, robot x step x coordinate for the refit) under which each
gets :data:`ELITE_LANES` threads on CUDA: with fewer items than about one per eight CUDA cores of an
H100 (132 SMs x 128), a thread per item leaves the GPU idle and its serial loop (over the S samples
or the elites, a dependent load each) is the latency (measured: docs/planner_results.md)."""


def split_lanes(items: int, device) -> int:
    """Lanes per item of the rank and refit launches: :data:`ELITE_LANES` below
    :data:`SPLIT_BELOW` items on CUDA, else 0 (a thread per item; always on the CPU)."""
    return ELITE_LANES if wp.get_device(device).is_cuda and items < SPLIT_BELOW else 0


def warm_start(
    mu_prev: wp.array3d[float],
    sigma_prev: wp.array3d[float],
    mu_rl: wp.array3d[float],
    has_prev: wp.array[int],
    alpha: float,
    sigma_rl: float,
    mu: wp.array3d[float],
    sigma: wp.array3d[float],
) -> None:
    """Initial (mu, sigma) of a control step from the previous solution and the RL rollout."""
    wp.launch(
        warm_start_kernel,
        dim=mu.shape,
        inputs=[mu_prev, sigma_prev, mu_rl, has_prev, float(alpha), float(sigma_rl)],
        outputs=[mu, sigma],
        device=mu.device,
    )


def shift(
    mu: wp.array3d[float],
    sigma: wp.array3d[float],
    extrapolate: bool,
    mu_prev: wp.array3d[float],
    sigma_prev: wp.array3d[float],
    has_prev: wp.array[int],
) -> None:
    """Store the one-step-shifted solution for the next control step."""
    wp.launch(
        shift_kernel,
        dim=mu.shape,
        inputs=[mu, sigma, int(extrapolate)],
        outputs=[mu_prev, sigma_prev, has_prev],
        device=mu.device,
    )
