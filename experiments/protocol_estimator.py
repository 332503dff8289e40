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

from jaxgran.calibration.protocol_bootstrap import fit_runs as library_fit_runs
from jaxgran.calibration.protocol_bootstrap import (StatisticsModel, basic_interval, bootstrap,
                                                    model_fit, self_model, spread_growth)
from jaxgran.calibration.protocol_fit import end_point
from jaxgran.calibration.quick import PROTOCOL_SERIES as Q

NAMES = ("K", "gamma", "mu")


def fit_runs(fit: dict, rows: list) -> list:
    """Every program run of ``fit``'s starts as ``(x, rows, s [r, n])``,
    ``x`` the log offset from the truth, ``rows`` indices into ``rows``."""
    log_truth = np.log([fit["truth"][k] for k in NAMES])
    return [(x - log_truth, r, s) for x, r, s in
            library_fit_runs([e for st in fit["starts"] for e in st["evaluations"]], NAMES, rows)]


def study(model, n_target, n_members, experiments, lo, hi, starts, *, rng,
          replicates: int = 0, radius: float = 0.15) -> dict:
    errs, sds, joint, boot_sd, boot_in68, boot_in95, boot_joint = [], [], [], [], [], [], []
    boot_rsd = []
    for i in range(experiments):
        t_mean, t_se, T = model.target(rng, n_target)
        U = model.draw(rng, n_members)
        ok = okb = True
        for j, s in enumerate(starts):
            x, sd, end, runs = model_fit(model, rng, t_mean, t_se, U, s, lo, hi)
            errs.append(x)
            sds.append(sd)
            good = bool(np.all(np.abs(np.expm1(x)) < 0.05))
            ok &= good and bool(np.all(np.abs(x) <= 2 * sd))
            if replicates:
                r, J, m, se = end
                own = self_model(x_hat=x, J=J, w=np.sqrt(t_se ** 2 + se ** 2), member_mean=m,
                                 target_records=T, runs=runs, exact=model.exact,
                                 radius=radius)
                b = bootstrap(own, start=s, lo=lo, hi=hi, n_target=n_target,
                              n_members=n_members, replicates=replicates,
                              seed=1000003 * i + j)
                boot_sd.append(b["sd_log"])
                q16, q84 = np.quantile(b["errors"], [0.16, 0.84], axis=0)
                boot_rsd.append((q84 - q16) / 2)
                for c, acc in ((0.6827, boot_in68), (0.9545, boot_in95)):
                    blo, bhi = basic_interval(x, b["errors"], c)
                    acc.append((blo <= 0) & (0 <= bhi))
                okb &= good and bool(np.all(np.abs(x) <= 2 * b["sd_log"]))

        joint.append(ok)
        boot_joint.append(okb)
    e, sd = np.array(errs), np.array(sds)
    z = e / sd
    per = lambda v: dict(zip(NAMES, np.asarray(v, np.float64).tolist()))    # noqa: E731
    out = dict(members=n_members, fits=len(e),
               mean_error_log=per(e.mean(0)),
               mean_error_se=per(e.std(0, ddof=1) / math.sqrt(experiments)),
               error_sd_log=per(e.std(0, ddof=1)), median_sd_log=per(np.median(sd, 0)),
               z_mean=per(z.mean(0)), z_sd=per(z.std(0, ddof=1)),
               inside_68=per((np.abs(z) <= 1).mean(0)), inside_95=per((np.abs(z) <= 2).mean(0)),
               within_5pc=per((np.abs(np.expm1(e)) < 0.05).mean(0)),
               all_four_starts_pass=float(np.mean(joint)))
    if replicates:
        bs = np.array(boot_sd)
        zb = e / bs

        def coverage(name, flags):
            # The se over experiments: an experiment's four starts share its draws.
            f = np.asarray(flags, np.float64).reshape(experiments, len(starts), -1).mean(1)
            out["bootstrap"][name] = per(f.mean(0))
            out["bootstrap"][name + "_se"] = per(f.std(0, ddof=1) / math.sqrt(experiments))
        out["bootstrap"] = dict(replicates=replicates, radius=radius,
                                median_sd_log=per(np.median(bs, 0)), z_sd=per(zb.std(0, ddof=1)),
                                all_four_starts_pass=float(np.mean(boot_joint)))
        coverage("basic_inside_68", boot_in68)
        coverage("basic_inside_95", boot_in95)
        coverage("sd_inside_68", np.abs(zb) <= 1)
        coverage("sd_inside_95", np.abs(zb) <= 1.96)
        coverage("inside_2sd", np.abs(zb) <= 2)
        zr = e / np.array(boot_rsd)
        out["bootstrap"]["median_robust_sd_log"] = per(np.median(boot_rsd, 0))
        coverage("robust_sd_inside_68", np.abs(zr) <= 1)
        coverage("robust_sd_inside_95", np.abs(zr) <= 1.96)
        coverage("linearised_inside_2sd", np.abs(z) <= 2)
    return out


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
    ap.add_argument("--bootstrap", type=int, default=0, metavar="N")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    try:
        members = [3] if a.quick else [int(v) for v in a.members.split(",")]
        if any(n < 2 for n in members) or a.target_packings < 2 or a.experiments < 2:
            raise ValueError("--members, --target-packings and --experiments must be >= 2")
        if a.bootstrap < 0 or 0 < a.bootstrap < 20:
            raise ValueError(f"--bootstrap is 0 (none) or a replicate count >= 20, got "
                             f"{a.bootstrap}")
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
    B = spread_growth(fit_runs(fit, rows), np.zeros(len(NAMES)), len(rows))
    logs = np.log(per)
    model = StatisticsModel(centre=np.zeros(len(NAMES)), log_s0=np.log(per.mean(1)), A=A, B=B,
                            pool=logs - logs.mean(1, keepdims=True), persistent=a.persistent,
                            exact=np.array([start["estimators"][r] == "jacfwd" for r in rows]))
    rng = np.random.default_rng(a.seed)
    f = np.array([Q["truth_factors"][k] for k in NAMES])
    lo = np.log(np.array([Q["box"][k][0] for k in NAMES]) / f)
    hi = np.log(np.array([Q["box"][k][1] for k in NAMES]) / f)
    starts = np.log(np.array(Q["starts"], np.float64))
    res = dict(command="python experiments/protocol_estimator.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), rows=rows, A=A.tolist(), B=B.tolist(),
        persistent=a.persistent, target_packings=a.target_packings, experiments=experiments,
        studies=[])
    for n in members:
        r = study(model, a.target_packings, n, experiments, lo, hi, starts, rng=rng,
                  replicates=20 if a.quick and a.bootstrap else a.bootstrap)
        res["studies"].append(r)
        print(f"members {n}: mean error % " + ", ".join(
            f"{k} {100 * r['mean_error_log'][k]:+.2f} ± {100 * r['mean_error_se'][k]:.2f}"
            for k in NAMES) + "; sd % " + ", ".join(
            f"{k} {100 * r['error_sd_log'][k]:.2f} (linearised {100 * r['median_sd_log'][k]:.2f})"
            for k in NAMES) + f"; all four starts pass {r['all_four_starts_pass']:.2f}"
            + ("" if "bootstrap" not in r else "; bootstrap sd inside 68/95 % " + ", ".join(
                f"{k} {r['bootstrap']['sd_inside_68'][k]:.2f}/{r['bootstrap']['sd_inside_95'][k]:.2f}"
                for k in NAMES) + f", all four pass {r['bootstrap']['all_four_starts_pass']:.2f}"),
            flush=True)
    res["wall_s"] = time.time() - t0
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=1)
    print(f"wrote {a.out} ({res['wall_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
