"""Figure 3: number density of disk centres versus height (in d).

Box 1 at the lowest and the highest rate of the sweep (the paper: 0.2 and
120 mm/s), one panel per cohesion reading; bins of d/10, pooled over the
snapshots of the recorded phase (disks per unit height in d per snapshot).
The layering height (jaxgran.analysis.layering_height) is marked, and the
bottom blades' tips (y = h) are drawn.

    python experiments/fig3_density_profiles.py SWEEP.h5 OUT_DIR
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402


def make(sweep_h5, out_dir, analysis=None):
    sw = F.Sweep(sweep_h5, analysis)
    rows = F.box1_presets(sw)
    prof = sw.profiles
    fig, axes = F.plt.subplots(1, len(rows), figsize=(6.5 * len(rows), 4), squeeze=False)
    data, units = {}, {"height": "d", "density": "disks per d of height per snapshot"}
    for i, pr in enumerate(rows):
        ax = axes[0, i]
        vs = sw.velocities(pr)
        for v, c in ((vs[0], "C0"), (vs[-1], "C3")):
            s = sw.find(pr, v)
            p = prof[s["system"]]
            if p is None:
                ax.plot([], [], color=c, label=f"v = {v:g} mm/s: no snapshot ({F.stopped_note(s)})")
                continue
            lab = f"v = {v:g} mm/s, layers to {s['layering_height_d']:.1f} d"
            if s.get("stopped"):
                lab += f" ({F.stopped_note(s)}, t < {s['duration_s'] + s['t_start_s']:.3g} s)"
            ax.plot(p["density_centres_d"], p["density"], color=c, lw=0.8, label=lab)
            ax.axvline(s["layering_height_d"], color=c, ls="--", lw=0.8)
            key = f"{pr}/v{v:g}"
            data[f"{key}/height"] = p["density_centres_d"]
            data[f"{key}/density"] = p["density"]
        h_d = sw.find(pr, vs[0])["h_cm"] / sw.find(pr, vs[0])["d_cm"]
        ax.axvline(h_d, color="k", lw=0.6, ls=":", label=f"bottom blade tips ({h_d:g} d)")
        ax.set_xlabel("height above the bottom plate (d)")
        ax.set_ylabel("disk centres per d of height")
        ax.set_title(F.label({"preset": pr}), fontsize=9)
        ax.legend(fontsize=7)
    return F.finish(fig, out_dir, "fig3_density_profiles", data, units, dpi=130)


if __name__ == "__main__":
    F.main(make)
