"""Calibration from protocol targets by Levenberg-Marquardt, with the derivative
each protocol allows (issue 31, item 2).

The target is a :class:`~jaxgran.calibration.protocol_targets.ProtocolTarget`.
Each experiment contributes the statistics ``stats[kind]``
(``DEFAULT_STATS``: the ringdown's ``beta``, the steady shear force
``force_x_mean`` and the cover's height ``height_mean`` at each load of a
load series: with the target's own preparation the height carries mu where
the force carries K and mu together, docs/calibration.md 14.6), averaged
over its records (its packings) with the standard error of that mean. The
calibrator's members run the same protocols on packings of their own
(``seeds``, never the target's), settled at each program run's own
constants (``prepare="candidate"``, the target's own preparation) or once
at ``overrides`` on ``preset`` (``"fixed"``), and run at the candidate's;
the residual of each statistic
is

.. math::  r = (\\bar s(\\theta) - \\bar s_{target}) / \\sqrt{se_{target}^2 + se_{members}^2}

and each iteration takes a Levenberg-Marquardt step of ``r`` in ``log
theta`` (capped at ``max_step`` in log units, kept inside ``box``), kept
only where it lowers ``|r|`` (else the damping grows and the step
shrinks): the members' statistics are rough functions of the constants. The derivative
of each statistic comes from the estimator its protocol allows
(``protocol_stats.ESTIMATORS``):

* ``jacfwd`` (ringdowns: linear, contracting): ``jax.jacfwd`` through the
  protocol, exact for the members' mean, at every iterate;
* ``crn-difference`` (sheared protocols: chaotic): forward differences of
  ``log s`` by ``crn_step`` in each ``log theta``, every member on the same
  packing (common random numbers), recomputed when the iterate has moved
  more than ``rejacobian`` (log units, any parameter) from where they were
  taken. The statistics are power laws of the constants to a good
  approximation (docs/calibration.md 12), so a Jacobian taken 0.2 away in
  log units is a close one; the fixed point of the iteration, ``J^T r = 0``,
  depends on J only through its weighting.

Experiments of one shear protocol that differ only in their extra load run
as one batch, the load a member leaf. With ``screen``, ringdowns at two
kicks screen the packings by superposition (:mod:`screen`): the target's
failing packings leave every experiment, and the members are packings
that pass. The interval's sd (log units) is the
bootstrap's (``bootstrap`` replicates, :mod:`protocol_bootstrap`): the fit's
own iteration rerun on a model of its statistics built from its own
evaluations, which carries the end point's selection among noisy
evaluations and the tails of the packings that the linearised ``(J^T
J)^{-1}`` at the last iterate (``linearised_sd_log``, ``bootstrap=0``)
leaves out (docs/calibration.md 14.11); ``interval_68`` and ``interval_95``
are ``exp(+-1 sd)`` and ``exp(+-1.96 sd)`` around the estimate. Every evaluation (values, statistics, per-member overlap) is kept
in ``evaluations`` (one entry per program run, the common-random-number
difference runs included: ``group``, its ``rows``, ``values``,
``member_stats [R, n]``, ``overlap_d``) for an emulator
(``calibration.emulator``).
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.calibration.least_squares import (IDENTIFIABLE_SD, crn_jacobian,
                                               jacobian_is_stale, levenberg_marquardt,
                                               linearised_cov)
from jaxgran.calibration.oracle import check_allowed
from jaxgran.calibration.protocol_bootstrap import end_point, fit_bootstrap, last_round
from jaxgran.calibration.protocol_stats import (ESTIMATORS, STATISTICS, protocol_statistics,
                                                statistics_fn)
from jaxgran.calibration.protocol_targets import record_step
from jaxgran.calibration.screen import choose_members, pair_defects, screen_pairs, screen_target
from jaxgran.engine import protocols as PR
from jaxgran.engine import system as S
from jaxgran.engine.runner import SimulationError
from jaxgran.model import params as P
from jaxgran.model.health import MAX_OVERLAP

__all__ = ["ProtocolFit", "DEFAULT_STATS", "pinned", "target_statistics", "target_records",
           "target_table", "fit_protocols", "fit_dt",
           "member_statistics", "end_point", "design_points", "levenberg_marquardt"]

DEFAULT_STATS = {"ringdown": ("beta",), "steady": ("force_x_mean", "height_mean"),
                 "velocity_step": ("force_before", "force_stepped")}


@dataclasses.dataclass
class ProtocolFit:
    """``estimate`` / intervals ``{name: value | [lo, hi]}``; ``sd_log`` the
    1-sd error of ``log estimate`` (the bootstrap's, or the linearised
    ``linearised_sd_log`` without one; for a parameter not pinned down,
    the larger of the two); ``bootstrap``: its summary
    (:func:`protocol_bootstrap.fit_bootstrap`) or None; ``rows`` the statistics fitted
    (``experiment:statistic``) with their ``estimators``; ``statistics``:
    the target's mean and se and the members' at the estimate, per row;
    ``screen``: the superposition screen's packings and defects
    (:func:`fit_protocols`' ``screen``) or None; ``history`` and
    ``evaluations`` entries carry their ``round`` (a screen's swap of
    members starts the next); ``identifiable``: whether the statistics pin
    each parameter down (:func:`pinned`), those they do not named in a
    warning."""
    estimate: dict
    interval_68: dict
    interval_95: dict
    sd_log: dict
    linearised_sd_log: dict
    bootstrap: dict | None
    covariance_log: list
    rows: list
    estimators: dict
    statistics: dict
    history: list
    evaluations: list
    design: list
    failures: list
    max_overlap_d: float
    warnings: list
    program_runs: int
    box: dict
    prepare: str
    wall_s: float
    screen: dict | None = None
    identifiable: dict | None = None

    def as_json(self) -> dict:
        return dataclasses.asdict(self)


def pinned(sd_log: float, estimate: float, lo: float, hi: float) -> bool:
    """Whether a parameter is pinned down by the statistics fitted: its sd
    of ``log theta`` (the fit's: the larger of the bootstrap's and the
    linearised one) below ``IDENTIFIABLE_SD`` (the signals fit's threshold)
    and its 95 % interval, ``estimate * exp(+-1.96 sd)``, inside the box
    ``[lo, hi]`` (else the data do not exclude the box's edge, and the
    interval says only where the box ends)."""
    return bool(sd_log < IDENTIFIABLE_SD and lo < estimate * math.exp(-1.96 * sd_log)
                and estimate * math.exp(1.96 * sd_log) < hi)


def target_records(experiment, stats) -> dict:
    """``{statistic: [n]}``: ``stats`` of each record (packing) of ``experiment``."""
    pr = experiment.protocol
    rows = []
    for r in experiment.records:
        sig = {k: jnp.asarray(np.asarray(v, np.float64))[None] for k, v in r.items()}
        st = protocol_statistics(pr, sig, record_step(r["time"]))
        rows.append({k: float(st[k][0]) for k in stats})
    return {k: [x[k] for x in rows] for k in stats}


def target_statistics(experiment, stats) -> tuple[dict, dict]:
    """``(mean, se)`` of ``stats`` over the records of ``experiment``."""
    rec = target_records(experiment, stats)
    n = len(experiment.records)
    mean = {k: float(np.mean(rec[k])) for k in stats}
    se = {k: float(np.std(rec[k], ddof=1) / math.sqrt(n)) if n > 1 else math.nan
          for k in stats}
    return mean, se


def fit_dt(preset: str, overrides, box: dict, protocols) -> float:
    """One step for every candidate of the fit: the smallest automatic dt
    over the corners of ``box`` (``{name: (lo, hi)}``) and the protocols'
    own settings (the automatic dt depends on gamma and Y, which the fit
    changes; one dt keeps the members' program and packings fixed)."""
    names = list(box)
    dts = []
    for corner in range(2 ** len(names)):
        vals = [(n, box[n][(corner >> i) & 1]) for i, n in enumerate(names)]
        for pr in protocols:
            ov = list(P.override_items(overrides)) + vals + pr.overrides()
            dts.append(S.make_spec(preset, ov)["dt"])
    return float(min(dts))


def _load_free(protocol):
    return dataclasses.replace(protocol, load_dyn=0.0) if hasattr(protocol, "load_dyn") \
        else protocol


class _Group:
    """Members that run one program: a ringdown experiment, or the shear
    experiments of one protocol at their loads (member ``l * n + s``: load
    ``l``, packing ``s``). ``prepare``: "candidate" settles the members of
    each program run at that run's own values (with ``overrides``), as the
    target's packings were settled at its constants; "fixed" settles them
    once, at ``overrides``, and runs every candidate from those states."""

    def __init__(self, protocol, experiments, stats, names, *, preset, seeds, overrides, dt,
                 prepare, init_logx):
        self.protocol, self.experiments, self.stats, self.names = (protocol, experiments, stats,
                                                                   names)
        self.estimator = ESTIMATORS[protocol.kind]
        self.n = len(seeds)
        self.loads = [float(getattr(e.protocol, "load_dyn", 0.0)) for _, e in experiments]
        self.prepare = prepare
        self._settle = lambda prep: PR.build_members(
            preset, protocol, list(seeds) * len(self.loads), overrides=list(overrides) + prep,
            dt=dt)[0]
        self._states = {}
        system = self._settle(self._prep(init_logx) if prepare == "candidate" else [])
        if prepare == "candidate":
            self._states[self._key(init_logx)] = system.state
        self.f = statistics_fn(system, protocol)
        self.load_leaf = np.repeat(np.asarray(self.loads), self.n)
        self.jac_at, self.jac = None, None
        # Statistics-only runs (design points) by point: the one the
        # iteration starts from is not run again for its Jacobian.
        self._runs = {}

        def mean_and_members(lx, state):
            per, health = self._stats(lx, state)
            return per.mean(-1), (per, health)
        # The protocol's program is jitted (make_protocol); the transforms
        # around it are not, so its states stay arguments, not constants.
        # jacfwd differentiates the values only: the packing is held.
        self._jacfwd = jax.jacfwd(mean_and_members, has_aux=True)

    def rows(self):
        return [f"{label}:{k}" for label, _ in self.experiments for k in self.stats]

    @staticmethod
    def _key(logx):
        return tuple(float(v) for v in np.round(np.asarray(logx, np.float64), 12))

    def _prep(self, logx):
        return [(k, float(np.exp(v))) for k, v in zip(self.names, self._key(logx))]

    def state(self, logx):
        """The members' settled states for a run at ``logx`` (None: the
        program's own, settled at the overrides)."""
        if self.prepare != "candidate":
            return None
        key = self._key(logx)
        if key not in self._states:
            if len(self._states) >= 8:          # the last iterate's and its differences'
                self._states.pop(next(iter(self._states)))
            self._states[key] = self._settle(self._prep(logx)).state
        return self._states[key]

    def _stats(self, logx, state):
        vals = {k: jnp.exp(logx[i]) for i, k in enumerate(self.names)}
        vals["cover_load"] = jnp.asarray(self.load_leaf)
        st, health = self.f(vals, state)
        # [rows, n]: experiment-major, then statistic.
        per = jnp.stack([st[k].reshape(len(self.loads), self.n) for k in self.stats], 1)
        return per.reshape(-1, self.n), health

    def evaluate(self, logx, *, rejacobian: float, crn_step: float, upper,
                 jacobian: bool = True):
        """``(mean [R], se [R], dmean/dlogx [R, P] | None, points, overlap
        [B])``: ``points`` every program run of this call, ``(logx, stats [R,
        n], overlap [B])``, and ``overlap`` the members' largest at ``logx``.
        A point run before without its Jacobian (a design point) is not run
        again: its statistics are kept.
        The differences of a sheared group re-settle at each shifted point
        when ``prepare`` is "candidate" (the derivative then carries the
        preparation's share); jacfwd holds the packing. ``jacobian=False``:
        the statistics only (a design point)."""
        logx = jnp.asarray(logx)
        key = self._key(logx)
        if self.estimator == "jacfwd" and jacobian:
            J, (per, health) = self._jacfwd(logx, self.state(logx))
            points = None
        elif key in self._runs:
            per, health = self._runs.pop(key)
            points = []                      # run before: not a new program run
        else:
            per, health = self._stats(logx, self.state(logx))
            points = None
        per = np.asarray(per, np.float64)
        if not jacobian and self.estimator != "jacfwd":
            if len(self._runs) >= 64:
                self._runs.pop(next(iter(self._runs)))
            self._runs[key] = (per, health)
        overlap = np.asarray(health["overlap"], np.float64)
        if points is None:
            points = [(np.asarray(logx, np.float64), per, overlap)]
        mean = per.mean(-1)
        se = per.std(-1, ddof=1) / math.sqrt(self.n)
        if not jacobian:
            return mean, se, None, points, overlap
        if self.estimator != "jacfwd":
            x = np.asarray(logx)
            if jacobian_is_stale(self.jac_at, x, rejacobian):
                def shifted(i, h):
                    xi = logx.at[i].add(h)
                    pi, hi = self._stats(xi, self.state(xi))
                    pi = np.asarray(pi, np.float64)
                    points.append((np.asarray(xi, np.float64), pi,
                                   np.asarray(hi["overlap"], np.float64)))
                    return pi
                self.jac = crn_jacobian(shifted, np.log(np.abs(per)), x, step=crn_step,
                                        upper=upper)                     # d log s / d log x
                self.jac_at = x.copy()
        J = np.asarray(J, np.float64) if self.estimator == "jacfwd" else self.jac * mean[:, None]
        return mean, se, J, points, overlap


def _member_heights(protocol, seeds, logx, *, names, preset, overrides, dt, prepare,
                    runs=None):
    """``[n, T]``: the cover's height in ``protocol`` (a ringdown) of the
    members ``seeds`` at ``logx``, settled as a :class:`_Group` settles them
    (the load a member leaf), for the screen. ``runs``: a dict that keeps
    each protocol's program between calls, which then run from the newly
    settled states (as a group's does), not compiled again."""
    pr = _load_free(protocol)
    key = _Group._key(logx)
    prep = [(k, float(np.exp(v))) for k, v in zip(names, key)] if prepare == "candidate" else []
    system = PR.build_members(preset, pr, list(seeds), overrides=list(overrides) + prep,
                              dt=dt)[0]
    runs = {} if runs is None else runs
    if pr not in runs:
        runs[pr] = statistics_fn(system, pr).run
    vals = {k: jnp.exp(jnp.asarray(v)) for k, v in zip(names, key)}
    vals["cover_load"] = jnp.full(len(seeds), float(protocol.load_dyn))
    sig, _ = runs[pr](P.substitute(system.params, vals), system.state)
    return np.asarray(sig["cover_height"], np.float64)


def _experiment_groups(target) -> list:
    """``[[(label, experiment)]]``: the experiments of ``target`` that run as
    one program (a ringdown alone; the shear experiments of one protocol at
    their loads), in the target's order."""
    keys = {}
    for i, e in enumerate(target.experiments):
        key = PR.as_dict(_load_free(e.protocol))
        key = tuple(sorted(key.items())) if e.protocol.kind != "ringdown" else ("ringdown", i)
        keys.setdefault(key, []).append((e.label or f"{e.protocol.kind}{i}", e))
    return list(keys.values())


def target_table(target, stats: dict) -> list:
    """``[R][n_e]``: the statistics ``stats`` (``{kind: statistics}``) of
    each record of ``target``'s experiments, in the fit's row order (the
    rows of :func:`fit_protocols` and :func:`member_statistics`). Raises
    ParameterError naming the experiment, the statistic and the records
    where a statistic is not finite (a ringdown whose bed rearranged during
    its record has no mode to fit): a fit would otherwise run its members
    and end on a NaN residual."""
    out = []
    for exps in _experiment_groups(target):
        for label, e in exps:
            rec = target_records(e, stats[e.protocol.kind])
            for k in stats[e.protocol.kind]:
                bad = [j for j, v in enumerate(rec[k]) if not math.isfinite(v)]
                if bad:
                    raise P.ParameterError(
                        f"experiment {label} ({e.protocol.kind}): its {k} is not finite "
                        f"in record(s) {bad} of {len(rec[k])}; remove those records from the "
                        "target (or that statistic with stats=)")
                out.append(rec[k])
    return out


def _groups(target, stats, names, *, init_logx, **kw) -> list:
    return [_Group(_load_free(exps[0][1].protocol), exps, stats[exps[0][1].protocol.kind], names,
                   init_logx=init_logx, **kw) for exps in _experiment_groups(target)]


def member_statistics(target, values: dict, *, seeds, preset: str | None = None,
                      dt: float | None = None, stats: dict | None = None, overrides=()):
    """``(rows, per [R, n], overlap [B])``: the fit's members run at
    ``values`` (``{name: value}``, settled and run there, as every
    evaluation of :func:`fit_protocols` with ``prepare="candidate"``) on
    packings ``seeds`` through every experiment of ``target``; ``per`` the
    statistics per packing, in the fit's row order. ``dt``: the members'
    step (None: the automatic one at ``values``, the target's default).
    A value is used as ``exp(round(log value, 12))``, as the fit's are: with
    the target's own constants so rounded, its step and its seeds, this
    reproduces the target's statistics (tests/test_protocol_fit.py), and on
    other packings it measures what the members' packings alone do to a fit
    (experiments/protocol_packings.py)."""
    preset = preset or target.preset
    stats = dict(DEFAULT_STATS, **(stats or {}))
    names = tuple(values)
    x = np.round(np.log([float(values[k]) for k in names]), 12)
    groups = _groups(target, stats, names, preset=preset, seeds=list(seeds), overrides=overrides,
                     dt=dt, prepare="candidate", init_logx=x)
    rows, per, overlap = [], [], []
    for g in groups:
        *_, points, ov = g.evaluate(x, rejacobian=math.inf, crn_step=0.0, upper=x,
                                    jacobian=False)
        rows += g.rows()
        per.append(points[0][1])
        overlap.append(ov)
    return rows, np.concatenate(per), np.concatenate(overlap)


def design_points(lo, hi, n: int, *, seed: int = 0) -> np.ndarray:
    """``[n, d]`` points of a Latin hypercube over the box ``[lo, hi]`` (log
    units), its centred discrepancy lowered by random coordinate swaps
    (scipy.stats.qmc.LatinHypercube, ``optimization="random-cd"``,
    ``seed``): one point in each of ``n`` slices of every coordinate, and
    space-filling, so that an emulator fitted to them does not extrapolate
    far from every evaluation."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    if n == 0:
        return np.zeros((0, lo.size))
    from scipy.stats import qmc
    u = qmc.LatinHypercube(d=lo.size, optimization="random-cd", seed=seed).random(n)
    return lo + u * (hi - lo)


def fit_protocols(target, *, preset: str | None = None, names=("K", "gamma", "mu"), init: dict,
                  seeds=range(6), stats: dict | None = None, overrides=(), box: dict | None = None,
                  iterations: int = 8, max_step: float = 0.5, tol: float = 5e-3,
                  crn_step: float = math.log(1.4), rejacobian: float = 0.2,
                  prepare: str = "candidate", design: int = 0, design_seed: int = 0,
                  bootstrap: int = 200, bootstrap_seed: int = 0,
                  screen: float | None = None, screen_pool: int | None = None,
                  screen_swaps: int = 1, progress=None, verbose: bool = False) -> ProtocolFit:
    """Fit ``names`` to every experiment of ``target`` (module docstring).

    ``init``: the starting values; ``box``: ``{name: (lo, hi)}`` (default
    init / 4 to init x 4), the iterates stay inside it and the step ``dt``
    is stable over all of it (:func:`fit_dt`); ``stats``: ``{kind:
    statistics}`` (default ``DEFAULT_STATS``); ``prepare``: "candidate"
    (the members of every run settled at that run's values, as the
    target's at its own) or "fixed" (settled once at ``overrides``);
    ``design``: that many points of :func:`design_points` (``design_seed``)
    over the box, evaluated with ``init`` (statistics only) before the
    iteration, which then starts from the one of them with the least
    ``|r|``: they find the region without a derivative and give the
    emulator evaluations over the whole box (``design`` in the result);
    ``bootstrap``: the interval's replicates (module docstring; 0: the
    linearised interval), drawn with ``bootstrap_seed``;
    ``screen``: the superposition screen's threshold
    (:mod:`jaxgran.calibration.screen`; None: no screen): the target's
    ringdowns that differ only in their kick screen its packings, the
    smallest kick of each pair is not fitted, and the packings that fail
    are left out of every experiment; the members are the first
    ``len(seeds)`` of ``screen_pool`` packings (default twice as many,
    ``seeds`` then the next ones) that pass at ``init``, and the pool is
    screened again at the estimate (``screen`` in the result). A member
    that fails there is replaced by the next pool packing that passes there
    and the iteration goes on from the estimate with the new members, at
    most ``screen_swaps`` times (each a ``round`` of the result's history
    and evaluations; the interval and the emulator use the last round's,
    the members whose statistics the estimate fits, so design points, of
    round 0, no longer train the emulator after a swap); the member count
    is kept (where fewer pool packings pass than members fail, the rest
    stay), and a member still failing after the swaps is a warning, as is
    a swap whose new members cannot be run there (the previous round's
    result then stands);
    ``progress``: a callable ``(iteration, values, |r|)``.
    """
    t0 = time.time()
    preset = preset or target.preset
    if preset is None:
        raise P.ParameterError("the target does not name its cell: give preset")
    names = tuple(names)
    check_allowed(names, tuple(P.PARAM_DOC), "parameter")
    missing = [n for n in names if n not in init]
    if missing:
        raise P.ParameterError(f"init has no value for {missing[0]!r}")
    stats = dict(DEFAULT_STATS, **(stats or {}))
    for kind, st in stats.items():
        check_allowed(tuple(st), STATISTICS.get(kind, ()), f"{kind} statistic")
    if not (isinstance(screen_swaps, int) and screen_swaps >= 0):
        raise P.ParameterError(f"screen_swaps must be a whole number >= 0, got {screen_swaps!r}")
    if not (isinstance(design, int) and design >= 0):
        raise P.ParameterError(f"design must be a whole number >= 0, got {design!r}")
    if not (isinstance(bootstrap, int) and (bootstrap == 0 or bootstrap >= 20)):
        raise P.ParameterError(f"bootstrap must be 0 (the linearised interval) or a replicate "
                               f"count >= 20, got {bootstrap!r}")
    if prepare not in ("candidate", "fixed"):
        raise P.ParameterError(f"prepare must be 'candidate' or 'fixed', got {prepare!r}")
    seeds = list(seeds)
    if len(seeds) < 2:
        raise P.ParameterError("the members need at least 2 packings (seeds) for an error bar")
    for i, e in enumerate(target.experiments):
        if len(e.records) < 2:
            raise P.ParameterError(f"experiment {e.label or i} has {len(e.records)} record(s); "
                                   "an error bar needs at least 2 (packings)")
    box = {k: tuple(box[k]) if box and k in box else (init[k] / 4.0, init[k] * 4.0)
           for k in names}
    for k, (lo, hi) in box.items():
        if not (0 < lo <= init[k] <= hi):
            raise P.ParameterError(f"box for {k}: need 0 < lo <= init <= hi, got "
                                   f"({lo}, {hi}) around {init[k]}")
    dt = fit_dt(preset, overrides, box, [e.protocol for e in target.experiments])
    x_init = np.log([init[k] for k in names])
    screen_info = None
    if screen is not None:
        protocols = [e.protocol for e in target.experiments]
        target, screen_info = screen_target(target, screen)
        pairs = screen_pairs(protocols)
        n_pool = 2 * len(seeds) if screen_pool is None else int(screen_pool)
        if n_pool < len(seeds):
            raise P.ParameterError(f"screen_pool must be >= the {len(seeds)} seeds, got "
                                   f"{n_pool}")
        pool = seeds + [max(seeds) + 1 + k for k in range(n_pool - len(seeds))]

        screen_runs = {}

        def pool_defects(logx):
            heights = {}
            for ref, others in pairs:
                for i in (ref, *others):
                    heights[i] = _member_heights(protocols[i], pool, logx, names=names,
                                                 preset=preset, overrides=overrides, dt=dt,
                                                 prepare=prepare, runs=screen_runs)
            return pair_defects(protocols, heights, pairs)
        d0 = pool_defects(x_init)
        seeds, _ = choose_members(d0, pool, len(seeds), screen)
        screen_info = dict(threshold=float(screen), target=screen_info,
                           members=dict(pool=pool, defect_init=d0.tolist(), chosen=seeds))
        if verbose:
            print(f"  screen: target packings {screen_info['target']['passed']} passed, "
                  f"members {seeds}", flush=True)

    t_rec = target_table(target, stats)
    t_mean = [float(np.mean(v)) for v in t_rec]
    t_se = [float(np.std(v, ddof=1) / math.sqrt(len(v))) for v in t_rec]
    groups = _groups(target, stats, names, preset=preset, seeds=seeds, overrides=overrides,
                     dt=dt, prepare=prepare, init_logx=x_init)
    # The members' round: a swap of members at the estimate (screen) starts the next.
    rnd = {"groups": groups, "round": 0}
    t_mean, t_se = np.asarray(t_mean), np.asarray(t_se)
    rows = [r for g in groups for r in g.rows()]
    estimators = {r: g.estimator for g in groups for r in g.rows()}
    lo = np.log([box[k][0] for k in names])
    hi = np.log([box[k][1] for k in names])

    evaluations, history, failures = [], [], []
    n_runs, worst = 0, 0.0

    def evaluate(logx, jacobian=True):
        nonlocal n_runs, worst
        try:
            out = [g.evaluate(logx, rejacobian=rejacobian, crn_step=crn_step, upper=hi,
                              jacobian=jacobian) for g in rnd["groups"]]
        except SimulationError as e:
            failures.append(dict(values={k: float(np.exp(logx[i])) for i, k in
                                         enumerate(names)}, error=str(e).splitlines()[0]))
            if verbose:
                print(f"  failed at {failures[-1]['values']}: {failures[-1]['error']}",
                      flush=True)
            return None
        mean = np.concatenate([o[0] for o in out])
        se = np.concatenate([o[1] for o in out])
        J = np.concatenate([o[2] for o in out]) if jacobian else None
        for gi, o in enumerate(out):
            for x, per, ov in o[3]:
                evaluations.append(dict(group=gi, round=rnd["round"], rows=rnd["groups"][gi].rows(),
                                        values={k: float(np.exp(x[i])) for i, k in
                                                enumerate(names)},
                                        member_stats=per.tolist(), overlap_d=ov.tolist()))
                worst = max(worst, float(ov.max()))
                n_runs += 1
        overlap = max(float(np.max(o[4])) for o in out)
        w = np.sqrt(t_se ** 2 + se ** 2)
        return (mean - t_mean) / w, None if J is None else J / w[:, None], mean, se, overlap

    def accepted(it, logx, out, lam):
        r, J, m, se_m, overlap = out
        values = {k: float(np.exp(logx[i])) for i, k in enumerate(names)}
        history.append(dict(iteration=it, round=rnd["round"], values=values,
                            residuals=r.tolist(),
                            jacobian=J.tolist(), damping=lam, member_mean=m.tolist(),
                            member_se=se_m.tolist(), max_overlap_d=overlap,
                            wall_s=time.time() - t0))
        if verbose:
            print(f"  iteration {it}: " + ", ".join(f"{k} = {v:.6g}" for k, v in values.items())
                  + f", |r| = {np.linalg.norm(r):.3g}, {time.time() - t0:.0f} s", flush=True)
        if progress is not None:
            progress(it, values, float(np.linalg.norm(r)))

    x0 = np.log([float(init[k]) for k in names])
    designed = []
    points = [x0] + list(design_points(lo, hi, design, seed=design_seed)) if design else []
    for i, x in enumerate(points):
        out = evaluate(x, jacobian=False)
        designed.append(dict(values={k: float(np.exp(x[j])) for j, k in enumerate(names)},
                             norm_r=None if out is None else float(np.linalg.norm(out[0])),
                             wall_s=time.time() - t0))
        if verbose:
            print(f"  design point {i}/{design}{' (init)' if i == 0 else ''}: " + ", ".join(
                f"{k} = {v:.6g}" for k, v in designed[-1]["values"].items())
                + ("" if out is None else f", |r| = {designed[-1]['norm_r']:.3g}")
                + f", {time.time() - t0:.0f} s", flush=True)
    ok = [d for d in designed if d["norm_r"] is not None]
    if ok:
        x0 = np.log([min(ok, key=lambda d: d["norm_r"])["values"][k] for k in names])
    lm = dict(iterations=iterations, max_step=max_step, tol=tol)
    logx, (r, J, m, se_m, overlap) = levenberg_marquardt(evaluate, x0, lo, hi, on_accept=accepted,
                                                         **lm)
    x_start = x0                             # the last round's start (the bootstrap's)
    if screen_info is not None:
        mem = screen_info["members"]
        mem["rounds"] = []
        while True:
            d1 = pool_defects(logx)
            failing = [s for s in seeds if d1[pool.index(s)] >= screen]
            mem["rounds"].append(dict(members=list(seeds), defect_estimate=d1.tolist(),
                                      failing_at_estimate=failing,
                                      estimate={k: float(np.exp(logx[i]))
                                                for i, k in enumerate(names)}))
            if not failing or len(mem["rounds"]) > screen_swaps:
                break
            spare = [s for s, d in zip(pool, d1) if d < screen and s not in seeds]
            if not spare:
                break
            keep = [s for s in seeds if s not in failing]
            new = keep + spare[:len(seeds) - len(keep)]
            # Fewer spares than failures: the rest of the failing members stay
            # (still failing, so warned), the member count does not shrink.
            new += [s for s in failing if s not in new][:len(seeds) - len(new)]
            if verbose:
                print(f"  screen: members {failing} fail at the estimate; members now {new}",
                      flush=True)
            previous = dict(rnd)
            rnd.update(round=rnd["round"] + 1, groups=_groups(
                target, stats, names, preset=preset, seeds=new, overrides=overrides, dt=dt,
                prepare=prepare, init_logx=logx))
            try:
                result = levenberg_marquardt(evaluate, logx, lo, hi, on_accept=accepted, **lm)
            except P.ParameterError:
                # The new members cannot be run at the estimate: the last
                # round's result stands (its members still failing, so warned).
                rnd.update(previous)
                mem["rounds"][-1]["swap_failed"] = (f"the members {new} could not be run at "
                                                    f"the estimate (see failures)")
                break
            seeds, x_start = new, logx
            logx, (r, J, m, se_m, overlap) = result
    cov = linearised_cov(J, hi - lo)
    sd_lin = np.sqrt(np.diag(cov))
    est = {k: float(np.exp(logx[i])) for i, k in enumerate(names)}
    n_min = min(len(v) for v in t_rec)
    boot, boot_error = None, None
    if bootstrap:
        # Records beyond the shortest experiment's count are left out of the
        # pool's joint deviations (a target's experiments may differ in count).
        try:
            boot = fit_bootstrap(names=names, x_hat=logx, start=x_start, lo=lo, hi=hi, J=J,
                                 w=np.sqrt(t_se ** 2 + se_m ** 2), member_mean=m, rows=rows,
                                 estimators=estimators, evaluations=last_round(evaluations),
                                 target_records=np.array([v[:n_min] for v in t_rec]),
                                 lm=dict(lm, crn_step=crn_step, rejacobian=rejacobian),
                                 replicates=bootstrap, seed=bootstrap_seed)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError) as e:
            # The fit's result is kept: its interval falls back to the linearised one.
            boot_error = f"{type(e).__name__}: {e}"
    sd = sd_lin if boot is None else np.array([boot["sd_log"][k] for k in names])
    warnings = []
    if worst > MAX_OVERLAP:
        warnings.append(f"a member's overlap reached {worst:.3g} d in some evaluation (> "
                        f"{MAX_OVERLAP} d, where a run stops): its statistics are suspect")
    if boot_error:
        warnings.append(f"the bootstrap failed ({boot_error}): the interval is the "
                        "linearised one")
    if np.array_equal(np.asarray(logx), np.asarray(x0)):
        warnings.append("no step from the start lowered |r|: the estimate is the start (a "
                        "derivative near zero or of the wrong sign there); start elsewhere, or "
                        "use design points (design=N)")
    if boot and boot["far"] > 0.05:
        warnings.append(f"{100 * boot['far']:.0f} % of the bootstrap's refits ended more than "
                        f"4 half-widths of their central 68 % from the estimate (another mode, "
                        f"or a flat direction): the interval is wide for that reason; a fit from "
                        f"another start, or more member packings, tells which")
    if failures:
        warnings.append(f"{len(failures)} trial point(s) could not be run (a member's "
                        f"settling or run failed) and were rejected: {failures[0]['error']}")
    if screen_info is not None:
        mem = screen_info["members"]
        final = mem["rounds"][-1]
        mem["members"] = final["members"]
        mem["defect_estimate"] = final["defect_estimate"]
        mem["failing_at_estimate"] = final["failing_at_estimate"]
        if mem["failing_at_estimate"]:
            warnings.append(f"the screen fails member packing(s) {mem['failing_at_estimate']} "
                            f"at the estimate after {len(mem['rounds']) - 1} swap(s) of "
                            f"members (screen_swaps={screen_swaps}): their ringdown is not "
                            f"linear there, and the members' beta is suspect"
                            + (f"; {final['swap_failed']}" if "swap_failed" in final else "")
                            + (" (too few pool packings pass there: give more with "
                               "screen_pool)" if "swap_failed" not in final
                               and len(mem["rounds"]) <= screen_swaps else ""))
    at_edge = [k for i, k in enumerate(names) if logx[i] <= lo[i] + 1e-9 or logx[i] >= hi[i] - 1e-9]
    if at_edge:
        warnings.append(f"estimate on the edge of the box for {', '.join(at_edge)}")
    # The larger of the two sds: a bootstrap built on a Jacobian column that
    # is zero never moves that parameter (sd 0), and would call it pinned.
    # A parameter that is not pinned gets the wider interval.
    sd_id = np.fmax(sd, sd_lin)
    ident = {k: pinned(float(sd_id[i]), est[k], float(np.exp(lo[i])), float(np.exp(hi[i])))
             for i, k in enumerate(names)}
    sd = np.where([ident[k] for k in names], sd, sd_id)
    for i, k in enumerate(names):
        if not ident[k]:
            narrow = bool(sd[i] < IDENTIFIABLE_SD)
            warnings.append(
                f"{k} is not pinned down by these statistics: its sd is {sd[i]:.3g} in log ("
                + ("< " if narrow else "not < ") + f"{IDENTIFIABLE_SD})"
                + (", and its 95 % interval reaches the box's edge" if narrow else "")
                + f"; its estimate says where the fit stopped, not what the data say (add an "
                f"experiment that carries {k}: docs/calibration.md 12)")
    return ProtocolFit(
        estimate=est,
        interval_68={k: [est[k] * math.exp(-sd[i]), est[k] * math.exp(sd[i])]
                     for i, k in enumerate(names)},
        interval_95={k: [est[k] * math.exp(-1.96 * sd[i]), est[k] * math.exp(1.96 * sd[i])]
                     for i, k in enumerate(names)},
        sd_log={k: float(sd[i]) for i, k in enumerate(names)},
        linearised_sd_log={k: float(sd_lin[i]) for i, k in enumerate(names)}, bootstrap=boot,
        covariance_log=cov.tolist(),
        rows=rows, estimators=estimators,
        statistics=dict(target_mean=t_mean.tolist(), target_se=t_se.tolist(), target_records=t_rec,
                        member_mean=m.tolist(), member_se=se_m.tolist(), residuals=r.tolist()),
        history=history, evaluations=evaluations, design=designed, failures=failures,
        max_overlap_d=worst,
        warnings=warnings,
        program_runs=n_runs, box={k: list(v) for k, v in box.items()}, prepare=prepare,
        wall_s=time.time() - t0, screen=screen_info, identifiable=ident)
