"""Where a protocol fit's time goes: settling the member packings of a
candidate against the rest of its evaluation (docs/calibration.md 14.13).

    python benchmarks/candidate_cost.py --fit FIT.json [--fit FIT.json ...]
        --out F.json [--members 6,12] [--points 3]

From each ``--fit`` (a protocol_fit.py JSON): per start, the wall time over
the distinct points its members were run at (every program of a point,
its differences included, re-settles there). Then the settling alone: the
small cell's member packings (seeds 0.., ``--members``) settled by
engine.packing (serially, one packing at a time, as every evaluation of
the fit does) at ``--points`` new points near quick.PROTOCOL_SERIES'
truth, each parameter times 1.011, 1.023, 1.037 .. raised to its index +
1, at the series' own steady-shear spec and the fit's step. The first
point includes the settling program's compilation. Set ``JAXGRAN_CACHE``
to an empty folder, so that no packing comes from the cache.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from jaxgran.calibration.protocol_fit import fit_dt
from jaxgran.calibration.quick import PROTOCOL_SERIES as Q
from jaxgran.calibration.quick import protocol_series
from jaxgran.engine import packing
from jaxgran.engine import protocols as PR
from jaxgran.engine import system as S

NAMES = ("K", "gamma", "mu")
FACTORS = (1.011, 1.023, 1.037, 1.044, 1.058)


def per_point(fit: dict) -> list:
    """Per start: ``(wall_s, distinct points, wall_s / point)``."""
    out = []
    for s in fit["starts"]:
        pts = {tuple(round(v, 10) for v in e["values"].values()) for e in s["evaluations"]}
        out.append(dict(wall_s=s["wall_s"], points=len(pts), per_point_s=s["wall_s"] / len(pts),
                        members=len(fit["seeds"])))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit", action="append", default=[])
    ap.add_argument("--out", required=True)
    ap.add_argument("--members", default="6,12")
    ap.add_argument("--points", type=int, default=3)
    a = ap.parse_args(argv)
    try:
        members = [int(v) for v in a.members.split(",")]
        if any(n < 2 for n in members) or not 1 <= a.points <= len(FACTORS):
            raise ValueError(f"--members >= 2 each, --points 1-{len(FACTORS)}")
        try:
            fits = {p: per_point(json.load(open(p))) for p in a.fit}
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"--fit: not a protocol_fit.py JSON ({type(e).__name__}: {e})") \
                from None
    except ValueError as e:
        print(f"candidate_cost.py: error: {e}", file=sys.stderr)
        return 2
    base = S.make_spec("small")
    truth = {k: base[k] * Q["truth_factors"][k] for k in NAMES}
    box = {k: (base[k] * Q["box"][k][0], base[k] * Q["box"][k][1]) for k in NAMES}
    protocols = [p for _, p in protocol_series(base)]
    dt = fit_dt("small", [], box, protocols)
    shear = next(p for p in protocols if p.kind != "ringdown")
    res = dict(command="python benchmarks/candidate_cost.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), dt=dt, fits=fits, settling=[])
    for p, rows in fits.items():
        for i, r in enumerate(rows):
            print(f"{p} start {i + 1}: {r['members']} members, {r['wall_s']:.1f} s over "
                  f"{r['points']} points, {r['per_point_s']:.1f} s a point", flush=True)
    for n in members:
        times = []
        for f in FACTORS[:a.points]:
            vals = {k: v * f ** (i + 1) for i, (k, v) in enumerate(truth.items())}
            # The ringdown's packings are the load series' (the settling
            # key leaves out the drive and the load): one per packing.
            specs = PR.protocol_specs("small", shear, n, overrides=list(vals.items()), dt=dt)
            t0 = time.time()
            for sp, sd in zip(specs, range(n)):
                packing.settled_packing(sp, sd, verbose=False)
            times.append(time.time() - t0)
        res["settling"].append(dict(members=n, settle_s=times))
        print(f"settling {n} packings at a point: {', '.join(f'{v:.2f}' for v in times)} s "
              f"(the first compiles)", flush=True)
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=1)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
