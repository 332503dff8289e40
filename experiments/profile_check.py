"""The profile check (fit_signals.profile_check) of a finished calibration,
from its history file alone (docs/calibration.md, section 7).

Recomputes the estimate from the history's stored rows with this version's
``fit_signals.final_estimate`` (as ``--reanalyze`` does), settles packings at
that estimate, shears them, and probes the edges of every parameter's
interval on its profile path; prints and writes the result as JSON (the
fit's ``as_json`` keys, with the probed uncertainty, interval and
identifiability, and the probe's rounds).

    python experiments/profile_check.py --history H.h5 --target T.h5 [--window 0,0.40] \\
        --preset small [--set K=0] --out H.profile.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--history", required=True)
    ap.add_argument("--target", required=True, help="FILE or a.csv,b.csv (as jaxgran calibrate)")
    ap.add_argument("--window", default=None, metavar="T0,T1")
    ap.add_argument("--preset", required=True)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    import numpy as np
    from jaxgran.calibration import signals as F
    from jaxgran.calibration import targets as measured
    t0 = time.time()
    target = measured.read_target(a.target.split(",") if "," in a.target else a.target)
    if a.window:
        target = target.window(*(float(x) for x in a.window.split(",")))
    info, rows, _ = F.load_history(a.history)
    names = info["params"]
    fin = F.final_estimate(rows, names)
    before = {k: fin[k] for k in ("uncertainty", "interval", "identifiable")}
    fin, log = F.profile_check(target, fin, preset=a.preset, names=names, lo=rows["lo"],
                               hi=rows["hi"], overrides=a.overrides,
                               config=F.FitConfig(probe_rounds=a.rounds,
                                                  statistics=tuple(info["statistics"])))
    out = dict(command="python experiments/profile_check.py " + " ".join(
                   argv if argv is not None else __import__("sys").argv[1:]),
               history=a.history, params=names, estimate=fin["recovered"],
               before_probe=before, uncertainty=fin["uncertainty"], interval_2sd=fin["interval"],
               identifiable=fin["identifiable"], birge_ratio=fin["birge_ratio"],
               recovered={k: (fin["recovered"][k] if fin["identifiable"][k] else None)
                          for k in names},
               probe={k: np.asarray(v).tolist() for k, v in log.items()},
               seconds=time.time() - t0)
    if info.get("true"):
        out.update(true=info["true"],
                   relative_error={k: fin["recovered"][k] / info["true"][k] - 1 for k in names},
                   true_inside_2sd={k: F.inside(fin["interval"][k], info["true"][k])
                                    for k in names})
    Path(a.out).write_text(json.dumps(out, indent=1, default=float))
    print(json.dumps({k: out[k] for k in ("estimate", "uncertainty", "interval_2sd",
                                          "identifiable", "seconds")}, default=float))


if __name__ == "__main__":
    main()
