"""What the members' own packings do to a protocol fit: the truth's
statistics on many packings, and the error each fit's member packings
alone would give it (docs/calibration.md 14.10).

    python experiments/protocol_packings.py --out FILE.json
        [--seeds 0-23,200-211] [--fit FIT.json ...] [--sets 6,12]
        [--reanalyze PACKINGS.json] [--quick]

The members of experiments/protocol_fit.py are settled at each candidate
from the lattice of their seed. This runs the truth (quick.PROTOCOL_SERIES)
through the members' own pipeline (protocol_fit.member_statistics, at the
fit's common step) on the packings ``--seeds``, and from their statistics:

* ``implied``: for each start of each ``--fit`` (a protocol_fit.json of the
  same series), the error ``-pinv(J) (m_set - t) / w`` that its members'
  packings (the fit's ``seeds``) at the truth give a fit of its target
  (``t``, the target's mean in the fit's file), linearised through the
  start's end-point Jacobian ``J`` and weights ``w``; beside it the
  target's share (the members' mean replaced by the mean over all
  ``--seeds``) and the fit's observed error;
* ``set_sd``: the sd of that error over random sets of ``--sets`` packings
  drawn from ``--seeds`` (what the members' packings contribute, against
  the fits' own ``sd_log``);
* ``persistence``: per fit and program, each member packing's deviation
  from its evaluation's mean in units of the evaluation's sd, averaged
  over every evaluation of the fit: about ``1 / sqrt(E)`` if a packing
  re-settled at each candidate were a new draw, of order 1 if it keeps its
  identity (then the members' noise is common to every evaluation of a fit
  and to every fit on those seeds, and does not average out over starts);
  and from it the persistent share of a packing's variance, over every
  evaluation and over those near the truth (experiments/protocol_estimator.py's
  ``--persistent``).

``--reanalyze``: the packings' statistics from an earlier run's JSON (its
seeds, rows and ``per_packing``), not run again, for other fits.
``--quick``: two packings, the series' records at 0.1 of their length (no
fits or sets: the fits' rows are the full series').
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from jaxgran.calibration.protocol_bootstrap import packing_persistence
from jaxgran.calibration.protocol_fit import end_point, fit_dt, member_statistics
from jaxgran.calibration.protocol_targets import Experiment, ProtocolTarget
from jaxgran.calibration.quick import PROTOCOL_SERIES as Q
from jaxgran.calibration.quick import protocol_series
from jaxgran.cli import common
from jaxgran.engine import system as S

PRESET = "small"
NAMES = ("K", "gamma", "mu")


def parse_seeds(text: str) -> list:
    """``"0-23,200-211"`` -> [0, .., 23, 200, .., 211] (distinct, >= 0)."""
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        lo, hi = int(lo), int(hi or lo)
        if lo < 0 or hi < lo:
            raise ValueError(f"--seeds: {part!r} is not a packing or a range lo-hi of them")
        out += range(lo, hi + 1)
    return common.check_packings(out, text)


def implied_error(J, w, target_mean, members_mean):
    """The linearised fit error (log units) of members whose mean at the
    truth is ``members_mean``, against ``target_mean``."""
    return -np.linalg.pinv(J) @ ((members_mean - target_mean) / w)


def persistence(fit: dict, radius: float = 0.15) -> dict:
    """``{group: {rows, evaluations, mean_z [R, n], rms_mean_z, independent,
    share, share_near, evaluations_near}}``. ``share``: the persistent share
    of a packing's variance, from ``E[mean z^2] = (n - 1) / n (rho + (1 -
    rho) / E)`` over every evaluation; ``share_near`` over those within
    ``radius`` (log units, every parameter) of the truth, where a fit ends."""
    out = {}
    truth = fit["truth"]
    evs = [e for s in fit["starts"] for e in s["evaluations"]]

    def share(ms):
        return packing_persistence(ms) if ms.shape[0] >= 3 else (None, None)
    for g in sorted({e["group"] for e in evs}):
        ev = [e for e in evs if e["group"] == g]
        ms = np.array([e["member_stats"] for e in ev])    # [E, R, n]
        near = np.array([max(abs(np.log(e["values"][k] / truth[k])) for k in e["values"])
                         <= radius for e in ev])
        m, rho = share(ms)
        _, rho_near = share(ms[near])
        out[str(g)] = dict(rows=ev[0]["rows"], evaluations=len(ms), mean_z=m.tolist(),
                           rms_mean_z=float(np.sqrt(np.mean(m ** 2))),
                           independent=float(1 / np.sqrt(len(ms))), share=rho,
                           share_near=rho_near, evaluations_near=int(near.sum()), radius=radius)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", default="0-23,200-211")
    ap.add_argument("--fit", nargs="*", default=[])
    ap.add_argument("--sets", default="6,12")
    ap.add_argument("--reanalyze", default=None, metavar="PACKINGS.json")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    earlier = None
    try:
        seeds = [0, 1] if a.quick else parse_seeds(a.seeds)
        if a.reanalyze:
            try:
                earlier = json.load(open(a.reanalyze))
                seeds = earlier["seeds"]
                earlier["per_packing"], earlier["rows"]
            except (OSError, ValueError, KeyError) as e:
                raise ValueError(f"--reanalyze {a.reanalyze}: not a protocol_packings.py JSON "
                                 f"({type(e).__name__})") from None
        sets = [] if a.quick else [int(v) for v in a.sets.split(",")]
        if any(not 2 <= n < len(seeds) for n in sets):
            raise ValueError(f"--sets: sizes from 2 to {len(seeds) - 1} (fewer than --seeds), "
                             f"got {a.sets!r}")
        fits = {}
        for f in ([] if a.quick else a.fit):
            try:
                fits[f] = json.load(open(f))
                fits[f]["starts"][0]["rows"]
            except (OSError, ValueError, KeyError, IndexError) as e:
                raise ValueError(f"--fit {f}: not a protocol_fit.json with a start "
                                 f"({type(e).__name__})") from None
    except ValueError as e:
        print(f"protocol_packings.py: error: {e}", file=sys.stderr)
        return 2
    t0 = time.time()
    base = S.make_spec(PRESET)
    truth = {k: float(base[k] * f) for k, f in Q["truth_factors"].items()}
    series = protocol_series(base, scale=0.1 if a.quick else 1.0)
    box = {k: (base[k] * lo, base[k] * hi) for k, (lo, hi) in Q["box"].items()}
    dt = fit_dt(PRESET, [], box, [p for _, p in series])
    target = ProtocolTarget([Experiment(p, [], label) for label, p in series], preset=PRESET)
    if earlier is None:
        rows, per, overlap = member_statistics(target, truth, seeds=seeds, dt=dt)
        overlap = float(np.max(overlap))
    else:
        rows, per = earlier["rows"], np.asarray(earlier["per_packing"], np.float64)
        overlap = earlier["max_overlap_d"]
    col = {s: i for i, s in enumerate(seeds)}
    everyone = per.mean(1)
    res = dict(command="python experiments/protocol_packings.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), truth=truth, dt=dt, seeds=seeds, rows=rows,
        per_packing=per.tolist(), mean=everyone.tolist(), sd=per.std(1, ddof=1).tolist(),
        max_overlap_d=overlap, reanalyzed=a.reanalyze, implied=[], set_sd={}, persistence={})
    rng = np.random.default_rng(0)
    for f, fit in fits.items():
        bad = [k for k in NAMES if not np.isclose(fit["truth"][k], truth[k], rtol=1e-9)]
        if fit["starts"][0]["rows"] != rows or bad:
            print(f"protocol_packings.py: error: --fit {f}: its rows or truth are not this "
                  f"series' ({bad or 'rows'})", file=sys.stderr)
            return 2
        missing = [s for s in fit["seeds"] if s not in col]
        for i, st in enumerate(fit["starts"]):
            end = st["history"][-1]
            J, w = end_point(st)
            tm = np.asarray(st["statistics"]["target_mean"])
            row = dict(fit=f, start=i, members=fit["seeds"],
                       observed={k: st["estimate"][k] / truth[k] - 1 for k in end["values"]},
                       sd_log=st["sd_log"],
                       target_share=dict(zip(end["values"], implied_error(J, w, tm, everyone)
                                             .tolist())))
            if not missing:
                m = per[:, [col[s] for s in fit["seeds"]]].mean(1)
                row["predicted"] = dict(zip(end["values"], implied_error(J, w, tm, m).tolist()))
            res["implied"].append(row)
            if i == 0:
                for n in sets:
                    draws = np.array([implied_error(J, w, everyone, per[:, rng.choice(
                        len(seeds), n, replace=False)].mean(1)) for _ in range(2000)])
                    res["set_sd"].setdefault(f, {})[str(n)] = dict(zip(end["values"],
                                                                       draws.std(0).tolist()))
        res["persistence"][f] = persistence(fit)
    res["wall_s"] = time.time() - t0
    for r in res["implied"]:
        print(f"{r['fit']} start {r['start']}: " + ", ".join(
            f"{k} observed {100 * r['observed'][k]:+.1f} %"
            + (f", predicted {100 * r['predicted'][k]:+.1f} %" if "predicted" in r else "")
            + f", target's share {100 * r['target_share'][k]:+.1f} %" for k in r["observed"]))
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=1)
    print(f"wrote {a.out} ({res['wall_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
