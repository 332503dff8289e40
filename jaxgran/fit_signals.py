"""Calibration from measured signals alone: stationary statistics of a
population of parameter points, run as one vmapped batch with continuation.

The target (:mod:`jaxgran.measured`) gives, per velocity, long-time
statistics of the cover signals (:mod:`jaxgran.sigstats`). Gradients of a
long-time average of this chaotic, non-smooth system through the trajectory
are useless, and short-window gradients are biased (docs/calibration.md,
section 1). So both methods here need no derivative of the simulator:

* a :class:`Population` holds ``P`` parameter points x ``R`` velocities x
  ``M`` replicas (packing seeds ``0..M-1``, the same at every point: common
  random numbers) as ONE padded, vmapped, sharded batch. An evaluation
  substitutes new values into every member, re-shears ``burn`` records from
  the member's own last state (continuation: the states follow the points,
  so windows start from near-steady states of the current values) and
  measures ``measure`` records; the statistics are computed in the same
  jitted graph as the trajectory.
* ``method="surrogate"`` (default): a local linear response surface. The
  points are a centre and the ``2p`` axis points ``centre +- delta e_i`` in
  log space; a least-squares fit over them gives the Jacobian of the
  stationary statistics (not of a window), and a damped Gauss-Newton step
  moves the centre. The estimate is the mean of the last centres.
* ``method="eki"``: ensemble Kalman inversion (Iglesias, Law & Stuart,
  Inverse Problems 29 (2013) 045001) with perturbed observations; the
  ensemble is the population.

Noise: a statistic's variance is the spread of the ``M`` replicas (pooled
over points and iterations), which includes the packing-to-packing
variance that block standard errors miss; the target, one realisation of
the same process, gets that variance scaled by the record lengths, or its
own block error if larger.

Uncertainty (:func:`uncertainty`): ``Cov(log theta) = (J^T S^-1 J)^-1``
with the response-surface Jacobian ``J`` at the estimate and ``S`` the
target-plus-simulator noise. A parameter whose relative standard deviation
exceeds ``IDENTIFIABLE_SD`` is reported as not identifiable from these
statistics rather than as a number.

Shapes: ``P`` points, ``R`` velocities, ``M`` replicas; members are
point-major, ``b = (p R + r) M + m``.
"""

from __future__ import annotations

import dataclasses as _dc
import json
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import params as P
from . import system as S
from .driver import Progress, _batch_sharding, grow_capacity
from .measured import SignalTarget
from .neighbors import GROWABLE, error_code
from .sigstats import block_statistics, check_names
from .step import make_advance

__all__ = ["DEFAULT_STATISTICS", "Population", "FitResult", "fit", "uncertainty",
           "IDENTIFIABLE_SD"]

DEFAULT_STATISTICS = ("force_x_mean", "height_mean", "force_y_std", "height_std",
                      "band_x_300_1000", "band_y_1000_3000")
FITTABLE = ("K", "gamma", "mu", "Y", "kt_ratio", "cover_mass")
# sd of log(theta) above which a parameter counts as not identifiable (a
# factor exp(0.25) = 1.28 at one standard deviation).
IDENTIFIABLE_SD = 0.25


class FitError(RuntimeError):
    """A calibration from signals could not go on."""


def _stable_dt(spec: dict) -> float:
    sp = dict(spec)
    sp["dt"] = None
    return P.auto_dt(sp)


class Population:
    """``P x R x M`` members run as one batch; see the module docstring."""

    def __init__(self, preset: str, velocities_mm_s, names, points, *, overrides=(),
                 replicas: int = 2, statistics=DEFAULT_STATISTICS, block_seconds: float = 0.01,
                 burn_seconds: float = 0.01, measure_seconds: float = 0.04,
                 warmup_seconds: float = 0.03, verbose: bool = False):
        check_names(statistics)
        self.names = tuple(names)
        self.statistics = tuple(statistics)
        self.velocities = np.asarray(velocities_mm_s, np.float64)
        self.R, self.M = len(self.velocities), int(replicas)
        points = np.atleast_2d(np.asarray(points, np.float64))
        self.P = points.shape[0]
        base = [S.make_spec(preset, list(overrides) + [("cover_velocity", v / 10.0)])
                for v in self.velocities]
        # The batch is built (and its packings settled) once, at the preset
        # values; the points are substituted into the parameter leaves.
        specs, seeds = [], []
        for _ in range(self.P):
            for r in range(self.R):
                for m in range(self.M):
                    specs.append(base[r])
                    seeds.append(m)
        self.base = base
        # The record interval is fixed from the stiffest dt the search may
        # need; each member runs at its own stable dt (a Params leaf).
        self.record_every = base[0]["record_every"]
        self.system = S.build_batch(specs, seeds, verbose=verbose)
        self.sharding = _batch_sharding(self.system.size)
        dt0 = base[0]["dt"]
        self.n_block = max(4, int(round(block_seconds / (self.record_every * dt0))))
        self._burn_s, self._meas_s = burn_seconds, measure_seconds
        self._compile()
        self.values = None
        self.set_points(points)
        self.warmup(warmup_seconds)

    # -- batch plumbing ---------------------------------------------------
    def _records(self, seconds):
        mult = self.advance.records_multiple
        n = int(math.ceil(seconds / (self.record_every * self.base[0]["dt"])))
        return max(mult, -(-n // mult) * mult)

    def _compile(self):
        sysm = self.system
        adv, _ = make_advance(sysm.config, sysm.builder)
        self.advance = adv
        nb_meas = max(2, self._records(self._meas_s) // self.n_block)
        n_meas = nb_meas * self.n_block
        n_meas = -(-n_meas // adv.records_multiple) * adv.records_multiple
        self.n_burn, self.n_meas = self._records(self._burn_s), n_meas
        stats, nblk = self.statistics, self.n_block
        d = jnp.asarray(np.array([sp["d"] for sp in sysm.specs]))

        def member(p, s, n_burn, n_meas):
            s = s.set(nbr_error=jnp.zeros_like(s.nbr_error), disp_ratio=jnp.zeros_like(
                s.disp_ratio), ov_max=jnp.zeros_like(s.ov_max))
            if n_burn:
                s, _ = adv(p, s, n_burn)
            s, sig = adv(p, s, n_meas)
            per = block_statistics(sig, p.dt * self.record_every, nblk, stats)
            return s, per, (s.nbr_error, s.disp_ratio, s.ov_max)

        def run(params, state, n_burn, n_meas):
            s, per, (err, disp, ov) = jax.vmap(lambda p, s: member(p, s, n_burn, n_meas))(
                params, state)
            return s, per, dict(nbr_error=err, disp_ratio=disp, overlap=ov / d)
        self._run = jax.jit(run, static_argnums=(2, 3))

    def _place(self, tree):
        return tree if self.sharding is None else jax.device_put(tree, self.sharding)

    def member_values(self, points) -> dict:
        """``{name: [B]}`` values of every member from ``points [P, n]`` (log space)."""
        rep = self.R * self.M
        return {k: np.repeat(np.exp(points[:, i]), rep) for i, k in enumerate(self.names)}

    def set_points(self, points):
        points = np.atleast_2d(np.asarray(points, np.float64))
        if points.shape != (self.P, len(self.names)):
            raise ValueError(f"points must be [{self.P}, {len(self.names)}], got {points.shape}")
        vals = self.member_values(points)
        sysm = self.system
        dts = []
        for b, sp in enumerate(sysm.specs):
            spb = dict(sp, **{k: float(v[b]) for k, v in vals.items()})
            dts.append(_stable_dt(spb))
        dtype = sysm.params.K.dtype
        new = {k: jnp.asarray(v, dtype) for k, v in vals.items()}
        new["dt"] = jnp.asarray(np.array(dts), dtype)
        sysm.params = sysm.params.set(**new)
        self.points = points
        self.dts = np.array(dts)

    def warmup(self, seconds):
        """Shear every member for ``seconds`` (plus one measurement, discarded)."""
        if seconds > 0:
            self._evaluate(self._records(seconds))

    def _evaluate(self, n_burn):
        sysm = self.system
        n_meas = self.n_meas
        for _ in range(8):
            start = sysm.state
            state, per, health = self._run(self._place(sysm.params), self._place(start),
                                           int(n_burn), int(n_meas))
            code = error_code(health["nbr_error"])
            if code and code & GROWABLE and np.all(np.isfinite(np.asarray(health["overlap"]))):
                grow_capacity(sysm, code)
                self._compile()
                continue
            break
        else:
            raise FitError("neighbour list kept overflowing after 8 reallocations")
        ov = np.asarray(health["overlap"], np.float64)
        disp = np.asarray(health["disp_ratio"], np.float64)
        per = {k: np.asarray(v, np.float64) for k, v in per.items()}
        finite = np.all(np.stack([np.all(np.isfinite(v), -1) for v in per.values()]), 0)
        ok = finite & np.isfinite(ov) & (ov <= 0.25) & np.isfinite(disp) & (disp <= 1.0)
        # A failed member restarts from a healthy member of its velocity
        # (same rate, other point or replica) so the batch keeps its shape.
        if not np.all(ok):
            state = self._refill(state, ok)
        sysm.state = state
        return per, ok, dict(overlap=ov, disp_ratio=disp)

    def _refill(self, state, ok):
        P_, R, M = self.P, self.R, self.M
        src = np.arange(P_ * R * M)
        for b in np.flatnonzero(~ok):
            r = (b // M) % R
            same = [c for c in range(P_ * R * M) if (c // M) % R == r and ok[c]]
            src[b] = same[0] if same else b
        if np.any(src[~ok] == np.flatnonzero(~ok)):
            raise FitError("every member at one velocity failed (NaN, overlap above 25 % of d "
                           "or skin violation): the points are out of the model's stable range")
        idx = jnp.asarray(src)
        return jax.tree_util.tree_map(lambda x: x[idx], state)

    def evaluate(self, points):
        """Statistics at ``points [P, n]`` (log values), after continuation.

        Returns ``(mean {stat: [P, R]}, var {stat: [P, R]} (replica variance
        of one member's statistic; NaN with M = 1), block_se {stat: [P, R]},
        ok [P])``; a point with a failed member is not ok and its numbers
        are NaN.
        """
        self.set_points(points)
        per, ok, _ = self._evaluate(self.n_burn)
        P_, R, M = self.P, self.R, self.M
        mean, var, bse = {}, {}, {}
        okp = ok.reshape(P_, R * M).all(1)
        for k, v in per.items():
            memb = v.mean(-1).reshape(P_, R, M)
            nb = v.shape[-1]
            bse[k] = (v.std(-1, ddof=1) / np.sqrt(nb)).reshape(P_, R, M).mean(-1) if nb > 1 \
                else np.full((P_, R), np.nan)
            mean[k] = np.where(okp[:, None], memb.mean(-1), np.nan)
            var[k] = np.where(okp[:, None], memb.var(-1, ddof=1) if M > 1 else np.nan, np.nan)
        return mean, var, bse, okp

    @property
    def measure_seconds(self):
        return self.n_meas * self.record_every * self.base[0]["dt"]


# ---------------------------------------------------------------------------
# noise, residuals, uncertainty
# ---------------------------------------------------------------------------

class _Noise:
    """Pooled replica variance per (statistic, velocity) of one member's
    statistic over ``measure`` seconds."""

    def __init__(self, stats, R):
        self.sum = {k: np.zeros(R) for k in stats}
        self.n = 0

    def add(self, var: dict, okp):
        if not np.any(okp):
            return
        v0 = next(iter(var.values()))
        if np.all(np.isnan(v0)):
            return
        for k, v in var.items():
            self.sum[k] += np.nansum(v[okp], 0)
        self.n += int(np.sum(okp))

    def member_var(self) -> dict:
        return {k: v / max(self.n, 1) for k, v in self.sum.items()}


def _sigma(noise: _Noise, bse_center, target_se, target_seconds, member_seconds, M):
    """sd of (centre statistic - target statistic), per stat [R]."""
    out = {}
    mv = noise.member_var()
    for k in mv:
        # fmax: a NaN (no replica yet, or one block) gives way to the other.
        rep = np.fmax(mv[k] if noise.n else np.nan, bse_center[k] ** 2)
        tvar = np.fmax(rep * member_seconds / target_seconds, target_se[k] ** 2)
        out[k] = np.sqrt(rep / M + tvar)
    return out


def _vec(d: dict, names):
    return np.concatenate([np.atleast_1d(d[k]) for k in names])


def regression_jacobian(points, G):
    """Least-squares fit ``G ~ a + J (theta - mean theta)`` over the rows of
    ``points [P, n]`` and ``G [P, q]``; returns ``(a [q], J [q, n])``."""
    X = points - points.mean(0)
    A = np.hstack([np.ones((len(points), 1)), X])
    coef, *_ = np.linalg.lstsq(A, G, rcond=None)
    return coef[0], coef[1:].T


def uncertainty(J, sigma, names):
    """Standard deviations of log(theta) and their correlation from the
    linearised model ``(J^T S^-1 J)^-1`` (``J`` in units of sigma is
    ``J / sigma``); plus which parameters are identifiable."""
    Jw = J / sigma[:, None]
    F = Jw.T @ Jw
    cov = np.linalg.pinv(F)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = cov / np.outer(np.where(sd > 0, sd, 1), np.where(sd > 0, sd, 1))
    ident = {k: bool(sd[i] < IDENTIFIABLE_SD) for i, k in enumerate(names)}
    return sd, corr, ident


# ---------------------------------------------------------------------------
# the calibrators
# ---------------------------------------------------------------------------

@_dc.dataclass
class FitResult:
    method: str
    names: tuple
    initial: dict
    recovered: dict
    uncertainty: dict                 # relative sd (sd of log theta)
    interval: dict                    # [lo, hi] of the 2-sd interval
    identifiable: dict
    correlation: list
    iterations: int
    wall_s: float
    history: dict
    true: dict | None = None
    statistics: tuple = ()
    failures: int = 0

    def errors(self):
        if not self.true:
            return None
        return {k: self.recovered[k] / self.true[k] - 1.0 for k in self.names if k in self.true}

    def within(self):
        if not self.true:
            return None
        return {k: bool(self.interval[k][0] <= self.true[k] <= self.interval[k][1])
                for k in self.names if k in self.true}

    def as_json(self) -> dict:
        out = dict(method=self.method, params=list(self.names), initial=self.initial,
                   recovered={k: (self.recovered[k] if self.identifiable[k] else None)
                              for k in self.names},
                   estimate=self.recovered, uncertainty=self.uncertainty,
                   interval_2sd=self.interval, identifiable=self.identifiable,
                   correlation=self.correlation, iterations=self.iterations,
                   wall_s=self.wall_s, statistics=list(self.statistics), failures=self.failures)
        if self.true:
            out.update(true=self.true, relative_error=self.errors(), true_inside_2sd=self.within())
        return out


def _design(center, delta):
    n = len(center)
    pts = [center]
    for i in range(n):
        for s in (+1.0, -1.0):
            e = np.zeros(n)
            e[i] = s * delta
            pts.append(center + e)
    return np.array(pts)


def fit(target: SignalTarget, *, preset: str, names=("K", "gamma"), init: dict,
        overrides=(), method: str = "surrogate", iterations: int = 12,
        statistics=DEFAULT_STATISTICS, replicas: int = 2, ensemble: int = 8,
        delta: float = 0.15, max_step: float = 0.5, damping: float = 0.1,
        block_seconds: float = 0.01, burn_seconds: float = 0.01,
        measure_seconds: float = 0.04, warmup_seconds: float = 0.03, average_last: int = 3,
        bounds: float = 8.0, seed: int = 0, true: dict | None = None, progress: bool = True,
        verbose: bool = False) -> FitResult:
    """Fit ``names`` to the signal statistics of ``target``; see the module docstring.

    ``init``: starting values; ``bounds``: the search stays within a factor
    ``bounds`` of them. ``method``: "surrogate" or "eki".
    """
    if method not in ("surrogate", "eki"):
        raise P.ParameterError(f"method must be surrogate or eki, got {method!r}")
    bad = [n for n in names if n not in FITTABLE]
    if bad:
        raise P.ParameterError(f"parameter {bad[0]!r} cannot be fitted from signals; allowed: "
                               f"{', '.join(FITTABLE)}")
    if set(init) != set(names):
        raise P.ParameterError(f"init must give exactly {', '.join(names)}")
    if iterations < 1:
        raise P.ParameterError(f"iterations must be >= 1, got {iterations}")
    try:
        check_names(statistics)
    except ValueError as e:
        raise P.ParameterError(str(e)) from None
    for k, v in init.items():
        if not v > 0:
            raise P.ParameterError(f"init: {k} must be > 0 (fitted in log space), got {v}")
    t_start = time.time()
    n = len(names)
    theta0 = np.log(np.array([float(init[k]) for k in names]))
    lo, hi = theta0 - math.log(bounds), theta0 + math.log(bounds)
    ts = max(target.duration(r) for r in range(target.n_rates))
    tmean, tse, _ = target.statistics(statistics, block_seconds)
    y = _vec(tmean, statistics)
    rng = np.random.default_rng(seed)
    if method == "surrogate":
        points = _design(theta0, delta)
        M = replicas
    else:
        points = theta0 + 0.3 * rng.standard_normal((ensemble, n))
        points[0] = theta0
        M = 1
    pop = Population(preset, target.velocities_mm_s, names, np.clip(points, lo, hi),
                     overrides=overrides, replicas=M, statistics=statistics,
                     block_seconds=block_seconds, burn_seconds=burn_seconds,
                     measure_seconds=measure_seconds, warmup_seconds=warmup_seconds,
                     verbose=verbose)
    member_s = pop.measure_seconds
    noise = _Noise(statistics, pop.R)
    hist = {k: [] for k in ("loss", "n_ok", "seconds")}
    hist.update({f"{k}": [] for k in names})
    centers, Js, sigmas = [], [], []
    failures = 0
    bar = Progress(iterations, f"calibrate ({method})", enabled=progress)
    center = theta0.copy()
    J_avg = None
    for it in range(iterations):
        mean, var, bse, okp = pop.evaluate(np.clip(points, lo, hi))
        failures += int(np.sum(~okp))
        noise.add(var, okp)
        ref = 0 if (method == "surrogate" and okp[0]) else int(np.argmax(okp))
        sig = _vec(_sigma(noise, {k: np.nanmean(v, 0) for k, v in bse.items()}, tse, ts,
                          member_s, M), statistics)
        G = np.stack([_vec({k: mean[k][p] for k in statistics}, statistics)
                      for p in range(pop.P)])
        good = okp
        if good.sum() < n + 1:
            raise FitError(f"only {good.sum()} of {pop.P} points ran at iteration {it}: the "
                           "search left the model's stable range (see the failures)")
        a, J = regression_jacobian(pop.points[good], G[good] / sig)
        J_avg = J if J_avg is None else 0.5 * (J_avg + J)
        if method == "surrogate":
            center = pop.points[0]
            r = (G[0] - y) / sig if okp[0] else a - y / sig
            loss = float(np.mean(r ** 2))
            A = J_avg.T @ J_avg
            step = -np.linalg.solve(A + damping * np.diag(np.diag(A)) + 1e-12 * np.eye(n),
                                    J_avg.T @ r)
            norm = np.linalg.norm(step)
            if norm > max_step:
                step *= max_step / norm
            if not okp[0]:
                step = 0.5 * (theta0 - center) if it == 0 else -0.5 * (center - centers[-1])
            centers.append(center.copy())
            new_center = np.clip(center + step, lo, hi)
            points = _design(new_center, delta)
        else:
            Gs = G / sig                         # whitened: noise covariance = I
            ok_idx = np.flatnonzero(good)
            th, g = pop.points[ok_idx], Gs[ok_idx]
            dth, dg = th - th.mean(0), g - g.mean(0)
            Cthg = dth.T @ dg / (len(ok_idx) - 1)
            Cgg = dg.T @ dg / (len(ok_idx) - 1)
            yw = y / sig
            gain = Cthg @ np.linalg.inv(Cgg + np.eye(len(yw)))
            new = pop.points.copy()
            for j in range(pop.P):
                if okp[j]:
                    pert = yw + rng.standard_normal(len(yw))
                    new[j] = pop.points[j] + gain @ (pert - Gs[j])
                else:
                    new[j] = th.mean(0) + 0.5 * (pop.points[j] - th.mean(0))
            center = th.mean(0)
            loss = float(np.mean((g.mean(0) - yw) ** 2))
            centers.append(center.copy())
            points = np.clip(new, lo, hi)
        Js.append(J_avg)
        sigmas.append(sig)
        hist["loss"].append(loss)
        hist["n_ok"].append(int(okp.sum()))
        hist["seconds"].append(time.time() - t_start)
        for i, k in enumerate(names):
            hist[k].append(float(np.exp(center[i])))
        bar.update(it + 1, f"loss {loss:.3g} " + " ".join(
            f"{k}={math.exp(center[i]):.4g}" for i, k in enumerate(names)))
    bar.close()
    k_last = min(average_last, len(centers))
    est = np.mean(np.array(centers[-k_last:]), 0)
    sd, corr, ident = uncertainty(Js[-1], sigmas[-1], names)
    # The estimate averages k_last noisy centres; the Fisher sd is that of
    # one centre fitted to the target's noise: both enter.
    rec = {k: float(np.exp(est[i])) for i, k in enumerate(names)}
    unc = {k: float(sd[i]) for i, k in enumerate(names)}
    interval = {k: [float(np.exp(est[i] - 2 * sd[i])), float(np.exp(est[i] + 2 * sd[i]))]
                for i, k in enumerate(names)}
    return FitResult(method=method, names=tuple(names), initial={k: float(init[k]) for k in names},
                     recovered=rec, uncertainty=unc, interval=interval, identifiable=ident,
                     correlation=corr.tolist(), iterations=iterations,
                     wall_s=time.time() - t_start, history={k: np.array(v) for k, v in hist.items()},
                     true=true, statistics=tuple(statistics), failures=failures)


def save_history(path, result: FitResult):
    import h5py
    with h5py.File(path, "w") as f:
        g = f.create_group("history")
        for k, v in result.history.items():
            g[k] = np.asarray(v)
        f.attrs["result_json"] = json.dumps(result.as_json(), default=float)
