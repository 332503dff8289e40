"""Figure 2: the force on the cover versus time in the permanent regime.

The paper shows the total horizontal force on the cover at 0.2 mm/s (box 1).
Here: box 1 (720 disks) at the lowest and at an intermediate rate of the
sweep (30 mm/s, or the nearest), one row per cohesion reading present in the
file.  The plotted force is the one the grains exert against the cover's
motion, -F_x (dyn); the right axis gives it as a shear stress per unit cell
length, -F_x / L (dyn/cm).

    python experiments/fig2_stress_signal.py SWEEP.h5 OUT_DIR
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402


def make(sweep_h5, out_dir, analysis=None):
    sw = F.Sweep(sweep_h5, analysis)
    rows = F.box1_presets(sw)
    vs = sorted({v for p in rows for v in sw.velocities(p)})
    cols = [vs[0], 30.0]
    fig, axes = F.plt.subplots(len(rows), 2, figsize=(11, 3.2 * len(rows)), squeeze=False)
    data, units = {}, {"time": "s", "force": "dyn"}
    for i, pr in enumerate(rows):
        for j, v in enumerate(cols):
            s = sw.find(pr, v)
            ax = axes[i, j]
            t, fx = sw.signal(s["system"])
            f = -fx
            ax.plot(t, f, lw=0.6)
            L = s["L_cm"]
            sec = ax.secondary_yaxis("right", functions=(lambda x, L=L: x / L, lambda x, L=L: x * L))
            sec.set_ylabel("-F_x / L (dyn/cm)")
            ax.set_xlabel("t (s)")
            ax.set_ylabel("-F_x on the cover (dyn)")
            verdict = {None: "undetermined (short record)", True: "periodic",
                       False: "no characteristic peak"}[s.get("periodic")]
            ax.set_title(f"{F.label(s)}, v = {s['velocity_mm_s']:g} mm/s: {verdict}"
                         + (f"\n{F.stopped_note(s)}" if s.get("stopped") else ""), fontsize=9)
            key = f"{pr}/v{s['velocity_mm_s']:g}"
            data[f"{key}/time"] = t
            data[f"{key}/force"] = f
    return F.finish(fig, out_dir, "fig2_stress_signal", data, units, {
        "description": "force the grains exert against the cover motion, -F_x"})

if __name__ == "__main__":
    F.main(make)
