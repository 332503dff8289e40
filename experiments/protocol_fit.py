"""K, gamma and mu from a protocol target (a ringdown and a normal-load
series): a synthetic truth, its packings' records written as a protocol
target, and the Gauss-Newton fit (jacfwd through the ringdown, common-
random-number differences through the sheared load series) from starts off
by 2x in each parameter (issue 31; docs/calibration.md 14).

    python experiments/protocol_fit.py --out DIR [--truth K=..,gamma=..,mu=..]
        [--target-seeds 6] [--seeds 6] [--starts 4] [--quick]

The truth (default: the small preset with K x 1.3, gamma x 0.8, mu x 0.8)
prepares the target: packings 100.. settled at the truth's constants, then
a ringdown (engine.protocols.Ringdown) and steady shear at 4 mm/s under
the extra loads 0, 1 and 2 cover weights (0.05 s warm-up, 0.1 s
recorded; at 12 mm/s and 1-3 cover weights the largest overlap passed the
0.25 d stop bound); only the recorded signals are written (DIR/target.h5) and read
back before the fit. The fit runs on packings 0.. of its own, settled at
the preset's constants (it does not know the truth), inside the box
``BOX`` (x the preset) for every start. Starts: the truth times
``(2, 1/2, 2), (1/2, 2, 1/2), (2, 2, 1/2), (1/2, 1/2, 2)`` in (K, gamma,
mu), the first ``--starts`` of them. Writes DIR/protocol_fit.json: per
start the estimate, its 68 % and 95 % intervals (linearised), the errors,
the iterations, every evaluation, the wall time, and the emulator posterior
(calibration.emulator: GP per statistic over the start's evaluations, NUTS)
with its quantiles. ``--quick``: 3 target and 3 member packings, half-length
records, one start, 4 iterations.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from jaxgran.calibration import protocol_targets as T
from jaxgran.calibration.emulator import emulator_posterior
from jaxgran.calibration.protocol_fit import fit_protocols
from jaxgran.engine import protocols as PR
from jaxgran.engine import system as S

PRESET = "small"
NAMES = ("K", "gamma", "mu")
TRUTH_FACTORS = {"K": 1.3, "gamma": 0.8, "mu": 0.8}
BOX = {"K": (0.3, 3.0), "gamma": (0.3, 2.0), "mu": (0.3, 2.0)}
START_FACTORS = [(2, 0.5, 2), (0.5, 2, 0.5), (2, 2, 0.5), (0.5, 0.5, 2)]
LOADS_MG = (0.0, 1.0, 2.0)
VELOCITY_MM_S = 4.0


def target_protocols(quick: bool, base: dict) -> list:
    """``[(label, protocol)]``: the ringdown and the load series."""
    short = 0.5 if quick else 1.0
    mg = base["cover_mass"] * base["gravity"]
    out = [("ringdown", PR.Ringdown(record_s=0.1 * short))]
    for f, p in zip(LOADS_MG, PR.load_series(VELOCITY_MM_S, [f * mg for f in LOADS_MG],
                                              warmup_s=0.05 * short, record_s=0.1 * short)):
        out.append((f"shear_{VELOCITY_MM_S:g}mm_s_load_{f:g}Mg", p))
    return out


def make_target(path, truth: dict, protocols, seeds) -> T.ProtocolTarget:
    """Run the truth through each protocol on ``seeds`` (settled at the
    truth's constants) and write only what the experiments record."""
    exps = []
    for label, prot in protocols:
        system, params = PR.build_members(PRESET, prot, seeds, overrides=list(truth.items()))
        sig, health = PR.make_protocol(system, prot)(params)
        sig = jax.tree.map(np.asarray, sig)
        print(f"  target {label}: max overlap {float(np.max(health['overlap'])):.3f} d",
              flush=True)
        exps.append(T.Experiment(prot, T.records_from_run(prot, sig, range(len(seeds))), label))
    T.write_protocol_target(path, T.ProtocolTarget(exps, preset=PRESET,
                                                   source="experiments/protocol_fit.py"))
    return T.read_protocol_target(path)


def parse_truth(text, base):
    truth = {k: base[k] * f for k, f in TRUTH_FACTORS.items()}
    if text:
        for item in text.split(","):
            k, _, v = item.partition("=")
            if k not in NAMES:
                raise ValueError(f"--truth: {k!r} is not one of {', '.join(NAMES)}")
            truth[k] = float(v)
            if not truth[k] > 0:
                raise ValueError(f"--truth: {k} must be > 0")
    return truth


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--truth", default=None, metavar="K=..,gamma=..,mu=..")
    ap.add_argument("--target-seeds", type=int, default=6)
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    base = S.make_spec(PRESET)
    try:
        truth = parse_truth(a.truth, base)
    except ValueError as e:
        print(f"protocol_fit.py: error: {e}", file=sys.stderr)
        return 2
    if a.quick:
        a.target_seeds, a.seeds, a.starts, a.iterations = 3, 3, 1, 4
    if a.target_seeds < 2 or a.seeds < 2 or not 1 <= a.starts <= len(START_FACTORS):
        print("protocol_fit.py: error: --target-seeds and --seeds must be >= 2, --starts 1-4",
              file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    box = {k: (base[k] * lo, base[k] * hi) for k, (lo, hi) in BOX.items()}
    t0 = time.time()
    tseeds = list(range(100, 100 + a.target_seeds))
    target = make_target(out / "target.h5", truth, target_protocols(a.quick, base), tseeds)
    res = dict(command="python experiments/protocol_fit.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), truth=truth,
        preset={k: base[k] for k in NAMES}, box=box, target_seeds=tseeds,
        seeds=list(range(a.seeds)), target_wall_s=time.time() - t0, starts=[])
    for factors in START_FACTORS[:a.starts]:
        init = {k: truth[k] * f for k, f in zip(NAMES, factors)}
        r = fit_protocols(target, preset=PRESET, names=NAMES, init=init, box=box,
                          seeds=range(a.seeds), iterations=a.iterations, verbose=True)
        row = dict(init_factors=dict(zip(NAMES, factors)), init=init, **r.as_json())
        row["error_rel"] = {k: r.estimate[k] / truth[k] - 1 for k in NAMES}
        row["truth_inside_68"] = {k: bool(r.interval_68[k][0] <= truth[k] <= r.interval_68[k][1])
                                  for k in NAMES}
        row["truth_inside_95"] = {k: bool(r.interval_95[k][0] <= truth[k] <= r.interval_95[k][1])
                                  for k in NAMES}
        t1 = time.time()
        post = emulator_posterior(r, box)
        post["wall_s"] = time.time() - t1
        post["truth_inside_68"] = {k: bool(post["quantiles"][k]["q16"] <= truth[k]
                                           <= post["quantiles"][k]["q84"]) for k in NAMES}
        post["truth_inside_95"] = {k: bool(post["quantiles"][k]["q02.5"] <= truth[k]
                                           <= post["quantiles"][k]["q97.5"]) for k in NAMES}
        row["emulator"] = post
        res["starts"].append(row)
        print("  emulator posterior: " + ", ".join(
            f"{k} {q['q50']:.5g} [{q['q16']:.5g}, {q['q84']:.5g}]"
            for k, q in post["quantiles"].items()) + f", {post['wall_s']:.0f} s", flush=True)
        print(f"start {factors}: " + ", ".join(
            f"{k} {r.estimate[k]:.5g} ({100 * row['error_rel'][k]:+.1f} %, "
            f"sd {100 * r.sd_log[k]:.1f} %)" for k in NAMES) + f", {r.wall_s:.0f} s"
            + (f"; warnings: {r.warnings}" if r.warnings else ""), flush=True)
        (out / "protocol_fit.json").write_text(json.dumps(res, indent=1))
    (out / "protocol_fit.json").write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
