"""What sets the characteristic frequency: controls per rate, with
replicates (issue 29).

    python experiments/controls.py OUT_DIR [--base SCAN_H5] [--rates 4,16,60]
        [--seeds 0,1,2] [--variants K0,K10,mass4,load4,Y0.25,Y4,Y16,g0.5,g2]
        [--preset paper-720-spring] [--quick]

Each variant reruns box 1 of the default reading at the given rates on the
given packings, with durations by rate (two blade passages, ``jaxgran
sweep --passages 2 --duration 0.36``, warm-up 0.04 s), as one sweep each
(``OUT_DIR/variant_<name>.h5``; a complete file is reused):

* ``K0`` (no cohesion), ``K10`` (bonds ten times stronger);
* ``mass4``: the cover four times heavier with its weight kept by an
  upward force (``cover_mass x 4``, ``cover_load = -3 M g``): inertia
  alone; ``load4``: four times the load on the same cover
  (``cover_load = 3 M g``): weight alone;
* ``Y0.25``, ``Y4``, ``Y16``: every contact that much stiffer, with its
  restitution kept (``Y x F``, ``gamma x sqrt(F)``; dt follows by itself);
* ``g0.5``, ``g2``: gravity halved, doubled (the disks' and the cover's
  weight with it).

The base is the rate scan's sweep of the same preset, rates and packings
(``--base``; it ran with the same protocol), or a run of its own. All
variants but ``load4`` settle their packings anew (each changes what the
packing is settled with; a positive load is put on the settled bed,
``jaxgran.engine.packing.settling_load``), so the packings of one seed differ
between variants, and the comparison is between means over packings, not
pairs (for ``load4`` this overstates the error a little). Only the
records whose peak is significant enter a mean: the means are
conditional on significance, and a variant that makes the peak weaker
than the 99 % test can see reports fewer packings, not a lower
frequency. Per variant and rate: the
significant peaks' mean log frequency over the packings and its s.e.;
the ratio to the base and the exponent ``d ln f / d ln F`` with their
errors; the stiffness and gravity exponents also as slopes over all their
levels with two significant records or more, stopped records counted but
not averaged (weighted by the inverse squared s.e. of each mean, the error
scaled by the Birge ratio where it exceeds 1). Writes ``controls.json``,
``fig_controls.png`` and the tables.
``--quick``: the small cell, one variant, tiny durations (the tests).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np

import jaxgran as jg
from jaxgran.io import hdf5 as jio
from jaxgran.model import params as P
from jaxgran.analysis import rate_law as RL


def variant_overrides(preset: str) -> dict:
    """name -> (what is varied, factor F, overrides)."""
    b = P.preset(preset)
    M, g = b["cover_mass"], b["gravity"]
    stiff = lambda F: ("stiffness", F, [f"Y={b['Y'] * F!r}", f"gamma={b['gamma'] * math.sqrt(F)!r}"])
    return {
        "K0": ("cohesion", 0.0, ["K=0.0"]),
        "K10": ("cohesion", 10.0, [f"K={b['K'] * 10!r}"]),
        "mass4": ("inertia", 4.0, [f"cover_mass={4 * M!r}", f"cover_load={-3 * M * g!r}"]),
        "load4": ("load", 4.0, [f"cover_load={3 * M * g!r}"]),
        "Y0.25": stiff(0.25), "Y4": stiff(4.0), "Y16": stiff(16.0),
        "g0.5": ("gravity", 0.5, [f"gravity={g * 0.5!r}"]),
        "g2": ("gravity", 2.0, [f"gravity={g * 2.0!r}"]),
    }


def run_variant(path: Path, preset, rates, seeds, overrides, *, duration, warmup, passages):
    if jio.is_complete(path):
        return None
    t0 = time.perf_counter()
    jg.run_sweep([preset], rates, seeds=seeds, overrides=overrides, duration=duration,
                 warmup=warmup, passages=passages, out=str(path), overwrite=not path.exists(),
                 resume=path.exists(), chunk_steps=2000, progress=False, verbose=False)
    return time.perf_counter() - t0


def log_mean(rows):
    """The mean log centroid over the significant records that ran their
    whole duration (:func:`jaxgran.analysis.rate_law.log_centroids`): a stopped
    record is shorter and ended in a failure, so it is counted
    (``stopped``), not averaged."""
    return RL.log_centroids([r for r in rows if not r.get("stopped")])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("--base", default=None, help="the rate scan's sweep file (same protocol)")
    ap.add_argument("--preset", default="paper-720-spring")
    ap.add_argument("--rates", default="4,16,60")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--variants", default="K0,K10,mass4,load4,Y0.25,Y4,Y16,g0.5,g2")
    ap.add_argument("--surrogates", type=int, default=19)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    preset, rates = a.preset, [float(v) for v in a.rates.split(",")]
    seeds = [int(s) for s in a.seeds.split(",")]
    names = [n for n in a.variants.split(",") if n]
    duration, warmup, passages = 0.36, 0.04, 2.0
    if a.quick:
        preset, rates, seeds, names = "small", [30.0], [0, 1], ["load4"]
        duration, warmup, passages = 0.004, 0.001, None
    table_v = variant_overrides(preset)
    bad = [n for n in names if n not in table_v]
    if bad:
        raise SystemExit(f"--variants: unknown {bad}; allowed: {', '.join(table_v)}")
    walls, files = {}, {}
    if a.base is None:
        files["base"] = out / "variant_base.h5"
        walls["base"] = run_variant(files["base"], preset, rates, seeds, [], duration=duration,
                                    warmup=warmup, passages=passages)
    else:
        files["base"] = Path(a.base)
    for n in names:
        files[n] = out / f"variant_{n}.h5"
        walls[n] = run_variant(files[n], preset, rates, seeds, table_v[n][2], duration=duration,
                               warmup=warmup, passages=passages)
        print(f"variant {n}: {walls[n] if walls[n] is not None else 'reused'} s", flush=True)
    rows = {}
    for n, path in files.items():
        rs, _ = RL.peak_rows([str(path)], surrogates=a.surrogates)
        rows[n] = [r for r in rs if r["preset"] == preset and r["seed"] in seeds
                   and any(math.isclose(r["velocity_mm_s"], v) for v in rates)]
    summary = []
    for n in files:
        what, F, ov = ("base", 1.0, []) if n == "base" else table_v[n]
        for v in rates:
            rs = [r for r in rows[n] if math.isclose(r["velocity_mm_s"], v)]
            base = [r for r in rows["base"] if math.isclose(r["velocity_mm_s"], v)]
            lm, lb = log_mean(rs), log_mean(base)
            s = dict(variant=n, varied=what, factor=F, overrides=ov, velocity_mm_s=v, n=len(rs),
                     stopped=[r["stopped"] for r in rs if r.get("stopped")],
                     kinds=[r.get("signal_kind") for r in rs],
                     mu_eff=[r.get("mu_eff") for r in rs],
                     slip_rate_hz=[r.get("slip_rate_hz") for r in rs], **lm)
            if n != "base" and lm["n_periodic"] and lb["n_periodic"]:
                d = lm["mean_log"] - lb["mean_log"]
                se = math.hypot(lm["se_log"], lb["se_log"])
                s.update(ratio=math.exp(d), ratio_se=math.exp(d) * se)
                if F > 0 and F != 1:
                    s.update(exponent=d / math.log(F), exponent_se=se / abs(math.log(F)))
            summary.append(s)
    slopes = {}
    for what in ("stiffness", "gravity"):
        for v in rates:
            pts = [s for s in summary if math.isclose(s["velocity_mm_s"], v)
                   and (s["varied"] == what or s["variant"] == "base") and s["n_periodic"] >= 2
                   and np.isfinite(s["se_log"])]
            # Two levels give an exponent without a check of the line
            # (dof 0); where the base has fewer than two significant records
            # (60 mm/s) the variants' own levels still give one.
            if len(pts) >= 2:
                x = np.log([s["factor"] for s in pts])
                y = np.array([s["mean_log"] for s in pts])
                w = 1.0 / np.array([s["se_log"] for s in pts]) ** 2
                X = np.stack([np.ones_like(x), x], 1)
                cov = np.linalg.inv(X.T @ (w[:, None] * X))
                beta = cov @ X.T @ (w * y)
                chi2 = float(np.sum(w * (y - X @ beta) ** 2))
                dof = len(pts) - 2
                # The weights come from 2-4 packings each: where the points
                # scatter more than they say, the error is scaled up by the
                # Birge ratio sqrt(chi2 / dof).
                birge = math.sqrt(chi2 / dof) if dof > 0 else float("nan")
                se = math.sqrt(cov[1, 1]) * (max(1.0, birge) if dof > 0 else 1.0)
                slopes[f"{what} at {v:g} mm/s"] = dict(
                    exponent=float(beta[1]), se=float(se), n_levels=len(pts),
                    factors=[s["factor"] for s in pts], chi2=chi2, dof=dof, birge=birge)
    res = dict(preset=preset, rates=rates, seeds=seeds, files={k: str(p) for k, p in files.items()},
               wall_s=walls, summary=summary, slopes=slopes, rows=rows,
               date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    (out / "controls.json").write_text(json.dumps(RL.json_safe(res), indent=1, allow_nan=False))
    g = lambda x: "-" if x is None or not np.isfinite(x) else f"{x:.4g}"
    print("| variant | v (mm/s) | significant / packings | geometric mean f (Hz) | ratio to base "
          "+- s.e. | exponent +- s.e. | stopped | calibrated verdicts |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | --- | --- |")
    for s in summary:
        ks = [str(k) for k in s["kinds"]]
        kinds = ", ".join(f"{k} {ks.count(k)}" for k in sorted(set(ks)))
        print(f"| {s['variant']} | {s['velocity_mm_s']:g} | {s['n_periodic']} / {s['n']} | "
              f"{g(s.get('geo_mean_hz'))} | {g(s.get('ratio'))} +- {g(s.get('ratio_se'))} | "
              f"{g(s.get('exponent'))} +- {g(s.get('exponent_se'))} | {len(s['stopped'])} | "
              f"{kinds} |")
    for k, sl in slopes.items():
        print(f"slope, {k}: {sl['exponent']:.4g} +- {sl['se']:.4g} over factors {sl['factors']} "
              f"(chi2 {sl['chi2']:.3g}, {sl['dof']} dof)")
    _figure(summary, out)
    print(f"wrote {out / 'controls.json'}")
    return res


def _figure(summary, out):
    import matplotlib.pyplot as plt
    groups = ["cohesion", "inertia", "load", "stiffness", "gravity"]
    fig, axes = plt.subplots(1, len(groups), figsize=(4 * len(groups), 3.8), squeeze=False)
    rates = sorted({s["velocity_mm_s"] for s in summary})
    for ax, what in zip(axes[0], groups):
        drawn = False
        for j, v in enumerate(rates):
            pts = [s for s in summary if s["velocity_mm_s"] == v and s["n_periodic"]
                   and (s["varied"] == what or s["variant"] == "base")]
            pts.sort(key=lambda s: s["factor"])
            x = [s["factor"] if s["factor"] > 0 else 0.1 for s in pts]
            y = [s["geo_mean_hz"] for s in pts]
            e = [s["geo_mean_hz"] * (s["se_log"] if np.isfinite(s["se_log"]) else 0) for s in pts]
            if pts:
                ax.errorbar(x, y, yerr=e, fmt="o-", color=f"C{j}", capsize=3,
                            label=f"{v:g} mm/s")
                drawn = True
        if drawn:
            ax.set_xscale("log"); ax.set_yscale("log")
            ax.legend(fontsize=7)
        ax.set_title(what + (" (K = 0 drawn at 0.1)" if what == "cohesion" else ""), fontsize=9)
        ax.set_xlabel("factor F"); ax.set_ylabel("peak centroid, geometric mean [Hz]")
    fig.tight_layout()
    fig.savefig(out / "fig_controls.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
