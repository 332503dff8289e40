"""jaxgran.analysis.spectra: spectra (PSD, red noise, peak test) and snapshot profiles."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.analysis import spectra as A

DT = 1e-3          # s
T = 2048
DF = 1.0 / (T * DT)


def ar1(rng_or_seeds, r, n=T, shape=()):
    """AR(1) x_t = r x_{t-1} + e_t, unit innovations, stationary start."""
    rng = np.random.default_rng(rng_or_seeds)
    e = rng.standard_normal(shape + (n,))
    x = np.empty_like(e)
    x[..., 0] = e[..., 0] / math.sqrt(1 - r * r)
    for t in range(1, n):
        x[..., t] = r * x[..., t - 1] + e[..., t]
    return x


def sine(f, amp=1.0, phase=0.3, n=T):
    t = jnp.arange(n) * DT
    return amp * jnp.sin(2 * jnp.pi * f * t + phase)


# ---------------------------------------------------------------- spectra

@pytest.mark.parametrize("f0", [37.3, 101.0, 250.26])
def test_psd_sinusoid_peak(f0):
    freqs, p = jax.jit(A.psd)(sine(f0) + 0.01 * jnp.arange(T) * DT, DT)   # with a trend
    assert freqs.shape == p.shape == (T // 2 + 1,)
    assert abs(float(freqs[jnp.argmax(p)]) - f0) <= DF


@pytest.mark.parametrize("window,detrend,n", [("hann", "linear", T), ("hann", "mean", T - 1),
                                              ("boxcar", "linear", T - 1)])
def test_psd_parseval(window, detrend, n):
    x = jnp.asarray(ar1(1, 0.6, n=n)) + 3.0 + 0.5 * jnp.arange(n) / n
    freqs, p = jax.jit(lambda s: A.psd(s, DT, window=window, detrend=detrend))(x)
    w = np.sin(np.pi * np.arange(n) / (n - 1)) ** 2 if window == "hann" else np.ones(n)
    xd = np.asarray(A.detrend(x, detrend))
    var = np.var(w * xd)
    df = float(freqs[1] - freqs[0])
    assert np.isclose(df, 1.0 / (n * DT))
    assert float(p[0]) < 1e-12 * float(jnp.max(p))
    np.testing.assert_allclose(float(jnp.sum(p) * df), var, rtol=1e-10)


def test_ar1_coefficient_within_3_se():
    for seed, r in [(0, 0.0), (1, 0.5), (2, 0.9)]:
        x = ar1(seed, r, n=4096)
        rh = float(A.ar1_coefficient(jnp.asarray(x)))
        se = math.sqrt((1 - r * r) / x.size)
        assert abs(rh - r) < 3 * se, (r, rh, se)


def test_red_noise_background_shape_and_variance():
    r = 0.8
    x = jnp.asarray(ar1(3, r))
    freqs, p = jax.jit(A.psd)(x, DT)
    bg = jax.jit(A.red_noise_background)(freqs, p, DT, A.ar1_coefficient(x))
    df = float(freqs[1])
    np.testing.assert_allclose(float(jnp.sum(bg[1:]) * df), float(jnp.sum(p[1:]) * df),
                               rtol=1e-10)
    # band-averaged periodogram follows the AR(1) shape
    band = np.asarray(p[1:]).reshape(-1, 64)[:, :].mean(1)[:15]
    bb = np.asarray(bg[1:]).reshape(-1, 64).mean(1)[:15]
    assert np.all(np.abs(np.log(band / bb)) < 0.5)
    # r from the spectrum itself (Wiener-Khinchin) is close
    bg2 = jax.jit(A.red_noise_background)(freqs, p, DT)
    assert np.allclose(np.asarray(bg2[1:]), np.asarray(bg[1:]), rtol=0.1)


def test_peak_threshold_sidak():
    assert np.isclose(float(A.peak_threshold(0.99, 1)), -math.log(0.01))
    m = 1000
    assert np.isclose(float(A.peak_threshold(0.99, m)), -math.log(1 - 0.99 ** (1 / m)))


def test_characteristic_peak_100_trials():
    seeds_noise = ar1(42, 0.7, shape=(100,))
    f0 = 123.4
    peak = jax.jit(jax.vmap(lambda s: A.characteristic_peak(s, DT, fmin=2.0)))
    red = peak(jnp.asarray(seeds_noise))
    assert int(jnp.sum(~red["periodic"])) >= 95
    sig = peak(jnp.asarray(seeds_noise) + sine(f0, amp=1.5)[None])
    assert int(jnp.sum(sig["periodic"])) >= 95
    assert np.all(np.abs(np.asarray(sig["frequency"])[np.asarray(sig["periodic"])] - f0)
                  <= DF)
    assert np.all(np.asarray(sig["ratio"]) > 0)


def test_ratio_candidate_keeps_its_size_and_finds_a_peak_above_a_weak_background():
    """candidate="ratio" tests the ordinate that stands highest above the
    AR(1) background with the same Sidak threshold: on 200 strongly red
    AR(1) records it rejects at 99 % in at most 6 (an expected 2; 6 is the
    binomial 0.5 % tail); a weak sinusoid high in the spectrum, where the
    red background is low, is found in >= 95 of 100 records by it and in
    none by the largest-ordinate rule, whose candidate stays in the red
    power at low frequency."""
    noise = jnp.asarray(ar1(11, 0.95, shape=(200,)))
    ratio = jax.jit(jax.vmap(lambda s: A.characteristic_peak(s, DT, fmin=2.0,
                                                             candidate="ratio")))
    assert int(jnp.sum(ratio(noise)["periodic"])) <= 6
    f0 = 301.7
    sig = noise[:100] + sine(f0, amp=0.4)[None]
    by_ratio = ratio(sig)
    by_ordinate = jax.jit(jax.vmap(lambda s: A.characteristic_peak(s, DT, fmin=2.0)))(sig)
    assert int(jnp.sum(by_ratio["periodic"])) >= 95
    assert np.all(np.abs(np.asarray(by_ratio["frequency"])[np.asarray(by_ratio["periodic"])]
                         - f0) <= DF)
    assert int(jnp.sum(by_ordinate["periodic"])) == 0
    with pytest.raises(ValueError, match="candidate"):
        A.characteristic_peak(noise[0], DT, candidate="largest")


def test_soft_peak_frequency_and_gradient():
    noise = jnp.asarray(ar1(7, 0.5)) * 0.1

    @jax.jit
    def fsoft(f):
        return A.soft_peak_frequency(sine(f) + noise, DT, fmin=2.0)

    for f0 in (60.0, 60.2, 150.7):
        assert abs(float(fsoft(f0)) - f0) < 0.5 * DF
    grad = jax.jit(jax.grad(fsoft))
    h = 0.02
    for f0 in np.linspace(60.0, 60.0 + DF, 5):
        g = float(grad(f0))
        assert np.isfinite(g) and 0.3 < g < 3.0, (f0, g)
        fd = (float(fsoft(f0 + h)) - float(fsoft(f0 - h))) / (2 * h)
        assert np.isclose(g, fd, rtol=0.05, atol=0.02), (f0, g, fd)
    gw = jax.jit(jax.grad(lambda f: A.soft_peak_frequency(sine(f) + noise, DT, whiten=True)))(60.2)
    assert np.isfinite(float(gw)) and float(gw) > 0.0


def test_jit_vmap_batch_matches_single():
    xs = jnp.stack([sine(40.0) + jnp.asarray(ar1(s, 0.6)) for s in range(3)])
    fns = {
        "psd": lambda s: A.psd(s, DT)[1],
        "peak": lambda s: A.characteristic_peak(s, DT),
        "soft": lambda s: A.soft_peak_frequency(s, DT),
    }
    for name, fn in fns.items():
        batched = jax.jit(jax.vmap(fn))(xs)
        one = jax.jit(fn)
        for i in range(3):
            single = one(xs[i])
            jax.tree_util.tree_map(
                lambda b, s: np.testing.assert_allclose(np.asarray(b)[i], np.asarray(s),
                                                        rtol=1e-10, atol=1e-12),
                batched, single)
    # dt traced under vmap too
    dts = jnp.array([DT, 2 * DT, 0.5 * DT])
    fb = jax.jit(jax.vmap(lambda s, d: A.characteristic_peak(s, d)["frequency"]))(xs, dts)
    np.testing.assert_allclose(np.asarray(fb), [40.0 * (DT / d) for d in np.asarray(dts)],
                               atol=1.0 / (T * float(dts.min())))


# ---------------------------------------------------------------- profiles

D = 0.02           # cm
SP = math.sqrt(3) / 2


def layered_points(seed, n_layers=8, n_x=40, S=20, y_top=15.0, jitter=0.04):
    """Hexagonal layers (centres at d/2 + k sqrt(3)/2 d) up to layer n_layers,
    then a uniform disordered region up to y_top (units of d) with the same
    areal density; NaN padding in the last slots."""
    rng = np.random.default_rng(seed)
    yl = 0.5 + SP * np.arange(n_layers)
    lay = np.repeat(yl, n_x)[None, :] + jitter * rng.standard_normal((S, n_layers * n_x))
    y0 = yl[-1] + 0.5
    n_u = int(round((y_top - y0) / SP * n_x))
    uni = rng.uniform(y0, y_top, (S, n_u))
    pad = np.full((S, 5), np.nan)
    return np.concatenate([lay, uni, pad], axis=1) * D, yl


def test_density_profile_counts_and_mask():
    y = jnp.array([[0.05, 0.15, 0.15, np.nan, 0.95], [0.05, 0.25, 5.0, -1.0, 0.15]]) * D
    mask = jnp.array([[True, True, False, True, True], [True] * 5])
    c, rho = A.density_profile(y, D, 1.0 * D, bin_width=0.1, mask=mask)
    assert c.shape == (10,)
    np.testing.assert_allclose(np.asarray(c), 0.05 + 0.1 * np.arange(10))
    counts = np.asarray(rho) * 0.1 * 2
    np.testing.assert_allclose(counts, [2, 2, 1, 0, 0, 0, 0, 0, 0, 1])


def test_density_profile_layer_spacing_and_layering_height():
    y, yl = layered_points(0)
    dens = jax.jit(lambda yy: A.density_profile(yy, D, 16 * D, bin_width=0.05))
    layer = jax.jit(lambda p: A.layering_height(c, p, D, bin_width=0.05))
    c, rho = dens(jnp.asarray(y))
    assert np.isclose(float(jnp.sum(rho) * 0.05), np.isfinite(y).sum() / y.shape[0])
    # layer spacing: from the autocorrelation of the layered part
    r = np.asarray(rho)[np.asarray(c) < yl[-1] + 0.3]
    r = r - r.mean()
    ac = np.correlate(r, r, "full")[r.size - 1:]
    lag0 = int(0.5 / 0.05)
    spacing = (lag0 + np.argmax(ac[lag0:int(1.3 / 0.05)])) * 0.05
    assert abs(spacing - SP) <= 0.05
    lh = layer(rho)
    assert abs(float(lh["height"]) - yl[-1]) <= 0.05 + 1e-9
    assert int(lh["n_layers"]) == len(yl)
    assert np.isclose(float(lh["height_cm"]), float(lh["height"]) * D)
    # a shorter layered zone, vmapped over a batch of profiles
    y2, yl2 = layered_points(1, n_layers=4)
    rhos = jnp.stack([rho, dens(jnp.asarray(y2))[1]])
    hb = jax.jit(jax.vmap(lambda p: layer(p)["height"]))(rhos)
    np.testing.assert_allclose(np.asarray(hb), [yl[-1], yl2[-1]], atol=0.05 + 1e-9)
    # no layering at all -> the first (noise) peak only, or nothing
    flat = layer(jnp.zeros_like(rho))
    assert float(flat["height"]) == 0.0 and int(flat["n_layers"]) == 0


def test_velocity_profile_and_shear_band_width():
    rng = np.random.default_rng(5)
    S, n, v = 10, 4000, 0.8
    ya, yb = 5.0, 13.0
    y = rng.uniform(0, 20.0, (S, n))
    vx = v * np.clip((y - ya) / (yb - ya), 0, 1) + 0.01 * rng.standard_normal((S, n))
    y[:, -3:] = np.nan
    vx[:, -3:] = np.nan
    c, m, sd = jax.jit(lambda a, b: A.velocity_profile(a, b, D, 20 * D, bin_width=0.5))(
        jnp.asarray(y * D), jnp.asarray(vx))
    sbw = jax.jit(A.shear_band_width)
    assert c.shape == m.shape == sd.shape == (40,)
    inside = (np.asarray(c) > ya + 0.5) & (np.asarray(c) < yb - 0.5)
    np.testing.assert_allclose(np.asarray(m)[inside],
                               v * (np.asarray(c)[inside] - ya) / (yb - ya), atol=0.01)
    assert np.all(np.asarray(sd)[np.asarray(c) < ya - 0.5] < 0.02)
    w = float(sbw(c, m, v))
    assert abs(w - 0.8 * (yb - ya)) <= 0.5
    assert abs(w - 0.8 * (yb - ya)) <= 0.05
    # empty bins are NaN; a profile that never reaches 90% has no width
    _, m2, _ = jax.jit(lambda a, b: A.velocity_profile(a, b, D, 25 * D))(
        jnp.asarray(y * D), jnp.asarray(vx))
    assert np.all(np.isnan(np.asarray(m2)[-10:]))
    assert np.isnan(float(sbw(c, m * 0.5, v)))
    # jit + vmap over a batch of profiles
    ms = jnp.stack([m, jnp.asarray(v * np.clip((np.asarray(c) - 2.0) / 4.0, 0, 1))])
    wb = jax.jit(jax.vmap(lambda p: A.shear_band_width(c, p, v)))(ms)
    np.testing.assert_allclose(np.asarray(wb), [w, 0.8 * 4.0], atol=1e-9)


# ---------------------------------------------------------------------------
# Frequency-vs-velocity fits (claims 6 and 7)
# ---------------------------------------------------------------------------

def test_linear_fit_exact_line_and_standard_errors():
    from jaxgran.analysis.report import linear_fit
    x = np.array([8.0, 16, 30, 60, 120])
    f = linear_fit(x, 0.25 * x + 1.5)
    assert f["slope"] == pytest.approx(0.25, rel=1e-14)
    assert f["intercept"] == pytest.approx(1.5, rel=1e-13)
    assert f["r2"] == pytest.approx(1.0, abs=1e-14)
    assert f["slope_se"] == pytest.approx(0.0, abs=1e-12)
    # Noisy: estimates and standard errors equal numpy's scaled covariance
    # (residual variance over n - 2), R^2 the squared correlation.
    rng = np.random.default_rng(0)
    x = np.linspace(8, 120, 7)
    y = 0.3 * x + 2 + rng.normal(0, 1, 7)
    f = linear_fit(x, y)
    p, c = np.polyfit(x, y, 1, cov=True)
    np.testing.assert_allclose([f["slope"], f["intercept"]], p, rtol=1e-12)
    np.testing.assert_allclose([f["slope_se"], f["intercept_se"]], np.sqrt(np.diag(c)), rtol=1e-10)
    assert f["r2"] == pytest.approx(np.corrcoef(x, y)[0, 1] ** 2, rel=1e-12)
    assert np.isnan(linear_fit([1.0, 2.0], [1.0, 3.0])["slope_se"])


def test_frequency_fits_select_periodic_systems_in_range():
    from jaxgran.analysis.report import frequency_fits

    def row(v, f, per, stopped=None):
        return dict(preset="p", velocity_mm_s=v, peak_frequency_hz=f, periodic=per,
                    stopped=stopped, n_blades=4, L_cm=0.8)
    res = {"systems": [row(0.2, 99.0, False), row(4, 50.0, True), row(8, 10.0, True),
                       row(16, 20.0, True), row(30, 37.5, True), row(60, 500.0, False),
                       row(120, 1.0, True, stopped="overlap")]}
    fit = frequency_fits(res)["p"]
    assert fit["velocities_periodic"] == [8, 16, 30]
    assert fit["periodic"]["slope"] == pytest.approx(1.25)
    assert fit["all_peaks"]["n"] == 4
    assert fit["blade_slope_hz_per_mm_s"] == pytest.approx(0.5)   # 4 blades / 8 mm


# ---------------------------------------------------------------------------
# Steadiness of the warm-up (analysis.steady.steady_report)
# ---------------------------------------------------------------------------

def _ar1(rng, n, r, sigma=1.0):
    e = rng.normal(0, sigma, n)
    x = np.empty(n)
    x[0] = e[0] / math.sqrt(1 - r * r)
    for i in range(1, n):
        x[i] = r * x[i - 1] + e[i]
    return x


def test_steady_report_accepts_correlated_stationary_noise_and_rejects_a_drift():
    from jaxgran.analysis.steady import steady_report
    rng = np.random.default_rng(1)
    n, r = 4000, 0.95
    accepted = 0
    for _ in range(40):
        sig = {"cover_force_x": 100 + _ar1(rng, n, r), "cover_height": 0.4 + 1e-4 * _ar1(rng, n, r)}
        accepted += steady_report(sig)["steady"]
    # 3 standard errors: a stationary AR(1) signal passes nearly always (the
    # uncorrected sqrt(var / w) rejected most of these).
    assert accepted >= 36
    drift = {"cover_force_x": 100 + _ar1(rng, n, r) + np.linspace(0, 20, n),
             "cover_height": 0.4 + 1e-4 * _ar1(rng, n, r)}
    assert not steady_report(drift)["steady"]
    sink = {"cover_force_x": 100 + _ar1(rng, n, r),
            "cover_height": 0.4 - np.linspace(0, 0.08, n)}      # the cover sinking by 20 %
    assert not steady_report(sink)["steady"]
    # A force that varies slower than the windows: not judged, not steady.
    slow = {"cover_force_x": 100 + _ar1(rng, 800, 0.9999, 0.01),
            "cover_height": 0.4 + 1e-4 * _ar1(rng, 800, r)}
    rep = steady_report(slow)
    assert rep["judged_each"] == [False] and not rep["steady"]
