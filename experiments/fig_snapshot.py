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
from jaxgran import plot  # noqa: E402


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
            d = sp["d"]
            u = vel[:, 0] / sp["cover_velocity"]
            # The frame the snapshot is: jaxgran.plot.cell draws it (disks by
            # v_x / v, plates, blades from the cover's recorded position).
            frames = np.atleast_2d(sw.result.trajectory["time"])[b]
            plot.cell(sw.result, system=b, frame=int(np.argmin(np.abs(frames - t))), ax=ax)
            ax.set_title(title + f", t = {t:.3g} s", fontsize=9)
            key = f"{pr}/v{s['velocity_mm_s']:g}"
            data[f"{key}/x"] = pos[:, 0] / d
            data[f"{key}/y"] = pos[:, 1] / d
            data[f"{key}/vx_over_v"] = u
    return F.finish(fig, out_dir, "fig_snapshot", data, units, dpi=120)


if __name__ == "__main__":
    F.main(make)
