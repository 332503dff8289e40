"""The protocol fit's estimator on a stochastic model of its statistics: is
it biased, and do its linearised intervals hold the truth as often as they
say? (docs/calibration.md 14.10)

    python experiments/protocol_estimator.py --ensemble PACKINGS.json
        --fit FIT.json --out FILE.json [--members 6,12] [--experiments 100]
        [--persistent 0.35] [--seed 0] [--quick]

The model is built from measurements, not assumed:

* the mean of each statistic is a power law of the constants, ``log s =
  log s0 + A log(theta / truth)``, with ``s0`` the truth's mean over the
  packings of PACKINGS.json (experiments/protocol_packings.py) and ``A``
  the log-sensitivities of FIT.json's first start at its end point;
* a packing's statistics deviate from the mean by one packing of the
  ensemble, drawn at random (their spread, skew and correlation between
  rows kept), scaled by ``exp(B log(theta / truth))``, ``B`` the growth
  of each row's spread with the constants over FIT.json's evaluations
  (least squares of the log of the members' sd);
* a member packing keeps a share ``--persistent`` (in variance) of its
  deviation at every candidate and draws the rest anew at each one, as a
  packing re-settled at each candidate does (protocol_packings.py's
  ``persistence``); the target's packings are drawn once.

Every model experiment draws a target of the fit's target packings and a
set of ``--members`` member packings, and runs the fit's own
``levenberg_marquardt`` with the fit's residual, weights, common-random-
number Jacobian (log differences at log 1.4, re-taken after moving 0.2)
and step limits from the four starts. Writes per member count: the mean
error and its se (a bias), the error's sd, the median linearised sd, the z
distribution, the fraction inside the 1- and 2-sd intervals and within 5 %
of the truth, and the fraction of experiments whose four starts all land
within 5 % with the truth inside 2 sd (issue 31's first criterion).
``--quick``: 3 experiments, 3 members.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from jaxgran.calibration.protocol_fit import end_point, levenberg_marquardt
from jaxgran.calibration.quick import PROTOCOL_SERIES as Q

NAMES = ("K", "gamma", "mu")
CRN_STEP = math.log(1.4)


def spread_growth(fit: dict, rows: list) -> np.ndarray:
    """``[R, P]``: d log(members' sd) / d log theta over every evaluation of ``fit``."""
    truth = fit["truth"]
    B = []
    for g in sorted({e["group"] for s in fit["starts"] for e in s["evaluations"]}):
        ev = [e for s in fit["starts"] for e in s["evaluations"] if e["group"] == g]
        X = np.array([[math.log(e["values"][k] / truth[k]) for k in NAMES] for e in ev])
        sd = np.array([np.std(e["member_stats"], axis=-1, ddof=1) for e in ev])      # [E, R_g]
        c, *_ = np.linalg.lstsq(np.c_[np.ones(len(X)), X], np.log(sd), rcond=None)
        B += list(c[1:].T)
    B = np.array(B)
    if len(B) != len(rows):
        raise ValueError("the fit's groups do not give one row per statistic")
    return B


class Model:
    """The statistics' model (module docstring); ``rng`` draws every noise."""

    def __init__(self, log_s0, A, B, dev, persistent, rng):
        self.log_s0, self.A, self.B, self.dev = log_s0, A, B, dev
        self.rho, self.rng = persistent, rng

    def draw(self, n):
        return self.dev[:, self.rng.integers(0, self.dev.shape[1], n)]

    def packings(self, x, U):
        """``[R, n]`` statistics at log offset ``x`` of members whose
        persistent deviations are ``U``."""
        noise = math.sqrt(self.rho) * U + math.sqrt(1 - self.rho) * self.draw(U.shape[1])
        return np.exp(self.log_s0[:, None] + (self.A @ x)[:, None]
                      + np.exp(self.B @ x)[:, None] * noise)


def model_fit(model, t_mean, t_se, U, start, lo, hi):
    """The fit's iteration on the model: ``(end point, linearised sd)`` in log units."""
    n = U.shape[1]
    jac = {"at": None}

    def evaluate(x):
        p = model.packings(x, U)
        m, se = p.mean(1), p.std(1, ddof=1) / math.sqrt(n)
        if jac["at"] is None or np.max(np.abs(x - jac["at"])) > 0.2:
            cols = []
            for i in range(len(x)):
                h = CRN_STEP if x[i] + CRN_STEP <= hi[i] + 1e-12 else -CRN_STEP
                xi = x.copy()
                xi[i] += h
                cols.append((np.log(model.packings(xi, U)) - np.log(p)).mean(1) / h)
            jac["at"], jac["J"] = x.copy(), np.stack(cols, 1)
        w = np.sqrt(t_se ** 2 + se ** 2)
        return (m - t_mean) / w, jac["J"] * m[:, None] / w[:, None]

    x, out = levenberg_marquardt(evaluate, np.asarray(start, np.float64), lo, hi, iterations=8,
                                 max_step=0.5, tol=5e-3)
    J = out[1]
    return x, np.sqrt(np.diag(np.linalg.pinv(J.T @ J)))


def study(model, n_target, n_members, experiments, lo, hi, starts) -> dict:
    errs, sds, joint = [], [], []
    for _ in range(experiments):
        T = np.exp(model.log_s0[:, None] + model.draw(n_target))
        t_mean, t_se = T.mean(1), T.std(1, ddof=1) / math.sqrt(n_target)
        U = model.draw(n_members)
        ok = True
        for s in starts:
            x, sd = model_fit(model, t_mean, t_se, U, s, lo, hi)
            errs.append(x)
            sds.append(sd)
            ok &= bool(np.all(np.abs(np.expm1(x)) < 0.05) and np.all(np.abs(x) <= 2 * sd))
        joint.append(ok)
    e, sd = np.array(errs), np.array(sds)
    z = e / sd
    per = lambda v: dict(zip(NAMES, np.asarray(v, np.float64).tolist()))    # noqa: E731
    return dict(members=n_members, fits=len(e),
                mean_error_log=per(e.mean(0)),
                mean_error_se=per(e.std(0, ddof=1) / math.sqrt(experiments)),
                error_sd_log=per(e.std(0, ddof=1)), median_sd_log=per(np.median(sd, 0)),
                z_mean=per(z.mean(0)), z_sd=per(z.std(0, ddof=1)),
                inside_68=per((np.abs(z) <= 1).mean(0)), inside_95=per((np.abs(z) <= 2).mean(0)),
                within_5pc=per((np.abs(np.expm1(e)) < 0.05).mean(0)),
                all_four_starts_pass=float(np.mean(joint)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ensemble", required=True)
    ap.add_argument("--fit", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--members", default="6,12")
    ap.add_argument("--target-packings", type=int, default=12)
    ap.add_argument("--experiments", type=int, default=100)
    ap.add_argument("--persistent", type=float, default=0.35)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    try:
        members = [3] if a.quick else [int(v) for v in a.members.split(",")]
        if any(n < 2 for n in members) or a.target_packings < 2 or a.experiments < 2:
            raise ValueError("--members, --target-packings and --experiments must be >= 2")
        if not 0 <= a.persistent <= 1:
            raise ValueError(f"--persistent is a share of variance in [0, 1], got {a.persistent}")
        try:
            ens, fit = json.load(open(a.ensemble)), json.load(open(a.fit))
            per, rows = np.asarray(ens["per_packing"], np.float64), ens["rows"]
            start = fit["starts"][0]
        except (OSError, ValueError, KeyError, IndexError) as e:
            raise ValueError(f"--ensemble must be a protocol_packings.py JSON and --fit a "
                             f"protocol_fit.json with a start ({type(e).__name__}: {e})") from None
        if start["rows"] != rows:
            raise ValueError(f"--fit's rows {start['rows']} are not the ensemble's {rows}")
    except ValueError as e:
        print(f"protocol_estimator.py: error: {e}", file=sys.stderr)
        return 2
    t0 = time.time()
    experiments = 3 if a.quick else a.experiments
    J, w = end_point(start)
    A = J * w[:, None] / np.asarray(start["history"][-1]["member_mean"])[:, None]
    B = spread_growth(fit, rows)
    logs = np.log(per)
    model = Model(np.log(per.mean(1)), A, B, logs - logs.mean(1, keepdims=True), a.persistent,
                  np.random.default_rng(a.seed))
    f = np.array([Q["truth_factors"][k] for k in NAMES])
    lo = np.log(np.array([Q["box"][k][0] for k in NAMES]) / f)
    hi = np.log(np.array([Q["box"][k][1] for k in NAMES]) / f)
    starts = np.log(np.array(Q["starts"], np.float64))
    res = dict(command="python experiments/protocol_estimator.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), rows=rows, A=A.tolist(), B=B.tolist(),
        persistent=a.persistent, target_packings=a.target_packings, experiments=experiments,
        studies=[])
    for n in members:
        r = study(model, a.target_packings, n, experiments, lo, hi, starts)
        res["studies"].append(r)
        print(f"members {n}: mean error % " + ", ".join(
            f"{k} {100 * r['mean_error_log'][k]:+.2f} ± {100 * r['mean_error_se'][k]:.2f}"
            for k in NAMES) + "; sd % " + ", ".join(
            f"{k} {100 * r['error_sd_log'][k]:.2f} (linearised {100 * r['median_sd_log'][k]:.2f})"
            for k in NAMES) + f"; all four starts pass {r['all_four_starts_pass']:.2f}", flush=True)
    res["wall_s"] = time.time() - t0
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=1)
    print(f"wrote {a.out} ({res['wall_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
