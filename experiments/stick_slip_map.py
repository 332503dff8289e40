"""Where stick-slip lives: the kind of the drive force's signal over the drive
spring's stiffness, the drive velocity and the bonds' spring constant
(issue 32).

    python experiments/stick_slip_map.py OUT_DIR [--quick] [--preset paper-720]
        [--k-drive K1,K2,...] [--velocities V1,...] [--K K1,...] [--seeds S1,...]
        [--duration S] [--warmup S] [--drive-zeta Z] [--surrogates N]

Every cell ``(k_drive, velocity, K)`` runs on each packing seed (replicates)
with the compliant drive (docs/model.md 1.7): the cover pulled through a
spring ``k_drive`` (dyn/cm) from an anchor at the velocity (mm/s), with a
dashpot at ``--drive-zeta`` of the spring's critical damping on the cover's
mass (default 0: the spring alone, as the spring-sliders of Nasuno, Kudrolli
and Gollub, PRL 79, 949, 1997). All cells and seeds run as one sweep
(``jaxgran.engine.sweep.run_specs``: one batch, the spring, the velocity and K
are leaves), written to ``OUT_DIR/stick_slip_map.h5``; ``jaxgran.analyze_file``
then judges each system's ``drive_force`` record (the spring's force: what a
gauge in the drive measures) with the surrogate-calibrated slip detector
(jaxgran.analysis.slips): stick-slip, intermittent slips, resonance, noise,
or None where the record is too short to judge (fewer than 64 records or one
blade passage), reported as ``undetermined``, never guessed.

A cell's verdict is the kind shared by more than half of its seeds, else
``mixed``; its ``kinds`` are the seeds' own. Inside a cell judged stick-slip
its seeds' slip statistics are compared with a spring-slider's: while the
cover sticks the spring loads at ``k_drive v`` (``loading_rate_dyn_s``
against ``k v``), and a cycle lasts its force drop over that rate
(``slip_interval_s`` against ``slip_size / (k v)``).

Writes ``OUT_DIR/stick_slip_map.json``: the command, the grid, the wall
time, per system its cell, seed and the analysis row's kind and slip
numbers, and per cell the verdict. ``--quick``: the small cell, two springs,
one velocity, one K, one seed, 0.02 s (the suite runs it; every cell is
undetermined there: the record is too short to judge).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

import jaxgran as jg
from jaxgran.engine import options as O
from jaxgran.engine import sweep as SW
from jaxgran.engine import system as S
from jaxgran.model import params as P

SLIP_KEYS = ("force_signal", "slip_events", "rise_events", "slip_size_median_dyn", "slip_interval_s",
             "slip_interval_cv", "slip_fraction", "loading_rate_dyn_s", "force_mean_dyn",
             "force_std_dyn", "n_records", "blade_passages", "short")


def _floats(text, name, ap):
    try:
        vals = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        ap.error(f"--{name}: cannot read {text!r} as comma-separated numbers")
    if not vals or not all(math.isfinite(v) and v >= 0 for v in vals):
        ap.error(f"--{name} needs numbers >= 0, got {text!r}")
    return vals


def cell_verdict(kinds) -> str:
    """The kind shared by more than half of a cell's seeds (None:
    ``undetermined``), else ``mixed``."""
    named = ["undetermined" if k is None else k for k in kinds]
    top = max(set(named), key=named.count)
    return top if named.count(top) * 2 > len(named) else "mixed"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--preset", default="paper-720")
    ap.add_argument("--k-drive", default="1e3,1e4,1e5,1e6,1e7")
    ap.add_argument("--velocities", default="0.2,2,12,120")
    ap.add_argument("--K", default=None, help="bond spring constants (default: 0 and the "
                                              "preset's)")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--warmup", type=float, default=0.05)
    ap.add_argument("--drive-zeta", type=float, default=0.0)
    ap.add_argument("--surrogates", type=int, default=19)
    a = ap.parse_args(argv)
    if a.quick:
        a.preset, a.k_drive, a.velocities, a.seeds = "small", "1e4,1e6", "12", "0"
        a.duration, a.warmup, a.surrogates = 0.02, 0.005, 3
    if a.preset not in P.PRESETS:
        ap.error(f"unknown preset {a.preset!r}; allowed: {', '.join(P.PRESETS)}")
    for name in ("duration", "warmup", "drive_zeta"):
        v = getattr(a, name)
        if not (math.isfinite(v) and v >= 0) or (name == "duration" and v == 0):
            ap.error(f"--{name.replace('_', '-')} must be a number "
                     f"{'> 0' if name == 'duration' else '>= 0'}, got {v}")
    if a.surrogates < 0:
        ap.error(f"--surrogates must be >= 0, got {a.surrogates}")
    ks = _floats(a.k_drive, "k-drive", ap)
    vs = _floats(a.velocities, "velocities", ap)
    base = P.PRESETS[a.preset]
    Ks = [0.0, float(base["K"])] if a.K is None and not a.quick else (
        [float(base["K"])] if a.K is None else _floats(a.K, "K", ap))
    try:
        seeds = [int(t) for t in a.seeds.split(",") if t.strip()]
    except ValueError:
        ap.error(f"--seeds: cannot read {a.seeds!r} as comma-separated integers")
    cells = [(k, v, K) for k in ks for v in vs for K in Ks]
    specs, sds = [], []
    try:
        for k, v, K in cells:
            M = base["cover_mass"]
            c = 2.0 * a.drive_zeta * math.sqrt(k * M)
            sp = S.make_spec(a.preset, [("compliant_drive", 1), ("k_drive", k), ("c_drive", c),
                                        ("cover_velocity", v / 10.0), ("K", K)])
            for s in seeds:
                specs.append(sp)
                sds.append(s)
    except P.ParameterError as e:
        print(f"stick_slip_map.py: error: {e}", file=sys.stderr)
        return 2
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    h5 = out / "stick_slip_map.h5"
    t0 = time.time()
    opts = O.sweep_options(duration=a.duration, warmup=a.warmup, out=h5, overwrite=True,
                           progress=False, verbose=False, save=jg.Save(fields=()))
    SW.run_specs(specs, sds, opts)
    run_s = time.time() - t0
    rows = jg.analyze_file(h5, surrogates=a.surrogates)["systems"]
    systems = []
    for i, row in enumerate(rows):
        k, v, K = cells[i // len(seeds)]
        systems.append(dict(k_drive=k, velocity_mm_s=v, K=K, seed=sds[i],
                            kind=row.get("signal_kind"), stopped=row.get("stopped"),
                            **{key: row.get(key) for key in SLIP_KEYS}))
    verdicts = []
    for j, (k, v, K) in enumerate(cells):
        mine = systems[j * len(seeds):(j + 1) * len(seeds)]
        kinds = [s["kind"] for s in mine]
        cell = dict(k_drive=k, velocity_mm_s=v, K=K, kinds=kinds, verdict=cell_verdict(kinds))
        if cell["verdict"] == "stick-slip":
            kv = k * v / 10.0                                  # dyn/s
            ss = [s for s in mine if s["kind"] == "stick-slip"]
            cell.update(k_v_dyn_s=kv,
                        loading_rate_dyn_s=[s["loading_rate_dyn_s"] for s in ss],
                        slip_interval_s=[s["slip_interval_s"] for s in ss],
                        spring_slider_interval_s=[s["slip_size_median_dyn"] / kv for s in ss])
        verdicts.append(cell)
    summary = dict(command="python experiments/stick_slip_map.py "
                   + " ".join(sys.argv[1:] if argv is None else argv),
                   preset=a.preset, k_drive=ks, velocities_mm_s=vs, K=Ks, seeds=seeds,
                   duration_s=a.duration, warmup_s=a.warmup, drive_zeta=a.drive_zeta,
                   surrogates=a.surrogates, run_wall_s=run_s, wall_s=time.time() - t0,
                   cells=verdicts, systems=systems)
    (out / "stick_slip_map.json").write_text(json.dumps(summary, indent=1, default=float))
    for c in verdicts:
        print(f"k_drive {c['k_drive']:9.3g} dyn/cm  v {c['velocity_mm_s']:6g} mm/s  "
              f"K {c['K']:9.4g}: {c['verdict']:18s} {c['kinds']}")
    print(f"{len(specs)} systems in {summary['wall_s']:.1f} s (runs {run_s:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
