"""The emulator posterior (calibration.emulator) on exact models: the GP
reproduces a known function between its points, and NUTS on it returns the
posterior that a linear-Gaussian model has in closed form."""
import numpy as np
import pytest

from jaxgran.calibration.emulator import fit_gp, posterior_samples

A = np.array([[0.01, 1.00, -0.37],
              [0.61, 0.01, 0.51],
              [0.52, 0.08, 0.60],
              [0.46, 0.05, 0.59]])
C = np.array([-9.9, 7.6, 7.8, 8.1])


def test_gp_interpolates_a_power_law_with_a_bend():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (40, 3))

    def f(x):
        return x @ A[1] + C[1] + 0.05 * np.sin(2 * x[..., 0])
    gp = fit_gp(X, f(X), np.full(40, 1e-8))
    Xt = rng.uniform(-0.8, 0.8, (20, 3))
    pred = np.array([[float(v) for v in gp.predict(x)] for x in Xt])
    err = np.abs(pred[:, 0] - f(Xt))
    assert err.max() < 5e-3, err.max()
    # Its variance is small inside the points and larger far out.
    far = float(gp.predict(np.array([4.0, 4.0, 4.0]))[1])
    assert pred[:, 1].max() < far


def test_nuts_on_the_emulator_gives_the_exact_linear_gaussian_posterior():
    """Statistics linear in log theta, the GPs trained on them without noise:
    the posterior of a flat prior over a box much wider than it is
    N(S A^T T^-1 (t - c), S), S = (A^T T^-1 A)^-1, in closed form."""
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (30, 3))
    gps = [fit_gp(X, X @ a + c, np.full(30, 1e-8)) for a, c in zip(A, C)]
    tau = np.array([0.04, 0.03, 0.03, 0.03])
    x_true = np.array([0.3, -0.2, 0.1])
    t = A @ x_true + C + tau * rng.normal(size=4)
    Ti = np.diag(1 / tau ** 2)
    S = np.linalg.inv(A.T @ Ti @ A)
    mean = S @ A.T @ Ti @ (t - C)
    s = posterior_samples(gps, t, tau ** 2, np.full(3, -3.0), np.full(3, 3.0),
                          num_warmup=400, num_samples=1500, seed=0)
    x = s["x"]
    sd = np.sqrt(np.diag(S))
    assert np.all(s["r_hat"] < 1.05) and np.all(s["n_eff"] > 300), (s["r_hat"], s["n_eff"])
    # Monte Carlo error of the mean ~ sd / sqrt(n_eff) < 0.06 sd.
    np.testing.assert_array_less(np.abs(x.mean(0) - mean) / sd, 0.2)
    np.testing.assert_allclose(np.std(x, 0) / sd, 1.0, atol=0.15)
    corr = np.corrcoef(x.T)
    exact = S / np.outer(sd, sd)
    np.testing.assert_allclose(corr, exact, atol=0.1)
