"""What each rate's force record shows: slip events, a resonance, or noise (issue 13).

    python experiments/slip_events.py SWEEP_H5 OUT_DIR [--quick]

SWEEP_H5: a sweep file (docs/reproduction.md runs the default reading's,
``jaxgran sweep --presets paper-720-spring,paper-1080-spring --velocities
0.2,1,2,4,8,16,30,60,120 --warmup 0.04 --duration 0.36 --chunk-steps
2000``). For every system it finds the slip events of -F_x
(:mod:`jaxgran.analysis.slips`), takes the spectral verdict of
:func:`jaxgran.analysis.report.analyze_file`, and writes to OUT_DIR:

* ``slips.json``: per system the slip numbers, the kind of the record, and
  the slip rate against the cell's kinematic frequencies (blade passage v
  n_b / L, one grain v / d) and against the spectral peak;
* ``slips.png``: per box, the distribution of slip sizes (the fraction of
  events larger than a size, sizes over the record's mean force), one
  curve per rate;
* the table on stdout (``slips.log`` when redirected).

``--quick``: only the first two systems (for the tests).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import jaxgran as jg
from jaxgran.analysis import slips as SL
from jaxgran.analysis.report import analyze_file

COLUMNS = ("preset", "velocity_mm_s", "signal_kind", "slip_events", "rise_events", "slip_rate_hz",
           "slip_interval_cv", "slip_fraction", "slip_size_over_mean", "periodic",
           "peak_frequency_hz", "blade_frequency_hz")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep_h5")
    ap.add_argument("out_dir")
    ap.add_argument("--quick", action="store_true", help="the first two systems only")
    a = ap.parse_args(argv)
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = analyze_file(a.sweep_h5, store=False)
    r = jg.load(a.sweep_h5)
    systems = res["systems"][:2] if a.quick else res["systems"]
    rows, sizes = [], []
    for row in systems:
        b = row["system"]
        n = row["n_records"]
        fx = -np.asarray(r.one(b).signals["cover_force_x"][:n], np.float64)
        ev = SL.slip_events(fx, row["record_dt_s"]) if n else dict(size=np.zeros(0))
        # Sizes over the mean force (the figure's log axis needs it positive).
        mean = row.get("force_mean_dyn", float("nan"))
        sizes.append(ev["size"] / mean if mean > 0 else np.zeros(0))
        keep = {k: row.get(k) for k in row if k.startswith("slip_") or k in COLUMNS
                or k.endswith("frequency_hz") or k in ("short", "duration_s", "rise_events",
                                                       "noise_sigma_dyn", "loading_rate_dyn_s",
                                                       "drift_dyn_s", "force_mean_dyn")}
        rate = row.get("slip_rate_hz", float("nan"))
        keep["slip_rate_over_blade"] = rate / row["blade_frequency_hz"]
        keep["slip_rate_over_grain"] = rate / row["grain_frequency_hz"]
        pk = row.get("peak_frequency_hz")
        keep["slip_rate_over_peak"] = rate / pk if pk else float("nan")
        rows.append(keep)
    summary = dict(file=str(a.sweep_h5), z_slip=SL.Z_SLIP, min_events=SL.MIN_EVENTS,
                   asymmetry=SL.ASYMMETRY,
                   max_cv_regular=SL.MAX_CV_REGULAR, max_slip_fraction=SL.MAX_SLIP_FRACTION,
                   systems=rows)
    (out / "slips.json").write_text(json.dumps(summary, indent=1, default=float))
    print(" | ".join(COLUMNS))
    for row in rows:
        print(" | ".join(_fmt(row.get(k)) for k in COLUMNS))
    _figure(rows, sizes, out / "slips.png")
    return summary


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _figure(rows, sizes, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    presets = list(dict.fromkeys(r["preset"] for r in rows))
    fig, axes = plt.subplots(1, len(presets), figsize=(5 * len(presets), 4), squeeze=False)
    for ax, pr in zip(axes[0], presets):
        for r, s in zip(rows, sizes):
            if r["preset"] != pr or len(s) < 2:
                continue
            x = np.sort(s)[::-1]
            ax.loglog(x, np.arange(1, len(x) + 1) / len(x), ".-", ms=3,
                      label=f"{r['velocity_mm_s']:g} mm/s ({r.get('signal_kind') or 'short: undetermined'})")
        ax.set_xlabel("slip size / mean force")
        ax.set_ylabel("fraction of slips larger")
        ax.set_title(pr)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "fewer than 2 slip events at every rate", ha="center",
                    transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
