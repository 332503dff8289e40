"""Is the characteristic frequency the cover's mode on the bed?  Change the
cover mass and the contact stiffness by known factors and see how the peak
moves (issue 13).

    python experiments/peak_scaling.py OUT_DIR [--rates 16,30,60] [--factor 4]
        [--duration 0.36] [--warmup 0.04] [--seed S] [--presets P1,P2] [--quick]

The default reading's systems (paper-720-spring, paper-1080-spring) at the
rates where their force shows periodic peaks (docs/reproduction.md,
"Reading of the frequencies"), sheared as in that section's sweep, in three
variants run as three sweeps:

* ``base``: the presets;
* ``cover mass x F``: the cover F times heavier (its weight too, so the
  normal load on the bed grows F-fold);
* ``stiffness x F``: Y x F and gamma x sqrt(F) (every contact F times
  stiffer with its restitution kept; dt shrinks by sqrt(F) by itself);
* ``gravity x F`` (``--variants 0,3``): g x F, which moves a time scale set
  by gravity and the grain size (sqrt(d / g): a disk falling into a gap) by
  sqrt(F) and the cover's mode on a bed of linear contacts not at all.

A mass on a spring rings at sqrt(k / M): if the peak is the cover's mode on
the bed, it moves by 1/sqrt(F) with the cover mass (if the bed's stiffness
does not depend on the load) and by sqrt(F) with the contact stiffness. A
frequency set by the driving (blade passage v n_blades / L, v / d) does not
move in either. Each sweep is analysed with jaxgran.analysis.report.analyze_file (the
same test of significance as the reproduction report); OUT_DIR gets one
HDF5 file per variant, ``peak_scaling.json`` (per system and variant: the
periodic verdict, the peak of -F_x, the strongest peak of the spectrum
whether significant or not, the cover height's peak, mu_eff, and the ratios
to ``base``) and the table printed. ``--quick``: the small cell, two rates,
tiny durations (a smoke test; its numbers mean nothing).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import jaxgran as jg
from jaxgran.model import params as P
from jaxgran.engine import system as S
from jaxgran.engine import sweep as SW
from jaxgran.engine.options import sweep_options
from jaxgran.analysis.report import analyze_file

PRESETS = ("paper-720-spring", "paper-1080-spring")
FIELDS = ("periodic", "peak_frequency_hz", "soft_peak_hz", "height_periodic",
          "height_peak_frequency_hz", "mu_eff", "blade_frequency_hz", "stopped",
          "signal_kind", "slip_events", "rise_events", "slip_rate_hz")


def variants(preset: str, factor: float) -> dict:
    base = P.preset(preset)
    return {
        "base": [],
        f"cover mass x {factor:g}": [f"cover_mass={base['cover_mass'] * factor!r}"],
        f"stiffness x {factor:g}": [f"Y={base['Y'] * factor!r}",
                                    f"gamma={base['gamma'] * math.sqrt(factor)!r}"],
        f"gravity x {factor:g}": [f"gravity={base['gravity'] * factor!r}"],
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("--rates", default="16,30,60", help="cover velocities, mm/s")
    ap.add_argument("--presets", default=",".join(PRESETS),
                    help="the systems' presets (default: the default reading C3's two boxes)")
    ap.add_argument("--factor", type=float, default=4.0)
    ap.add_argument("--duration", type=float, default=0.36)
    ap.add_argument("--warmup", type=float, default=0.04)
    ap.add_argument("--seed", type=int, default=0, help="packing seed of every system")
    ap.add_argument("--variants", default="0,1,2",
                    help="which variants to run (0 base, 1 cover mass, 2 stiffness, 3 gravity); "
                         "ratios need the base")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    jg.configure()
    presets, rates = tuple(p for p in a.presets.split(",") if p), [float(v) for v in a.rates.split(",")]
    bad = [p for p in presets if p not in P.PRESETS]
    if bad or not presets:
        raise SystemExit(f"--presets: unknown {bad or a.presets!r}; allowed: {', '.join(P.PRESETS)}")
    duration, warmup = a.duration, a.warmup
    if a.quick:
        presets, rates, duration, warmup = ("small",), [8.0, 120.0], 0.004, 0.001
    if not a.factor > 0:
        raise SystemExit(f"--factor must be > 0, got {a.factor}")
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = list(variants(presets[0], a.factor))
    chosen = [int(k) for k in a.variants.split(",")]
    if 0 not in chosen or not set(chosen) <= {0, 1, 2, 3}:
        raise SystemExit(f"--variants must include 0 (the base) and be among 0,1,2,3; "
                         f"got {a.variants}")
    rows, walls = [], {}
    for k, name in enumerate(names):
        if k not in chosen:
            continue
        specs = [S.make_spec(p, variants(p, a.factor)[name] + [f"cover_velocity={v / 10.0!r}"])
                 for p in presets for v in rates]
        path = out / f"variant{k}.h5"
        t0 = time.perf_counter()
        SW.run_specs(specs, [a.seed] * len(specs), sweep_options(
            duration=duration, warmup=warmup, out=path, overwrite=True, chunk_steps=2000,
            progress=False, verbose=False))
        walls[name] = time.perf_counter() - t0
        res = analyze_file(path, store=True)
        for sysm in res["systems"]:
            rows.append(dict(variant=name, file=path.name, preset=sysm["preset"],
                             velocity_mm_s=sysm["velocity_mm_s"],
                             cover_mass_g=specs[sysm["system"]]["cover_mass"],
                             Y=specs[sysm["system"]]["Y"], dt_s=specs[sysm["system"]]["dt"],
                             **{f: sysm.get(f) for f in FIELDS}))
    base = {(r["preset"], r["velocity_mm_s"]): r for r in rows if r["variant"] == "base"}
    for r in rows:
        b = base[(r["preset"], r["velocity_mm_s"])]
        # A peak counts only where the analysis found it significant
        # (periodic); the strongest peak of the spectrum is compared always.
        for f, gate in (("peak_frequency_hz", "periodic"), ("soft_peak_hz", None),
                        ("height_peak_frequency_hz", "height_periodic"), ("slip_rate_hz", None)):
            ok = (r.get(f) is not None and b.get(f) not in (None, 0)
                  and (gate is None or (r.get(gate) and b.get(gate))))
            r[f"{f}_over_base"] = r[f] / b[f] if ok else None
    pred = {names[0]: 1.0, names[1]: 1.0 / math.sqrt(a.factor), names[2]: math.sqrt(a.factor),
            names[3]: 1.0}
    pred = {k: v for i, (k, v) in enumerate(pred.items()) if i in chosen}
    # A time scale set by gravity and the grain size (a disk falling into a
    # gap, sqrt(d / g)) moves by sqrt(F) with gravity only.
    pred_g = {k: (math.sqrt(a.factor) if k == names[3] else 1.0) for k in pred}
    (out / "peak_scaling.json").write_text(json.dumps(dict(
        command="python experiments/peak_scaling.py " + " ".join(argv if argv is not None else
                                                                 __import__("sys").argv[1:]),
        date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), factor=a.factor, seed=a.seed,
        duration_s=duration, warmup_s=warmup, wall_s=walls,
        cover_mode_prediction=pred, gravity_scale_prediction=pred_g, rows=rows), indent=1,
        default=float))
    print("| variant | preset | v mm/s | periodic | significant peak Hz | / base | strongest Hz | "
          "/ base | cover height's significant peak Hz | mu_eff | kind | slip rate Hz | / base |")
    print("| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: |")
    fmt = lambda x: "-" if x is None else (f"{x:.4g}" if isinstance(x, float) else str(x))
    for r in rows:
        peak = r["peak_frequency_hz"] if r["periodic"] else None
        hpeak = r["height_peak_frequency_hz"] if r["height_periodic"] else None
        print(f"| {r['variant']} | {r['preset']} | {r['velocity_mm_s']:g} | {r['periodic']} | "
              f"{fmt(peak)} | {fmt(r['peak_frequency_hz_over_base'])} | "
              f"{fmt(r['soft_peak_hz'])} | {fmt(r['soft_peak_hz_over_base'])} | "
              f"{fmt(hpeak)} | {fmt(r['mu_eff'])} | {fmt(r['signal_kind'])} | "
              f"{fmt(r['slip_rate_hz'])} | {fmt(r['slip_rate_hz_over_base'])} |")
    print(f"cover-mode prediction of the ratio: {pred}")
    print(f"gravity-scale prediction of the ratio: {pred_g}")
    print(f"wrote {out / 'peak_scaling.json'}")


if __name__ == "__main__":
    main()
