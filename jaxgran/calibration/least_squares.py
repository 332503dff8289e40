"""The protocol fit's iteration and its sheared derivative, as functions of
a residual: one copy for the fit (``protocol_fit``) and for its model
(``protocol_bootstrap``), so that the model runs the fit's own code.

* :func:`levenberg_marquardt`: ``evaluate(x) -> (r [R], J [R, P], *aux)``,
  Marquardt's scaled damping, a step kept only where it lowers ``|r|``;
* :func:`crn_jacobian`: ``d mean(log s) / d log x`` [R, P] by forward
  differences on the same member packings (common random numbers);
* :func:`jacobian_is_stale`: the rule that re-takes it after the iterate
  has moved more than ``rejacobian`` (log units) in any parameter;
* :func:`linearised_cov`, :func:`linearised_sd`: the Gauss-Newton
  covariance of ``log theta`` and its sds, the search box a wide prior (a
  direction J does not resolve gets the box's width).
"""

from __future__ import annotations

import numpy as np

from jaxgran.model import params as P

__all__ = ["levenberg_marquardt", "crn_jacobian", "jacobian_is_stale", "linearised_cov",
           "linearised_sd", "IDENTIFIABLE_SD"]

# sd of log(theta) above which a parameter counts as not identifiable from
# the statistics fitted (a factor exp(0.25) = 1.28 at one standard
# deviation): one threshold for the signals fit and the protocol fit.
IDENTIFIABLE_SD = 0.25


def linearised_cov(J, span) -> np.ndarray:
    """``[P, P]``: ``(J^T J + diag(span^-2))^{-1}``, the Gauss-Newton
    (Laplace) covariance of ``log theta`` from the residual's Jacobian ``J
    [R, P]`` (residuals in units of their sd), with the search box as a
    wide prior: a normal of sd ``span [P]`` (the box's width in log units)
    per parameter. Where J resolves a parameter the prior changes its
    variance by a share of about ``1 / (span^2 J^T J)``; along a direction
    J does not resolve, the parameter's sd is the box's width, where
    ``pinv(J^T J)`` gave it a confident 0 and the plain inverse an infinite
    or undefined one."""
    J = np.asarray(J, np.float64)
    prior = np.diag(1.0 / np.asarray(span, np.float64) ** 2)
    return np.linalg.inv(J.T @ J + prior)


def linearised_sd(J, span) -> np.ndarray:
    """``[P]``: the sds of :func:`linearised_cov` (log units)."""
    return np.sqrt(np.diag(linearised_cov(J, span)))


def jacobian_is_stale(jac_at, x, rejacobian: float) -> bool:
    """True when no Jacobian was taken yet (``jac_at`` None) or ``x`` is more
    than ``rejacobian`` from ``jac_at`` in some coordinate. The statistics
    are power laws of the constants to a good approximation
    (docs/calibration.md 12), so a Jacobian taken 0.2 away in log units is a
    close one; the fixed point ``J^T r = 0`` depends on J only through its
    weighting."""
    return jac_at is None or float(np.max(np.abs(np.asarray(x) - jac_at))) > rejacobian


def crn_jacobian(run, log_base, x, *, step: float, upper) -> np.ndarray:
    """``[R, P]``: ``(mean_j log s_j(x + h e_i) - log s_j(x)) / h``, every
    member ``j`` on the same packing (common random numbers); ``run(i, h)
    -> s [R, n]`` runs the members at ``x`` shifted by ``h`` in coordinate
    ``i``, ``log_base [R, n]`` is ``log |s(x)|``. ``h = step``, or ``-step``
    where ``x + step`` would leave the box's upper side ``upper``: a member
    is never settled or run where the fit's step was not chosen."""
    cols = []
    for i in range(len(x)):
        h = step if x[i] + step <= upper[i] + 1e-12 else -step
        cols.append((np.log(np.abs(np.asarray(run(i, h), np.float64))) - log_base).mean(-1) / h)
    return np.stack(cols, 1)


def levenberg_marquardt(evaluate, x0, lo, hi, *, iterations: int, max_step: float, tol: float,
                        on_accept=None):
    """``(x, evaluate(x))`` at the least-squares point of ``r(x)`` inside
    the box ``[lo, hi]``; ``evaluate(x) -> (r, J, *aux)``.

    Marquardt's scaled damping; a step (capped at ``max_step`` in any
    coordinate, clipped to the box) is kept only if it lowers ``|r|^2``,
    else the damping grows fourfold and the step is retried (the members'
    statistics are rough functions of the constants); a retried step that
    lands within ``tol`` of the point just rejected (capped or clipped the
    same, or moved less than the fit resolves) is rejected again without
    being evaluated. Stops after
    ``iterations`` kept steps, a step shorter than ``tol``, or a damping
    above 1e3 (no lower point nearby). ``evaluate`` may return None for
    a point that cannot be run (a member's settling or run failed): that
    step is rejected like one that does not lower ``|r|``.
    ``on_accept(i, x, out, damping)`` sees every kept point, the start as
    ``i = 0``.
    """
    if not tol > 0:
        raise P.ParameterError(f"tol must be > 0 (the fit's resolution in log units), got {tol}")
    x = np.asarray(x0, np.float64)
    out = evaluate(x)
    if out is None:
        raise P.ParameterError("the starting point cannot be run (a member failed; see the "
                               "fit's failures): start elsewhere or narrow the box")
    lam = 1e-3
    if on_accept is not None:
        on_accept(0, x, out, lam)
    for it in range(1, iterations + 1):
        r, J = out[0], out[1]
        rejected = None
        while True:
            A = J.T @ J
            step = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), J.T @ r)
            big = np.max(np.abs(step))
            if big > max_step:
                step *= max_step / big
            new = np.clip(x + step, lo, hi)
            if np.max(np.abs(new - x)) < tol:
                return x, out
            # A step capped at max_step (or clipped to the box) stays the
            # same point while the damping grows, and a small damping moves
            # it by less than tol: to this fit (a step shorter than tol
            # ends it) that is the point just rejected, and a second run
            # there would only redraw the members' noise, so it is
            # rejected again without one.
            if rejected is None or np.max(np.abs(new - rejected)) >= tol:
                trial = evaluate(new)
                if trial is not None and trial[0] @ trial[0] < r @ r:
                    x, out = new, trial
                    lam = max(lam / 3.0, 1e-6)
                    break
                rejected = new
            lam *= 4.0
            if lam > 1e3:
                return x, out
        if on_accept is not None:
            on_accept(it, x, out, lam)
    return x, out
