"""K, gamma and mu from a protocol target (a ringdown and a normal-load
series): a synthetic truth, its packings' records written as a protocol
target, and the Levenberg-Marquardt fit (jacfwd through the ringdown, common-
random-number differences through the sheared load series) from starts off
by 2x in each parameter (issue 31; docs/calibration.md 14).

    python experiments/protocol_fit.py --out DIR [--truth K=..,gamma=..,mu=..]
        [--target-seeds 6] [--target-first 100] [--target-dt auto|fit]
        [--seeds 6] [--seeds-first 0] [--starts 4]
        [--params K,gamma,mu]
        [--prepare candidate|fixed] [--warmup-s S] [--record-s S]
        [--steady-stats force_x_mean,height_mean] [--design N] [--quick]

The truth (default: the small preset with K x 1.3, gamma x 0.8, mu x 0.8)
prepares the target: packings 100.. (``--target-first``) settled at the
truth's constants (at its automatic step, or with ``--target-dt fit`` at
the members' common step, settling and runs), then
a ringdown (engine.protocols.Ringdown) and steady shear at 4 mm/s under
the extra loads 0, 1 and 2 cover weights (0.1 s warm-up, 0.3 s recorded;
``--warmup-s`` and ``--record-s`` change them, 0.05 and 0.1 s before
docs/calibration.md 14.6; at 12 mm/s and 1-3 cover weights the largest
overlap passed the 0.25 d stop bound); ``--steady-stats`` are the shear
statistics fitted (default the fit's, the force and the cover height;
``force_x_mean`` alone before 14.6); ``--design N`` evaluates N
space-filling points over the box before each start's iteration
(``fit_protocols(design=N)``, a design seed per start), which starts from
the best of them and the start; only the recorded signals are written (DIR/target.h5) and read
back before the fit. The fit runs on packings 0.. (``--seeds-first``) of its own (it does not
know the truth), settled at each candidate's constants (``--prepare
candidate``, the target's own preparation) or once at the preset's
(``fixed``); ``--params`` are fitted, the rest of K, gamma, mu given to
the fit at the truth's values (known constants); inside the box
``BOX`` (x the preset) for every start. Starts: the truth times
``(2, 1/2, 2), (1/2, 2, 1/2), (2, 2, 1/2), (1/2, 1/2, 2)`` in (K, gamma,
mu), the first ``--starts`` of them. Writes DIR/protocol_fit.json: per
start the estimate, its 68 % and 95 % intervals (linearised), the errors,
the iterations, every evaluation, the wall time, and the emulator posterior
(calibration.emulator: GP per statistic over the start's evaluations, NUTS)
with its quantiles. The set-up is ``jaxgran.calibration.quick``'s
PROTOCOL_SERIES; ``--quick`` is QUICK_PROTOCOLS (3 target and 3 member
packings, shorter records, the loads 0 and 2 cover weights, one start, 4
iterations), the set-up of
``jaxgran calibrate --quick``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from jaxgran.calibration.emulator import emulator_posterior, truth_inside
from jaxgran.calibration.protocol_fit import DEFAULT_STATS, fit_dt, fit_protocols
from jaxgran.calibration.protocol_stats import STATISTICS
from jaxgran.calibration.quick import (PROTOCOL_SERIES, QUICK_PROTOCOLS, make_protocol_target,
                                       protocol_series)
from jaxgran.engine import protocols as PR
from jaxgran.engine import system as S

PRESET = "small"
NAMES = ("K", "gamma", "mu")
Q = PROTOCOL_SERIES
BOX = Q["box"]
START_FACTORS = list(Q["starts"])


def parse_truth(text, base):
    truth = {k: base[k] * f for k, f in Q["truth_factors"].items()}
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
    ap.add_argument("--target-first", type=int, default=Q["target_seeds"],
                    help="the target's first packing (another target: other packings)")
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--target-dt", default="auto", choices=("auto", "fit"),
                    help="the target's step: the truth's automatic one, or the fit's")
    ap.add_argument("--seeds-first", type=int, default=0,
                    help="the members' first packing (other members: other packings)")
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--params", default="K,gamma,mu")
    ap.add_argument("--prepare", default="candidate", choices=("candidate", "fixed"))
    ap.add_argument("--warmup-s", type=float, default=None)
    ap.add_argument("--record-s", type=float, default=None)
    ap.add_argument("--steady-stats", default=None)
    ap.add_argument("--design", type=int, default=0,
                    help="space-filling points before each start's iteration (fit_protocols)")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    base = S.make_spec(PRESET)
    try:
        truth = parse_truth(a.truth, base)
        names = tuple(a.params.split(","))
        if not names or len(set(names)) != len(names) or any(k not in NAMES for k in names):
            raise ValueError(f"--params: distinct names of {', '.join(NAMES)}, got {a.params!r}")
        steady = None if a.steady_stats is None else tuple(a.steady_stats.split(","))
        if steady is not None and not set(steady) <= set(STATISTICS["steady"]):
            raise ValueError(f"--steady-stats: names of {', '.join(STATISTICS['steady'])}, "
                             f"got {a.steady_stats!r}")
        if a.design < 0:
            raise ValueError(f"--design must be >= 0, got {a.design}")
        for k in ("warmup_s", "record_s"):
            v = getattr(a, k)
            if v is not None and not (v > 0 or (k == "warmup_s" and v == 0)):
                raise ValueError(f"--{k.replace('_', '-')} must be > 0, got {v}")
    except ValueError as e:
        print(f"protocol_fit.py: error: {e}", file=sys.stderr)
        return 2
    if a.quick:
        q = QUICK_PROTOCOLS
        a.target_seeds, a.seeds, a.starts, a.iterations = (q["target_packings"], q["packings"], 1,
                                                           q["iterations"])
    if a.target_seeds < 2 or a.seeds < 2 or not 1 <= a.starts <= len(START_FACTORS):
        print("protocol_fit.py: error: --target-seeds and --seeds must be >= 2, --starts 1-4",
              file=sys.stderr)
        return 2
    tseeds = list(range(a.target_first, a.target_first + a.target_seeds))
    mseeds = list(range(a.seeds_first, a.seeds_first + a.seeds))
    if min(tseeds + mseeds) < 0 or set(tseeds) & set(mseeds):
        print(f"protocol_fit.py: error: --target-first and --seeds-first must give packings "
              f">= 0 that the target and the members do not share, got {tseeds[0]}.."
              f"{tseeds[-1]} and {mseeds[0]}..{mseeds[-1]}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    box = {k: (base[k] * lo, base[k] * hi) for k, (lo, hi) in BOX.items()}
    known = {k: truth[k] for k in NAMES if k not in names}     # given to the fit, not fitted
    t0 = time.time()
    qq = QUICK_PROTOCOLS
    series = protocol_series(base, scale=qq["scale"] if a.quick else 1.0,
                             shear_scale=qq["shear_scale"] if a.quick else 1.0,
                             warmup_s=a.warmup_s, record_s=a.record_s,
                             loads_mg=qq["loads_mg"] if a.quick else None)
    # --target-dt fit: the target settled and run at the members' common
    # step, which takes the step's share out of a bias (docs/calibration.md
    # 14.9: the settling's step follows the run's).
    target_dt = None if a.target_dt == "auto" else fit_dt(
        PRESET, list(known.items()), {k: box[k] for k in names}, [p for _, p in series])
    target = make_protocol_target(
        out / "target.h5", truth, series, tseeds, dt=target_dt,
        preset=PRESET, source="experiments/protocol_fit.py",
        report=lambda label, ov: print(f"  target {label}: max overlap {ov:.3f} d", flush=True))
    res = dict(command="python experiments/protocol_fit.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), truth=truth,
        params=list(names), prepare=a.prepare, known=known,
        protocols={label: PR.as_dict(p) for label, p in series},
        stats=dict(DEFAULT_STATS, **({"steady": steady} if steady else {})),
        preset={k: base[k] for k in NAMES}, box=box, target_seeds=tseeds,
        seeds=mseeds, target_dt=target_dt, target_wall_s=time.time() - t0, starts=[])
    for factors in START_FACTORS[:a.starts]:
        init = {k: truth[k] * f for k, f in zip(NAMES, factors) if k in names}
        r = fit_protocols(target, preset=PRESET, names=names, init=init,
                          box={k: box[k] for k in names}, overrides=list(known.items()),
                          seeds=mseeds, iterations=a.iterations, prepare=a.prepare,
                          stats={"steady": steady} if steady else None, design=a.design,
                          design_seed=len(res["starts"]), verbose=True)
        row = dict(init_factors=dict(zip(NAMES, factors)), init=init, **r.as_json())
        row["error_rel"] = {k: r.estimate[k] / truth[k] - 1 for k in names}
        row["truth_inside_68"] = {k: bool(r.interval_68[k][0] <= truth[k] <= r.interval_68[k][1])
                                  for k in names}
        row["truth_inside_95"] = {k: bool(r.interval_95[k][0] <= truth[k] <= r.interval_95[k][1])
                                  for k in names}
        t1 = time.time()
        post = emulator_posterior(r, r.box)
        post["wall_s"] = time.time() - t1
        post.update(truth_inside(post["quantiles"], {k: truth[k] for k in names}))
        row["emulator"] = post
        res["starts"].append(row)
        print("  emulator posterior: " + ", ".join(
            f"{k} {q['q50']:.5g} [{q['q16']:.5g}, {q['q84']:.5g}]"
            for k, q in post["quantiles"].items()) + f", {post['wall_s']:.0f} s", flush=True)
        print(f"start {factors}: " + ", ".join(
            f"{k} {r.estimate[k]:.5g} ({100 * row['error_rel'][k]:+.1f} %, "
            f"sd {100 * r.sd_log[k]:.1f} %)" for k in names) + f", {r.wall_s:.0f} s"
            + (f"; warnings: {r.warnings}" if r.warnings else ""), flush=True)
        (out / "protocol_fit.json").write_text(json.dumps(res, indent=1))
    (out / "protocol_fit.json").write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
