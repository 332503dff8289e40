"""Do the default presets run every rate of the paper, in both boxes?

    python experiments/default_range.py OUT_DIR [--quick] [--duration S] [--presets A,B]

Runs ``jaxgran.engine.sweep.run_sweep`` on the default presets
(``params.DEFAULT_PRESETS``, reading C3 of docs/model.md) at the paper's
rates, 0.2, 1, 2, 4, 8, 16, 30, 60 and 120 mm/s, the sweep's own settings
(one batch per box, 10 ms warm-up covering the start-up ramp), for
``--duration`` seconds of records (default 0.3 s: at 120 mm/s the cover
travels 36 mm, 4.5 laps of box 1). The fast rates are where a reading
fails: under C1 (``--presets paper-720,paper-1080``) box 1 stops from 8
mm/s and box 2 from 4 mm/s on overlaps above 25 % of d
(docs/reproduction/default_range/default_range_c1.json).

Writes OUT_DIR/default_range.h5 (the sweep) and OUT_DIR/default_range.json:
per system the preset, the rate, whether it stopped (and why), the
largest overlap over the records in units of d, mu_eff = <-F_x>/<F_y>, the
mean bond count and the capillary force in disk weights of the preset.
``--quick``: 0.2, 8 and 120 mm/s for 2 ms (a smoke test of the script).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from jaxgran.model import params as P
from jaxgran.engine import sweep as SW
from jaxgran.analysis.sigstats import effective_friction

PAPER_RATES = (0.2, 1, 2, 4, 8, 16, 30, 60, 120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--duration", type=float, default=0.3)
    ap.add_argument("--presets", default=",".join(P.DEFAULT_PRESETS))
    a = ap.parse_args(argv)
    if not (a.duration > 0 and math.isfinite(a.duration)):
        ap.error(f"--duration must be a positive number of seconds, got {a.duration}")
    presets = [p for p in a.presets.split(",") if p]
    unknown = [p for p in presets if p not in P.PRESETS]
    if unknown:
        ap.error(f"unknown preset(s) {unknown}; allowed: {', '.join(P.PRESETS)}")
    rates = (0.2, 8, 120) if a.quick else PAPER_RATES
    duration = 0.002 if a.quick else a.duration
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    h5 = out / "default_range.h5"
    res = SW.run_sweep(presets, list(rates), duration=duration, warmup=0.01, out=h5,
                       overwrite=True, progress=False)
    rows = []
    for b, sp in enumerate(res.specs):
        sig = {k: np.asarray(v[b]) for k, v in res.signals.items()}
        ok = np.isfinite(sig["cover_force_x"])
        stop = res.stopped.get(b)
        diag = P.diagnostics(sp)
        rows.append(dict(
            preset=sp["preset"], velocity_mm_s=float(sp["cover_velocity"]) * 10.0,
            stopped=stop is not None, reason=(stop or {}).get("reason"),
            records=int(ok.sum()),
            max_overlap_over_d=float(np.nanmax(sig["max_overlap"][ok]) / sp["d"]) if ok.any() else None,
            mu_eff=float(effective_friction(sig["cover_force_x"][ok], sig["cover_force_y"][ok]))
            if ok.any() else None,
            bonds_mean=float(np.mean(sig["n_bonds"][ok])) if ok.any() else None,
            bond_to_weight=diag["bond_to_weight"]))
    summary = dict(presets=presets, rates_mm_s=list(rates), duration_s=duration, warmup_s=0.01,
                   all_ran=not any(r["stopped"] for r in rows), systems=rows,
                   command="python experiments/default_range.py " + " ".join(sys.argv[1:] if argv is None else argv))
    (out / "default_range.json").write_text(json.dumps(summary, indent=1))
    fmt = lambda x: "-" if x is None else f"{x:.4g}"
    for r in rows:
        print(f"{r['preset']:18s} {r['velocity_mm_s']:6g} mm/s  "
              f"{'STOPPED: ' + r['reason'] if r['stopped'] else 'ran'}; {r['records']} records, "
              f"max overlap {fmt(r['max_overlap_over_d'])} d, mu_eff {fmt(r['mu_eff'])}")
    print("all ran" if summary["all_ran"] else "some stopped")
    return summary


if __name__ == "__main__":
    main()
