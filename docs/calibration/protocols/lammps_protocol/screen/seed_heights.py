"""jaxgran alone at LAMMPS's truth: the load series' heights and forces on
packings 0-11 against 100-111 (the target's), one step (the target's),
LAMMPS's dashpot; and the LAMMPS target's own records."""
import json, time, sys
import numpy as np
import dataclasses
from jaxgran.calibration.protocol_targets import read_protocol_target, ProtocolTarget
from jaxgran.calibration.protocol_fit import member_statistics, target_table, DEFAULT_STATS
t0 = time.time()
T = read_protocol_target('/work/runs/s45/lmp/S.h5')
shear = ProtocolTarget([e for e in T.experiments if e.protocol.kind == 'steady'], preset=T.preset)
truth = dict(gamma=96.99484522385713, mu=0.4)
ov = [("K", 0.0), ("half_step_dashpot", 1)]
out = dict(command="python seed_heights.py", truth=truth, overrides=ov, dt=4.240314776518928e-06)
rows, tgt = None, np.asarray(target_table(shear, DEFAULT_STATS))
out["lammps_100_111"] = tgt.tolist()
for name, seeds in (("jaxgran_100_111", list(range(100, 112))), ("jaxgran_0_11", list(range(12)))):
    rows, per, _ = member_statistics(shear, truth, seeds=seeds, dt=out["dt"], overrides=ov)
    out[name] = np.asarray(per).tolist()
    print(name, round(time.time() - t0, 1), flush=True)
out["rows"] = rows
summ = {}
for name in ("lammps_100_111", "jaxgran_100_111", "jaxgran_0_11"):
    a = np.asarray(out[name])
    summ[name] = dict(mean=a.mean(1).tolist(), se_rel=(a.std(1, ddof=1) / np.sqrt(a.shape[1]) / np.abs(a.mean(1))).tolist())
out["summary"] = summ
a, b = np.asarray(out["jaxgran_0_11"]), np.asarray(out["jaxgran_100_111"])
out["seeds_0_11_over_100_111_pct"] = (100 * (a.mean(1) / b.mean(1) - 1)).tolist()
c = np.asarray(out["lammps_100_111"])
out["jaxgran_over_lammps_same_packings_pct"] = (100 * (b.mean(1) / c.mean(1) - 1)).tolist()
out["wall_s"] = time.time() - t0
json.dump(out, open('/work/runs/s45/heights/seed_heights.json', 'w'), indent=1)
for i, r in enumerate(rows):
    print(f"{r:36s} 0-11/100-111 {out['seeds_0_11_over_100_111_pct'][i]:+.2f} %   jaxgran/LAMMPS same {out['jaxgran_over_lammps_same_packings_pct'][i]:+.2f} %  se {[round(100*summ[n]['se_rel'][i],2) for n in summ]}")
print("wall", out["wall_s"])
