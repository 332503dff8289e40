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
# # A sweep over shear rates, its spectra and the paper's Fig. 6
#
# One call runs every (preset, velocity) pair as a vmapped, compiled batch
# (one batch per disk count). Then: the spectrum of each cover force with
# its red-noise background and detection threshold, the periodic /
# non-periodic verdicts, the characteristic frequency against the cover
# velocity (Fig. 6) beside the cell's kinematic frequencies.
#
# `FULL = False` runs the small cell at two rates for a few hundred steps
# (what the test suite executes; the records are far too short for a
# verdict, and the table says so). `FULL = True`: both boxes of the paper
# under the default reading at the paper's nine rates, 0.04 s warm-up and
# 0.36 s recorded (about ten minutes on two cores).

# %%
FULL = False

# %%
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

import jaxgran as jg
from jaxgran.engine import system as S
from jaxgran.model import params as P
from jaxgran.viz import plot as jp
from jaxgran.analysis.report import analyze_file, format_table

if FULL:
    presets = list(P.DEFAULT_PRESETS)
    velocities = [0.2, 1, 2, 4, 8, 16, 30, 60, 120]
    warmup, duration, chunk = 0.04, 0.36, 2000
else:
    presets, velocities = ["small"], [8.0, 120.0]
    spec = S.make_spec("small")
    rec = spec["record_every"] * spec["dt"]
    warmup, duration, chunk = 9.5 * rec, 29.5 * rec, 10 * spec["record_every"]
out = Path(tempfile.mkdtemp(prefix="jaxgran-sweep-")) / "sweep.h5"

# %%
result = jg.run_sweep(presets, velocities, duration=duration, warmup=warmup, out=out,
                      chunk_steps=chunk, progress=False)
print(len(result), "systems;", {k: v.shape for k, v in result.signals.items()
                                if k in ("time", "cover_force_x")})

# %% [markdown]
# ## The verdicts
# `analyze_file` tests each spectrum for a peak above the AR(1) red-noise
# background (99 %, Sidak-corrected over the tested frequencies) and gives
# the cell's kinematic frequencies: one lap of the cover (v/L), a blade
# passage (v n_blades / L) and one grain per period (v/d).

# %%
res = analyze_file(out, store=False)
print(format_table(res))
for s in res["systems"]:
    print(f"{s['preset']:>18s} {s['velocity_mm_s']:6g} mm/s: peak {s.get('peak_frequency_hz', float('nan')):8.3g} Hz, "
          f"lap {s['lap_frequency_hz']:.3g} Hz, blade {s['blade_frequency_hz']:.3g} Hz, "
          f"v/d {s['grain_frequency_hz']:.3g} Hz, periodic: {s.get('periodic')}")

# %% [markdown]
# ## The spectra

# %%
fig, axes = plt.subplots(1, len(result), figsize=(5 * len(result), 3.5), squeeze=False)
for b, ax in enumerate(axes[0]):
    jp.spectrum(result, system=b, ax=ax)
fig.tight_layout()

# %% [markdown]
# ## Fig. 6: characteristic frequency against cover velocity

# %%
ax = jp.frequencies(res)

# %% [markdown]
# ## One system of the sweep, by value

# %%
fast = result.select(velocity=velocities[-1])
ax = jp.cell(fast, system=0)
