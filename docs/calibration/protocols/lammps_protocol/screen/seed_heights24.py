"""14.17's seed_heights.py, twelve more packings a side: jaxgran alone at
LAMMPS's truth (the target's step, LAMMPS's dashpot), the load series on
packings 12-23 and 112-123, combined with seed_heights.json's 0-11 and
100-111 into 24 a side: does the sets' offset shrink as sampling noise
would (1/sqrt(n)), or stay (something that differs between the seed
ranges)?

    python seed_heights24.py S.h5 seed_heights24.json
"""
import json
import sys
import time

import numpy as np

from jaxgran.calibration.protocol_fit import member_statistics
from jaxgran.calibration.protocol_targets import ProtocolTarget, read_protocol_target

t0 = time.time()
T = read_protocol_target(sys.argv[1])
shear = ProtocolTarget([e for e in T.experiments if e.protocol.kind == "steady"], preset=T.preset)
old = json.load(open("seed_heights.json"))
truth, ov, dt = old["truth"], [tuple(x) for x in old["overrides"]], old["dt"]
out = dict(command="python seed_heights24.py S.h5 seed_heights24.json", truth=truth,
           overrides=ov, dt=dt)
for name, seeds in (("jaxgran_112_123", list(range(112, 124))), ("jaxgran_12_23", list(range(12, 24)))):
    rows, per, _ = member_statistics(shear, truth, seeds=seeds, dt=dt, overrides=ov)
    out[name] = np.asarray(per).tolist()
    print(name, round(time.time() - t0, 1), flush=True)
out["rows"] = rows
assert rows == old["rows"]
sets = {"low_12": np.asarray(old["jaxgran_0_11"]), "high_12": np.asarray(old["jaxgran_100_111"]),
        "low_24": np.concatenate([old["jaxgran_0_11"], out["jaxgran_12_23"]], 1),
        "high_24": np.concatenate([old["jaxgran_100_111"], out["jaxgran_112_123"]], 1),
        "low_new": np.asarray(out["jaxgran_12_23"]), "high_new": np.asarray(out["jaxgran_112_123"])}


def offset(a, b):
    """100 (mean a / mean b - 1) and its se from both sets' se."""
    ma, mb = a.mean(1), b.mean(1)
    sa, sb = a.std(1, ddof=1) / np.sqrt(a.shape[1]), b.std(1, ddof=1) / np.sqrt(b.shape[1])
    return (100 * (ma / mb - 1)).tolist(), (100 * np.hypot(sa / ma, sb / mb)).tolist()


out["offset_pct"] = {}
for tag in ("12", "new", "24"):
    pct, se = offset(sets[f"low_{tag}"], sets[f"high_{tag}"])
    out["offset_pct"][tag] = dict(pct=pct, se=se)
out["wall_s"] = time.time() - t0
json.dump(out, open(sys.argv[2], "w"), indent=1)
for i, r in enumerate(rows):
    print(f"{r:36s} " + "  ".join(f"{tag}: {out['offset_pct'][tag]['pct'][i]:+.2f} +- "
                                  f"{out['offset_pct'][tag]['se'][i]:.2f} %"
                                  for tag in ("12", "new", "24")))
print("wall", out["wall_s"])
