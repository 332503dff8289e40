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
# # Where stick-slip lives: the compliant drive's map
#
# The paper's cover is driven rigidly. Here it is pulled through a spring
# `k_drive` from an anchor at the drive velocity (docs/model.md 1.7), and
# every cell of a grid (spring, velocity, bond constant K, drive damping)
# runs on several packings as one vmapped sweep. The spring's force -- what a
# gauge in the drive measures -- is judged by the surrogate-calibrated slip
# detector: stick-slip, intermittent slips, resonance, noise, or
# *undetermined* where the record is too short to judge. Inside any
# stick-slip region the spring-slider relations are checked (loading at
# `k v`, a cycle lasting its drop over `k v`, the power of v in the
# frequency).
#
# `FULL = False` runs the small cell, two springs, one rate, one packing,
# 0.02 s (what the test suite executes; every cell is undetermined: the
# records are far too short, and the map says so). `FULL = True`: box 1
# (paper-720), the grid of docs/reproduction.md 0.7 (hours on two cores).

# %%
FULL = False

# %%
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

import jaxgran as jg
from jaxgran.viz import plot as jp
from jaxgran.viz import stick_slip as SS

if FULL:
    grid = dict(preset="paper-720", k_drive=[1e3, 1e4, 1e5, 1e6], velocities_mm_s=[2, 12, 60],
                K=None, drive_zeta=[0.0, 1.0], seeds=[0, 1, 2], duration=0.6, warmup=0.05,
                passages=1.0)
else:
    grid = dict(preset="small", k_drive=[1e4, 1e6], velocities_mm_s=[12],
                K=[float(jg.PRESETS["small"]["K"])], seeds=[0], duration=0.02, warmup=0.005,
                surrogates=3)
out = Path(tempfile.mkdtemp(prefix="jaxgran-stick-slip-"))

# %%
summary = SS.stick_slip_map(out, **grid)
for c in summary["cells"]:
    print(f"k_drive {c['k_drive']:8.3g} dyn/cm, v {c['velocity_mm_s']:5g} mm/s, K {c['K']:.4g}, "
          f"zeta {c['zeta']:g}: {c['verdict']}  {c['kinds']}")
print(f"{len(summary['systems'])} systems in {summary['wall_s']:.1f} s")

# %% [markdown]
# ## The map
# One panel per (K, zeta); each cell's marker is its verdict (the kind shared
# by more than half of its packings, else *mixed*), with how many packings
# share it.

# %%
axes = SS.plot_map(summary)
axes[0].figure.tight_layout()

# %% [markdown]
# ## The spring's force of one system
# `drive_force` is the spring's pull on the cover; `drive_stretch` its
# extension. Under a stick-slip the force rises at `k v` while the cover
# sticks and drops when it slips.

# %%
r = jg.load(out / "stick_slip_map.h5")
fig, axes = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
jp.signal(r, "drive_force", system=0, ax=axes[0])
jp.signal(r, "drive_stretch", system=0, ax=axes[1])
fig.tight_layout()

# %% [markdown]
# ## The spring-slider laws
# Over the systems judged stick-slip (else intermittent slips): the loading
# rate over `k v` and the slip interval over `drop / (k v)` (both 1 for a
# spring-slider), and the power of v in the recurrence frequency at each
# spring (1: the paper's "frequency linear in the shear rate").

# %%
laws = summary["laws"]
if laws["kind"] is None:
    print("no system of this map shows stick-slip or intermittent slips")
else:
    print(laws["kind"], laws["n_systems"], "systems: loading / (k v) median",
          laws["loading_over_kv_median"], "; interval / (drop / (k v)) median",
          laws["interval_over_spring_slider_median"])
    for p in laws["frequency_power"]:
        print(f"k_drive {p['k_drive']:g}, K {p['K']:g}, zeta {p['zeta']:g}: f ~ v^{p['power']:.3f}")
