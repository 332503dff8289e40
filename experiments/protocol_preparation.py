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
   packings of two settings are not the same packing). ``--record-s``,
   ``--warmup-s``, ``--packings`` and ``--factor`` change the set-up;
   ``--window-s W`` also splits the record into windows of ``W`` seconds
   and gives every steady statistic (force_x_mean, force_y_mean,
   height_mean) per window, to show how the total derivative evolves with
   the cover's travel (does the force forget the preparation?).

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
from jaxgran.model import params as P

PRESET = "small"
NAMES = ("K", "gamma", "mu")


def _members(protocol, seeds, prepared_at: dict, run_at: dict, dt, loads):
    """``(system, f, values)``: ``protocol`` at each of ``loads`` on
    ``seeds`` (member ``l * n + s``) settled at ``prepared_at``, its
    statistics function and the values of ``run_at`` with the loads."""
    members = [s for _ in loads for s in seeds]
    system, _ = PR.build_members(PRESET, protocol, members, overrides=list(prepared_at.items()),
                                 dt=dt)
    vals = {k: jax.numpy.asarray(v) for k, v in run_at.items()}
    vals["cover_load"] = jax.numpy.asarray(np.repeat(loads, len(seeds)))
    return system, statistics_fn(system, protocol), vals


def _summary(v, n_loads: int, n_seeds: int) -> dict:
    """Mean, standard error and values per load of a statistic ``[L n]``."""
    v = np.asarray(v, np.float64).reshape(n_loads, n_seeds)
    return dict(mean=v.mean(1).tolist(), se=(v.std(1, ddof=1) / np.sqrt(n_seeds)).tolist(),
                values=v.tolist())


def measure(protocol, seeds, prepared_at: dict, run_at: dict, dt, loads=(0.0,)):
    """``{stat: (mean [L], se [L], values [L, n])}`` of ``protocol`` at
    ``loads`` on ``seeds`` settled at ``prepared_at``, run at ``run_at``."""
    _, f, vals = _members(protocol, seeds, prepared_at, run_at, dt, loads)
    st, health = f(vals)
    out = {k: _summary(v, len(loads), len(seeds)) for k, v in st.items()}
    out["record_dt"] = f.run.record_dt
    out["max_overlap_d"] = float(np.max(health["overlap"]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--total", action="store_true")
    ap.add_argument("--record-s", type=float, default=None,
                    help="--total: the record (default PROTOCOL_SERIES' 0.1 s)")
    ap.add_argument("--warmup-s", type=float, default=None,
                    help="--total: the warm-up (default PROTOCOL_SERIES' 0.05 s)")
    ap.add_argument("--window-s", type=float, default=None,
                    help="--total: also give every statistic per window of this length")
    ap.add_argument("--packings", type=int, default=6, help="--total: packings 0..N-1")
    ap.add_argument("--factor", type=float, default=1.3, help="--total: the factor on K, mu")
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
        shear = dataclasses.replace(shear, **{k: v for k, v in (
            ("record_s", a.record_s), ("warmup_s", a.warmup_s)) if v is not None})
        return total_sensitivities(a, argv, truth, shear, loads, dt,
                                   list(range(a.packings)), t0)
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


def windowed(protocol, seeds, at: dict, dt, loads, window_s):
    """``{stat: {window: (mean [L], se [L], values [L, n])}}``: the steady
    statistics over consecutive windows of ``window_s`` of the record (the
    whole record as ``"all"``), on ``seeds`` settled and run at ``at``."""
    from jaxgran.calibration.protocol_stats import protocol_statistics
    system, f, vals = _members(protocol, seeds, at, at, dt, loads)
    sig, health = f.run(P.substitute(system.params, vals))
    sig = {k: np.asarray(v, np.float64) for k, v in sig.items()}
    t = sig["time"][0] - sig["time"][0, 0] + f.run.record_dt
    spans = {"all": (0.0, np.inf)}
    if window_s:
        n = int(round(protocol.record_s / window_s))
        spans.update({f"{i * window_s:.3g}-{(i + 1) * window_s:.3g}s":
                      (i * window_s, (i + 1) * window_s) for i in range(n)})
    out = {}
    for name, (a0, a1) in spans.items():
        keep = (t > a0 + 1e-12) & (t <= a1 + 1e-12)
        st = protocol_statistics(protocol, {k: v[:, keep] for k, v in sig.items()},
                                 f.run.record_dt)
        for k, v in st.items():
            out.setdefault(k, {})[name] = _summary(v, len(loads), len(seeds))
    out["max_overlap_d"] = np.asarray(health["overlap"]).reshape(len(loads), len(seeds)).tolist()
    return out


def total_sensitivities(a, argv, truth, shear, loads, dt, members, t0):
    """Section 3 of the module docstring."""
    plain = dataclasses.replace(shear, load_dyn=0.0)
    fac = a.factor
    base = windowed(plain, members, truth, dt, loads, a.window_s)
    res = dict(command="python experiments/protocol_preparation.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), truth=truth, fit_dt=dt, loads_dyn=loads,
        members=members, factor=fac, warmup_s=plain.warmup_s, record_s=plain.record_s,
        velocity_mm_s=plain.velocity_mm_s, at_truth=base, total={})
    for k in ("K", "mu"):
        moved = dict(truth, **{k: truth[k] * fac})
        m = windowed(plain, members, moved, dt, loads, a.window_s)
        res["total"][k] = dict(moved=m, derivative={})
        for stat in ("force_x_mean", "force_y_mean", "height_mean"):
            for w in base[stat]:
                b0, b1 = np.asarray(base[stat][w]["mean"]), np.asarray(m[stat][w]["mean"])
                s0, s1 = np.asarray(base[stat][w]["se"]), np.asarray(m[stat][w]["se"])
                d = np.log(b1 / b0) / np.log(fac)
                se = np.sqrt((s0 / b0) ** 2 + (s1 / b1) ** 2) / np.log(fac)
                res["total"][k]["derivative"].setdefault(stat, {})[w] = dict(
                    dlntheta=d.tolist(), se=se.tolist())
                print(k, stat, w, "d ln / d ln", k, np.round(d, 3), "+-", np.round(se, 3),
                      flush=True)
        # the earlier layout (force over the whole record), kept for the docs' table
        res["total"][k].update(dlnF_dlntheta=res["total"][k]["derivative"]["force_x_mean"]["all"]
                               ["dlntheta"],
                               se=res["total"][k]["derivative"]["force_x_mean"]["all"]["se"])
    res["wall_s"] = time.time() - t0
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
