"""The bootstrap interval of protocol fits already run: for each start of
each fit, the truth against its linearised and its bootstrap intervals
(protocol_bootstrap; docs/calibration.md 14.11).

    python experiments/protocol_intervals.py --out FILE.json
        --fit FIT.json TARGET [--fit FIT.json TARGET ...]
        [--replicates 200] [--seed 0] [--quick]

FIT.json is a protocol_fit.py JSON (its ``truth``, ``params`` and, per
start, what ``ProtocolFit.as_json()`` keeps), TARGET the protocol target it
was fitted to (HDF5 or CSV; the bootstrap's pool takes its records'
statistics), or a JSON of those statistics, ``{"rows": [...],
"target_records": [R][n]}`` (what FILE.json keeps per fit). Each
start is bootstrapped from what the fit kept, with the fit's options
(``fit_protocols``' defaults where the JSON does not record them). Writes
per start: the error (log units), the linearised and the bootstrap sd, z
under each, and whether the truth is inside each 68 % and 95 % interval.
Nothing is simulated: each start takes a few seconds. ``--quick``: 20
replicates of the first start of each fit.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from jaxgran.calibration.protocol_bootstrap import end_point, fit_bootstrap
from jaxgran.calibration.protocol_fit import DEFAULT_STATS, target_table
from jaxgran.calibration.protocol_targets import read_protocol_target

LM = dict(iterations=8, max_step=0.5, tol=5e-3, crn_step=math.log(1.4), rejacobian=0.2)


def target_statistics(fit: dict, path: str) -> list:
    """``[R][n]``: the target's statistics per record, in the fit's rows,
    from the target file at ``path`` or a JSON of them."""
    rows = fit["starts"][0]["rows"]
    if str(path).endswith(".json"):
        d = json.load(open(path))
        if d["rows"] != rows:
            raise ValueError(f"its rows {d['rows']} are not the fit's {rows}")
        return d["target_records"]
    target = read_protocol_target(path)
    return target_table(target, dict(DEFAULT_STATS, **fit.get("stats", {})))


def start_bootstrap(fit: dict, start: dict, records, *, replicates: int, seed: int) -> dict:
    """One start of ``fit`` bootstrapped (module docstring)."""
    names = list(start["estimate"])
    truth = {k: fit["truth"][k] for k in names}
    J, w = end_point(start)
    x_hat = np.log([start["estimate"][k] for k in names])
    lm = dict(LM, iterations=int(fit.get("iterations", LM["iterations"])))
    b = fit_bootstrap(names=names, x_hat=x_hat,
                      start=np.log([start["history"][0]["values"][k] for k in names]),
                      lo=np.log([start["box"][k][0] for k in names]),
                      hi=np.log([start["box"][k][1] for k in names]), J=J, w=w,
                      member_mean=start["history"][-1]["member_mean"], rows=start["rows"],
                      estimators=start["estimators"], evaluations=start["evaluations"],
                      target_records=records, lm=lm, replicates=replicates, seed=seed)
    err = {k: math.log(start["estimate"][k] / truth[k]) for k in names}
    lin, boot = start["sd_log"], b["sd_log"]
    return dict(error_log=err, linearised_sd_log=lin, bootstrap_sd_log=boot,
                z_linearised={k: err[k] / lin[k] for k in names},
                z_bootstrap={k: err[k] / boot[k] for k in names},
                linearised_inside_68={k: bool(abs(err[k]) <= lin[k]) for k in names},
                linearised_inside_95={k: bool(abs(err[k]) <= 1.959964 * lin[k]) for k in names},
                bootstrap_inside_68={k: bool(abs(err[k]) <= boot[k]) for k in names},
                bootstrap_inside_95={k: bool(abs(err[k]) <= 1.959964 * boot[k]) for k in names},
                bootstrap=b)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--fit", nargs=2, action="append", required=True,
                    metavar=("FIT.json", "TARGET.h5"))
    ap.add_argument("--replicates", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    replicates = 20 if a.quick else a.replicates
    try:
        if replicates < 20:
            raise ValueError(f"--replicates must be >= 20, got {replicates}")
        fits = []
        for fpath, tpath in a.fit:
            try:
                fit = json.load(open(fpath))
                starts = fit["starts"]
                records = target_statistics(fit, tpath)
            except (OSError, ValueError, KeyError, IndexError) as e:
                raise ValueError(f"--fit {fpath} {tpath}: need a protocol_fit.py JSON and its "
                                 f"protocol target ({type(e).__name__}: {e})") from None
            fits.append((fpath, tpath, fit, starts[:1] if a.quick else starts, records))
    except ValueError as e:
        print(f"protocol_intervals.py: error: {e}", file=sys.stderr)
        return 2
    t0 = time.time()
    res = dict(command="python experiments/protocol_intervals.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), replicates=replicates, fits=[])
    for fpath, tpath, fit, starts, rec in fits:
        n = min(len(v) for v in rec)
        records = np.array([v[:n] for v in rec])
        rows = []
        for i, st in enumerate(starts):
            r = start_bootstrap(fit, st, records, replicates=replicates, seed=a.seed + i)
            rows.append(r)
            print(f"{fpath} start {i + 1}: " + ", ".join(
                f"{k} {100 * r['error_log'][k]:+.2f} % (sd {100 * r['linearised_sd_log'][k]:.2f}"
                f" -> {100 * r['bootstrap_sd_log'][k]:.2f} %, z {r['z_linearised'][k]:+.2f} -> "
                f"{r['z_bootstrap'][k]:+.2f})" for k in r["error_log"]), flush=True)
        res["fits"].append(dict(fit=fpath, target=tpath, rows=fit["starts"][0]["rows"],
                                target_records=rec, starts=rows))
    res["wall_s"] = time.time() - t0
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=1)
    print(f"wrote {a.out} ({res['wall_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
