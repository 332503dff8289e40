"""The frequency law decided with replicates: the peak of the force against
the cover velocity, over packings (issue 29).

    python experiments/rate_scan.py OUT_DIR SWEEP_H5 [SWEEP_H5 ...] [--surrogates N]
    python experiments/rate_scan.py OUT_DIR --quick

SWEEP_H5: sweeps with several packings per rate (``jaxgran sweep --seeds``),
e.g. box 1 of docs/reproduction.md section 0.1::

    jaxgran sweep --presets paper-720-spring \\
        --velocities 1,1.5,2,3,4,6,8,11,16,30,60,120 --seeds 0,1,2,3 \\
        --warmup 0.04 --duration 0.36 --passages 2 --chunk-steps 2000 --out scan_box1.h5

For every system: :func:`jaxgran.analysis.report.analyze_file` (the peak test, the
slip detector calibrated against phase-randomised surrogates), then the
significant peak described on a multitaper spectrum
(:func:`jaxgran.analysis.peaks.describe_peak`: centroid, FWHM, Q, prominence
against the local background). Per preset and rate: the peak's mean over
the packings where it is significant, its s.e., the spatial period v / f
in d (:func:`jaxgran.analysis.rate_law.rate_summary`); per preset the laws of
:mod:`jaxgran.analysis.rate_law` fitted over all significant (rate, packing)
points. Writes to OUT_DIR:

* ``rate_scan.json``: the systems' rows, the per-rate summaries and the
  fits under both rules of the peak test (``rules``: the candidate is the
  largest ordinate, the report's default, or the largest ratio to the
  background; :func:`jaxgran.analysis.spectra.characteristic_peak`), the default's
  also at the top level;
* ``fig_rate_scan.png``, ``fig_rate_scan_ratio.png`` (+ ``.h5`` with the
  plotted arrays): f against v (each packing, the means with their s.e.,
  the fitted broken and crossover laws, v / d) and v / f in d against v,
  one row per preset, one figure per rule;
* ``fig_rate_spectra.png``: per preset, the multitaper spectra over their
  local background, averaged over the packings of each rate;
* the tables on stdout.

``--quick``: a small sweep of its own (preset small, 8 and 30 mm/s, two
packings, 20 ms) into OUT_DIR, for the tests; its numbers mean nothing.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np

import jaxgran as jg
from jaxgran.analysis import rate_law as RL

def fits_of(rows, summary):
    out = {}
    for preset in sorted({r["preset"] for r in rows}):
        pts = [r for r in rows if r["preset"] == preset and r.get("periodic")
               and not r.get("short") and np.isfinite(r["centroid_hz"])]
        if not pts:
            continue
        d_mm = 10.0 * pts[0]["d_cm"]
        v = np.array([r["velocity_mm_s"] for r in pts])
        f = np.array([r["centroid_hz"] for r in pts])
        seeds = np.array([r["seed"] for r in pts])
        out[preset] = {name: RL.fit_law(name, v, f, d_mm, packing=seeds) for name in RL.LAWS}
        best = min(out[preset].values(), key=lambda x: x["aic"] if np.isfinite(x["aic"])
                   else np.inf)
        for fit in out[preset].values():
            fit["delta_aic"] = fit["aic"] - best["aic"]
    return out


def figure(summary, rows, fits, out: Path, rule: str = "ordinate"):
    import h5py
    import matplotlib.pyplot as plt
    presets = sorted({s["preset"] for s in summary})
    fig, axes = plt.subplots(len(presets), 2, figsize=(11, 4.2 * len(presets)), squeeze=False)
    arrays = {}
    for i, preset in enumerate(presets):
        ss = sorted((s for s in summary if s["preset"] == preset),
                    key=lambda s: s["velocity_mm_s"])
        rs = [r for r in rows if r["preset"] == preset]
        d_mm = 10.0 * rs[0]["d_cm"]
        v_all = np.array([s["velocity_mm_s"] for s in ss])
        ax, bx = axes[i]
        per = [r for r in rs if r.get("periodic") and np.isfinite(r["centroid_hz"])]
        vp = np.array([r["velocity_mm_s"] for r in per])
        fp = np.array([r["centroid_hz"] for r in per])
        ax.plot(vp, fp, ".", color="0.6", label="one packing (significant peak)")
        vm = np.array([s["velocity_mm_s"] for s in ss if s["n_periodic"]])
        fm = np.array([s["centroid_mean_hz"] for s in ss if s["n_periodic"]])
        fe = np.array([s["centroid_se_hz"] for s in ss if s["n_periodic"]])
        ax.errorbar(vm, fm, yerr=np.nan_to_num(fe), fmt="o", color="k", capsize=3,
                    label="mean over packings, s.e.")
        vv = np.geomspace(v_all.min() * 0.8, v_all.max() * 1.2, 200)
        ax.plot(vv, vv / d_mm, ":", color="C2", label="v / d")
        for name, col, ls in (("broken", "C3", "-"), ("crossover", "C1", "--")):
            fit = fits.get(preset, {}).get(name)
            if fit and np.all(np.isfinite(fit["params"])):
                lam, fs = fit["params"]
                ax.plot(vv, RL.law(name, vv, d_mm, fit["params"]), ls, color=col,
                        label=f"{name}: lambda = {lam:.3g} d, f_s = {fs:.3g} Hz "
                              f"(delta AIC {fit['delta_aic']:.3g})")
                arrays[f"{preset}/{name}_hz"] = RL.law(name, vv, d_mm, fit["params"])
        for s in ss:
            ax.annotate(f"{s['n_periodic']}/{s['n']}", (s["velocity_mm_s"], 0.02),
                        xycoords=("data", "axes fraction"), fontsize=7, ha="center", color="C0")
        ax.set_xscale("log"); ax.set_yscale("log")
        ax.set_xlabel("cover velocity v [mm/s]"); ax.set_ylabel("peak centroid f [Hz]")
        ax.set_title(f"{preset}, candidate: largest {rule}; significant / packings at the "
                     "bottom", fontsize=9)
        ax.legend(fontsize=7)
        lam_p = vp / (fp * d_mm)
        bx.plot(vp, lam_p, ".", color="0.6")
        lm = np.array([s["period_d_mean"] for s in ss if s["n_periodic"]])
        le = np.array([s["period_d_se"] for s in ss if s["n_periodic"]])
        bx.errorbar(vm, lm, yerr=np.nan_to_num(le), fmt="o", color="k", capsize=3)
        bx.set_xscale("log"); bx.set_yscale("log")
        bx.set_xlabel("cover velocity v [mm/s]"); bx.set_ylabel("spatial period v / f [d]")
        bx.axhline(1.0, ls=":", color="C2")
        arrays.update({f"{preset}/v_mm_s": vp, f"{preset}/f_hz": fp,
                       f"{preset}/v_mean_mm_s": vm, f"{preset}/f_mean_hz": fm,
                       f"{preset}/f_se_hz": fe, f"{preset}/period_d": lam_p,
                       f"{preset}/v_line_mm_s": vv})
    fig.tight_layout()
    stem = "fig_rate_scan" + ("" if rule == "ordinate" else f"_{rule}")
    png = out / f"{stem}.png"
    fig.savefig(png, dpi=120)
    plt.close(fig)
    with h5py.File(out / f"{stem}.h5", "w") as h:
        for k, a in arrays.items():
            h[k] = np.asarray(a, np.float64)
            h[k].attrs["unit"] = ("mm/s" if "v_" in k else "d" if "period" in k else "Hz")
    return png


def spectra_figure(spectra, summary, out: Path):
    import matplotlib.pyplot as plt
    presets = sorted({p for p, *_ in spectra})
    fig, axes = plt.subplots(1, max(1, len(presets)), figsize=(6 * max(1, len(presets)), 7),
                             squeeze=False)
    if not presets:
        axes[0, 0].text(0.5, 0.5, "no record of 64 samples or more", ha="center")
    for ax, preset in zip(axes[0], presets):
        vs = sorted({v for p, v, *_ in spectra if p == preset})
        for j, v in enumerate(vs):
            ss = [(f, s) for p, vv, f, s in spectra if p == preset and vv == v]
            # Records of one rate share a frequency grid unless one stopped
            # early: average those of the commonest length only.
            lens = [len(f) for f, _ in ss]
            n = max(set(lens), key=lens.count)
            ss = [(f, s) for f, s in ss if len(f) == n]
            f = ss[0][0]
            mean = np.mean([s for _, s in ss], axis=0)
            ax.plot(f[1:], mean[1:] * 10.0 ** j, lw=0.7, color=f"C{j % 10}")
            ax.text(f[-1] * 1.05, 10.0 ** j, f"{v:g}", fontsize=7)
            row = [s for s in summary if s["preset"] == preset and s["velocity_mm_s"] == v]
            if row and row[0]["n_periodic"]:
                ax.plot([row[0]["centroid_mean_hz"]], [3 * 10.0 ** j], "v", color="k", ms=4)
        ax.set_xscale("log"); ax.set_yscale("log")
        ax.set_xlabel("f [Hz]")
        ax.set_ylabel("multitaper S / local background, shifted by 10x per rate (mm/s at right)")
        ax.set_title(f"{preset}: mean over packings; triangles: mean centroid")
    fig.tight_layout()
    png = out / "fig_rate_spectra.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def table(summary, fits):
    lines = ["| preset | v (mm/s) | significant / packings | f centroid (Hz), mean +- s.e. | "
             "v/f (d), mean +- s.e. | median Q (resolved) | verdicts (calibrated; the default "
             "rule's spectral verdict) |",
             "| --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    g = lambda x: "-" if x is None or not np.isfinite(x) else f"{x:.4g}"
    for s in sorted(summary, key=lambda s: (s["preset"], s["velocity_mm_s"])):
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(s["kinds"].items()))
        lines.append(f"| {s['preset']} | {s['velocity_mm_s']:g} | {s['n_periodic']} / {s['n']} | "
                     f"{g(s['centroid_mean_hz'])} +- {g(s['centroid_se_hz'])} | "
                     f"{g(s['period_d_mean'])} +- {g(s['period_d_se'])} | {g(s['q_median'])} | "
                     f"{kinds} |")
    lines += ["", "| preset | law | n | parameters (Jacobian s.e.; bootstrap 16-84 %) | v_c (mm/s) "
              "| delta AIC |", "| --- | --- | ---: | --- | --- | ---: |"]
    for preset, fs in fits.items():
        for name, fit in fs.items():
            ps = "; ".join(
                f"{nm} = {g(p)} +- {g(e)}" + (f" [{g(lo)}, {g(hi)}]" if "boot_lo" in fit else "")
                for nm, p, e, lo, hi in zip(fit["names"], fit["params"], fit["se"],
                                            fit.get("boot_lo", fit["params"]),
                                            fit.get("boot_hi", fit["params"])))
            vc = (f"{g(fit['v_c_mm_s'])}" + (f" [{g(fit['v_c_boot'][0])}, {g(fit['v_c_boot'][1])}]"
                                             if "v_c_boot" in fit else "")
                  if "v_c_mm_s" in fit else "-")
            lines.append(f"| {preset} | {name} | {fit['n']} | {ps} | {vc} | "
                         f"{g(fit.get('delta_aic'))} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("files", nargs="*")
    ap.add_argument("--quick", action="store_true", help="a small sweep of its own (tests)")
    ap.add_argument("--surrogates", type=int, default=19)
    a = ap.parse_args(argv)
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    files = list(a.files)
    if a.quick:
        q = out / "quick.h5"
        jg.run_sweep(["small"], [8.0, 30.0], seeds=[0, 1], duration=0.02, warmup=0.005,
                     out=str(q), overwrite=True, progress=False, verbose=False)
        files = [str(q)]
    if not files:
        raise SystemExit("rate_scan: give sweep files, or --quick")
    rows, spectra = RL.peak_rows(files, surrogates=a.surrogates)
    res = dict(files=files, surrogates=a.surrogates, rows=rows, rules={})
    pngs = []
    for rule in RL.RULES:
        rr = RL.by_rule(rows, rule)
        summary = RL.rate_summary(rr)
        fits = fits_of(rr, summary)
        res["rules"][rule] = dict(summary=summary, fits=fits)
        pngs.append(figure(summary, rr, fits, out, rule))
        print(f"## peak test: the candidate is the largest {rule}\n")
        print(table(summary, fits) + "\n")
        if rule == "ordinate":
            res.update(summary=summary, fits=fits)
            pngs.append(spectra_figure(spectra, summary, out))
    res["analysis_wall_s"] = time.time() - t0
    (out / "rate_scan.json").write_text(json.dumps(RL.json_safe(res), indent=1, allow_nan=False))
    for p in pngs + [out / "rate_scan.json"]:
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
