"""The analysis of one reading's sweep, as docs/reproduction.md 2.1 and 4.1-4.2 report it.

    python experiments/analyze_reading.py SWEEP_H5 OUT_DIR [--wall-s SECONDS]

SWEEP_H5 is the full-mode sweep of one reading (``jaxgran sweep --presets
paper-720-FAM,paper-1080-FAM --velocities 0.2,1,2,4,8,16,30,60,120 --warmup
0.04 --duration 0.36 --chunk-steps 2000``). Writes to OUT_DIR:
``analysis.json`` (:func:`jaxgran.analysis.report.analyze_file`, with the profiles),
``claims.json`` (:func:`jaxgran.analysis.report.claim_numbers`) and
``sweep_summary.json`` (stops, the largest overlap of each system over its
records in units of its d, and the sweep's wall time if given).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import jaxgran as jg
from jaxgran.analysis.report import analyze_file, claim_numbers


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep_h5")
    ap.add_argument("out_dir")
    ap.add_argument("--wall-s", type=float, default=None, help="the sweep's wall time, for the record")
    a = ap.parse_args(argv)
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = analyze_file(a.sweep_h5, store=True, profiles=True)
    table = {k: v for k, v in res.items() if k not in ("profiles", "spectra")}
    (out / "analysis.json").write_text(json.dumps(table, indent=1, default=float))
    (out / "claims.json").write_text(json.dumps(claim_numbers(res), indent=1, default=float))
    r = jg.load(a.sweep_h5)
    ov = [float(np.nanmax(r.signals["max_overlap"][b]) / r.specs[b]["d"]) for b in range(len(r.specs))]
    presets = ",".join(dict.fromkeys(s["preset"] for s in r.specs))
    summary = dict(
        command=f"jaxgran sweep --presets {presets} --velocities 0.2,1,2,4,8,16,30,60,120 "
                "--warmup 0.04 --duration 0.36 --chunk-steps 2000 --out sweep.h5 --quiet",
        wall_s_sweep=a.wall_s, stopped={str(k): v for k, v in r.stopped.items()},
        systems=[dict(preset=s["preset"], velocity_mm_s=float(s["cover_velocity"]) * 10,
                      max_overlap_over_d=o) for s, o in zip(r.specs, ov)])
    (out / "sweep_summary.json").write_text(json.dumps(summary, indent=1))
    return summary


if __name__ == "__main__":
    main()
