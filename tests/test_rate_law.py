"""jaxgran.analysis.rate_law: the laws f(v) fitted over packings, on data drawn from
known laws; the error bars' coverage over many truths."""
import numpy as np

from jaxgran.analysis import rate_law as RL

D_MM = 0.2
RATES = np.array([1, 1.5, 2, 3, 4, 6, 8, 11, 16, 30, 60, 120.0])
SEEDS = np.arange(4)


def _draw(rng, lam, fs, sigma=0.1, name="crossover"):
    v = np.repeat(RATES, len(SEEDS))
    seeds = np.tile(SEEDS, len(RATES))
    f = RL.law(name, v, D_MM, [lam, fs] if name != "linear" else [lam])
    return v, f * np.exp(sigma * rng.standard_normal(len(v))), seeds


def test_laws_at_their_limits():
    v = np.array([1e-3, 1e6])
    f = RL.law("crossover", v, D_MM, [1.5, 70.0])
    np.testing.assert_allclose(f[0], 1e-3 / (1.5 * D_MM), rtol=1e-4)
    np.testing.assert_allclose(f[1], 70.0, rtol=1e-4)
    np.testing.assert_allclose(RL.law("broken", [1.5 * D_MM * 70.0], D_MM, [1.5, 70.0]), 70.0)


def test_the_crossover_is_recovered_and_preferred():
    rng = np.random.default_rng(0)
    v, f, seeds = _draw(rng, 1.5, 70.0)
    fits = {n: RL.fit_law(n, v, f, D_MM, packing=seeds, n_boot=200) for n in RL.LAWS}
    cx = fits["crossover"]
    lam, fs = cx["params"]
    assert abs(lam - 1.5) < 3 * cx["se"][0] and abs(fs - 70.0) < 3 * cx["se"][1]
    assert cx["boot_lo"][0] < lam < cx["boot_hi"][0]
    np.testing.assert_allclose(cx["v_c_mm_s"], lam * D_MM * fs)
    assert cx["aic"] < fits["linear"]["aic"] - 10 and cx["aic"] < fits["constant"]["aic"] - 10
    # linear data: the linear law is not beaten by more than the AIC's
    # penalty of the crossover's extra parameter.
    v, f, seeds = _draw(rng, 1.2, None, name="linear")
    lin = RL.fit_law("linear", v, f, D_MM)
    assert abs(lin["params"][0] - 1.2) < 3 * lin["se"][0]
    assert RL.fit_law("constant", v, f, D_MM)["aic"] > lin["aic"] + 10
    # A crossover nests the line (f_s -> infinity): on linear data it may
    # fit a little better, by less than a likelihood-ratio chi^2_1 of 6
    # (p 1.4 %) beyond its extra parameter's penalty of 2.
    assert RL.fit_law("crossover", v, f, D_MM)["aic"] > lin["aic"] - 4


def test_the_crossover_error_bars_cover_their_truths():
    """200 truths drawn over the box lambda in [0.7, 2.5] d, f_s in
    [40, 120] Hz, noise 10 % per point: the Jacobian's one-sigma interval
    covers the true lambda and f_s in 68 % +- 8 % of them (three binomial
    standard deviations of 3.3 %)."""
    rng = np.random.default_rng(1)
    hit = np.zeros(2)
    n = 200
    for _ in range(n):
        lam, fs = rng.uniform(0.7, 2.5), rng.uniform(40.0, 120.0)
        v, f, seeds = _draw(rng, lam, fs)
        fit = RL.fit_law("crossover", v, f, D_MM, n_boot=0)
        hit += np.abs(np.array(fit["params"]) - [lam, fs]) < np.array(fit["se"])
    cover = hit / n
    assert np.all(np.abs(cover - 0.683) < 0.08), cover


def test_rate_summary_counts_and_means():
    rows = [dict(preset="p", velocity_mm_s=4.0, seed=s, d_cm=0.02, periodic=s < 3,
                 centroid_hz=10.0 + s, q=3.0 + s, q_lower=2.0, resolved=s != 1, prominence=5.0,
                 signal_kind="resonance", short=False) for s in range(4)]
    (r,) = RL.rate_summary(rows)
    assert r["n"] == 4 and r["n_periodic"] == 3
    np.testing.assert_allclose(r["centroid_mean_hz"], 11.0)
    np.testing.assert_allclose(r["centroid_se_hz"], 1.0 / np.sqrt(3))
    np.testing.assert_allclose(r["period_d_mean"], np.mean([4.0 / (f * 0.2) for f in (10, 11, 12)]))
    assert r["kinds"] == {"resonance": 4}
    assert r["n_resolved"] == 2 and r["q_median"] == 4.0        # seeds 0 and 2: Q 3 and 5
