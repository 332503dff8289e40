"""What the members' preparation and the ringdown's lag do to the protocol
statistics (docs/calibration.md 14): the two systematic errors the first
joint fit met.

    python experiments/protocol_preparation.py --out FILE.json

1. **Preparation.** At the truth of ``quick.PROTOCOL_SERIES`` (the small
   preset with K x 1.3, gamma x 0.8, mu x 0.8), the ringdown's beta and
   the load series' shear forces on packings 0-5 settled at the preset's
   constants, at the truth's, at the truth's mu only and at the truth's K
   only, all run at the truth's constants with the fit's step
   (``protocol_fit.fit_dt`` over PROTOCOL_SERIES' box), against the same
   statistics on packings 100-105 settled and run at the truth (the
   target of experiments/protocol_fit.py, at the truth's own step).
2. **The ringdown's lag.** beta on packings 100-105 at the truth, at the
   truth's automatic step and at the fit's, for mode-fit lags of 10, 20
   and 40 samples of the automatic step's records, and the same lag times
   in samples of the fit's step (``Ringdown.lag_s``).

3. **Total sensitivities** (``--total``, written instead of 1-2): the
   load series on packings 0-5 settled and run at the truth, and at the
   truth with K, then mu, times 1.3 (settled and run there): the
   derivative a fit with the target's own preparation sees,
   ``d ln F / d ln theta``, per load, with its standard error (the
   packings of two settings are not the same packing).

Each entry: the mean over the packings, its standard error, the values.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import jax
import numpy as np

from jaxgran.calibration.protocol_fit import fit_dt
from jaxgran.calibration.protocol_stats import statistics_fn
from jaxgran.calibration.quick import PROTOCOL_SERIES, protocol_series
from jaxgran.engine import protocols as PR
from jaxgran.engine import system as S

PRESET = "small"
NAMES = ("K", "gamma", "mu")


def measure(protocol, seeds, prepared_at: dict, run_at: dict, dt, loads=(0.0,)):
    """``{stat: (mean [L], se [L], values [L, n])}`` of ``protocol`` at
    ``loads`` on ``seeds`` settled at ``prepared_at``, run at ``run_at``."""
    members = [s for _ in loads for s in seeds]
    system, _ = PR.build_members(PRESET, protocol, members, overrides=list(prepared_at.items()),
                                 dt=dt)
    f = statistics_fn(system, protocol)
    vals = {k: jax.numpy.asarray(v) for k, v in run_at.items()}
    vals["cover_load"] = jax.numpy.asarray(np.repeat(loads, len(seeds)))
    st, health = f(vals)
    out = {}
    for k, v in st.items():
        v = np.asarray(v, np.float64).reshape(len(loads), len(seeds))
        out[k] = dict(mean=v.mean(1).tolist(), se=(v.std(1, ddof=1) / np.sqrt(len(seeds))).tolist(),
                      values=v.tolist())
    out["record_dt"] = f.run.record_dt
    out["max_overlap_d"] = float(np.max(health["overlap"]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--total", action="store_true")
    a = ap.parse_args(argv)
    t0 = time.time()
    base = S.make_spec(PRESET)
    q = PROTOCOL_SERIES
    truth = {k: base[k] * q["truth_factors"][k] for k in NAMES}
    box = {k: (base[k] * lo, base[k] * hi) for k, (lo, hi) in q["box"].items()}
    series = protocol_series(base)
    ringdown, shear = series[0][1], series[1][1]
    loads = [p.load_dyn for _, p in series[1:]]
    dt = fit_dt(PRESET, [], box, [p for _, p in series])
    members, target = list(range(6)), list(range(100, 106))
    if a.total:
        return total_sensitivities(a, argv, truth, shear, loads, dt, members, t0)
    preps = {"preset": {}, "truth": truth, "truth_mu_only": {"mu": truth["mu"]},
             "truth_K_only": {"K": truth["K"]}}
    res = dict(command="python experiments/protocol_preparation.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), truth=truth, fit_dt=dt,
        loads_dyn=loads, members=members, target_seeds=target, preparation={}, lag={})
    for name, prep in preps.items():
        res["preparation"][name] = dict(
            prepared_at=prep,
            ringdown=measure(ringdown, members, prep, truth, dt),
            shear=measure(dataclasses.replace(shear, load_dyn=0.0), members, prep, truth, dt,
                          loads))
        print(name, "beta", res["preparation"][name]["ringdown"]["beta"]["mean"], "force",
              res["preparation"][name]["shear"]["force_x_mean"]["mean"], flush=True)
    res["preparation"]["target"] = dict(
        prepared_at=truth, ringdown=measure(ringdown, target, truth, truth, None),
        shear=measure(dataclasses.replace(shear, load_dyn=0.0), target, truth, truth, None, loads))
    auto_dt = measure(ringdown, target[:2], truth, truth, None)["record_dt"]
    for samples in (10, 20, 40):
        lag = dataclasses.replace(ringdown, lag_s=samples * auto_dt)
        res["lag"][f"{samples}_samples"] = dict(
            lag_s=lag.lag_s,
            auto_dt=measure(lag, target, truth, truth, None)["beta"],
            fit_dt=measure(lag, target, truth, truth, dt)["beta"],
            fit_dt_same_count=measure(dataclasses.replace(ringdown, lag_s=samples * (
                auto_dt * dt / S.make_spec(PRESET, list(truth.items()) + ringdown.overrides())
                ["dt"])), target, truth, truth, dt)["beta"])
        print("lag", samples, {k: v["mean"] for k, v in res["lag"][f"{samples}_samples"].items()
                               if isinstance(v, dict)}, flush=True)
    res["wall_s"] = time.time() - t0
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=1)
    return 0


def total_sensitivities(a, argv, truth, shear, loads, dt, members, t0):
    """Section 3 of the module docstring."""
    plain = dataclasses.replace(shear, load_dyn=0.0)
    base = measure(plain, members, truth, truth, dt, loads)["force_x_mean"]
    res = dict(command="python experiments/protocol_preparation.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), truth=truth, fit_dt=dt, loads_dyn=loads,
        members=members, factor=1.3, at_truth=base, total={})
    for k in ("K", "mu"):
        moved = dict(truth, **{k: truth[k] * 1.3})
        m = measure(plain, members, moved, moved, dt, loads)["force_x_mean"]
        b0, b1 = np.asarray(base["mean"]), np.asarray(m["mean"])
        s0, s1 = np.asarray(base["se"]), np.asarray(m["se"])
        d = np.log(b1 / b0) / np.log(1.3)
        se = np.sqrt((s0 / b0) ** 2 + (s1 / b1) ** 2) / np.log(1.3)
        res["total"][k] = dict(moved=m, dlnF_dlntheta=d.tolist(), se=se.tolist())
        print(k, "total d ln F / d ln", k, np.round(d, 3), "+-", np.round(se, 3), flush=True)
    res["wall_s"] = time.time() - t0
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
