"""Where stick-slip lives: the kind of the drive force's signal over the drive
spring's stiffness, the drive velocity, the bonds' spring constant and the
drive's damping (issue 32). The command line of
:func:`jaxgran.viz.stick_slip.stick_slip_map` (its docstring says what runs
and how each cell is judged).

    python experiments/stick_slip_map.py OUT_DIR [--quick] [--preset paper-720]
        [--k-drive K1,K2,...] [--velocities V1,...] [--K K1,...] [--seeds S1,...]
        [--duration S] [--warmup S] [--passages P [--max-duration S]]
        [--drive-zeta Z1,...] [--surrogates N] [--resume] [--progress]

``--passages P``: each rate records the shortest of duration x 1, 2, 4, ...
that gives P blade passages (at most ``--max-duration``), so that the slow
rates are not all undetermined. Writes ``OUT_DIR/stick_slip_map.h5`` (the
sweep), ``OUT_DIR/stick_slip_map.json`` (grid, wall time, per system its
kind and slip numbers, per cell its verdict, the spring-slider laws) and
``OUT_DIR/stick_slip_map.png`` (the map). ``--quick``: the small cell, two
springs, one velocity, one K, one seed, 0.02 s (the suite runs it; every
cell is undetermined there: the record is too short to judge).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import jaxgran as jg
from jaxgran.viz import stick_slip as SS


def _floats(text, name, ap):
    try:
        vals = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        ap.error(f"--{name}: cannot read {text!r} as comma-separated numbers")
    if not vals or not all(math.isfinite(v) and v >= 0 for v in vals):
        ap.error(f"--{name} needs numbers >= 0, got {text!r}")
    return vals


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
    ap.add_argument("--passages", type=float, default=None)
    ap.add_argument("--max-duration", type=float, default=None)
    ap.add_argument("--drive-zeta", default="0")
    ap.add_argument("--surrogates", type=int, default=19)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--progress", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.preset, a.k_drive, a.velocities, a.seeds, a.K = "small", "1e4,1e6", "12", "0", None
        a.duration, a.warmup, a.surrogates = 0.02, 0.005, 3
    for name in ("duration", "warmup"):
        v = getattr(a, name)
        if not (math.isfinite(v) and v >= 0) or (name == "duration" and v == 0):
            ap.error(f"--{name} must be a number {'> 0' if name == 'duration' else '>= 0'}, "
                     f"got {v}")
    if a.surrogates < 0:
        ap.error(f"--surrogates must be >= 0, got {a.surrogates}")
    try:
        seeds = [int(t) for t in a.seeds.split(",") if t.strip()]
    except ValueError:
        ap.error(f"--seeds: cannot read {a.seeds!r} as comma-separated integers")
    if a.quick:
        K = [float(jg.PRESETS["small"]["K"])]
    else:
        K = None if a.K is None else _floats(a.K, "K", ap)
    command = "python experiments/stick_slip_map.py " + " ".join(
        sys.argv[1:] if argv is None else argv)
    try:
        summary = SS.stick_slip_map(
            a.out_dir, preset=a.preset, k_drive=_floats(a.k_drive, "k-drive", ap),
            velocities_mm_s=_floats(a.velocities, "velocities", ap), K=K,
            drive_zeta=_floats(a.drive_zeta, "drive-zeta", ap), seeds=seeds,
            duration=a.duration, warmup=a.warmup, passages=a.passages,
            max_duration=a.max_duration, surrogates=a.surrogates, resume=a.resume,
            progress=a.progress, command=command)
    except jg.ParameterError as e:
        print(f"stick_slip_map.py: error: {e}", file=sys.stderr)
        return 2
    import matplotlib
    matplotlib.use("Agg")
    axes = SS.plot_map(summary)
    axes[0].figure.savefig(Path(a.out_dir) / "stick_slip_map.png", dpi=120, bbox_inches="tight")
    for c in summary["cells"]:
        print(f"k_drive {c['k_drive']:9.3g} dyn/cm  v {c['velocity_mm_s']:6g} mm/s  "
              f"K {c['K']:9.4g}  zeta {c['zeta']:g}: {c['verdict']:18s} {c['kinds']}")
    laws = summary["laws"]
    if laws["kind"] is None:
        print("no system shows stick-slip or intermittent slips: no spring-slider laws")
    else:
        print(f"{laws['kind']}: {laws['n_systems']} systems; loading rate / (k v) median "
              f"{laws['loading_over_kv_median']}, interval / (drop / (k v)) median "
              f"{laws['interval_over_spring_slider_median']}; frequency ~ v^p: "
              + (", ".join(f"k {p['k_drive']:g} K {p['K']:g}: p = {p['power']:.3f}"
                           for p in laws["frequency_power"]) or "fewer than two rates a spring"))
    print(f"{len(summary['systems'])} systems in {summary['wall_s']:.1f} s "
          f"(runs {summary['run_wall_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
