"""Steadiness of a record: the first and last quarters of each signal
compared against their blocking errors (``steady_report``)."""

from __future__ import annotations

import numpy as np


MIN_EFFECTIVE = 5.0


def _lag1(x):
    """Lag-1 autocorrelation along the last axis of the linearly detrended
    signal, clipped to [0, 0.99] (detrended: a drift must not pass for
    correlation, which would inflate the standard error and hide it)."""
    t = np.arange(x.shape[-1], dtype=np.float64)
    t = t - t.mean()
    x = x - x.mean(-1, keepdims=True)
    x = x - (np.sum(x * t, -1) / np.sum(t * t))[..., None] * t
    den = np.sum(x * x, -1)
    r = np.sum(x[..., 1:] * x[..., :-1], -1) / np.where(den > 0, den, 1.0)
    return np.clip(r, 0.0, 0.99)


def steady_report(sig: dict, n_windows: int = 4) -> dict:
    """Judge steadiness of a warm-up: compare the last two of n windows.

    Steady when the mean cover force x and the mean cover height of the last
    two windows differ by less than 3 standard errors of the difference of the
    window means (plus 1% of the mean height for the height).  The records
    are strongly correlated, so each window's standard error uses the AR(1)
    effective sample size, w (1 - r) / (1 + r), with r the lag-1
    autocorrelation of the two windows together after removing their linear
    trend (a plain sqrt(var / w) would call almost any fluctuating signal
    unsteady).  With fewer than 5 effective samples per window the warm-up
    is too short to judge and the system counts as not steady
    (``judged_each`` False).  Returns the numbers.
    """
    if not sig:
        return dict(steady=False, reason="no warm-up")
    fx = np.asarray(sig["cover_force_x"], dtype=np.float64)
    hy = np.asarray(sig["cover_height"], dtype=np.float64)
    T = fx.shape[-1]
    w = T // n_windows
    if w < 2:
        return dict(steady=False, reason="warm-up too short to judge (fewer than 8 records)")

    def win(a, k):
        return a[..., k * w:(k + 1) * w]

    def test(x):
        a, b = win(x, n_windows - 2), win(x, n_windows - 1)
        r = _lag1(np.concatenate([a, b], -1))
        n_eff = np.maximum(w * (1.0 - r) / (1.0 + r), 1.0)
        se = np.sqrt(a.var(-1) / n_eff + b.var(-1) / n_eff)
        return np.abs(a.mean(-1) - b.mean(-1)), se, b.mean(-1), n_eff
    dfx, se, _, n_eff = test(fx)
    dh, seh, hb, _ = test(hy)
    # Fewer than MIN_EFFECTIVE independent samples per window: the force
    # varies too slowly for the warm-up to show whether it is steady.
    judged = n_eff >= MIN_EFFECTIVE
    steady = judged & (dfx <= 3 * se + 1e-12) & (dh <= 3 * seh + 0.01 * np.abs(hb))
    return dict(steady=bool(np.all(steady)), steady_each=np.atleast_1d(steady).tolist(),
                judged_each=np.atleast_1d(judged).tolist(),
                effective_samples=np.atleast_1d(n_eff).tolist(),
                force_change=np.atleast_1d(dfx).tolist(), force_stderr=np.atleast_1d(se).tolist(),
                height_change=np.atleast_1d(dh).tolist())
