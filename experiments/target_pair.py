"""A protocol target against jaxgran's members on the target's own
packings, constants and step, statistic by statistic and packing by
packing (issue 31: where a LAMMPS target and jaxgran part).

    python experiments/target_pair.py --target T.h5 --seeds 100,101,...
        --at gamma=G,mu=M[,...] [--set NAME=VALUE ...] [--dt DT] --out FILE.json

Record ``j`` of every experiment of T.h5 is paired with packing
``--seeds[j]`` (a LAMMPS target of experiments/lammps_protocol_target.py
starts from jaxgran's settled packing of that seed, so the pair starts from
one bed); the members run every experiment there
(protocol_fit.member_statistics at ``--at`` over the target's cell and
``--set``, step ``--dt``, default the members' automatic one), and every
statistic of protocol_stats.STATISTICS is compared. Per row:
``log_ratio`` per packing (members over target; NaN where either is not
finite: a ringdown whose bed rearranged has no mode), its mean and se over
the finite pairs, and ``target_sd_log``, the target's own spread over its
packings: a mean log ratio many se from 0 and large against that spread is
a difference between the codes, not between packings. Runs each experiment
once; no fit.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from jaxgran.calibration.protocol_fit import member_statistics, target_records
from jaxgran.calibration.protocol_stats import STATISTICS
from jaxgran.calibration.protocol_targets import read_protocol_target
from jaxgran.cli import common
from jaxgran.model import params as P


def pair(target_rows: np.ndarray, member_rows: np.ndarray) -> dict:
    """Per row of the ``[R, n]`` target and member statistics (module
    docstring): the log ratios, their mean and se over finite pairs, the
    pair count and the target's spread in log."""
    t, m = np.asarray(target_rows, np.float64), np.asarray(member_rows, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        lr = np.log(np.abs(m)) - np.log(np.abs(t))
        lt = np.log(np.abs(t))
    out = dict(log_ratio=[], mean_log_ratio=[], se_log_ratio=[], pairs=[], target_sd_log=[])
    for r, tr in zip(lr, lt):
        ok = np.isfinite(r)
        n = int(ok.sum())
        out["log_ratio"].append([float(x) if np.isfinite(x) else None for x in r])
        out["pairs"].append(n)
        out["mean_log_ratio"].append(float(r[ok].mean()) if n else None)
        out["se_log_ratio"].append(float(r[ok].std(ddof=1) / math.sqrt(n)) if n > 1 else None)
        fin = tr[np.isfinite(tr)]
        out["target_sd_log"].append(float(fin.std(ddof=1)) if fin.size > 1 else None)
    return out


def target_rows(target, stats: dict, rows) -> list:
    """``[R][n]``: the target's statistic of each record for each of
    ``rows`` (``experiment:statistic``, in member_statistics' order, which
    groups the shear experiments of one protocol, not the target's
    order)."""
    by_row = {}
    for i, e in enumerate(target.experiments):
        rec = target_records(e, stats[e.protocol.kind])
        by_row.update({f"{e.label or f'{e.protocol.kind}{i}'}:{k}": rec[k]
                       for k in stats[e.protocol.kind]})
    if sorted(by_row) != sorted(rows):
        raise ValueError(f"the members' rows {rows} are not the target's {sorted(by_row)}")
    return [by_row[r] for r in rows]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", required=True)
    ap.add_argument("--seeds", required=True, help="the packing of each record, in order")
    ap.add_argument("--at", required=True, metavar="NAME=VALUE[,...]")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="NAME=VALUE")
    ap.add_argument("--dt", type=float, default=None)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    try:
        values = common.values(a.at, "at")
        P.check_positive(values, "--at:")
        seeds = common.check_packings(common.csv(a.seeds, "seeds", int), a.seeds)
        if a.dt is not None and not (a.dt > 0 and math.isfinite(a.dt)):
            raise P.ParameterError(f"--dt must be > 0 s, got {a.dt}")
        common.check_out_folder(a.out)
        target = read_protocol_target(a.target)
        # the members' cell: a name or override that it does not take is
        # refused here, before anything runs
        P.apply_overrides(P.preset(target.preset), list(P.override_items(a.overrides))
                          + list(values.items()))
        bad = [e.label for e in target.experiments if len(e.records) != len(seeds)]
        if bad:
            raise P.ParameterError(f"--seeds gives {len(seeds)} packings; experiment {bad[0]} "
                                   "has another record count (pair each record with its seed)")
    except ValueError as e:                    # ParameterError is one
        print(f"target_pair.py: error: {e}", file=sys.stderr)
        return 2
    t0 = time.time()
    stats = {k: tuple(v) for k, v in STATISTICS.items()}
    rows, per, overlap = member_statistics(target, values, seeds=seeds, dt=a.dt, stats=stats,
                                           overrides=a.overrides)
    want = target_rows(target, stats, rows)
    res = dict(command="python experiments/target_pair.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), target=a.target, source=target.source,
        at=values, overrides=a.overrides, dt=a.dt, seeds=seeds, rows=rows,
        target_stats=np.asarray(want, np.float64).tolist(), member_stats=per.tolist(),
        **pair(want, per), max_overlap_d=float(np.max(overlap)), wall_s=time.time() - t0)
    with open(a.out, "w") as fh:
        json.dump(common.json_safe(res), fh, indent=1, allow_nan=False)
    for i, r in enumerate(rows):
        m, se = res["mean_log_ratio"][i], res["se_log_ratio"][i]
        sd = res["target_sd_log"][i]
        print(f"{r:40s} members/target {'-' if m is None else f'{100 * m:+.2f}'} +- "
              f"{'-' if se is None else f'{100 * se:.2f}'} % (log, {res['pairs'][i]} pairs); "
              f"target spread {'-' if sd is None else f'{100 * sd:.2f}'} %")
    print(f"wrote {a.out} ({res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
