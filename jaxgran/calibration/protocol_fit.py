"""Calibration from ringdown targets by Gauss-Newton with jax's derivatives
(issue 31, item 2; the first protocol fit).

The target is a :class:`~jaxgran.calibration.protocol_targets.ProtocolTarget`
whose ringdown experiments recorded the cover height; its statistics
(``protocol_stats.STATISTICS["ringdown"]``, chosen by ``stats``,
checked against it) are
averaged over its records (its packings), with the standard error of that
mean. The calibrator's members run the same protocol on packings of its
own (``seeds``, never the target's), prepared at the preset's constants
and relaxed at the candidate's (the protocol's relaxation); the residual
of each statistic is

.. math::  r = (\\bar s(\\theta) - \\bar s_{target}) / \\sqrt{se_{target}^2 + se_{members}^2}

and each iteration takes the Gauss-Newton step of ``r`` in ``log theta``,
with ``J = d r / d log theta`` from ``jax.jacfwd`` through the protocol
(exact for the members' mean: the ringdown is linear and contracting), the
step capped at ``max_step`` in log units. The interval of the result is
the linearised ``(J^T J)^{-1}`` at the last iterate, in log units, so it
holds both the target's and the members' packing-to-packing error.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.calibration.oracle import check_allowed
from jaxgran.calibration.protocol_stats import (ESTIMATORS, STATISTICS, protocol_statistics,
                                                statistics_fn)
from jaxgran.engine import protocols as PR
from jaxgran.model import params as P

__all__ = ["RingdownFit", "target_statistics", "fit_ringdown"]


@dataclasses.dataclass
class RingdownFit:
    estimate: dict
    interval_68: dict
    history: list
    statistics: dict
    estimators: dict
    wall_s: float

    def as_json(self) -> dict:
        return dataclasses.asdict(self)


def target_statistics(experiment, stats) -> tuple[dict, dict]:
    """``(mean, se)`` of ``stats`` over the records of a ringdown experiment."""
    pr = experiment.protocol
    rows = []
    for r in experiment.records:
        t = r["time"]
        dt = float((t[-1] - t[0]) / (len(t) - 1))
        st = protocol_statistics(pr, {"cover_height": jnp.asarray(r["cover_height"])[None]}, dt)
        rows.append({k: float(st[k][0]) for k in stats})
    n = len(rows)
    mean = {k: float(np.mean([x[k] for x in rows])) for k in stats}
    se = {k: float(np.std([x[k] for x in rows], ddof=1) / math.sqrt(n)) if n > 1 else math.nan
          for k in stats}
    return mean, se


def fit_ringdown(target, *, preset: str = "small", names=("gamma",), init: dict,
                 seeds=range(8), stats=("beta",), overrides=(), iterations: int = 6,
                 max_step: float = 0.7, tol: float = 1e-3, verbose: bool = False) -> RingdownFit:
    """Fit ``names`` to the ringdown experiment of ``target`` (module
    docstring); ``init`` the starting values."""
    t0 = time.time()
    exps = [e for e in target.experiments if e.protocol.kind == "ringdown"]
    if len(exps) != 1:
        raise P.ParameterError(f"a ringdown fit needs one ringdown experiment in the target, "
                               f"it has {len(exps)}")
    exp = exps[0]
    names, stats = tuple(names), tuple(stats)
    check_allowed(names, tuple(P.PARAM_DOC), "parameter")
    check_allowed(stats, STATISTICS["ringdown"], "ringdown statistic")
    missing = [n for n in names if n not in init]
    if missing:
        raise P.ParameterError(f"init has no value for {missing[0]!r}")
    if len(exp.records) < 2:
        raise P.ParameterError("the ringdown experiment needs at least 2 records (packings) "
                               "for an error bar")
    t_mean, t_se = target_statistics(exp, stats)
    seeds = list(seeds)
    system, _ = PR.build_members(preset, exp.protocol, seeds, overrides=overrides)
    f = statistics_fn(system, exp.protocol)
    n = len(seeds)

    def member_stats(logx):
        st, health = f({k: jnp.exp(logx[i]) for i, k in enumerate(names)})
        return jnp.stack([st[k] for k in stats]), health       # [S, B]

    def residuals(logx):
        st, health = member_stats(logx)
        m = st.mean(-1)
        se_m = st.std(-1, ddof=1) / math.sqrt(n)
        tm = jnp.asarray([t_mean[k] for k in stats])
        ts = jnp.asarray([t_se[k] for k in stats])
        # The members' error is held fixed in the derivative (a weight).
        w = jax.lax.stop_gradient(jnp.sqrt(ts ** 2 + se_m ** 2))
        r = (m - tm) / w
        return r, (r, m, se_m, health)

    # One forward-mode pass gives the residuals and their Jacobian together.
    jac = jax.jacfwd(residuals, has_aux=True)
    logx = jnp.log(jnp.asarray([float(init[k]) for k in names]))
    history = []
    for it in range(iterations):
        J, (r, m, se_m, health) = jac(logx)
        r, J = np.asarray(r, np.float64), np.asarray(J, np.float64)
        step = -np.linalg.lstsq(J, r, rcond=None)[0]
        big = np.max(np.abs(step))
        if big > max_step:
            step *= max_step / big
        history.append(dict(iteration=it, values={k: float(np.exp(logx[i]))
                                                  for i, k in enumerate(names)},
                            residuals=r.tolist(), member_mean=np.asarray(m).tolist(),
                            member_se=np.asarray(se_m).tolist(),
                            max_overlap_d=float(np.max(np.asarray(health["overlap"])))))
        if verbose:
            print(f"  iteration {it}: " + ", ".join(f"{k} = {v:.6g}" for k, v in
                                                    history[-1]["values"].items())
                  + f", |r| = {np.linalg.norm(r):.3g}", flush=True)
        logx = logx + jnp.asarray(step)
        if np.max(np.abs(step)) < tol:
            break
    J = np.asarray(jac(logx)[0], np.float64)
    cov = np.linalg.pinv(J.T @ J)
    est = {k: float(np.exp(logx[i])) for i, k in enumerate(names)}
    sd = np.sqrt(np.diag(cov))
    interval = {k: [est[k] * math.exp(-sd[i]), est[k] * math.exp(sd[i])]
                for i, k in enumerate(names)}
    return RingdownFit(estimate=est, interval_68=interval, history=history,
                       statistics=dict(target_mean=t_mean, target_se=t_se),
                       estimators={k: ESTIMATORS["ringdown"] for k in stats},
                       wall_s=time.time() - t0)
