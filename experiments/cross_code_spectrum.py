"""The spectrum of the force on the cover from another code: LAMMPS and
jaxgran on the same packings, the same cell, cohesionless (issue 29).

    python experiments/cross_code_spectrum.py OUT_DIR [--rates 8,30] [--seeds 0,1,2,3]
        [--warmup 0.04] [--quick]

(needs LAMMPS: ``pip install -e ".[bench]"``)

Both codes run box 1 cohesionless (``paper-720`` with K = 0, which is the
default reading's box 1 with K = 0: C1 and C3 differ only in K) in the
deck with jaxgran's exact walls (benchmarks/lammps/in.shear, one region
fix per blade), from the same settled packings, at rest and without
tangential springs (LAMMPS cannot be given jaxgran's), through
``benchmarks/lammps_agreement.py``'s runners. Each rate records two blade
passages at least (durations by rate: 0.72 s at 8 mm/s, 0.36 s at 30),
the force as window means of 20 steps in both (LAMMPS: ``fix ave/time 1 20
20``). Each record is analysed the same way: the red-noise peak test of
:func:`jaxgran.analysis.report.spectrum_stats` (periodic or not), the peak on a
multitaper spectrum (:func:`jaxgran.analysis.peaks.describe_peak`), mu_eff. Per
code and rate: how many packings have a significant peak, its mean
centroid and s.e.; and, paired by packing where both codes have a
significant peak, the difference of their log frequencies with its z
(mean over s.e. of the paired differences). Writes ``cross_code.json``, ``fig_cross_code.png``
(the mean multitaper spectra over their local background, both codes,
each rate) and the table. ``--quick``: two packings, 30 mm/s, 20 ms.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import jaxgran as jg  # noqa: E402
from benchmarks.compare_lammps import COHESIONLESS  # noqa: E402
from benchmarks.lammps_agreement import run_jaxgran, run_lammps_seed  # noqa: E402
from jaxgran.analysis import peaks as PK  # noqa: E402
from jaxgran.analysis import rate_law as RL  # noqa: E402
from jaxgran.engine.sweep import rate_durations  # noqa: E402
from jaxgran.engine.system import make_spec  # noqa: E402
from jaxgran.engine.packing import settled_packing
from jaxgran.io.result import valid_prefix


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("--rates", default="8,30")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--warmup", type=float, default=0.04)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rates = [float(v) for v in a.rates.split(",")]
    seeds = [int(s) for s in a.seeds.split(",")]
    warmup = a.warmup
    if a.quick:
        rates, seeds, warmup = [30.0], [0, 1], 0.005
    rows, spectra, walls = [], {}, {}
    for v in rates:
        spec = make_spec("paper-720", COHESIONLESS + [("cover_velocity", v / 10.0)])
        T = 0.02 if a.quick else rate_durations([spec], duration=0.36, passages=2.0)[0]
        specs = [spec] * len(seeds)
        starts = [settled_packing(spec, s, verbose=False) for s in seeds]
        t0 = time.perf_counter()
        J = run_jaxgran(specs, seeds, warmup, T, out / f"jaxgran_v{v:g}")
        walls[f"jaxgran {v:g}"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        Ls = [run_lammps_seed(spec, st, warmup, T, out / f"lammps_v{v:g}_seed{s}", "region")
              for s, st in zip(seeds, starts)]
        walls[f"lammps {v:g}"] = time.perf_counter() - t0
        dt = spec["dt"] * spec["record_every"]
        for code, fxs, fys in (("jaxgran", J["fx"], J["fy"]),
                               ("lammps", [l["fx"] for l in Ls], [l["fy"] for l in Ls])):
            for s, fx, fy in zip(seeds, fxs, fys):
                f = -np.asarray(fx, np.float64)
                n = valid_prefix(f)          # a stopped run's records end in NaN
                f = f[:n]
                row = dict(code=code, velocity_mm_s=v, seed=s, n_records=n, duration_s=n * dt,
                           mu_eff=float(jg.effective_friction(-f, np.asarray(fy)[:n])),
                           **RL.record_peak(f, dt))
                rows.append(row)
                if len(f) >= 64:
                    fr, S = PK.multitaper_psd(f, dt)
                    spectra.setdefault((code, v), []).append((fr, S / PK.local_background(fr, S)))
    summary = []
    for v in rates:
        per = {}
        for code in ("jaxgran", "lammps"):
            rs = [r for r in rows if r["code"] == code and r["velocity_mm_s"] == v]
            lm = RL.log_centroids(rs)
            per[code] = dict(n=len(rs), n_periodic=lm["n_periodic"], centroid_hz=lm["f_hz"],
                             geo_mean_hz=lm.get("geo_mean_hz", float("nan")),
                             se_log=lm["se_log"],
                             mu_eff_mean=float(np.mean([r["mu_eff"] for r in rs])),
                             q_median=float(np.median([r["q"] for r in rs if r["periodic"]]))
                             if lm["n_periodic"] else float("nan"))
        j, l_ = per["jaxgran"], per["lammps"]
        # Paired by packing: both codes start from the same one, so the
        # difference of log frequencies is taken seed by seed where both
        # are significant.
        by = {(r["code"], r["seed"]): r for r in rows if r["velocity_mm_s"] == v}
        pairs = [(by[("jaxgran", sd)], by[("lammps", sd)]) for sd in seeds]
        diff = np.array([math.log(a["centroid_hz"]) - math.log(b["centroid_hz"])
                         for a, b in pairs if RL.has_peak(a) and RL.has_peak(b)])
        z = (float(diff.mean() / (diff.std(ddof=1) / math.sqrt(len(diff))))
             if len(diff) > 1 and diff.std(ddof=1) > 0 else float("nan"))
        summary.append(dict(velocity_mm_s=v, jaxgran=j, lammps=l_, n_pairs=int(len(diff)),
                            log_ratio_paired=[float(x) for x in diff], z_log_frequency=z,
                            ratio=j["geo_mean_hz"] / l_["geo_mean_hz"]
                            if l_["n_periodic"] and j["n_periodic"] else float("nan")))
    res = dict(rates=rates, seeds=seeds, warmup_s=warmup, wall_s=walls, rows=rows,
               summary=summary, command="python experiments/cross_code_spectrum.py "
               + " ".join(sys.argv[1:] if argv is None else argv),
               date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    (out / "cross_code.json").write_text(json.dumps(RL.json_safe(res), indent=1, allow_nan=False))
    _figure(spectra, summary, out, 10.0 * make_spec("paper-720")["d"])
    g = lambda x: "-" if x is None or not np.isfinite(x) else f"{x:.4g}"
    print("| v (mm/s) | code | significant / packings | centroids (Hz) | geometric mean (Hz) "
          "| median Q | mu_eff | paired z (log f) |")
    print("| ---: | --- | ---: | --- | ---: | ---: | ---: | ---: |")
    for s in summary:
        for code in ("jaxgran", "lammps"):
            p = s[code]
            print(f"| {s['velocity_mm_s']:g} | {code} | {p['n_periodic']} / {p['n']} | "
                  f"{', '.join(f'{x:.4g}' for x in p['centroid_hz']) or '-'} | "
                  f"{g(p['geo_mean_hz'])} | {g(p['q_median'])} | {g(p['mu_eff_mean'])} | "
                  f"{g(s['z_log_frequency'])} |")
    print(f"wrote {out / 'cross_code.json'}")
    return res


def _figure(spectra, summary, out, d_mm):
    import matplotlib.pyplot as plt
    rates = [s["velocity_mm_s"] for s in summary]
    fig, axes = plt.subplots(1, len(rates), figsize=(6 * len(rates), 4), squeeze=False)
    for ax, v in zip(axes[0], rates):
        for code, col in (("jaxgran", "C0"), ("lammps", "C3")):
            ss = spectra.get((code, v), [])
            if not ss:
                continue
            n = min(len(f) for f, _ in ss)
            ax.plot(ss[0][0][1:n], np.mean([s[1:n] for _, s in ss], axis=0), color=col,
                    label=f"{code} ({len(ss)} packings)", lw=0.8)
        ax.axvline(v / d_mm, ls=":", color="C2", label="v / d")
        ax.set_xscale("log"); ax.set_yscale("log")
        ax.set_xlabel("f [Hz]"); ax.set_ylabel("multitaper S / local background")
        ax.set_title(f"box 1, K = 0, {v:g} mm/s: mean over packings")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig_cross_code.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
