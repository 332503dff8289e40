"""The peak-scaling test over several packings: how far the peak moves from
one seed to the next, beside how far the cover mass and the stiffness move
it (issue 13).

    python experiments/peak_scaling_seeds.py OUT.json DIR [DIR ...]

Each DIR holds the ``peak_scaling.json`` of one ``experiments/peak_scaling.py
DIR --seed S`` run (same rates, factor and durations). Writes OUT.json: per
system (preset, velocity), the significant peak of -F_x of every variant
and seed (None where that run is not periodic) and the ratios to the same
seed's base; and over all systems and seeds, the range, the median and the
count above 1 of the ratios per variant, and the range of the base peak
between seeds of the same system (largest over smallest); the same for
the rate of slip events (:mod:`jaxgran.analysis.slips`) where the runs have it.
Prints the table.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path


def main(argv):
    if len(argv) < 2:
        raise SystemExit(__doc__.strip().splitlines()[2].strip())
    out, dirs = Path(argv[0]), [Path(d) for d in argv[1:]]
    runs = [json.loads((d / "peak_scaling.json").read_text()) for d in dirs]
    keys = ("factor", "duration_s", "warmup_s")
    if any(tuple(r[k] for k in keys) != tuple(runs[0][k] for k in keys) for r in runs):
        raise SystemExit("the runs differ in factor or durations; combine like with like")
    seeds = [r.get("seed", 0) for r in runs]
    variants = list(runs[0]["cover_mode_prediction"])
    systems = {}
    for seed, run in zip(seeds, runs):
        for row in run["rows"]:
            key = (row["preset"], row["velocity_mm_s"])
            peak = row["peak_frequency_hz"] if row["periodic"] else None
            entry = systems.setdefault(key, {v: {} for v in variants})
            entry[row["variant"]][str(seed)] = dict(
                peak_hz=peak, ratio=row["peak_frequency_hz_over_base"],
                slip_rate_hz=row.get("slip_rate_hz"),
                slip_rate_ratio=row.get("slip_rate_hz_over_base"))
    table = []
    ratios = {v: [] for v in variants[1:]}
    rate_ratios = {v: [] for v in variants[1:]}
    base_spread = []
    for (preset, v), entry in systems.items():
        base = [e["peak_hz"] for e in entry[variants[0]].values() if e["peak_hz"]]
        spread = max(base) / min(base) if len(base) > 1 else None
        if spread is not None:
            base_spread.append(spread)
        for var in variants[1:]:
            ratios[var] += [e["ratio"] for e in entry[var].values() if e["ratio"] is not None]
            rate_ratios[var] += [e["slip_rate_ratio"] for e in entry[var].values()
                                 if e.get("slip_rate_ratio") is not None]
        table.append(dict(preset=preset, velocity_mm_s=v, base_spread_between_seeds=spread,
                          **{var: entry[var] for var in variants}))
    summary = dict(
        command="python experiments/peak_scaling_seeds.py " + " ".join(argv), seeds=seeds,
        cover_mode_prediction=runs[0]["cover_mode_prediction"], systems=table,
        ratio_range={var: [min(r), max(r), len(r)] if r else None for var, r in ratios.items()},
        ratio_median={var: statistics.median(r) if r else None for var, r in ratios.items()},
        ratios_above_1={var: sum(x > 1 for x in r) for var, r in ratios.items()},
        gravity_scale_prediction=runs[0].get("gravity_scale_prediction"),
        slip_rate_ratio_range={var: [min(r), max(r), len(r)] if r else None
                               for var, r in rate_ratios.items()},
        slip_rate_ratio_median={var: statistics.median(r) if r else None
                                for var, r in rate_ratios.items()},
        base_spread_range=[min(base_spread), max(base_spread), len(base_spread)]
        if base_spread else None)
    out.write_text(json.dumps(summary, indent=1, default=float))
    fmt = lambda x: "-" if x is None else f"{x:.4g}"
    print("| preset | v mm/s | " + " | ".join(f"{var}: seed {s}" for var in variants for s in seeds)
          + " | base max/min over seeds |")
    print("| --- | ---: |" + " ---: |" * (len(variants) * len(seeds) + 1))
    for row in table:
        cells = []
        for var in variants:
            for s in seeds:
                e = row[var].get(str(s), {})
                val = e.get("peak_hz") if var == variants[0] else e.get("ratio")
                cells.append(fmt(val))
        print(f"| {row['preset']} | {row['velocity_mm_s']:g} | " + " | ".join(cells)
              + f" | {fmt(row['base_spread_between_seeds'])} |")
    print(f"ratio ranges [min, max, n]: {summary['ratio_range']}; medians "
          f"{summary['ratio_median']}; above 1: {summary['ratios_above_1']}; "
          f"base peak between seeds [min, max, n]: {summary['base_spread_range']}")
    print(f"slip-event rate ratios [min, max, n]: {summary['slip_rate_ratio_range']}; medians "
          f"{summary['slip_rate_ratio_median']}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
