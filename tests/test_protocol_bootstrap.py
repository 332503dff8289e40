"""The bootstrap of a protocol fit (calibration.protocol_bootstrap) against
exact results: the fit's iteration on a model whose least-squares point and
derivative are known in closed form, the spread's growth and the
persistent share read back from runs made with known ones, and the
bootstrap's spread against the estimator's exact sampling distribution.
No simulation: numpy only, seconds."""

import math

import numpy as np
import pytest

from jaxgran.calibration import protocol_bootstrap as PB


def _model(A, pool, *, persistent=1.0, exact=None, B=None):
    R, P = A.shape
    return PB.StatisticsModel(centre=np.zeros(P), log_s0=np.zeros(R), A=A,
                              B=np.zeros((R, P)) if B is None else B, pool=pool,
                              persistent=persistent,
                              exact=np.zeros(R, bool) if exact is None else np.asarray(exact))


LM = dict(iterations=60, max_step=0.5, tol=1e-12)


def test_model_fit_ends_at_the_exact_least_squares_point_with_the_exact_jacobian():
    """A square model (R = P), every deviation persistent and a constant
    spread: ``log mean_j s_j(x) = A x + log mean_j exp(d_j)`` exactly, so
    the fit's end point solves ``A x = L_T - L_U`` (``L`` the log of the
    mean of ``exp(d)`` over the target's and the members' packings); the
    common-random-number Jacobian of ``log s`` is A itself, and the exact
    (jacfwd) rows give the derivative of the mean, ``mean_j s_j A``."""
    rng = np.random.default_rng(1)
    A = np.array([[0.9, 0.2, 0.0], [0.1, 0.7, 0.3], [0.2, -0.1, 0.8]])
    model = _model(A, 0.05 * rng.normal(size=(3, 30)), exact=[True, False, False])
    t_mean, t_se, T = model.target(rng, 12)
    U = model.draw(rng, 6)
    x, sd, (r, J, m, se), runs = PB.model_fit(model, rng, t_mean, t_se, U, np.log([2, .5, 2]),
                                              np.full(3, -2.0), np.full(3, 2.0), **LM)
    L_T, L_U = np.log(T.mean(1)), np.log(np.exp(U).mean(1))      # T is s, U is log s
    np.testing.assert_allclose(x, np.linalg.solve(A, L_T - L_U), atol=1e-9)
    np.testing.assert_allclose(r, 0, atol=1e-7)
    w = np.sqrt(t_se ** 2 + se ** 2)
    np.testing.assert_allclose(J * w[:, None], m[:, None] * A, rtol=1e-9)
    # every program run is kept: the base runs of all rows, the differences of the sheared rows
    assert {len(rows) for _, rows, _ in runs} == {3, 2}


def test_model_fit_reaches_the_truth_from_every_start_without_noise():
    rng = np.random.default_rng(0)
    R = 7
    A = np.c_[rng.uniform(0.3, 1.0, R), rng.uniform(-0.5, 0.5, R), rng.uniform(0.2, 0.8, R)]
    model = _model(A, 1e-7 * rng.normal(size=(R, 40)), persistent=0.35)
    for s in np.log([(2, .5, 2), (.5, 2, .5), (2, 2, .5), (.5, .5, 2)]):
        x, *_ = PB.model_fit(model, rng, np.ones(R), np.full(R, 1e-7), model.draw(rng, 6), s,
                             np.full(3, -1.2), np.full(3, 1.2))
        # from log 2 off to the fit's stop: a step shorter than its tol, 5e-3
        np.testing.assert_allclose(x, 0, atol=1e-2)


def test_spread_growth_and_joined_runs_read_back_what_made_the_runs():
    """Runs whose members' log sd is ``0.1 exp(B x)`` exactly (two programs
    at each point, rows split between them): the least squares gives B back,
    and the joined runs give every row at every point."""
    rng = np.random.default_rng(2)
    R = 5
    B = rng.uniform(-1, 1, (R, 3))
    runs = []
    for _ in range(12):
        x = rng.uniform(-0.3, 0.3, 3)
        sd = 0.1 * np.exp(B @ x)
        s = 5 * np.exp(np.array([-1.0, 1.0, -1.0, 1.0]) * sd[:, None])  # log sd: sd * 2 / sqrt(3)
        runs += [(x, np.array([0]), s[:1]), (x, np.arange(1, R), s[1:])]
    np.testing.assert_allclose(PB.spread_growth(runs, np.zeros(3), R), B, atol=1e-10)
    joined = PB.joined_runs(runs, R)
    assert len(joined) == 12 and all(s.shape == (R, 4) for _, s in joined)
    np.testing.assert_array_equal(joined[3][1][1:], runs[7][2])


@pytest.mark.parametrize("rho", [0.0, 0.35, 0.8])
def test_persistent_share_reads_back_the_share_that_made_the_runs(rho):
    """Runs of 12 packings whose deviations keep a share rho (in variance)
    from one run to the next: the estimate from ``E[mean z^2] = (n - 1) / n
    (rho + (1 - rho) / E)`` is within 0.06 of the share that made them
    (over 200 draws of this set-up its mean is 0.000, 0.335 and 0.785 at
    these rho, its sd 0.001, 0.016 and 0.013: the bound is 3-4 sd from the
    mean)."""
    rng = np.random.default_rng(3)
    n, R, E = 12, 40, 60
    U = rng.normal(size=(R, n))
    runs = [(np.zeros(3), np.arange(R),
             np.exp(0.1 * (math.sqrt(rho) * U + math.sqrt(1 - rho) * rng.normal(size=(R, n)))))
            for _ in range(E)]
    assert abs(PB.persistent_share(runs, n) - rho) < 0.06


def test_bootstrap_spread_is_the_estimators_exact_sampling_spread():
    """On the square, fully persistent model the estimator's error is
    ``A^-1 (L_T - L_U)`` exactly (first test); its sd over 1e5 direct draws
    of target and member packings from the pool is the truth that the
    bootstrap's 300 refits estimate (their sd's own sampling error is about
    4 %; the bound is 15 %), and the basic interval's ends straddle the
    estimate."""
    rng = np.random.default_rng(4)
    A = np.array([[0.9, 0.2], [0.1, 0.7]])
    pool = np.exp(0.3 * rng.standard_t(4, size=(2, 36))) - 1          # heavy-tailed, skewed
    model = _model(A, pool)
    b = PB.bootstrap(model, start=np.log([2, .5]), lo=np.full(2, -2.0), hi=np.full(2, 2.0),
                     n_target=12, n_members=6, replicates=300, seed=5, **LM)
    d = np.random.default_rng(6)
    L = lambda n: np.log(np.exp(pool[:, d.integers(0, 36, (100000, n))]).mean(-1))  # noqa: E731
    exact = np.linalg.solve(A, L(12) - L(6)).std(1)
    np.testing.assert_allclose(b["sd_log"], exact, rtol=0.15)
    lo, hi = PB.basic_interval(np.zeros(2), b["errors"], 0.9545)
    assert np.all(lo < 0) and np.all(hi > 0)


def test_last_round_keeps_the_estimates_members_only():
    """protocol_bootstrap.last_round: a fit's evaluations of its last round
    (the bootstrap's and the emulator's); ones saved without a round are
    round 0."""
    from jaxgran.calibration.protocol_bootstrap import last_round
    old = [dict(values=1), dict(values=2)]
    assert last_round(old) == old and last_round([]) == []
    ev = [dict(round=0, values=1), dict(round=1, values=2), dict(round=1, values=3)]
    assert last_round(ev) == ev[1:]


def test_linearised_sd_is_the_inverse_where_J_resolves_and_the_box_where_not():
    """least_squares.linearised_cov: (J^T J + diag(span^-2))^-1. A full-rank
    J with a wide box gives the plain inverse's sds; a zero column gives
    that parameter the box's width; one statistic for two parameters
    strongly coupled, [[1000, 1]], pins the first (it moves 1e-3 per unit
    of the second) and not the second; a zero J gives the box."""
    from jaxgran.calibration.least_squares import linearised_cov, linearised_sd
    J = np.random.default_rng(3).normal(size=(6, 3))
    np.testing.assert_allclose(linearised_sd(J, np.full(3, 1e8)),
                               np.sqrt(np.diag(np.linalg.inv(J.T @ J))), rtol=1e-9)
    cov = linearised_cov(J, np.full(3, 1e8))
    np.testing.assert_allclose(cov, cov.T, rtol=0, atol=1e-15)
    np.testing.assert_allclose(linearised_sd(np.array([[2.0, 0.0], [1.0, 0.0]]), [3.0, 2.0]),
                               [1 / np.sqrt(5 + 1 / 9), 2.0], rtol=1e-12)
    sd = linearised_sd(np.array([[1000.0, 1.0]]), [2.8, 2.8])
    # (var_0 = (1 + q) / (1e6 q + q + q^2), q = 2.8^-2: about 2.8e-3 sqrt(1 + q).)
    assert sd[0] == pytest.approx(2.8e-3 * math.sqrt(1 + 2.8 ** -2), rel=1e-5)
    assert sd[1] == pytest.approx(2.8, rel=1e-6)
    np.testing.assert_allclose(linearised_sd(np.zeros((3, 2)), [1.5, 2.5]), [1.5, 2.5])
