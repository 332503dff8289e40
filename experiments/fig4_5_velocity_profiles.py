"""Figures 4 and 5: horizontal velocities of the disks versus height.

The paper's Figs. 4 (0.2 mm/s) and 5 (120 mm/s) are snapshots of the
instantaneous horizontal velocity of every disk against its height.  Here,
for box 1 at the lowest and highest rate of the sweep, one panel per
(rate, reading): the last snapshot of the recorded phase as points
(v_x / v against height in d), the time-averaged profile <v_x>/v over all
snapshots (bins of d/2) as a line, with its 10 %-90 % shear band shaded.

    python experiments/fig4_5_velocity_profiles.py SWEEP.h5 OUT_DIR
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran import analysis as A  # noqa: E402


def make(sweep_h5, out_dir, analysis=None):
    sw = F.Sweep(sweep_h5, analysis)
    rows = F.box1_presets(sw)
    prof = sw.profiles
    vs = sorted({v for p in rows for v in sw.velocities(p)})
    cols = [vs[0], vs[-1]]
    fig, axes = F.plt.subplots(len(rows), 2, figsize=(11, 3.6 * len(rows)), squeeze=False)
    data, units = {}, {"height": "d", "vx_over_v": "1", "mean_height": "d", "mean_vx_over_v": "1"}
    for i, pr in enumerate(rows):
        for j, v in enumerate(cols):
            ax = axes[i, j]
            s = sw.find(pr, v)
            snap = sw.snapshot(s["system"])
            vc = s["velocity_mm_s"] / 10.0
            title = f"Fig. {4 + j}: {F.label(s)}, v = {s['velocity_mm_s']:g} mm/s"
            if snap is None:
                ax.set_title(title + f"\nno snapshot ({F.stopped_note(s)})", fontsize=9)
                continue
            t, pos, vel = snap
            d = s["d_cm"]
            ax.plot(vel[:, 0] / vc, pos[:, 1] / d, ".", ms=2, alpha=0.6,
                    label=f"snapshot t = {t:.3g} s")
            p = prof[s["system"]]
            ax.plot(p["vx_mean"] / vc, p["velocity_centres_d"], "k-", lw=1.2,
                    label=f"time average ({s.get('n_snapshots', 0)} snapshots)")
            w = s.get("shear_band_width_d")
            if w is not None and np.isfinite(w):
                lo = float(A.crossing_height(p["velocity_centres_d"], p["vx_mean"] / vc, 0.1))
                ax.axhspan(lo, lo + w, color="C1", alpha=0.2, label=f"10-90 % band: {w:.1f} d")
            ax.axvline(0, color="grey", lw=0.5)
            ax.set_xlabel("v_x / v")
            ax.set_ylabel("height (d)")
            ax.set_xlim(-1.5, 2.5)
            if s.get("stopped"):
                title += f"\n{F.stopped_note(s)}"
            ax.set_title(title, fontsize=9)
            ax.legend(fontsize=7, loc="lower right")
            key = f"{pr}/v{s['velocity_mm_s']:g}"
            data[f"{key}/height"] = pos[:, 1] / d
            data[f"{key}/vx_over_v"] = vel[:, 0] / vc
            data[f"{key}/mean_height"] = p["velocity_centres_d"]
            data[f"{key}/mean_vx_over_v"] = p["vx_mean"] / vc
    return F.finish(fig, out_dir, "fig4_5_velocity_profiles", data, units, dpi=130)


if __name__ == "__main__":
    F.main(make)
