"""Replays the trial points of fit_half.json's iteration under the
Levenberg-Marquardt rule of stop 43 (least_squares.levenberg_marquardt: a
retry within ``tol`` of the point just rejected is rejected without a
run): which of the fit's rejected trials would have run. Exact, because a
skipped trial changes nothing the next proposal depends on (the iterate,
its residual and Jacobian, and the damping, which grows fourfold either
way) until a trial is kept, and after the last kept point none was.

    python lm_replay.py > lm_replay.json
"""
import json
import math

import numpy as np

TOL = 5e-3                       # protocol_fit.fit_protocols' default tol
fit = json.load(open("fit_half.json"))
names = list(fit["estimate"])
pts = [np.log([e["values"][k] for k in names]) for e in fit["evaluations"] if e["group"] == 0]
last = np.log([fit["history"][-1]["values"][k] for k in names])
i0 = next(i for i, p in enumerate(pts) if np.allclose(p, last, atol=1e-6)) + 1
trials, rejected, runs = pts[i0:], None, []
for p in trials:
    run = rejected is None or float(np.max(np.abs(p - rejected))) >= TOL
    runs.append(run)
    if run:
        rejected = p
t_kept, t_all = fit["history"][-1]["wall_s"], fit["wall_s"]
per = (t_all - t_kept) / len(trials)
print(json.dumps(dict(
    command="python lm_replay.py", tol=TOL, names=names,
    trials_log=[p.tolist() for p in trials], runs=runs, trials=len(trials),
    trials_run=int(sum(runs)), rejected_wall_s=t_all - t_kept, wall_s_per_trial=per,
    saved_wall_s=per * (len(trials) - sum(runs))), indent=1))
