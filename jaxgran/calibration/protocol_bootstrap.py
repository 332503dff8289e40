"""The sampling distribution of a protocol fit's end point, from a model of
its statistics built from the fit's own evaluations (docs/calibration.md
14.11).

The linearised interval ``(J^T J)^-1`` of :mod:`protocol_fit` leaves out
two things that 14.10 measured: the end point is the best ``|r|`` among
noisy evaluations (the members are re-settled at every candidate, and only
part of a packing's deviation persists from one to the next), and the
members' sample sd of a few heavy-tailed packings is usually below their
spread. A parametric bootstrap of the whole estimator carries both. Its
model of the statistics (:class:`StatisticsModel`), for packing ``j`` at
``x = log theta``,

.. math::  \\log s_j(x) = \\log s_0 + A (x - c) + e^{B (x - c)} d_j

has a power-law mean (``A`` the log-sensitivities), a spread that grows as
``exp(B (x - c))``, and deviations ``d_j`` drawn from a pool of measured
ones (their spread, skew and correlation between rows kept); a member keeps
a share ``persistent`` (in variance) of its deviation at every candidate
and draws the rest anew, as a packing re-settled from its seed's lattice
does. :func:`model_fit` runs the fit's own
:func:`~jaxgran.calibration.least_squares.levenberg_marquardt` on it, with
the fit's residual and weights, its common-random-number Jacobian
(:func:`~jaxgran.calibration.least_squares.crn_jacobian`, re-taken by the
fit's rule) for sheared rows and the exact derivative of the members' mean
for jacfwd rows (the packing held, as ``jax.jacfwd`` holds it).

:func:`self_model` builds that model from one fit alone, centred at its end
point ``c = x_hat`` (the bootstrap's truth): ``s_0`` the members' mean
there, ``A`` from the end point's Jacobian, ``B`` by least squares of each
row's log sd over the fit's evaluations, the pool the target's records' and
the members' end-point deviations (each scaled by ``sqrt(n / (n - 1))``,
deviations from a sample mean being that much narrower), and the persistent
share from the members' deviations over the evaluations
(:func:`persistent_share`). :func:`bootstrap` draws ``replicates`` targets
and member sets from it and refits each from the fit's start; the errors
``e_b = x_b - x_hat`` give the basic-bootstrap interval ``[x_hat -
q_{(1+c)/2}(e), x_hat - q_{(1-c)/2}(e)]`` at coverage ``c``, and ``sd``.
Nothing here runs a simulation: a few hundred replicates take seconds.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from jaxgran.calibration.least_squares import (crn_jacobian, jacobian_is_stale, linearised_sd,
                                               levenberg_marquardt)

__all__ = ["end_point", "fit_bootstrap", "fit_runs", "last_round", "StatisticsModel", "model_fit",
           "packing_persistence", "persistent_share", "spread_at", "spread_growth",
           "self_model", "bootstrap", "joined_runs", "basic_interval"]

SPREAD_LIMIT = math.log(4.0)
FAR = 4.0


@dataclasses.dataclass(frozen=True)
class StatisticsModel:
    """The statistics' model (module docstring). Shapes: ``centre [P]``,
    ``log_s0 [R]``, ``A``, ``B`` ``[R, P]``, ``pool [R, D]`` (D measured
    deviations), ``exact [R]`` (rows with the exact derivative, jacfwd's);
    ``persistent`` in [0, 1]."""
    centre: np.ndarray
    log_s0: np.ndarray
    A: np.ndarray
    B: np.ndarray
    pool: np.ndarray
    persistent: float
    exact: np.ndarray

    def draw(self, rng, n: int) -> np.ndarray:
        """``[R, n]`` deviations of ``n`` packings, drawn from the pool."""
        return self.pool[:, rng.integers(0, self.pool.shape[1], n)]

    def packings(self, rng, x, U):
        """``(s [R, n], noise [R, n])``: the statistics at ``x`` of members
        whose persistent deviations are ``U``, each with a fresh share."""
        noise = (math.sqrt(self.persistent) * U
                 + math.sqrt(1 - self.persistent) * self.draw(rng, U.shape[1]))
        dx = np.asarray(x, np.float64) - self.centre
        return np.exp(self.log_s0[:, None] + (self.A @ dx)[:, None]
                      + self.spread(dx)[:, None] * noise), noise

    def spread(self, dx) -> np.ndarray:
        """``[R]``: ``exp(B dx)``, the deviations' scale at ``centre + dx``
        (:func:`spread_at`)."""
        return spread_at(self.B, dx)

    def target(self, rng, n: int):
        """``(mean [R], se [R], s [R, n])`` of a target of ``n`` packings at ``centre``."""
        T = np.exp(self.log_s0[:, None] + self.draw(rng, n))
        return T.mean(1), T.std(1, ddof=1) / math.sqrt(n), T


def model_fit(model: StatisticsModel, rng, t_mean, t_se, U, start, lo, hi, *,
              iterations: int = 8, max_step: float = 0.5, tol: float = 5e-3,
              crn_step: float = math.log(1.4), rejacobian: float = 0.2):
    """The fit's iteration on ``model``: ``(x, sd_log, end)`` with ``x`` the
    end point and ``sd_log`` its linearised sd (log units), ``end`` the
    last kept evaluation ``(r, J, mean, se)``, and ``model_fit.runs`` (the
    returned tuple's fourth item) every program run ``(x, rows, s [r, n])``
    as the fit's ``evaluations`` keep them. ``U [R, n]``: the members'
    persistent deviations."""
    n = U.shape[1]
    x_box_hi = np.asarray(hi, np.float64)
    jac = {"at": None, "J": None}
    runs = []
    exact = np.asarray(model.exact, bool)
    shear = np.flatnonzero(~exact)

    def evaluate(x):
        p, noise = model.packings(rng, x, U)
        runs.append((np.array(x), np.arange(len(p)), p))
        m, se = p.mean(1), p.std(1, ddof=1) / math.sqrt(n)
        if shear.size and jacobian_is_stale(jac["at"], x, rejacobian):
            def shifted(i, h):
                xi = np.array(x, np.float64)
                xi[i] += h
                pi = model.packings(rng, xi, U)[0][shear]
                runs.append((xi, shear, pi))
                return pi
            jac["J"] = crn_jacobian(shifted, np.log(p[shear]), x, step=crn_step, upper=x_box_hi)
            jac["at"] = np.array(x)
        J = np.zeros_like(model.A)
        if shear.size:
            J[shear] = jac["J"] * m[shear, None]
        if exact.any():
            dx = np.asarray(x, np.float64) - model.centre
            inside = (np.abs(model.B @ dx) < SPREAD_LIMIT)[:, None, None]
            g = (model.spread(dx)[:, None, None] * noise[:, None, :] * model.B[:, :, None]
                 * inside)
            dlog = model.A[:, :, None] + g                                  # [R, P, n]
            J[exact] = (p[:, None, :] * dlog).mean(-1)[exact]
        w = np.sqrt(t_se ** 2 + se ** 2)
        return (m - t_mean) / w, J / w[:, None], m, se

    x, out = levenberg_marquardt(evaluate, np.asarray(start, np.float64), lo, hi,
                                 iterations=iterations, max_step=max_step, tol=tol)
    J = out[1]
    return x, linearised_sd(J, np.asarray(hi, np.float64) - np.asarray(lo, np.float64)), out, runs


def persistent_share(runs, n: int) -> float:
    """The share rho of a member packing's variance that persists across a
    fit's program runs ``runs`` (``[(x, rows, s [r, n])]``), from
    ``E[mean_e z^2] = (n - 1) / n (rho + (1 - rho) / E)`` over the ``E``
    runs of each set of rows, ``z`` a packing's deviation from its run's
    mean in units of the run's sd; clipped to [0, 1], averaged over the
    sets of rows weighted by their row counts (0 where a set has fewer
    than 3 runs)."""
    sets = {}
    for _, rows, s in runs:
        sets.setdefault(tuple(int(r) for r in rows), []).append(np.log(np.abs(s)))
    num = den = 0.0
    for rows, ss in sets.items():
        if len(ss) < 3:
            continue
        _, rho = packing_persistence(np.array(ss))
        num += len(rows) * min(max(rho, 0.0), 1.0)
        den += len(rows)
    return num / den if den else 0.0


def packing_persistence(ms) -> tuple[np.ndarray, float]:
    """``(m [r, n], rho)`` from one set of rows' statistics ``ms [E, r, n]``
    over ``E >= 2`` program runs: ``m`` each packing's deviation from its
    run's mean in units of the run's sd, averaged over the runs, and ``rho``
    (not clipped) the share of its variance that persists, from ``E[m^2] =
    (n - 1) / n (rho + (1 - rho) / E)``."""
    ms = np.asarray(ms, np.float64)
    E, n = ms.shape[0], ms.shape[-1]
    z = (ms - ms.mean(-1, keepdims=True)) / ms.std(-1, ddof=1, keepdims=True)
    m = z.mean(0)
    return m, float((np.mean(m ** 2) * n / (n - 1) - 1 / E) / (1 - 1 / E))


def spread_at(B, dx) -> np.ndarray:
    """``[R]``: ``exp(B dx)``, its exponent held within +-log 4 (a spread
    grown from a fit's evaluations is a local fit, not a law for the whole
    box)."""
    return np.exp(np.clip(np.asarray(B) @ np.asarray(dx, np.float64), -SPREAD_LIMIT,
                          SPREAD_LIMIT))


def spread_growth(runs, centre, n_rows: int) -> np.ndarray:
    """``[R, P]``: ``d log sd / d log theta`` of each row's members over the
    program runs ``runs`` (least squares of the log of the members' sd
    against ``x - centre``); 0 for a row with fewer runs than P + 2."""
    centre = np.asarray(centre, np.float64)
    X = {r: [] for r in range(n_rows)}
    Y = {r: [] for r in range(n_rows)}
    for x, rows, s in runs:
        sd = np.std(np.log(np.abs(s)), axis=-1, ddof=1)
        for k, r in enumerate(rows):
            X[int(r)].append(np.asarray(x, np.float64) - centre)
            Y[int(r)].append(np.log(max(sd[k], 1e-300)))
    B = np.zeros((n_rows, centre.size))
    for r in range(n_rows):
        if len(X[r]) >= centre.size + 2:
            M = np.c_[np.ones(len(X[r])), np.array(X[r])]
            B[r] = np.linalg.lstsq(M, np.array(Y[r]), rcond=None)[0][1:]
    return B


def _deviations(s):
    logs = np.log(np.abs(np.asarray(s, np.float64)))
    n = logs.shape[1]
    return (logs - logs.mean(1, keepdims=True)) * math.sqrt(n / (n - 1))


def self_model(*, x_hat, J, w, member_mean, target_records, runs, exact,
               radius: float = 0.15) -> StatisticsModel:
    """The model of a fit's statistics centred at its end point (module
    docstring): ``x_hat [P]`` the end point (log units); ``J [R, P]`` and
    ``w [R]`` its residual's Jacobian and weights (:func:`protocol_fit.end_point`);
    ``member_mean [R]`` the members' mean there; ``target_records [R, n_t]``
    the target's statistics per record; ``runs`` the fit's program runs
    ``[(x, rows, s [r, n])]``, every row's run at one point joined; ``exact
    [R]`` the rows whose derivative is jacfwd. The pool holds the target's
    deviations and those of the members in every run of all rows within
    ``radius`` (log units, every parameter) of ``x_hat``, each run's
    rescaled by its spread there: a packing's fresh share is drawn anew at
    each run, so the runs near the end point sample it many times where the
    end point alone samples it once (the tails of a few heavy-tailed
    packings, which one sample of them mostly misses)."""
    member_mean = np.asarray(member_mean, np.float64)
    x_hat = np.asarray(x_hat, np.float64)
    R = len(member_mean)
    A = np.asarray(J, np.float64) * np.asarray(w, np.float64)[:, None] / member_mean[:, None]
    B = spread_growth(runs, x_hat, R)
    full = [(x, s) for x, s in joined_runs(runs, R)
            if np.max(np.abs(np.asarray(x) - x_hat)) <= radius + 1e-12]
    if not full:
        raise ValueError("no run of every row within the radius of the end point")
    n = full[0][1].shape[1]
    pool = np.concatenate([_deviations(target_records)]
                          + [_deviations(s) / spread_at(B, x - x_hat)[:, None] for x, s in full],
                          1)
    return StatisticsModel(centre=x_hat, log_s0=np.log(member_mean), A=A, B=B, pool=pool,
                           persistent=persistent_share(runs, n), exact=np.asarray(exact, bool))


def joined_runs(runs, n_rows: int) -> list:
    """``[(x, s [R, n])]``: the runs of ``runs`` that together give every
    row at one point ``x`` (a fit runs its programs, each its own rows, at
    the same points), in the order of their first run."""
    at = {}
    for x, rows, s in runs:
        key = tuple(np.round(np.asarray(x, np.float64), 12))
        d = at.setdefault(key, (np.asarray(x, np.float64), {}))[1]
        for k, r in enumerate(rows):
            d.setdefault(int(r), np.asarray(s)[k])
    return [(x, np.stack([d[r] for r in range(n_rows)])) for x, d in at.values()
            if len(d) == n_rows]


def basic_interval(x_hat, errors, coverage: float):
    """``(lo [P], hi [P])``: ``x_hat - q_{(1+c)/2}(e)``, ``x_hat - q_{(1-c)/2}(e)``
    over the bootstrap errors ``e [B, P]`` (log units)."""
    q = np.quantile(np.asarray(errors), [(1 - coverage) / 2, (1 + coverage) / 2], axis=0)
    return np.asarray(x_hat) - q[1], np.asarray(x_hat) - q[0]


def bootstrap(model: StatisticsModel, *, start, lo, hi, n_target: int, n_members: int,
              replicates: int = 200, seed: int = 0, **lm) -> dict:
    """Refit ``replicates`` targets of ``n_target`` packings and member sets
    of ``n_members`` drawn from ``model`` (truth ``model.centre``) from
    ``start`` inside ``[lo, hi]`` (``lm``: :func:`model_fit`'s options):
    ``{errors [B, P], sd_log [P], linearised_sd_log [B, P]}`` (log units)."""
    rng = np.random.default_rng(seed)
    errs, lin = [], []
    for _ in range(replicates):
        t_mean, t_se, _ = model.target(rng, n_target)
        U = model.draw(rng, n_members)
        x, sd, *_ = model_fit(model, rng, t_mean, t_se, U, start, lo, hi, **lm)
        errs.append(x - model.centre)
        lin.append(sd)
    e = np.array(errs)
    return dict(errors=e, sd_log=e.std(0, ddof=1), linearised_sd_log=np.array(lin))


def end_point(start: dict) -> tuple:
    """``(J [R, P], w [R])`` of a fit's end point from its JSON
    (``ProtocolFit.as_json()``): the Jacobian of the residual (already
    divided by w) and the residual's weight ``w = sqrt(se_target^2 +
    se_members^2)``, so that ``pinv(J) d / w`` is the parameters' move (log
    units) for a shift ``d`` of the statistics."""
    end = start["history"][-1]
    w = np.sqrt(np.asarray(start["statistics"]["target_se"], np.float64) ** 2
                + np.asarray(end["member_se"], np.float64) ** 2)
    return np.asarray(end["jacobian"], np.float64), w


def last_round(evaluations) -> list:
    """The evaluations of a fit's last ``round`` (a screen's swap of members
    starts one; an evaluation without a round, as saved before rounds
    existed, is round 0): the members whose statistics its estimate fits."""
    final = max((e.get("round", 0) for e in evaluations), default=0)
    return [e for e in evaluations if e.get("round", 0) == final]


def fit_runs(evaluations, names, rows) -> list:
    """A fit's ``evaluations`` (``ProtocolFit.evaluations``) as program runs
    ``[(x, rows, s [r, n])]``: ``x`` the log of the values of ``names``,
    ``rows`` indices into ``rows``."""
    return [(np.log([float(e["values"][k]) for k in names]),
             np.array([rows.index(r) for r in e["rows"]]), np.asarray(e["member_stats"],
                                                                       np.float64))
            for e in evaluations]


def fit_bootstrap(*, names, x_hat, start, lo, hi, J, w, member_mean, rows, estimators,
                  evaluations, target_records, lm: dict, replicates: int = 200, seed: int = 0,
                  radius: float = 0.15) -> dict:
    """The bootstrap of one fit (module docstring), from what the fit
    keeps: ``x_hat``, ``start`` (the iteration's first point), ``lo``,
    ``hi`` (log units, in ``names`` order); the end point's residual
    Jacobian ``J [R, P]``, weights ``w [R]`` and members' mean; ``rows`` and
    their ``estimators``; every evaluation; the target's statistics per
    record ``target_records [R, n_t]``; ``lm`` the iteration's options
    (:func:`model_fit`'s). Returns ``{sd_log, interval_68, interval_95,
    basic_68, basic_95: {name: ...}, replicates, seed, radius, persistent,
    pool, members, target_records, lm, far, error_quantiles, wall_s}``;
    intervals in the parameters' units, ``interval_*`` ``x_hat exp(+-z sd)``,
    ``basic_*`` the basic bootstrap's; ``far`` the share of refits more than
    ``FAR`` half-widths of the central 68 % from the median in some
    parameter (a Gaussian has 1e-4 of them)."""
    t0 = time.time()
    runs = fit_runs(evaluations, names, rows)
    exact = np.array([estimators[r] == "jacfwd" for r in rows])
    model = self_model(x_hat=x_hat, J=J, w=w, member_mean=member_mean,
                       target_records=target_records, runs=runs, exact=exact, radius=radius)
    n_t = np.asarray(target_records).shape[1]
    b = bootstrap(model, start=start, lo=lo, hi=hi, n_target=n_t,
                  n_members=runs[0][2].shape[1], replicates=replicates, seed=seed, **lm)
    x_hat = np.asarray(x_hat, np.float64)
    sd = b["sd_log"]
    per = lambda f: {k: f(i) for i, k in enumerate(names)}              # noqa: E731
    interval = lambda z: per(lambda i: [float(np.exp(x_hat[i] - z * sd[i])),   # noqa: E731
                                        float(np.exp(x_hat[i] + z * sd[i]))])
    basic = {}
    for c, key in ((0.6827, "basic_68"), (0.9545, "basic_95")):
        blo, bhi = basic_interval(x_hat, b["errors"], c)
        basic[key] = per(lambda i: [float(np.exp(blo[i])), float(np.exp(bhi[i]))])
    qs = (0.025, 0.16, 0.5, 0.84, 0.975)
    q = np.quantile(b["errors"], qs, axis=0)
    # Refits far outside the central 68 % (another mode, or a flat
    # direction) widen the sd; their share says so.
    half = (q[3] - q[1]) / 2
    far = np.mean(np.any(np.abs(b["errors"] - q[2]) > FAR * half, axis=1))
    return dict(sd_log=per(lambda i: float(sd[i])), interval_68=interval(1.0),
                interval_95=interval(1.959964), **basic, replicates=replicates, seed=seed,
                radius=radius, persistent=float(model.persistent), pool=int(model.pool.shape[1]),
                members=int(runs[0][2].shape[1]), target_records=int(n_t), lm=dict(lm),
                far=float(far),
                error_quantiles={f"q{v:g}": per(lambda i, j=j: float(q[j, i]))
                                 for j, v in enumerate(qs)},
                wall_s=time.time() - t0)
