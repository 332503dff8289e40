"""A snapshot of the cell (not in the paper): disks coloured by v_x / v.

Box 1 at the lowest and highest rate of the sweep, the last snapshot of the
recorded phase, one row per cohesion reading; bottom and cover blades drawn
(vertical segments of height h; the cover blades from the cover position of
the snapshot).

    python experiments/fig_snapshot.py SWEEP.h5 OUT_DIR
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402


def make(sweep_h5, out_dir, analysis=None):
    sw = F.Sweep(sweep_h5, analysis)
    rows = F.box1_presets(sw)
    vs = sorted({v for p in rows for v in sw.velocities(p)})
    cols = [vs[0], vs[-1]]
    fig, axes = F.plt.subplots(len(rows), 2, figsize=(13, 3.3 * len(rows)), squeeze=False)
    data, units = {}, {"x": "d", "y": "d", "vx_over_v": "1"}
    for i, pr in enumerate(rows):
        for j, v in enumerate(cols):
            ax = axes[i, j]
            s = sw.find(pr, v)
            b = s["system"]
            snap = sw.snapshot(b)
            title = f"{F.label(s)}, v = {s['velocity_mm_s']:g} mm/s"
            if snap is None:
                ax.set_title(title + f": no snapshot ({F.stopped_note(s)})", fontsize=9)
                ax.axis("off")
                continue
            t, pos, vel = snap
            sp = sw.result.specs[b]
            d, L, h = sp["d"], sp["L"], sp["h"]
            vc = sp["cover_velocity"]
            u = vel[:, 0] / vc
            disks = [Circle((x / d, y / d), 0.5) for x, y in pos]
            pc = PatchCollection(disks, cmap="coolwarm", edgecolor="none")
            pc.set_array(np.clip(u, -1.0, 2.0))
            pc.set_clim(-1.0, 2.0)
            ax.add_collection(pc)
            # Cover position at the snapshot's time: from the signals.
            ts, cy = sw.signal(b, "cover_height")
            _, cx = sw.signal(b, "cover_x")
            k = int(np.argmin(np.abs(ts - t)))
            nb = sp["n_blades"]
            for q in range(nb):
                xb = (q + 0.5) * L / nb
                ax.plot([xb / d, xb / d], [0, h / d], "k-", lw=2)
                xc = (cx[k] + q * L / nb) % L
                ax.plot([xc / d, xc / d], [(cy[k] - h) / d, cy[k] / d], "k-", lw=2)
            ax.axhline(0, color="k", lw=2)
            ax.axhline(cy[k] / d, color="k", lw=2)
            ax.set_xlim(0, L / d)
            ax.set_ylim(-0.5, cy[k] / d + 0.5)
            ax.set_aspect("equal")
            ax.set_xlabel("x (d)")
            ax.set_ylabel("y (d)")
            ax.set_title(title + f", t = {t:.3g} s", fontsize=9)
            fig.colorbar(pc, ax=ax, label="v_x / v (clipped to [-1, 2])", shrink=0.8)
            key = f"{pr}/v{s['velocity_mm_s']:g}"
            data[f"{key}/x"] = pos[:, 0] / d
            data[f"{key}/y"] = pos[:, 1] / d
            data[f"{key}/vx_over_v"] = u
    return F.finish(fig, out_dir, "fig_snapshot", data, units, dpi=120)


if __name__ == "__main__":
    F.main(make)
