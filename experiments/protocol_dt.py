"""How much the time step moves the protocol target's statistics, and the
bias in K, gamma and mu that this would give a fit (docs/calibration.md 14.8).

    python experiments/protocol_dt.py --out FILE.json [--packings 8]
        [--fit FILE] [--quick]

The synthetic target of experiments/protocol_fit.py runs at the truth's
automatic step, the fit's members at the fit's common step (the smallest
automatic dt over the box, protocol_fit.fit_dt), 1.55 times smaller. This
runs the truth (quick.PROTOCOL_SERIES) through each experiment of the
target (the ringdown, steady shear under 0, 1 and 2 cover weights) at
three steps -- the truth's automatic dt, the fit's, and half the fit's --
from the same settled packings (target seeds 100.., settled once at the
fit's step), so that the differences between steps are paired over the
packings. For every statistic of the fit (protocol_fit.DEFAULT_STATS):
the mean and se at each step, and the paired difference against half the
fit's step with its se. ``--fit``: a protocol_fit.json whose first start's
end point (its Jacobian and the members' and target's se) turns the
difference between the target's step and the members' into the parameter
bias ``pinv(J) (s_target - s_members) / w`` that it would give that fit.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from jaxgran.calibration.protocol_fit import DEFAULT_STATS, end_point, fit_dt
from jaxgran.calibration.protocol_stats import statistics_fn
from jaxgran.calibration.quick import PROTOCOL_SERIES as Q
from jaxgran.calibration.quick import protocol_series
from jaxgran.engine import protocols as PR
from jaxgran.engine import system as S
from jaxgran.model import params as P

PRESET = "small"


def per_member(label, prot, truth, seeds, dts):
    """``{dt_name: {stat: [n]}}`` for ``prot`` from packings settled at dts["fit"]."""
    ref, _ = PR.build_members(PRESET, prot, seeds, overrides=list(truth.items()), dt=dts["fit"])
    stats = DEFAULT_STATS[prot.kind]
    out, overlap = {}, {}
    for name, dt in dts.items():
        system = ref if name == "fit" else PR.build_members(
            PRESET, prot, seeds, overrides=list(truth.items()), dt=dt)[0]
        st, health = statistics_fn(system, prot)({}, ref.state)
        out[name] = {k: np.asarray(st[k], np.float64) for k in stats}
        overlap[name] = float(np.max(health["overlap"]))
        print(f"  {label} at dt = {dt:.6g} s: " + ", ".join(
            f"{k} = {out[name][k].mean():.6g}" for k in stats)
            + f", max overlap {overlap[name]:.3g} d", flush=True)
    return out, overlap


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--packings", type=int, default=8)
    ap.add_argument("--fit", default=None, help="a protocol_fit.json (its first start)")
    ap.add_argument("--quick", action="store_true", help="2 packings, records at 0.1 of length")
    a = ap.parse_args(argv)
    if a.packings < 2:
        print(f"protocol_dt.py: error: --packings must be >= 2, got {a.packings}",
              file=sys.stderr)
        return 2
    t0 = time.time()
    base = P.preset(PRESET)
    truth = {k: float(base[k] * f) for k, f in Q["truth_factors"].items()}
    n = 2 if a.quick else a.packings
    scale = 0.1 if a.quick else 1.0
    spec = S.make_spec(PRESET, list(truth.items()))
    protocols = protocol_series(spec, scale=scale)
    box = {k: (base[k] * lo, base[k] * hi) for k, (lo, hi) in Q["box"].items()}
    dt_fit = fit_dt(PRESET, [], box, [p for _, p in protocols])
    dt_truth = float(spec["dt"])
    dts = {"truth_auto": dt_truth, "fit": dt_fit, "half_fit": dt_fit / 2}
    seeds = list(range(Q["target_seeds"], Q["target_seeds"] + n))
    fit = None
    if a.fit:
        rows_run = [f"{label}:{k}" for label, p in protocols for k in DEFAULT_STATS[p.kind]]
        try:
            fit = json.load(open(a.fit))["starts"][0]
            missing = [r for r in fit["rows"] if r not in rows_run]
        except (OSError, ValueError, KeyError, IndexError) as e:
            print(f"protocol_dt.py: error: --fit {a.fit}: not a protocol_fit.json with a start "
                  f"({type(e).__name__}: {e})", file=sys.stderr)
            return 2
        if missing:
            print(f"protocol_dt.py: error: --fit has rows {missing} that this run has not "
                  f"(it runs {rows_run})", file=sys.stderr)
            return 2
    rows, diff = [], {}
    for label, prot in protocols:
        per, overlap = per_member(label, prot, truth, seeds, dts)
        for k, ref in ((k, per["half_fit"][k]) for k in per["half_fit"]):
            row = dict(row=f"{label}:{k}", overlap_d=overlap)
            for name in dts:
                v = per[name][k]
                d = v - ref
                row[name] = dict(mean=float(v.mean()), se=float(v.std(ddof=1) / np.sqrt(n)),
                                 diff_vs_half_fit=float(d.mean()),
                                 diff_se=float(d.std(ddof=1) / np.sqrt(n)))
            t_m = per["truth_auto"][k] - per["fit"][k]
            diff[row["row"]] = (float(t_m.mean()), float(t_m.std(ddof=1) / np.sqrt(n)))
            row["target_minus_members"] = dict(mean=diff[row["row"]][0], se=diff[row["row"]][1],
                                               rel=diff[row["row"]][0] / row["fit"]["mean"])
            rows.append(row)
    result = dict(command="python experiments/protocol_dt.py " + " ".join(argv or sys.argv[1:]),
                  truth=truth, dts=dts, seeds=seeds, rows=rows)
    if fit is not None:
        J, w = end_point(fit)
        names = list(fit["history"][-1]["values"])
        frows = fit["rows"]
        dm = np.array([diff[r][0] for r in frows]) / w
        ds = np.array([diff[r][1] for r in frows]) / w
        pinv = np.linalg.pinv(J)
        bias = pinv @ dm
        bias_se = np.sqrt((pinv ** 2) @ ds ** 2)
        result["implied_bias_log"] = {k: dict(mean=float(bias[i]), se=float(bias_se[i]))
                                      for i, k in enumerate(names)}
        result["fit"] = a.fit
    result["wall_s"] = time.time() - t0
    print(json.dumps(result.get("implied_bias_log", {})))
    with open(a.out, "w") as fh:
        json.dump(result, fh, indent=1)
    print(f"wrote {a.out} ({result['wall_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
