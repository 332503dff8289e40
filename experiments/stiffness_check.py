"""Do the C1 stops come from soft contacts?  Rerun them 10x stiffer.

Under reading C1 (presets paper-720 / paper-1080, K/Y kept, capillary force
46 disk weights) some systems of the full reproduction stop with an overlap
above 25 % of d (docs/reproduction.md).  This study reruns box 1 and box 2 at
16 and 120 mm/s with contacts S' = 10 times stiffer than the presets (Y and K
x 10, so K/Y is kept; gamma x sqrt(10), so the restitution is kept; dt
shrinks by sqrt(10) automatically) and reports the largest overlap and
whether the systems run through.  If the overlap scales like 1/stiffness the
disks are pushed by a force that does not depend on the stiffness (a jammed
blade pushing a bonded cluster at imposed velocity); then the stop is a
limit of the soft-contact model, not a numerical instability.

    python experiments/stiffness_check.py OUT_DIR [--quick]

Writes OUT_DIR/stiffness_check.h5 (the sweep), stiffness_check.json (per
system: stopped?, the time of the stop, max overlap / d over the run) and
stiffness_check.png (max overlap per record vs time).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
import jaxgran as jg  # noqa: E402
from jaxgran import params as P  # noqa: E402

STIFFER = 10.0


def overrides(factor=STIFFER):
    base = P.preset("paper-720")
    return [f"Y={base['Y'] * factor!r}", f"K={base['K'] * factor!r}",
            f"gamma={base['gamma'] * math.sqrt(factor)!r}"]


def main(out_dir, quick=False):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    h5 = out / "stiffness_check.h5"
    vel = [120.0] if quick else [16.0, 120.0]
    dur, warm = (0.002, 0.001) if quick else (0.12, 0.04)
    res = jg.run_sweep(["paper-720", "paper-1080"], vel, duration=dur, warmup=warm, out=h5,
                       overrides=overrides(), overwrite=True, chunk_steps=4000,
                       progress=not quick)
    rows = []
    fig, ax = F.plt.subplots(figsize=(7, 4))
    for b, sp in enumerate(res.specs):
        ov = np.concatenate([np.atleast_2d(res.warmup["max_overlap"])[b],
                             np.atleast_2d(res.signals["max_overlap"])[b]]) / sp["d"]
        t = np.concatenate([np.atleast_2d(res.warmup["time"])[b],
                            np.atleast_2d(res.signals["time"])[b]])
        st = res.stopped.get(b)
        rows.append(dict(preset=sp["preset"], velocity_mm_s=10 * sp["cover_velocity"],
                         Y=sp["Y"], K=sp["K"], gamma=sp["gamma"], dt=sp["dt"],
                         stopped=st["reason"] if st else None,
                         stop_time_s=st["time"] if st else None,
                         max_overlap_d=float(np.nanmax(ov)) if np.isfinite(ov).any() else None,
                         simulated_s=float(t[np.isfinite(ov)][-1]) if np.isfinite(ov).any() else 0.0))
        ax.plot(t, ov, lw=0.6, label=f"{sp['preset']}, {10 * sp['cover_velocity']:g} mm/s"
                + (" (stopped)" if st else ""))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("largest overlap per record (d)")
    ax.set_title(f"reading C1 with {STIFFER:g}x stiffer contacts", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "stiffness_check.png", dpi=120)
    F.plt.close(fig)
    (out / "stiffness_check.json").write_text(json.dumps(rows, indent=1))
    for r in rows:
        print(r)
    return rows


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if len(args) != 1:
        raise SystemExit("usage: python experiments/stiffness_check.py OUT_DIR [--quick]")
    main(args[0], quick="--quick" in sys.argv)
