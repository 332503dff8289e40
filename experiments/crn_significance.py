"""Is a common-random-number Jacobian column signal or noise? The paired
differences of a protocol fit's member statistics between a base point and
its shifted points (docs/calibration.md 14.20).

    python experiments/crn_significance.py FIT.json BASE SHIFT[,SHIFT...] [--out OUT.json]

FIT.json is a protocol fit's ``--out`` file (its ``evaluations`` hold each
point's member statistics ``[rows, packings]``, paired by packing seed);
BASE and SHIFT are indices into them (a Jacobian's base point and its
shifted points, one parameter each). Per row, the mean over the packings of
the difference, its standard error, and t = mean / se; per shift the
chi-square sum of t^2 over the rows with its degrees of freedom and the
probability of a larger one for a column of pure noise.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


def _chi2_sf(x: float, k: int) -> float:
    # The survival function of chi-square with k degrees of freedom (series
    # of the regularised upper incomplete gamma function; k small).
    if k % 2 == 0:
        term, total = 1.0, 1.0
        for i in range(1, k // 2):
            term *= (x / 2) / i
            total += term
        return math.exp(-x / 2) * total
    return math.erfc(math.sqrt(x / 2)) + (
        0.0 if k == 1 else math.exp(-x / 2) * sum(
            (x / 2) ** (i - 0.5) / math.gamma(i + 0.5) for i in range(1, (k + 1) // 2)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fit")
    ap.add_argument("base", type=int)
    ap.add_argument("shifts")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    try:
        fit = json.loads(Path(a.fit).read_text())
        ev = fit["evaluations"]
        shifts = [int(s) for s in a.shifts.split(",") if s.strip()]
        base = np.asarray(ev[a.base]["member_stats"], np.float64)
        rows = ev[a.base]["rows"]
        pts = [np.asarray(ev[s]["member_stats"], np.float64) for s in shifts]
    except (OSError, ValueError, KeyError, IndexError, TypeError) as e:
        print(f"crn_significance.py: error: cannot read the evaluations {a.base} and {a.shifts} "
              f"of {a.fit}: {e}", file=sys.stderr)
        return 2
    out = dict(command="python experiments/crn_significance.py " + " ".join(
        sys.argv[1:] if argv is None else argv), base=dict(index=a.base, values=ev[a.base]["values"]),
        rows=rows, shifts=[])
    for s, p in zip(shifts, pts):
        if p.shape != base.shape:
            print(f"crn_significance.py: error: evaluation {s} has member statistics of shape "
                  f"{p.shape}, the base {base.shape}", file=sys.stderr)
            return 2
        diff = p - base
        mean = diff.mean(1)
        se = diff.std(1, ddof=1) / math.sqrt(diff.shape[1])
        t = mean / se
        chi2 = float(np.sum(t ** 2))
        out["shifts"].append(dict(index=s, values=ev[s]["values"], mean_diff=mean.tolist(),
                                  se_diff=se.tolist(), t=t.tolist(), chi2=chi2, dof=len(t),
                                  p_noise=_chi2_sf(chi2, len(t))))
        print(f"evaluation {s} {ev[s]['values']}: t = {np.round(t, 2).tolist()}, "
              f"chi2 {chi2:.3f} on {len(t)}, p {out['shifts'][-1]['p_noise']:.3g}")
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
