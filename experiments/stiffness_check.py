"""Do the C1 stops come from soft contacts?  Rerun them with 10x stiffer disks.

Under reading C1 (presets paper-720 / paper-1080, K/Y kept, capillary force
46 disk weights) some systems of the full reproduction stop with an overlap
above 25 % of d (docs/reproduction.md): box 1 at 120 mm/s and box 2 at
16 mm/s.  This study reruns exactly those two with Y x 10 and gamma x
sqrt(10) (the restitution is kept; dt shrinks by sqrt(10) automatically), in
two variants, as one batch of four:

* ``C1-stiff``: K x 10 too (K/Y kept, i.e. reading C1 with S = 3e5; the
  capillary force grows to 460 disk weights);
* ``bond46-stiff``: K unchanged (the capillary force stays 46 disk weights;
  K/Y, the cohesive overlap, drops to 0.2 % of d).

If the largest overlap falls about tenfold, the disks are pushed by forces
that do not depend on the contact stiffness (a blade driven at imposed
velocity against a bonded cluster), so the stop is a limit of the
soft-contact model at this stiffness, not a numerical instability.

    python experiments/stiffness_check.py OUT_DIR [--quick]

Writes OUT_DIR/stiffness_check.h5 (the batch), stiffness_check.json (per
system: stopped?, the time of the stop, the largest overlap / d) and
stiffness_check.png (largest overlap per record vs time).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

import matplotlib

matplotlib.use("Agg")                   # writes a file only
import matplotlib.pyplot as plt  # noqa: E402

import jaxgran as jg  # noqa: E402
from jaxgran.model import params as P  # noqa: E402
from jaxgran.engine import system as S  # noqa: E402
from jaxgran.engine import packing

STIFFER = 10.0


CASES = [("paper-720", 120.0), ("paper-1080", 16.0)]


def variants(factor=STIFFER):
    base = P.preset("paper-720")
    stiff = [f"Y={base['Y'] * factor!r}", f"gamma={base['gamma'] * math.sqrt(factor)!r}"]
    return {"C1-stiff": stiff + [f"K={base['K'] * factor!r}"], "bond46-stiff": stiff}


def main(out_dir, quick=False):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    h5 = out / "stiffness_check.h5"
    dur, warm = (0.002, 0.001) if quick else (0.08, 0.04)
    specs, names = [], []
    for vname, ov in variants().items():
        for preset, v in CASES:
            specs.append(S.make_spec(preset, ov + [f"cover_velocity={v / 10.0!r}"]))
            names.append(vname)
    system = packing.build_from_specs(specs, [0] * len(specs), verbose=not quick)
    res = jg.run(system, duration=dur, warmup=warm, out=h5, overwrite=True, chunk_steps=4000,
                 progress=not quick, keep_going=True)
    rows = []
    fig, ax = plt.subplots(figsize=(7, 4))
    for b, sp in enumerate(res.specs):
        ov = np.concatenate([np.atleast_2d(res.warmup["max_overlap"])[b],
                             np.atleast_2d(res.signals["max_overlap"])[b]]) / sp["d"]
        t = np.concatenate([np.atleast_2d(res.warmup["time"])[b],
                            np.atleast_2d(res.signals["time"])[b]])
        st = res.stopped.get(b)
        rows.append(dict(variant=names[b], preset=sp["preset"], velocity_mm_s=10 * sp["cover_velocity"],
                         Y=sp["Y"], K=sp["K"], gamma=sp["gamma"], dt=sp["dt"],
                         stopped=st["reason"] if st else None,
                         stop_time_s=st["time"] if st else None,
                         max_overlap_d=float(np.nanmax(ov)) if np.isfinite(ov).any() else None,
                         simulated_s=float(t[np.isfinite(ov)][-1]) if np.isfinite(ov).any() else 0.0))
        ax.plot(t, ov, lw=0.6, label=f"{names[b]}: {sp['preset']}, {10 * sp['cover_velocity']:g} mm/s"
                + (" (stopped)" if st else ""))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("largest overlap per record (d)")
    ax.axhline(0.25, color="k", ls=":", lw=0.8)
    ax.set_title(f"{STIFFER:g}x stiffer contacts (dotted: the 25 % stop)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "stiffness_check.png", dpi=120)
    plt.close(fig)
    (out / "stiffness_check.json").write_text(json.dumps(rows, indent=1))
    for r in rows:
        print(r)
    return rows


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if len(args) != 1:
        raise SystemExit("usage: python experiments/stiffness_check.py OUT_DIR [--quick]")
    main(args[0], quick="--quick" in sys.argv)
