"""Calibration from measured signals alone: stationary statistics of a
population of parameter points, run as one vmapped batch with continuation.

The target (:mod:`jaxgran.calibration.targets`) gives, per velocity, long-time
statistics of the cover signals (:mod:`jaxgran.analysis.sigstats`). Gradients of a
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
  moves the centre. The estimate is the minimum of one response surface
  fitted to every member of the last half of the iterations.
* ``method="eki"``: ensemble Kalman inversion (Iglesias, Law & Stuart,
  Inverse Problems 29 (2013) 045001) with perturbed observations; the
  ensemble is the population.

Noise (:func:`_sigma`): a statistic's variance is the spread of the ``M``
replicas (pooled over points and iterations), which includes the
packing-to-packing variance that block standard errors miss; the target
(one or several records per velocity of the same process) gets that
variance scaled by the record lengths and divided by its repeats, or its
own block error if larger.

Uncertainty (:func:`final_estimate`): ``Cov(log theta) = (J^T S^-1 J)^-1``
with the response-surface Jacobian ``J`` at the estimate and ``S`` the
target-plus-simulator noise, inflated by the Birge ratio, widened to a
bootstrap over (iteration, packing) groups, and set to 1 for a Jacobian
column that fails a chi-square test. Then the profile check
(:func:`profile_check`) simulates at the edges of each interval and widens
any side where the statistics do not move by Delta chi^2 = 4. A parameter
with an open side, or a relative standard deviation of at least
``IDENTIFIABLE_SD``, is reported as not identifiable from these statistics
rather than as a number.

Shapes: ``P`` points, ``R`` velocities, ``M`` replicas; members are
point-major, ``b = (p R + r) M + m``.
"""

from __future__ import annotations

import dataclasses as _dc
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.model import params as P
from jaxgran.engine import system as S
from jaxgran.calibration.history import CalibrationError, read_history, write_history
from jaxgran.calibration.least_squares import IDENTIFIABLE_SD
from jaxgran.engine.batching import batch_sharding, place
from jaxgran.io.progress import Progress
from jaxgran.engine.runner import grow_capacity
from jaxgran.calibration.targets import SignalTarget
from jaxgran.model.health import healthy
from jaxgran.model.neighbors import MAX_REALLOCATIONS, error_code, until_it_fits
from jaxgran.analysis.sigstats import blocking_se, check_names
from jaxgran.engine.sweep import make_block_statistics
from jaxgran.engine import packing

__all__ = ["DEFAULT_STATISTICS", "FITTABLE", "Population", "FitResult", "FitError", "fit",
           "uncertainty", "regression_jacobian", "surface_minimum", "save_history",
           "final_estimate", "reanalyze", "load_history", "jacobian_significance",
           "probe_profile", "profile_check", "profile_direction", "edge_response", "edge_holds",
           "apply_profile", "EDGE_CHI2", "IDENTIFIABLE_SD"]

DEFAULT_STATISTICS = ("force_x_mean", "height_mean", "force_y_std", "height_std",
                      "band_x_300_1000", "band_y_1000_3000")
FITTABLE = ("K", "gamma", "mu", "Y", "kt_ratio", "cover_mass")


class FitError(CalibrationError):
    """A calibration from signals could not go on (the CLI reports it in one
    line, exit 3, as every CalibrationError)."""


class Population:
    """``P x R x M`` members run as one batch; see the module docstring."""

    def __init__(self, preset: str, velocities_mm_s, names, points, *, overrides=(),
                 replicas: int = 2, point_seeds=None, statistics=DEFAULT_STATISTICS,
                 block_seconds: float = 0.01,
                 burn_seconds: float = 0.01, measure_seconds: float = 0.04,
                 warmup_seconds: float = 0.03, prepared_at: dict | None = None,
                 verbose: bool = False):
        check_names(statistics)
        self.names = tuple(names)
        self.statistics = tuple(statistics)
        self.velocities = np.asarray(velocities_mm_s, np.float64)
        self.R, self.M = len(self.velocities), int(replicas)
        points = np.atleast_2d(np.asarray(points, np.float64))
        self.P = points.shape[0]
        # Packing seed of member (p, r, m): m + M * point_seeds[p] (default
        # 0): the same packings at every point (common random numbers).
        self.point_seeds = np.zeros(self.P, int) if point_seeds is None else \
            np.asarray(point_seeds, int)
        self.preset, self.overrides, self.verbose = preset, list(overrides), verbose
        self._burn_s, self._meas_s = burn_seconds, measure_seconds
        self._build(dict(prepared_at or {}))
        # The record interval and the block length (static: they size the
        # compiled statistics) are those of the first build's dt; each member
        # runs at its own stable dt (a Params leaf).
        self.dt_ref = self.base[0]["dt"]
        self.n_block = max(4, int(round(block_seconds / (self.record_every * self.dt_ref))))
        self._compile()
        self.set_points(points)
        self.warmup(warmup_seconds)

    def _build(self, values: dict):
        """The batch, its packings settled at the preset with ``values``;
        the points are then substituted into the parameter leaves."""
        self.base = [S.make_spec(self.preset, self.overrides + list(values.items()) +
                                 [("cover_velocity", v / 10.0)]) for v in self.velocities]
        specs, seeds = [], []
        for p in range(self.P):
            for r in range(self.R):
                for m in range(self.M):
                    specs.append(self.base[r])
                    seeds.append(int(m + self.M * self.point_seeds[p]))
        self.record_every = self.base[0]["record_every"]
        self.system = packing.build_from_specs(specs, seeds, verbose=self.verbose)
        self.sharding = batch_sharding(self.system.size)

    def reprepare(self, values: dict, warmup_seconds: float):
        """Settle new packings at ``values`` (the same preparation as a
        target made at those values) and shear them for ``warmup_seconds``.

        A settled packing remembers its preparation: on the small cell at
        4 mm/s the cover height of packings settled at 4 K sat 0.15 d above
        that of packings settled at K after 0.17 s of shear, which is the
        size of the effect of K itself (docs/calibration.md, section 7)."""
        points = self.points
        self._build({k: float(v) for k, v in values.items()})
        self._compile()
        self.set_points(points)
        self.warmup(warmup_seconds)

    # -- batch plumbing ---------------------------------------------------
    def _records(self, seconds):
        mult = self._mult
        n = int(math.ceil(seconds / (self.record_every * self.dt_ref)))
        return max(mult, -(-n // mult) * mult)

    def _compile(self):
        self._run, self._mult = make_block_statistics(self.system, self.statistics, self.n_block)
        mult = self._mult
        nb_meas = max(2, self._records(self._meas_s) // self.n_block)
        n_meas = nb_meas * self.n_block
        self.n_burn, self.n_meas = self._records(self._burn_s), -(-n_meas // mult) * mult

    def _place(self, tree):
        return place(tree, self.sharding)

    def member_values(self, points) -> dict:
        """``{name: [B]}`` values of every member from ``points [P, n]`` (log space)."""
        rep = self.R * self.M
        return {k: np.repeat(np.exp(points[:, i]), rep) for i, k in enumerate(self.names)}

    def set_points(self, points):
        """Place the members at ``points [P, n_params]`` (one row per member, in the fit's
        parameter order)."""
        points = np.atleast_2d(np.asarray(points, np.float64))
        if points.shape != (self.P, len(self.names)):
            raise ValueError(f"points must be [{self.P}, {len(self.names)}], got {points.shape}")
        vals = self.member_values(points)
        sysm = self.system
        # The stable dt depends on the point only (not on the velocity or
        # the packing): one per point, repeated over its members.
        dts = [P.auto_dt(dict(self.base[0], **{k: float(math.exp(x)) for k, x in
                                               zip(self.names, pt)})) for pt in points]
        dtype = sysm.params.K.dtype
        new = {k: jnp.asarray(v, dtype) for k, v in vals.items()}
        new["dt"] = jnp.asarray(np.repeat(dts, self.R * self.M), dtype)
        sysm.params = sysm.params.set(**new)
        self.points = points

    def warmup(self, seconds):
        """Shear every member for ``seconds`` (plus one measurement, discarded)."""
        if seconds > 0:
            self._evaluate(self._records(seconds))

    def _evaluate(self, n_burn):
        sysm = self.system
        n_meas = self.n_meas
        def attempt():
            out = self._run(self._place(sysm.params), self._place(sysm.state), int(n_burn),
                            int(n_meas))
            health = out[2]
            return out, error_code(health["nbr_error"]), bool(
                np.all(np.isfinite(np.asarray(health["overlap"]))))

        def grow(code):
            grow_capacity(sysm, code)
            self._compile()
        (state, per, health), _ = until_it_fits(attempt, grow, lambda code: FitError(
            f"neighbour list kept overflowing after {MAX_REALLOCATIONS} reallocations"))
        ov = np.asarray(health["overlap"], np.float64)
        disp = np.asarray(health["disp_ratio"], np.float64)
        per = {k: np.asarray(v, np.float64) for k, v in per.items()}
        finite = np.all(np.stack([np.all(np.isfinite(v), -1) for v in per.values()]), 0)
        ok = finite & healthy(ov, disp)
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

    def evaluate(self, points, *, burn_seconds: float | None = None):
        """Statistics at ``points [P, n]`` (log values), after continuation
        (``burn_seconds``, default the population's, of re-shear first).

        Returns ``(member {stat: [P, R, M]}, block_se {stat: [P, R, M]},
        ok [P])``: each member's statistic (mean over its blocks) and its
        blocking error; a point with a failed member is not ok and its
        numbers are NaN.
        """
        self.set_points(points)
        per, ok, _ = self._evaluate(self.n_burn if burn_seconds is None else
                                    self._records(burn_seconds))
        P_, R, M = self.P, self.R, self.M
        okp = ok.reshape(P_, R * M).all(1)
        memb, bse = {}, {}
        for k, v in per.items():
            memb[k] = np.where(okp[:, None, None], v.mean(-1).reshape(P_, R, M), np.nan)
            bse[k] = blocking_se(v).reshape(P_, R, M)
        return memb, bse, okp

    @property
    def measure_seconds(self):
        return self.n_meas * self.record_every * self.dt_ref


# ---------------------------------------------------------------------------
# noise, residuals, uncertainty
# ---------------------------------------------------------------------------

def _sigma(res, seed_id, bse, target_se, target_seconds, member_seconds, span_seconds=None,
           repeats: int = 1):
    """sd of (fitted statistic - target statistic), ``[q]``, from the
    residuals ``res [rows, q]`` of the members about the response surface.

    Simulator side: the members are not independent (continuation carries a
    slow fluctuation of a packing from one iteration to the next, and
    members of the same packing seed share it), so the fitted value's
    variance is the larger of ``var(res) / rows`` and the variance of the
    per-seed mean residuals divided by the number of seeds. Target side: one
    realisation of one packing over ``target_seconds`` per record, with
    ``repeats`` records (other packings) per velocity: the largest of its
    blocking error (pooled over the repeats), the member variance and the
    packing-to-packing variance (that of the per-seed means, followed over
    ``span_seconds``), each scaled by the ratio of the record lengths
    (ergodic decay) and divided by the repeats.
    """
    rep = np.fmax(np.var(res, 0, ddof=1) if len(res) > 1 else np.nan, np.nanmean(bse, 0) ** 2)
    ids = np.unique(seed_id)
    sim = rep / len(res)
    tvar = np.fmax(rep * min(1.0, member_seconds / target_seconds) / repeats, target_se ** 2)
    if len(ids) > 1:
        between = np.stack([res[seed_id == i].mean(0) for i in ids]).var(0, ddof=1)
        sim = np.fmax(sim, between / len(ids))
        span = member_seconds if span_seconds is None else span_seconds
        tvar = np.fmax(tvar, between * min(1.0, span / target_seconds) / repeats)
    return np.sqrt(sim + tvar)


def _vec(d: dict, names):
    return np.concatenate([np.atleast_1d(d[k]) for k in names])


def _member_rows(stats: dict, names):
    """``[P, M, R q]`` rows from ``{name: [P, R, M]}``: member (p, m)'s
    statistics in :func:`_vec`'s order (name-major, then velocity)."""
    return np.concatenate([np.swapaxes(np.asarray(stats[k]), 1, 2) for k in names], axis=-1)


def regression_jacobian(points, G):
    """Least-squares fit ``G ~ a + J (theta - c)`` over the rows of
    ``points [P, n]`` and ``G [P, q]``, ``c`` the mean of the points.
    Returns ``(a [q], J [q, n], c [n], residual variance [q] (NaN without
    degrees of freedom))``."""
    c = points.mean(0)
    A = np.hstack([np.ones((len(points), 1)), points - c])
    coef, *_ = np.linalg.lstsq(A, G, rcond=None)
    dof = len(points) - A.shape[1]
    res = G - A @ coef
    var = np.sum(res ** 2, 0) / dof if dof > 0 else np.full(G.shape[1], np.nan)
    return coef[0], coef[1:].T, c, var


def surface_minimum(a, J, c, y, sigma, lo, hi, *, damping=0.0, anchor=None):
    """theta minimising ``|(a + J (theta - c) - y) / sigma|^2`` (damped
    towards ``anchor``, default c), clipped to ``[lo, hi]``."""
    Jw, rw = J / sigma[:, None], (a - y) / sigma
    anchor = c if anchor is None else anchor
    rw = rw + Jw @ (anchor - c)
    A = Jw.T @ Jw
    n = A.shape[0]
    step = -np.linalg.solve(A + damping * np.diag(np.diag(A)) + 1e-12 * np.trace(A) * np.eye(n),
                            Jw.T @ rw)
    return np.clip(anchor + step, lo, hi)


def jacobian_significance(TH, GG):
    """Per parameter: how far its Jacobian column stands out of the
    regression's noise. With ``t_i = J_i / se(J_i)`` over the ``q``
    statistics, ``sum t_i^2`` is chi-square with q degrees of freedom for a
    column that is pure noise; the returned ``z = (sum t_i^2 - q) /
    sqrt(2 q)`` is about 0 +- 1 for noise and large for a real response."""
    _, J, c, var = regression_jacobian(TH, GG)
    A = np.hstack([np.ones((len(TH), 1)), TH - c])
    var = np.nan_to_num(var, nan=0.0)                            # no dof: se = 0 -> t = 0
    inv = np.linalg.pinv(A.T @ A)
    se = np.sqrt(np.outer(var, np.diag(inv)[1:]))                # [q, n]
    t2 = np.sum((J / np.where(se > 0, se, np.inf)) ** 2, 0)
    q = GG.shape[1]
    return (t2 - q) / math.sqrt(2.0 * q)


def bootstrap_estimates(TH, GG, EE, ID, groups, y, sig_target, yse, ts, member_s, span, lo, hi,
                        *, repeats: int = 1, n_boot: int = 200, rng=None):
    """``[n_boot, n]`` estimates of log theta, each from a surface refitted
    to the member rows resampled by group (with replacement) and minimised
    against the target perturbed by ``sig_target``."""
    rng = np.random.default_rng(0) if rng is None else rng
    ug = np.unique(groups)
    out = []
    for _ in range(n_boot):
        pick = rng.choice(ug, size=len(ug), replace=True)
        rows = np.concatenate([np.flatnonzero(groups == g) for g in pick])
        a, J, c, _ = regression_jacobian(TH[rows], GG[rows])
        sig = _sigma(GG[rows] - (a + (TH[rows] - c) @ J.T), ID[rows], EE[rows], yse, ts,
                     member_s, span, repeats)
        yb = y + sig_target * rng.standard_normal(len(y))
        out.append(surface_minimum(a, J, c, yb, sig, lo, hi))
    return np.array(out)


def _fisher_inverse(J, sigma):
    """``(J^T S^-1 J)^-1`` with ``S = diag(sigma^2)``; a null direction (no
    statistic responds) gets a huge, not an infinite, variance."""
    Jw = J / sigma[:, None]
    F = Jw.T @ Jw
    return np.linalg.inv(F + 1e-12 * max(np.trace(F), 1e-300) * np.eye(len(F)))


def uncertainty(J, sigma, names):
    """Standard deviations of log(theta) and their correlation from the
    linearised model ``(J^T S^-1 J)^-1`` (``J`` in units of sigma is
    ``J / sigma``); plus which parameters are identifiable."""
    cov = _fisher_inverse(J, sigma)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = cov / np.outer(np.where(sd > 0, sd, 1), np.where(sd > 0, sd, 1))
    ident = {k: bool(sd[i] < IDENTIFIABLE_SD) for i, k in enumerate(names)}
    return sd, corr, ident


# ---------------------------------------------------------------------------
# the profile check: is the reported interval as wide as the data say?
# ---------------------------------------------------------------------------

# Delta chi^2 at the edge of a 2-sd interval (profile likelihood, one
# parameter): the level that the probes must reach for an edge to hold.
EDGE_CHI2 = 4.0


def profile_direction(J, sigma, i):
    """The profile path of parameter ``i`` in the local linear model: the
    direction ``v`` (``v[i] = 1``) along which the other parameters follow
    their conditional optimum, ``v = C[:, i] / C[i, i]`` with ``C`` the
    inverse Fisher matrix of ``J / sigma`` (on it, Delta chi^2 = t^2 /
    C[i, i])."""
    C = _fisher_inverse(J, sigma)
    v = C[:, i] / C[i, i]
    v[i] = 1.0
    return v


def edge_response(G_edge, G_centre, predicted, sigma, *, se_floor=None):
    """How much of the predicted response an edge point shows, from paired
    member rows ``[g, q]`` (the same packing and evaluation in row j of
    both: common random numbers) and the linear surface's prediction
    ``predicted [q]`` of their difference, in units of the fit's noise
    ``sigma [q]``.

    With ``D`` the mean paired difference and ``se`` its standard error
    (at least ``se_floor(g)``, for pairs that are not independent:
    continued evaluations of one packing share its slow fluctuations), the
    weighted projection ``a = sum w D / sum w P`` (``w = P / sigma^2``) is 1
    where the statistics respond as the surface says and 0 where they do
    not respond, with ``se_a = sqrt(sum w^2 se^2) / sum w P``. Only the
    statistics the parameter is predicted to move weigh in, so the noise
    of the others does not drown the test. Returns ``(a, se_a, Delta chi^2
    predicted = sum P^2 / sigma^2)``; NaN when fewer than two pairs."""
    d = np.asarray(G_edge, np.float64) - np.asarray(G_centre, np.float64)
    d = d[np.all(np.isfinite(d), 1)]
    P_ = np.asarray(predicted, np.float64)
    w = P_ / sigma ** 2
    norm = float(np.sum(w * P_))
    if len(d) < 2 or not norm > 0:
        return math.nan, math.nan, norm
    D, se = d.mean(0), d.std(0, ddof=1) / math.sqrt(len(d))
    if se_floor is not None:
        se = np.fmax(se, se_floor(len(d)))
    return float(np.sum(w * D)) / norm, float(np.sqrt(np.sum(w ** 2 * se ** 2))) / norm, norm


def edge_holds(a, se_a, predicted_chi2):
    """An edge holds when the response it shows, less one standard error,
    still gives ``EDGE_CHI2``: ``(a - se_a)^2 Delta_pred >= 4`` with ``a -
    se_a > 0``."""
    lo = np.nan_to_num(np.asarray(a) - np.asarray(se_a), nan=-np.inf)
    return (lo > 0) & (np.where(lo > 0, lo, 0.0) ** 2 * np.asarray(predicted_chi2) >= EDGE_CHI2)


def probe_profile(evaluate, est, J, sigma, sd, lo, hi, *, rounds: int = 3,
                  t_min: float = 0.05, t_max: float = 2 * IDENTIFIABLE_SD, member_var=None,
                  max_move: float = 1.0):
    """Check the interval of each parameter by simulating at its edges.

    The linear surface's interval is only as good as the surface: where the
    statistics stop responding (gamma above critical damping,
    docs/calibration.md 11.1) its local slope makes the interval too narrow.
    So each side of each parameter's 2-sd interval is probed on the profile
    path (:func:`profile_direction`) at ``est +- t v``: the side holds at
    ``t`` when the statistics there move, one standard error included, by
    enough of the surface's predicted response ``J t v`` to give
    ``EDGE_CHI2`` (:func:`edge_response`, :func:`edge_holds`; its error at
    least what ``member_var`` allows). ``t`` starts at ``2 sd`` (at least ``t_min``) and
    grows geometrically to ``t_max`` over ``rounds``; a side that does not
    hold at ``t_max`` is open: the parameter is not bounded there (with one
    round, only ``t0`` is probed). The pairs of every round that probed a
    side at the same ``t`` are pooled (one test on all of them, not one
    chance per round to pass by noise). An edge point that had to be moved
    (another parameter more than ``max_move`` off the estimate, or out of
    ``[lo, hi]``) is off the profile path, where Delta chi^2 is larger: its
    side cannot hold in that round.

    The test is one-sided against a false bound: an edge exactly at the
    2-sd level (Delta chi^2 = 4) never holds, so a correct interval is
    widened at least one step, and "open" means "not confirmed at this
    probe's precision", not "flat".

    ``evaluate(points [2n+1, n]) -> G [2n+1, g, q]``: paired member rows
    (NaN for a point that failed) at the estimate (row 0) and the edges
    (``1 + 2 i``: +, ``2 + 2 i``: -). Returns ``(t [n, 2], held [n, 2],
    log)``: the half-width in log space of each side (+, -) and whether it
    held; ``log`` lists each round's points, rows, moved flags, and the
    pooled responses ``a``, their errors and the predicted Delta chi^2.
    """
    n = len(est)
    dirs = [profile_direction(J, sigma, i) for i in range(n)]
    t0 = np.clip(2 * np.asarray(sd, np.float64), t_min, t_max)
    sched = [t0 * (t_max / t0) ** (k / (rounds - 1)) if rounds > 1 else t0 for k in range(rounds)]
    t = np.repeat(t0[:, None], 2, 1)
    held = np.zeros((n, 2), bool)
    pool = [[None, None] for _ in range(n)]          # (t, edge rows, centre rows) per side
    floor = None
    if member_var is not None:
        # The pairs of a side are few packings followed through continued
        # evaluations, so their own spread underestimates the error of their
        # mean: it cannot be smaller than the fit's within-packing member
        # variance (``member_var [q]``, over every row of the final surface)
        # allows for two independent members per pair. The packing's own
        # offset is shared by the pair (same seed) and cancels.
        floor = lambda m: np.sqrt(2.0 * member_var / m)
    log = dict(points=[], rows=[], response=[], response_se=[], predicted_chi2=[], t=[],
               moved=[])
    for k in range(rounds):
        if held.all():
            break
        t = np.where(held, t, np.repeat(sched[k][:, None], 2, 1))
        pts = [est]
        moved = np.zeros((n, 2), bool)
        for i in range(n):
            for j, s in enumerate((+1.0, -1.0)):
                want = est + s * t[i, j] * dirs[i]
                got = np.clip(want, np.fmax(lo, est - max_move), np.fmin(hi, est + max_move))
                got[i] = np.clip(want[i], lo[i], hi[i])
                moved[i, j] = not np.allclose(got, want, rtol=0, atol=1e-12)
                pts.append(got)
        pts = np.array(pts)
        G = np.asarray(evaluate(pts), np.float64)
        a, se_a, pred = (np.full((n, 2), np.nan) for _ in range(3))
        for i in range(n):
            for j in range(2):
                edge, centre = G[1 + 2 * i + j], G[0]
                if pool[i][j] is not None and pool[i][j][0] == t[i, j]:
                    edge = np.concatenate([pool[i][j][1], edge])
                    centre = np.concatenate([pool[i][j][2], centre])
                pool[i][j] = (t[i, j], edge, centre)
                a[i, j], se_a[i, j], pred[i, j] = edge_response(
                    edge, centre, J @ (pts[1 + 2 * i + j] - est), sigma, se_floor=floor)
        held |= edge_holds(a, se_a, pred) & ~moved
        for key, val in (("points", pts), ("rows", G), ("response", a), ("response_se", se_a),
                         ("predicted_chi2", pred), ("t", t.copy()), ("moved", moved)):
            log[key].append(val)
    return t, held, {k: np.array(v) for k, v in log.items()}


def apply_profile(fin: dict, names, t, held) -> dict:
    """``fin`` (:func:`final_estimate`) with the probed intervals: the
    interval of each parameter widened to its probed sides (never narrowed),
    an open side set to None, and a parameter with an open side, or a probed
    sd (half the wider side) at or above ``IDENTIFIABLE_SD``, not
    identifiable."""
    out = dict(fin, uncertainty=dict(fin["uncertainty"]), interval=dict(fin["interval"]),
               identifiable=dict(fin["identifiable"]))
    for i, k in enumerate(names):
        x = math.log(fin["recovered"][k])
        lo0, hi0 = fin["interval"][k]
        hi = max(hi0, math.exp(x + t[i, 0])) if held[i, 0] else None
        lo = min(lo0, math.exp(x - t[i, 1])) if held[i, 1] else None
        out["interval"][k] = [lo, hi]
        sd = max(fin["uncertainty"][k], float(t[i].max()) / 2)
        out["uncertainty"][k] = sd if held[i].all() else max(sd, 1.0)
        out["identifiable"][k] = bool(held[i].all() and out["uncertainty"][k] < IDENTIFIABLE_SD
                                      and fin["identifiable"][k])
    return out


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
    birge_ratio: float = 1.0

    def errors(self):
        """Relative errors ``recovered / true - 1`` per parameter (None without ``true``)."""
        if not self.true:
            return None
        return {k: self.recovered[k] / self.true[k] - 1.0 for k in self.names if k in self.true}

    def within(self):
        """Whether each true value lies in its interval (an open side, None,
        is unbounded)."""
        if not self.true:
            return None
        return {k: inside(self.interval[k], self.true[k]) for k in self.names if k in self.true}

    def as_json(self) -> dict:
        """The fit as a JSON-ready dict (the CLI's ``--json``, the history file's
        attribute)."""
        out = dict(method=self.method, params=list(self.names), initial=self.initial,
                   recovered={k: (self.recovered[k] if self.identifiable[k] else None)
                              for k in self.names},
                   estimate=self.recovered, uncertainty=self.uncertainty,
                   interval_2sd=self.interval, identifiable=self.identifiable,
                   correlation=self.correlation, iterations=self.iterations,
                   wall_s=self.wall_s, statistics=list(self.statistics), failures=self.failures,
                   birge_ratio=self.birge_ratio)
        if self.true:
            out.update(true=self.true, relative_error=self.errors(), true_inside_2sd=self.within())
        return out


def inside(interval, x) -> bool:
    """Whether ``x`` lies in ``interval = (lo, hi)`` (None: unbounded on that side)."""
    lo, hi = interval
    return bool((lo is None or lo <= x) and (hi is None or x <= hi))


def _design(center, delta):
    n = len(center)
    pts = [center]
    for i in range(n):
        for s in (+1.0, -1.0):
            e = np.zeros(n)
            e[i] = s * delta
            pts.append(center + e)
    return np.array(pts)


@_dc.dataclass(frozen=True)
class FitConfig:
    """How a signals fit searches and measures; :func:`fit`'s own arguments
    say what is fitted (the target, the cell, the parameters and their
    starting values). Checked when made.

    ``method``: "surrogate" (centre and axis points ``delta`` apart in log
    space, ``replicas`` members each; a damped step of at most ``max_step``
    to the response surface's minimum, ``damping`` its Levenberg term) or
    "eki" (``ensemble`` points, one member each, spread over ``replicas``
    packings). ``iterations`` (>= 2); the estimate is the minimum of the
    response surface fitted to every member of the last half of them.
    ``statistics`` (:mod:`jaxgran.analysis.sigstats` names) over blocks of
    ``block_seconds``; every evaluation re-shears ``burn_seconds`` and
    measures ``measure_seconds``, the packings first sheared
    ``warmup_seconds``. ``bounds``: the search stays within this factor of
    the starting values. ``seed``: the EKI draws and the bootstrap.

    ``reprepare_at``: at that iteration (-1: a third of the way) the
    packings are settled anew at the current centre (:meth:`Population.
    reprepare`), so that the measured half of the fit runs on packings
    prepared like the target's; None: never.

    ``probe_rounds``: rounds of the profile check (:func:`probe_profile`;
    0: none), each ``probe_evaluations`` continued evaluations at the
    estimate and the edges of its intervals, the first after
    ``probe_burn_seconds`` of re-shear.
    """
    method: str = "surrogate"
    iterations: int = 10
    statistics: tuple = DEFAULT_STATISTICS
    replicas: int = 3
    ensemble: int = 8
    delta: float = 0.15
    max_step: float = 0.5
    damping: float = 0.1
    block_seconds: float = 0.01
    burn_seconds: float = 0.01
    measure_seconds: float = 0.03
    warmup_seconds: float = 0.05
    bounds: float = 8.0
    seed: int = 0
    reprepare_at: int | None = -1
    probe_rounds: int = 3
    probe_evaluations: int = 3
    probe_burn_seconds: float = 0.03

    def __post_init__(self):
        object.__setattr__(self, "statistics", tuple(self.statistics))
        if self.method not in ("surrogate", "eki"):
            raise P.ParameterError(f"method must be surrogate or eki, got {self.method!r}")
        if self.iterations < 2:
            raise P.ParameterError(f"iterations must be >= 2, got {self.iterations}")
        if self.probe_rounds < 0 or (self.probe_rounds and self.probe_evaluations < 1):
            raise P.ParameterError("probe_rounds must be >= 0 and probe_evaluations >= 1, got "
                                   f"{self.probe_rounds} and {self.probe_evaluations}")
        try:
            check_names(self.statistics)
        except ValueError as e:
            raise P.ParameterError(str(e)) from None

    def replace(self, **changes) -> "FitConfig":
        """A copy with ``changes`` (checked again)."""
        return _dc.replace(self, **changes)


def fit(target: SignalTarget, *, preset: str, names=("K", "gamma"), init: dict,
        overrides=(), config: FitConfig = FitConfig(), true: dict | None = None,
        progress: bool = True, verbose: bool = False) -> FitResult:
    """Fit ``names`` to the signal statistics of ``target`` from ``init``
    (starting values, each > 0: fitted in log space), the members built
    from ``preset`` with ``overrides``; ``config`` (:class:`FitConfig`):
    how it searches and measures. ``true``: known values, reported against.
    See the module docstring.
    """
    if not isinstance(config, FitConfig):
        raise P.ParameterError(f"config must be a FitConfig, got {type(config).__name__}")
    bad = [n for n in names if n not in FITTABLE]
    if bad:
        raise P.ParameterError(f"parameter {bad[0]!r} cannot be fitted from signals; allowed: "
                               f"{', '.join(FITTABLE)}")
    if set(init) != set(names):
        raise P.ParameterError(f"init must give exactly {', '.join(names)}")
    P.check_positive(init, "init:")
    c = config
    method, iterations, statistics, replicas = c.method, c.iterations, c.statistics, c.replicas
    block_seconds, burn_seconds = c.block_seconds, c.burn_seconds
    measure_seconds, warmup_seconds = c.measure_seconds, c.warmup_seconds
    seed, reprepare_at, probe_rounds = c.seed, c.reprepare_at, c.probe_rounds
    t_start = time.time()
    if reprepare_at == -1:
        reprepare_at = iterations // 3
    n = len(names)
    theta0 = np.log(np.array([float(init[k]) for k in names]))
    lo, hi = theta0 - math.log(c.bounds), theta0 + math.log(c.bounds)
    ts, n_rep = target.record_seconds(), target.repeats()
    tmean, tse, _ = target.statistics(statistics, block_seconds)
    y, yse = _vec(tmean, statistics), _vec(tse, statistics)
    rng = np.random.default_rng(seed)
    if method == "surrogate":
        points, M = _design(theta0, c.delta), replicas
    else:
        points, M = theta0 + 0.3 * rng.standard_normal((c.ensemble, n)), 1
        points[0] = theta0
    points = np.clip(points, lo, hi)
    # EKI: one member per point, the points spread over `replicas` packings.
    pseeds = None if method == "surrogate" else np.arange(len(points)) % replicas
    pop = Population(preset, target.rates, names, points, overrides=overrides,
                     replicas=M, point_seeds=pseeds, statistics=statistics, block_seconds=block_seconds,
                     burn_seconds=burn_seconds, measure_seconds=measure_seconds,
                     warmup_seconds=warmup_seconds, verbose=verbose)
    member_s = pop.measure_seconds
    hist = {k: [] for k in ("loss", "n_ok", "seconds")}
    hist.update({k: [] for k in names})
    rows_th, rows_g, rows_bse, rows_id = [], [], [], []
    failures = 0
    bar = Progress(iterations + probe_rounds, f"calibrate ({method})", enabled=progress)
    for it in range(iterations):
        if it == reprepare_at and it > 0:
            centre = (pop.points[0] if method == "surrogate" else pop.points.mean(0))
            pop.reprepare({k: math.exp(centre[i]) for i, k in enumerate(names)},
                          warmup_seconds)
        memb, bse, okp = pop.evaluate(points)
        failures += int(np.sum(~okp))
        if okp.sum() < n + 1:
            raise FitError(f"only {okp.sum()} of {pop.P} points ran at iteration {it}: the "
                           "search left the model's stable range (overlap, NaN or skin)")
        # One row per member: [P M, q] statistics, [P M, n] points.
        G = _member_rows(memb, statistics).reshape(pop.P * M, -1)
        E = _member_rows(bse, statistics).reshape(pop.P * M, -1)
        th = np.repeat(pop.points, M, axis=0)
        sid = np.array([m + M * pop.point_seeds[p] for p in range(pop.P) for m in range(M)])
        good = np.repeat(okp, M)
        a, J, c0, _ = regression_jacobian(th[good], G[good])
        res = G[good] - (a + (th[good] - c0) @ J.T)
        rows_th.append(th[good])
        rows_g.append(G[good])
        rows_bse.append(E[good])
        rows_id.append(sid[good])
        sig = _sigma(res, sid[good], E[good], yse, ts, member_s, repeats=n_rep)
        loss = float(np.mean(((a - y) / sig) ** 2))
        if method == "surrogate":
            center = pop.points[0] if okp[0] else c0
            new_center = surface_minimum(a, J, c0, y, sig, lo, hi, damping=c.damping,
                                         anchor=center)
            step = new_center - center
            norm = np.linalg.norm(step)
            if norm > c.max_step:
                new_center = center + step * (c.max_step / norm)
            points = np.clip(_design(new_center, c.delta), lo, hi)
        else:
            # EKI with perturbed observations, whitened so the noise is I.
            ok_idx = np.flatnonzero(okp)
            thp, gp = pop.points[ok_idx], G[ok_idx] / sig
            dth, dg = thp - thp.mean(0), gp - gp.mean(0)
            Cthg = dth.T @ dg / (len(ok_idx) - 1)
            Cgg = dg.T @ dg / (len(ok_idx) - 1)
            gain = Cthg @ np.linalg.inv(Cgg + np.eye(len(y)))
            new = pop.points.copy()
            for j in range(pop.P):
                if okp[j]:
                    new[j] = pop.points[j] + gain @ (y / sig + rng.standard_normal(len(y))
                                                     - G[j] / sig)
                else:
                    new[j] = thp.mean(0) + 0.5 * (pop.points[j] - thp.mean(0))
            center = thp.mean(0)
            points = np.clip(new, lo, hi)
        hist["loss"].append(loss)
        hist["n_ok"].append(int(okp.sum()))
        hist["seconds"].append(time.time() - t_start)
        for i, k in enumerate(names):
            hist[k].append(float(np.exp(center[i])))
        bar.update(it + 1, f"loss {loss:.3g} " + " ".join(
            f"{k}={math.exp(center[i]):.4g}" for i, k in enumerate(names)))
    # The estimate: one response surface over every member of the last half
    # of the iterations (the first ones are the approach).
    keep = slice(iterations // 2, None)
    TH, GG, EE, ID = (np.concatenate(r[keep]) for r in (rows_th, rows_g, rows_bse, rows_id))
    groups = np.concatenate([it * 1000 + ids for it, ids in enumerate(rows_id[keep])])
    span = (iterations - iterations // 2) * (pop.n_burn + pop.n_meas) * pop.record_every * \
        pop.dt_ref
    rows = dict(rows_theta=TH, rows_stats=GG, rows_block_se=EE, rows_seed=ID, rows_group=groups,
                target_stats=y, target_se=yse, target_seconds=ts, target_repeats=n_rep,
                member_seconds=member_s,
                span_seconds=span, lo=lo, hi=hi)
    fin = final_estimate(rows, names, seed=seed)
    if probe_rounds:
        done = [iterations]

        def on_round(values):
            done[0] += 1
            bar.update(done[0], "profile check " + " ".join(f"{k}={v:.4g}"
                                                              for k, v in values.items()))
        fin, plog = profile_check(
            target, fin, preset=preset, names=names, lo=lo, hi=hi,
            population=pop if method == "surrogate" else None, overrides=overrides,
            config=config, on_round=on_round, verbose=verbose)
        hist.update(plog)
        bar.update(iterations + probe_rounds, "done")
    bar.close()
    # The rows of the final surface, so that its estimate and uncertainty
    # can be recomputed from the history file alone (reanalyze).
    hist.update(rows)
    hist.update(final_residuals=fin["residuals"], bootstrap_log_estimates=fin["bootstrap"],
                jacobian_t=fin["jacobian_t"])
    return FitResult(method=method, names=tuple(names), initial={k: float(init[k]) for k in names},
                     recovered=fin["recovered"], uncertainty=fin["uncertainty"],
                     interval=fin["interval"], identifiable=fin["identifiable"],
                     correlation=fin["correlation"], iterations=iterations,
                     wall_s=time.time() - t_start, history={k: np.array(v) for k, v in hist.items()},
                     true=true, statistics=tuple(statistics), failures=failures,
                     birge_ratio=fin["birge_ratio"])


def profile_check(target: SignalTarget, fin: dict, *, preset: str, names, lo, hi,
                  population: "Population | None" = None, overrides=(),
                  config: FitConfig = FitConfig(), on_round=None, verbose: bool = False):
    """:func:`probe_profile` at the estimate of ``fin``
    (:func:`final_estimate`), then :func:`apply_profile`, with the
    statistics, measurement and ``probe_*`` settings of ``config``.
    ``population``: a surrogate population (``2n+1`` points) to continue;
    None: one is settled at the estimate (as :meth:`Population.reprepare`
    does) and sheared for ``config.warmup_seconds`` first. Returns ``(fin,
    log)``, ``log`` the ``probe_*`` arrays that the history stores."""
    c = config
    statistics, replicas, block_seconds = c.statistics, c.replicas, c.block_seconds
    burn_seconds, measure_seconds, warmup_seconds = (c.burn_seconds, c.measure_seconds,
                                                     c.warmup_seconds)
    rounds, evaluations, probe_burn_seconds = (c.probe_rounds, c.probe_evaluations,
                                               c.probe_burn_seconds)
    est = np.asarray(fin["log_estimate"], np.float64)
    values = {k: math.exp(est[i]) for i, k in enumerate(names)}
    pop = population
    if pop is None:
        pop = Population(preset, target.rates, names, _design(est, 0.0),
                         overrides=overrides, replicas=replicas, statistics=statistics,
                         block_seconds=block_seconds, burn_seconds=burn_seconds,
                         measure_seconds=measure_seconds, warmup_seconds=warmup_seconds,
                         prepared_at=values, verbose=verbose)

    def evaluate(points):
        G = _probe_rows(pop, points, statistics, evaluations, probe_burn_seconds)
        if on_round is not None:
            on_round(values)
        return G
    t, held, plog = probe_profile(evaluate, est, fin["jacobian"], fin["sigma"],
                                  [fin["uncertainty"][k] for k in names], lo, hi, rounds=rounds,
                                  member_var=fin["member_var"])
    log = {f"probe_{k}": v for k, v in plog.items()}
    log.update(probe_t_final=t, probe_held=held)
    return apply_profile(fin, names, t, held), log


def _probe_rows(pop, points, statistics, evaluations, burn_seconds):
    """``[P, evaluations M, q]`` member rows at ``points`` (NaN for a failed
    point), row ``e M + m`` from evaluation e and packing m at every point."""
    return np.concatenate([_member_rows(pop.evaluate(
        points, burn_seconds=burn_seconds if e == 0 else None)[0], statistics)
        for e in range(evaluations)], 1)


def final_estimate(rows: dict, names, *, seed: int = 0) -> dict:
    """Estimate and uncertainty from the member rows of the final surface
    (the keys ``fit`` stores in the history: ``rows_*``, ``target_*``,
    ``*_seconds``, ``lo``, ``hi``)."""
    TH, GG, EE, ID = (np.asarray(rows[k]) for k in ("rows_theta", "rows_stats", "rows_block_se",
                                                    "rows_seed"))
    groups, y, yse = (np.asarray(rows[k]) for k in ("rows_group", "target_stats", "target_se"))
    ts, member_s, span = (float(rows[k]) for k in ("target_seconds", "member_seconds",
                                                   "span_seconds"))
    lo, hi = np.asarray(rows["lo"]), np.asarray(rows["hi"])
    n = len(names)
    a, J, c, _ = regression_jacobian(TH, GG)
    # Histories written before repeats existed had one record per velocity.
    n_rep = int(rows.get("target_repeats", 1))
    res = GG - (a + (TH - c) @ J.T)
    sig = _sigma(res, ID, EE, yse, ts, member_s, span, n_rep)
    # The members' variance within a packing (its offset removed): the
    # noise that the paired probes of the profile check do not share.
    ids, seed_of = np.unique(ID, return_inverse=True)
    within = res - np.stack([res[ID == i].mean(0) for i in ids])[seed_of]
    est = surface_minimum(a, J, c, y, sig, lo, hi)
    # Its uncertainty: the target's noise and the surface's, through J,
    # inflated by the Birge ratio sqrt(chi^2 / (q - n)) when the surface
    # does not fit the target within that noise (chi^2 above its degrees of
    # freedom: the noise model is too optimistic or the model misses
    # something; the standard least-squares scale factor).
    r_fin = (a + J @ (est - c) - y) / sig
    dof = max(1, len(y) - n)
    birge = max(1.0, math.sqrt(float(np.sum(r_fin ** 2)) / dof))
    # The surface itself is fitted to noisy members, and a Jacobian column
    # that is mostly noise makes the Fisher matrix overconfident; so the
    # reported spread is also a bootstrap that redoes the whole estimate:
    # members resampled by (iteration, packing) group, the target perturbed
    # by its noise (times the Birge ratio).
    boot = bootstrap_estimates(TH, GG, EE, ID, groups, y, sig * birge, yse, ts, member_s,
                               span, lo, hi, repeats=n_rep, rng=np.random.default_rng(seed + 1))
    sd_f, _, _ = uncertainty(J, sig * birge, names)
    sd = np.fmax(sd_f, boot.std(0, ddof=1))
    # A bootstrap cannot see a response that the points never spanned (a
    # collapsed ensemble: every resampled Jacobian is noise over a tiny
    # spread, and its minimum stays put). So a parameter whose Jacobian
    # column does not stand 3 standard deviations out of the regression's
    # noise (a chi-square test) is not identifiable here, whatever the spread.
    t_stat = jacobian_significance(TH, GG)
    sd = np.where(t_stat < 3.0, np.fmax(sd, 1.0), sd)
    cov = np.atleast_2d(np.cov(boot.T)) if n > 1 else np.atleast_2d(boot.var(ddof=1))
    dg = np.sqrt(np.diag(cov))
    corr = cov / np.outer(np.where(dg > 0, dg, 1), np.where(dg > 0, dg, 1))
    return dict(
        recovered={k: float(np.exp(est[i])) for i, k in enumerate(names)},
        uncertainty={k: float(sd[i]) for i, k in enumerate(names)},
        interval={k: [float(np.exp(est[i] - 2 * sd[i])), float(np.exp(est[i] + 2 * sd[i]))]
                  for i, k in enumerate(names)},
        identifiable={k: bool(sd[i] < IDENTIFIABLE_SD) for i, k in enumerate(names)},
        correlation=corr.tolist(), birge_ratio=birge, residuals=r_fin, bootstrap=boot,
        jacobian_t=t_stat, jacobian=J, sigma=sig * birge, log_estimate=est,
        member_var=np.sum(within ** 2, 0) / max(1, len(res) - len(ids)))


ROW_KEYS = ("rows_theta", "rows_stats", "rows_block_se", "rows_seed", "rows_group",
            "target_stats", "target_se", "target_seconds", "member_seconds", "span_seconds",
            "lo", "hi")


def load_history(path, **missing):
    """``(result_json, rows, probe)`` of a history file: the stored result,
    the rows of its final surface (``missing`` fills keys an older history
    lacks; ``target_repeats`` defaults to 1) and the profile check's final
    ``(t, held, probed log estimate)`` or None."""
    h, info, _ = read_history(path)
    rows = {k: (h[k] if k in h else missing[k]) for k in ROW_KEYS}
    rows["target_repeats"] = int(h["target_repeats"]) if "target_repeats" in h else 1
    probe = ((h["probe_t_final"], h["probe_held"], h["probe_points"][0, 0])
             if "probe_held" in h else None)
    return info, rows, probe


def reanalyze(path, **missing) -> dict:
    """The result of a history file (``save_history``) recomputed from its
    stored rows with this version's :func:`final_estimate`: ``as_json`` of
    the stored result with the estimate, uncertainty and identifiability
    replaced. ``missing``: values of row keys that an older history lacks."""
    info, rows, probe = load_history(path, **missing)
    names = info["params"]
    fin = final_estimate(rows, names)
    # The stored probe holds only around the estimate it probed.
    probe_applied = probe is not None and np.allclose(probe[2], fin["log_estimate"],
                                                      rtol=0, atol=1e-9)
    if probe_applied:
        fin = apply_profile(fin, names, probe[0], probe[1])
    info.update(estimate=fin["recovered"], uncertainty=fin["uncertainty"],
                interval_2sd=fin["interval"], identifiable=fin["identifiable"],
                correlation=fin["correlation"], birge_ratio=fin["birge_ratio"],
                jacobian_t=fin["jacobian_t"].tolist(),
                profile_check=("applied" if probe_applied else "none stored" if probe is None
                               else "not applied: the recomputed estimate differs from the "
                                    "probed one"),
                recovered={k: (fin["recovered"][k] if fin["identifiable"][k] else None)
                           for k in names})
    if info.get("true"):
        info["relative_error"] = {k: fin["recovered"][k] / info["true"][k] - 1 for k in names}
        info["true_inside_2sd"] = {k: inside(fin["interval"][k], info["true"][k])
                                   for k in names}
    return info


def save_history(path, result: FitResult):
    """The iterations of a signals-only fit and its result to an HDF5 file
    (history.write_history)."""
    write_history(path, result.history, result.as_json())
