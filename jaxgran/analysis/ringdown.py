"""The frequency and damping of a ringdown, as a differentiable statistic.

A damped oscillation about an offset, ``y(t) = c + A e^{-sigma t} cos(omega_d
t + phi)``, sampled every ``Delta``, obeys exactly the linear recurrence

.. math::  y_n - c' = a_1 (y_{n-k} - c') + a_2 (y_{n-2k} - c'), \\qquad
           a_1 = 2 e^{-\\sigma \\tau} \\cos \\omega_d \\tau, \\quad
           a_2 = -e^{-2 \\sigma \\tau}, \\quad \\tau = k \\Delta

(the AR(2) form of a damped oscillator; Prony's method with one pole pair,
e.g. Kay and Marple, Proc. IEEE 69, 1981). :func:`mode_fit` fits ``(c,
a_1, a_2)`` of ``y_n = c + a_1 y_{n-k} + a_2 y_{n-2k}`` by least squares
over the record and reads the pole back:

.. math::  r = \\sqrt{-a_2}, \\quad \\sigma = -\\ln r / \\tau, \\quad
           \\omega_d = \\arccos(a_1 / 2r) / \\tau, \\quad
           \\zeta = \\sigma / \\sqrt{\\sigma^2 + \\omega_d^2}.

It is exact for the model (any amplitude, phase, offset), smooth in the
samples (a 3 x 3 normal-equation solve), hence differentiable through the
simulation that made them. The lag ``k`` (in samples) should make
``omega_d tau`` about ``pi / 4``: at 1 the recurrence is ill-conditioned
on an over-sampled record, near ``pi`` it aliases. Other modes and noise
bias it; the record should start after the fast modes have died out.

Shapes: ``y [..., T]`` (any leading batch), results ``[...]``.
"""

from __future__ import annotations

import jax.numpy as jnp


def ar2_coefficients(y, lag: int):
    """``(c, a1, a2)`` of the least-squares fit ``y_n = c + a1 y_{n-lag} +
    a2 y_{n-2 lag}`` over ``n = 2 lag .. T-1``; ``y [..., T]``. The samples
    are centred and scaled first (the fit is invariant to it), so that the
    normal equations are well scaled in float32 too."""
    y = jnp.asarray(y)
    m = jnp.mean(y, axis=-1, keepdims=True)
    s = jnp.std(y, axis=-1, keepdims=True)
    s = jnp.where(s > 0, s, 1.0)
    z = (y - m) / s
    y0, y1, y2 = z[..., 2 * lag:], z[..., lag:-lag], z[..., :-2 * lag]
    X = jnp.stack([jnp.ones_like(y0), y1, y2], axis=-1)          # [..., n, 3]
    XtX = jnp.einsum("...ni,...nj->...ij", X, X)
    Xty = jnp.einsum("...ni,...n->...i", X, y0)
    c, a1, a2 = jnp.moveaxis(jnp.linalg.solve(XtX, Xty[..., None])[..., 0], -1, 0)
    return c, a1, a2


def mode_fit(y, dt, lag: int):
    """``dict(frequency_hz, damping_ratio, decay_rate)`` of the ringdown
    ``y [..., T]`` sampled every ``dt`` seconds (module docstring):
    ``frequency_hz`` is the damped frequency ``omega_d / 2 pi``,
    ``decay_rate`` is ``sigma`` [1/s]. NaN where the fitted pole is not an
    oscillation (``a2 >= 0`` or ``|a1| >= 2 r``)."""
    _, a1, a2 = ar2_coefficients(y, lag)
    tau = lag * dt
    r2 = -a2
    ok = r2 > 0
    r = jnp.sqrt(jnp.where(ok, r2, 1.0))
    cos = a1 / (2.0 * r)
    ok = ok & (jnp.abs(cos) < 1)
    wd = jnp.arccos(jnp.where(ok, cos, 0.0)) / tau
    sigma = -jnp.log(r) / tau
    zeta = sigma / jnp.sqrt(sigma ** 2 + wd ** 2)
    nan = jnp.nan
    return dict(frequency_hz=jnp.where(ok, wd / (2 * jnp.pi), nan),
                damping_ratio=jnp.where(ok, zeta, nan), decay_rate=jnp.where(ok, sigma, nan))
