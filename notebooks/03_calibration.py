# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Calibrating K and gamma against a signals-only target
#
# The target is what an experiment records: the forces on the cover and its
# height against time, at a few cover velocities, and the description of
# the cell. Here it is made by jaxgran itself at known values (K*, gamma*)
# and stripped of everything else (`measured.strip_to_signals`); a CSV file
# per velocity works the same way (docs/calibration.md, section 6).
#
# The calibrator (`jaxgran.calibration.signals.fit`) needs no gradient of the long-time
# statistics: a population of systems around the current point, run as one
# batch, gives a local response surface of the stationary statistics, and a
# damped Gauss-Newton step moves the point. It reports an uncertainty and
# says when a parameter is not identifiable (gamma, above critical damping,
# usually is not: docs/calibration.md, section 11).
#
# `FULL = False`: a two-iteration fit on a 0.04 s target (what the test
# suite executes: the numbers mean nothing). `FULL = True`: the start K x 2,
# gamma / 2 of docs/calibration.md, table D, on one target packing instead
# of four (ten iterations, a 0.32 s target at three velocities). Run so on
# 2026-12-17 on the project's 2-core machine: 377.7 s, K = 2.619e5 (true
# 3.105e5) and gamma = 62.37 (true 121.2), neither identifiable, the truth
# inside both 2-sd intervals (table D's same start with four packings: K
# -10.4 %, gamma -50.0 %).

# %%
FULL = False

# %%
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import jaxgran as jg
from jaxgran.calibration import signals as F
from jaxgran.calibration import targets as measured

true = {"K": 310500.0, "gamma": 121.24}
if FULL:
    velocities, duration, warmup = (4.0, 12.0, 24.0), 0.32, 0.05
    fit_kw = dict(iterations=10)
else:
    velocities, duration, warmup = (12.0, 24.0), 0.04, 0.01
    fit_kw = dict(iterations=2, replicas=1, measure_seconds=0.02, warmup_seconds=0.0,
                  burn_seconds=0.0, probe_rounds=1, probe_evaluations=2, probe_burn_seconds=0.0)
tmp = Path(tempfile.mkdtemp(prefix="jaxgran-calibration-"))

# %% [markdown]
# ## The target: a run at the true values, stripped to its signals

# %%
truth = jg.build_batch(["small"] * len(velocities), velocities, seeds=[7] * len(velocities),
                       overrides={"K": true["K"], "gamma": true["gamma"]})
jg.run(truth, duration=duration, warmup=warmup,
       out=tmp / "truth.h5", progress=False, verbose=False)
measured.strip_to_signals(tmp / "truth.h5", tmp / "target.h5")
target = measured.read_target(str(tmp / "target.h5"))
fig, ax = plt.subplots(figsize=(8, 3))
for b, v in enumerate(velocities):
    ax.plot(target.signals[b]["time"], -target.signals[b]["cover_force_x"], lw=0.6,
            label=f"{v:g} mm/s")
ax.set_xlabel("t (s)"); ax.set_ylabel("-F_x (dyn)"); ax.legend()

# %% [markdown]
# ## The fit, from values off by 2x

# %%
init = {"K": 2.0 * true["K"], "gamma": 0.5 * true["gamma"]}
res = F.fit(target, preset="small", names=("K", "gamma"), init=init, true=true,
            config=F.FitConfig(**fit_kw), progress=False)
for k in res.names:
    lo, hi = res.interval[k]
    print(f"{k}: {res.recovered[k]:.4g} (true {true[k]:.4g}), sd(log) {res.uncertainty[k]:.3f}, "
          f"2-sd interval {lo} - {hi}, identifiable: {res.identifiable[k]}")

# %% [markdown]
# ## The loss, and the path of the centre over the chi^2 contours
# The contours are those of the fit's Gaussian approximation (Delta chi^2 =
# 1, 4, 9 about the estimate, from the reported sd and correlation), not a
# scan of the simulator.

# %%
h = res.history
fig, (a0, a1) = plt.subplots(1, 2, figsize=(10, 4))
a0.semilogy(np.arange(1, len(h["loss"]) + 1), h["loss"], "o-")
a0.set_xlabel("iteration"); a0.set_ylabel("loss (mean chi^2 per statistic)")
lk, lg = np.log(h["K"]), np.log(h["gamma"])
c = np.log([res.recovered["K"], res.recovered["gamma"]])
sd = np.array([res.uncertainty["K"], res.uncertainty["gamma"]])
rho = np.clip(res.correlation[0][1], -0.99, 0.99)
cov = np.array([[sd[0] ** 2, rho * sd[0] * sd[1]], [rho * sd[0] * sd[1], sd[1] ** 2]])
gk, gg = np.meshgrid(np.linspace(min(lk.min(), c[0]) - 0.5, max(lk.max(), c[0]) + 0.5, 80),
                     np.linspace(min(lg.min(), c[1]) - 0.5, max(lg.max(), c[1]) + 0.5, 80))
dxy = np.stack([gk - c[0], gg - c[1]], -1)
chi2 = np.einsum("...i,ij,...j->...", dxy, np.linalg.inv(cov), dxy)
a1.contour(np.exp(gk), np.exp(gg), chi2, levels=[1, 4, 9], colors="grey")
a1.plot(h["K"], h["gamma"], "o-", label="centre per iteration")
a1.plot(*np.exp(c), "r*", ms=12, label="estimate")
a1.plot(true["K"], true["gamma"], "kx", ms=10, label="truth")
a1.set_xscale("log"); a1.set_yscale("log")
a1.set_xlabel("K (g cm^-1 s^-2)"); a1.set_ylabel("gamma (cm/s)"); a1.legend(fontsize=7)
fig.tight_layout()
