"""Coverage of the protocol fit's intervals over many truths drawn over the
box (issue 31, item 4): gamma from a ringdown (Y known), or K, gamma and
mu together from the ringdown and load series (``--joint``).

    python experiments/protocol_coverage.py --out DIR [--joint] [--truths 10]
        [--target-seeds 4] [--seeds 4] [--record-s S] [--shared-members] [--rng 0]
        [--resume] [--quick]

Each truth draws every fitted parameter log-uniformly over 0.6-1.7 x the
small preset's (the fit's box: 0.3-2 x for gamma and mu, 0.3-3 x for K,
``quick.PROTOCOL_SERIES``); its target runs on packings of its own
(1000 + 10 i ..), settled at the truth's constants, and is written as a
protocol target and read back. The target is a ringdown
(engine.protocols.Ringdown, 0.05 s recorded) for gamma alone, and
PROTOCOL_SERIES' ringdown and load series with ``--joint`` (0.1 s of
warm-up, ``--record-s`` recorded, default PROTOCOL_SERIES' 0.3 s). The fit (calibration.protocol_fit.fit_protocols) runs on member packings
of each truth's own (50000 + 10 i .., settled at each candidate;
``packing_seeds``), so that the ten fits are independent draws: a member
packing keeps its identity when it is re-settled at another candidate, and
members shared by every truth (``--shared-members``: packings 0.., as in
docs/calibration.md 14.5) put the same error into every fit (14.10). Its
start is off the truth: 2x or 1/2 x for gamma alone, alternately; PROTOCOL_SERIES' starts
in turn with ``--joint``; clipped into the box. Per truth: the estimate,
the fit's 68 % and 95 % intervals (its bootstrap's, protocol_bootstrap),
the linearised ones and the emulator posterior's (calibration.emulator),
and whether each holds the truth. The summary, per parameter and pooled
over them: the empirical coverage of each interval with its binomial
standard error ``sqrt(p (1 - p) / n)``, and the distribution of ``z =
log(estimate / truth) / sd`` under the bootstrap's and the linearised sd (a
calibrated interval gives mean 0, sd 1). Writes DIR/protocol_coverage.json after every
truth; ``--resume`` keeps the truths that file already holds and goes on
from the next (the same options and draws, checked; ``resumed``), so a
study of hours can run over several sittings. ``--quick``: 2 truths, 2 + 2 packings (and half-length records with
``--joint``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from jaxgran.calibration.emulator import emulator_posterior, truth_inside
from jaxgran.calibration.protocol_fit import fit_protocols
from jaxgran.calibration.quick import PROTOCOL_SERIES, make_protocol_target, protocol_series
from jaxgran.engine import protocols as PR
from jaxgran.engine import system as S

PRESET = "small"
TRUTH_RANGE = (0.6, 1.7)


def packing_seeds(i: int, n_target: int, n_members: int, *, shared: bool = False):
    """``(target, members)``: the packings of truth ``i``, disjoint from
    every other truth's (a stride of at least 10) and from each other;
    ``shared``: the members 0.. for every truth."""
    stride = max(10, n_target, n_members)
    target = list(range(1000 + stride * i, 1000 + stride * i + n_target))
    members = list(range(n_members)) if shared else list(
        range(50000 + stride * i, 50000 + stride * i + n_members))
    return target, members


def truth_plan(base, names, n, *, rng, n_target, n_members, shared=False) -> list:
    """The ``n`` truths of a study: each fitted parameter log-uniform over
    TRUTH_RANGE x the preset's (generator ``rng``), with its packings."""
    draws = np.exp(np.random.default_rng(rng).uniform(*np.log(TRUTH_RANGE), (n, len(names))))
    return [dict(truth={k: float(base[k] * x) for k, x in zip(names, f)},
                 **dict(zip(("target_seeds", "seeds"),
                            packing_seeds(i, n_target, n_members, shared=shared))))
            for i, f in enumerate(draws)]


def resumed(prior: dict, res: dict, plan: list) -> list:
    """The rows of ``prior`` (a protocol_coverage.json) that this run would
    have made: the same names, protocols, box and member policy, and each
    row's truth and packings those of the same draw. Raises ValueError
    naming the first difference, so a resumed study never mixes two set-ups."""
    for key in ("names", "protocols", "box", "truth_range", "shared_members"):
        if json.loads(json.dumps(prior.get(key))) != json.loads(json.dumps(res[key])):
            raise ValueError(f"its {key} differ from this run's")
    rows = prior.get("truths", [])
    if len(rows) > len(plan):
        raise ValueError(f"it holds {len(rows)} truths, more than --truths {len(plan)}")
    for i, (row, want) in enumerate(zip(rows, plan)):
        if any(not math.isclose(row["truth"][k], want["truth"][k], rel_tol=1e-12)
               for k in res["names"]) or row["seeds"] != want["seeds"] \
                or row["target_seeds"] != want["target_seeds"]:
            raise ValueError(f"its truth {i} is not this run's (another --rng or packing count)")
    return rows


def coverage(flags) -> dict:
    n = len(flags)
    p = float(np.mean(flags)) if n else math.nan
    return dict(fraction=p, n=n, se=math.sqrt(p * (1 - p) / n) if n else math.nan)


def summary(rows, names) -> dict:
    """Coverage and z per parameter and pooled over ``names``."""
    def one(keys):
        pick = [(x, k) for x in rows for k in keys]
        z = np.array([x["z"][k] for x, k in pick])
        zl = np.array([x["z_linearised"][k] for x, k in pick])
        err = [abs(x["error_rel"][k]) for x, k in pick]
        return dict(
            n=len(pick),
            bootstrap_68=coverage([x["inside_68"][k] for x, k in pick]),
            bootstrap_95=coverage([x["inside_95"][k] for x, k in pick]),
            linearised_68=coverage([abs(v) <= 1 for v in zl]),
            linearised_95=coverage([abs(v) <= 1.959964 for v in zl]),
            z_linearised_mean=float(zl.mean()),
            z_linearised_sd=float(zl.std(ddof=1)) if len(zl) > 1 else math.nan,
            emulator_68=coverage([x["emulator_inside_68"][k] for x, k in pick]),
            emulator_95=coverage([x["emulator_inside_95"][k] for x, k in pick]),
            z_mean=float(z.mean()), z_sd=float(z.std(ddof=1)) if len(z) > 1 else math.nan,
            error_rel_abs_median=float(np.median(err)), error_rel_abs_max=float(np.max(err)))
    out = {k: one([k]) for k in names}
    if len(names) > 1:
        out["pooled"] = one(list(names))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--joint", action="store_true")
    ap.add_argument("--truths", type=int, default=10)
    ap.add_argument("--target-seeds", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--shared-members", action="store_true",
                    help="the members on packings 0.. for every truth (14.5's set-up)")
    ap.add_argument("--record-s", type=float, default=None)
    ap.add_argument("--rng", type=int, default=0)
    ap.add_argument("--resume", action="store_true",
                    help="keep the truths DIR/protocol_coverage.json holds, go on from the next")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.truths, a.target_seeds, a.seeds = 2, 2, 2
    if a.truths < 1 or a.target_seeds < 2 or a.seeds < 2:
        print("protocol_coverage.py: error: --truths >= 1, --target-seeds and --seeds >= 2",
              file=sys.stderr)
        return 2
    if a.record_s is not None and not (a.joint and a.record_s > 0):
        print("protocol_coverage.py: error: --record-s is the load series' record (s > 0), "
              "with --joint", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    base = S.make_spec(PRESET)
    names = ("K", "gamma", "mu") if a.joint else ("gamma",)
    box = {k: (base[k] * lo, base[k] * hi) for k, (lo, hi) in PROTOCOL_SERIES["box"].items()
           if k in names}
    if a.joint:
        protocols = protocol_series(base, scale=0.5 if a.quick else 1.0, record_s=a.record_s)
        starts = [dict(zip(names, f)) for f in PROTOCOL_SERIES["starts"]]
    else:
        protocols = [("ringdown", PR.Ringdown(record_s=0.05))]
        starts = [{"gamma": 2.0}, {"gamma": 0.5}]
    command = "python experiments/protocol_coverage.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    res = dict(command=command, names=list(names),
               preset={k: base[k] for k in names}, box=box, truth_range=TRUTH_RANGE,
               protocols={label: PR.as_dict(p) for label, p in protocols},
               shared_members=a.shared_members, truths=[])
    plan = truth_plan(base, names, a.truths, rng=a.rng, n_target=a.target_seeds,
                      n_members=a.seeds, shared=a.shared_members)
    path = out / "protocol_coverage.json"
    wall_before = 0.0
    if a.resume and path.exists():
        try:
            prior = json.loads(path.read_text())
            res["truths"] = resumed(prior, res, plan)
        except (ValueError, KeyError, TypeError, json.JSONDecodeError) as e:
            print(f"protocol_coverage.py: error: --resume: {path} cannot be resumed: {e}",
                  file=sys.stderr)
            return 2
        res["commands"] = prior.get("commands", [prior.get("command")]) + [command]
        wall_before = float(prior.get("wall_s", 0.0))
        print(f"resuming after {len(res['truths'])} truths", flush=True)
    t_all = time.time()

    def save():
        res["summary"] = summary(res["truths"], names)
        res["wall_s"] = wall_before + time.time() - t_all
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(res, indent=1))
        tmp.replace(path)

    for i, p in enumerate(plan):
        if i < len(res["truths"]):
            continue
        truth, tseeds, mseeds = p["truth"], p["target_seeds"], p["seeds"]
        t0 = time.time()
        target = make_protocol_target(out / f"target_{i}.h5", truth, protocols, tseeds,
                                      preset=PRESET, source="experiments/protocol_coverage.py")
        t_target = time.time() - t0
        start = starts[i % len(starts)]
        init = {k: min(max(truth[k] * start[k], box[k][0]), box[k][1]) for k in names}
        r = fit_protocols(target, preset=PRESET, names=names, init=init, box=box,
                          seeds=mseeds, iterations=8)
        post = emulator_posterior(r, r.box)
        q = post["quantiles"]
        inside = truth_inside(q, truth)
        lg = {k: math.log(r.estimate[k] / truth[k]) for k in names}
        row = dict(truth=truth, init=init, target_seeds=tseeds, seeds=mseeds, estimate=r.estimate,
                   sd_log=r.sd_log, z={k: lg[k] / r.sd_log[k] for k in names},
                   linearised_sd_log=r.linearised_sd_log,
                   z_linearised={k: lg[k] / r.linearised_sd_log[k] for k in names},
                   bootstrap_far=r.bootstrap["far"] if r.bootstrap else None,
                   error_rel={k: r.estimate[k] / truth[k] - 1 for k in names},
                   interval_68=r.interval_68, interval_95=r.interval_95,
                   inside_68={k: bool(abs(lg[k]) <= r.sd_log[k]) for k in names},
                   inside_95={k: bool(abs(lg[k]) <= 1.959964 * r.sd_log[k]) for k in names},
                   emulator_quantiles=q, emulator_r_hat=post["r_hat"],
                   emulator_inside_68=inside["truth_inside_68"],
                   emulator_inside_95=inside["truth_inside_95"],
                   iterations=len(r.history) - 1, program_runs=r.program_runs,
                   max_overlap_d=r.max_overlap_d, warnings=r.warnings,
                   target_wall_s=t_target, fit_wall_s=r.wall_s)
        res["truths"].append(row)
        save()
        print(f"truth {i}: " + ", ".join(
            f"{k} {truth[k]:.5g} -> {r.estimate[k]:.5g} ({100 * row['error_rel'][k]:+.1f} %, "
            f"z {row['z'][k]:+.2f}, emulator [{q[k]['q16']:.4g}, {q[k]['q84']:.4g}])"
            for k in names) + f"; {t_target:.0f} + {r.wall_s:.0f} s"
            + (f"; {r.warnings}" if r.warnings else ""), flush=True)
    save()
    for k, s in res["summary"].items():
        print(f"{k}: over {s['n']}: 68 % {s['bootstrap_68']['fraction']:.2f} +- "
              f"{s['bootstrap_68']['se']:.2f}, 95 % {s['bootstrap_95']['fraction']:.2f} +- "
              f"{s['bootstrap_95']['se']:.2f} (linearised {s['linearised_68']['fraction']:.2f}, "
              f"{s['linearised_95']['fraction']:.2f}); emulator 68 % "
              f"{s['emulator_68']['fraction']:.2f},"
              f" 95 % {s['emulator_95']['fraction']:.2f}; z {s['z_mean']:+.2f} +- "
              f"{s['z_sd']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
