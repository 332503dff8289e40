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
# # jaxgran quickstart: one run of the shear cell
#
# A preset, a run, the force on the cover, the cover height, a frame of the
# cell, a short animation and the path of one disk.
#
# `FULL = False` runs the small test cell for a few hundred steps (what the
# test suite executes); set `FULL = True` for the paper's box 1 under the
# default reading (720 disks, 8 mm/s, 0.1 s recorded: a few minutes on two
# cores).

# %%
FULL = False

# %%
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import jaxgran as jg
from jaxgran.engine import system as S
from jaxgran.model import params as P
from jaxgran.viz import plot as jp

if FULL:
    preset, velocity, warmup, duration, every = P.DEFAULT_PRESET, 8.0, 0.02, 0.1, 0.005
else:
    preset, velocity = "small", 8.0
    spec = S.make_spec("small")
    rec = spec["record_every"] * spec["dt"]           # one record, in s
    warmup, duration, every = 9.5 * rec, 29.5 * rec, 10 * rec
out = Path(tempfile.mkdtemp(prefix="jaxgran-quickstart-"))

# %% [markdown]
# ## Build and run
# `build_system` settles a packing (or loads it from the cache);
# `run` warms up, then records. The save policy `jg.Save` says which disk
# fields to keep and how often; the frames come back as `result.trajectory`
# and go to the file's `/snapshots`.

# %%
system = jg.build_system(preset, velocity_mm_s=velocity)
save = jg.Save(every=every, fields=("pos", "vel", "omega", "force", "contacts"))
result = jg.run(system, duration=duration, warmup=warmup, save=save, out=out / "run.h5",
                progress=False)
{k: v.shape for k, v in result.trajectory.items()}

# %% [markdown]
# `run` left `system` as it was; the advanced system is `result.system`,
# from which a second run would go on.

# %%
print(f"system left at step {int(system.state.step)}, result.system at step "
      f"{int(result.system.state.step)}")
print("mu_eff =", jg.effective_friction(result.signals["cover_force_x"],
                                            result.signals["cover_force_y"]))

# %% [markdown]
# ## The force on the cover (the paper's Fig. 2) and the cover height

# %%
fig, (a0, a1) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
jp.signal(result, ax=a0)
jp.signal(result, "cover_height", ax=a1)
fig.tight_layout()

# %% [markdown]
# ## A frame of the cell: disks coloured by v_x / v, blades and capillary bonds

# %%
ax = jp.cell(result, frame=-1)

# %% [markdown]
# ## A short animation (one picture per saved frame) and the path of one disk

# %%
n_frames = jp.animate(result, out / "cell.gif", progress=False)
print(f"{out / 'cell.gif'}: {n_frames} frames")
ax = jp.disk_path(result, disk=int(np.argmax(result.trajectory["pos"][-1, :, 1])))
