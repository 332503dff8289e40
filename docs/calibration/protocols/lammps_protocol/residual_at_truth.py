"""The LAMMPS fit's residual at the truth: fit_half.json's members
(packings 0-5, half-step dashpot, K = 0, the fit's common step) run at
LAMMPS's constants (gamma 96.9948, mu 0.4) against T5.h5, weighted as the
fit weights them; and the linearised move -pinv(J) r from the truth that
those members give a fit, J the fit's end-point Jacobian (issue 31, docs/calibration.md
14.14). Run in this folder with T5.h5 beside it (made by drop.py):

    python residual_at_truth.py > residual_at_truth.json
"""
import json
import math
import time

import numpy as np

from jaxgran.calibration.protocol_fit import (DEFAULT_STATS, fit_dt, member_statistics,
                                              target_table)
from jaxgran.calibration.protocol_targets import read_protocol_target

t0 = time.time()
fit = json.load(open("fit_half.json"))
target = read_protocol_target("T5.h5")
overrides = ["K=0", "half_step_dashpot=1"]
truth = {"gamma": 96.99484522385713, "mu": 0.4}
dt = fit_dt(target.preset, overrides, {k: tuple(v) for k, v in fit["box"].items()},
            [e.protocol for e in target.experiments])
rows, per, _ = member_statistics(target, truth, seeds=range(6), dt=dt, overrides=overrides)
assert rows == fit["rows"], rows
t = target_table(target, DEFAULT_STATS)
t_mean = np.array([np.mean(v) for v in t])
t_se = np.array([np.std(v, ddof=1) / math.sqrt(len(v)) for v in t])
m, se = per.mean(-1), per.std(-1, ddof=1) / math.sqrt(per.shape[1])
r = (m - t_mean) / np.sqrt(t_se ** 2 + se ** 2)
J = np.asarray(fit["history"][-1]["jacobian"])
move = -np.linalg.pinv(J) @ r
names = list(fit["estimate"])
print(json.dumps(dict(
    command="python residual_at_truth.py", truth=truth, overrides=overrides, dt=dt,
    seeds=list(range(6)), rows=rows, member_mean=m.tolist(), member_se=se.tolist(),
    target_mean=t_mean.tolist(), target_se=t_se.tolist(),
    relative_difference=(m / t_mean - 1).tolist(), residuals=r.tolist(),
    norm_at_truth=float(np.linalg.norm(r)),
    norm_at_end_point=float(np.linalg.norm(fit["history"][-1]["residuals"])),
    linearised_move_log={k: float(v) for k, v in zip(names, move)},
    fit_move_log={k: math.log(fit["estimate"][k] / truth[k]) for k in names},
    wall_s=time.time() - t0), indent=1))
