"""The structure claims at equal strain: layering, shear band and velocity
profiles compared at the same cover travel, over packings (issue 29).

    python experiments/equal_strain.py OUT_DIR [--rates 0.2,1,8,30,120]
        [--seeds 0,1,2] [--travel 10] [--windows 0,2,5,10] [--preset paper-720-spring]
        [--quick]

In the reproduction's sweeps every rate ran the same time, so the cover
travelled 0.36 d at 0.2 mm/s and 219 d at 120 mm/s: claim 3's "rate" was
confounded with strain. Here every rate starts from its settled packings
at rest (no warm-up) and runs through the start-up ramp (``ramp_time``,
in which the cover accelerates to v and travels v t_r / 2: 3 d at 120
mm/s, 0.005 d at 0.2 mm/s) and then until the cover has travelled
``--travel`` d more at its full speed, saving a frame every 1 % of that
travel (positions, velocities). Travel is counted from the end of the
ramp, and the frames of the ramp are left out, so that every window is
sheared at the rate it is labelled with. The frames are then grouped by
that travel into the windows ``--windows`` (in d, each window
``[lo, hi)``, the last one closed),
and each window's structure is measured as ``jaxgran analyze`` measures a
record's (:func:`jaxgran.analysis.report.structure`: layering height, shear-band
width, backward fractions; the mean v_x / v profile). Per rate and
window: the mean and s.e. over the packings. Writes ``equal_strain.json``,
``fig_equal_strain.png`` (the numbers against travel, one line per rate;
the mean velocity profiles of the last window) and the table.
``--quick``: the small cell at 120 mm/s with a 0.5 ms ramp, 0.2 d (the tests).
"""

from __future__ import annotations

import argparse
import json
import math
import time
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np

import jaxgran as jg
from jaxgran.analysis import rate_law as RL
from jaxgran.engine import system as S
from jaxgran.engine import sweep as SW
from jaxgran.engine.options import sweep_options
from jaxgran.analysis.report import structure

NUMBERS = ("layering_height_d", "n_layers", "shear_band_width_d", "backward_fraction_bottom",
           "backward_fraction_bulk")


def travel_of(t, v, ramp):
    """The cover's travel at times ``t`` (the closed form of drive.cover_motion)."""
    t = np.asarray(t, np.float64)
    if ramp <= 0:
        return v * t
    return v * np.where(t < ramp, 0.5 * t * t / ramp, t - 0.5 * ramp)


def after_ramp(t, v, ramp):
    """The travel since the end of the ramp (negative during it)."""
    return travel_of(t, v, ramp) - 0.5 * v * ramp


def in_window(x, lo, hi, last=False):
    """Travel ``x`` in ``[lo, hi)`` (``[lo, hi]`` for the last window, with
    a rounding margin of 1e-9 d)."""
    x = np.asarray(x)
    return (x >= lo - 1e-9) & ((x <= hi + 1e-9) if last else (x < hi - 1e-9))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("--preset", default="paper-720-spring")
    ap.add_argument("--rates", default="0.2,1,8,30,120")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--travel", type=float, default=10.0, help="cover travel to reach, in d")
    ap.add_argument("--windows", default="0,2,5,10", help="window edges of travel, in d")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    preset, rates = a.preset, [float(v) for v in a.rates.split(",")]
    seeds = [int(s) for s in a.seeds.split(",")]
    travel, edges = a.travel, [float(x) for x in a.windows.split(",")]
    if a.quick:
        preset, rates, seeds, travel, edges = "small", [120.0], [0, 1], 0.2, [0.0, 0.1, 0.2]
    extra = ["ramp_time=0.0005"] if a.quick else []
    rows, profiles, walls = [], {}, {}
    for v in rates:
        spec = S.make_spec(preset, [f"cover_velocity={v / 10.0!r}"] + extra)
        d = spec["d"]
        # The ramp, then the travel at full speed.
        ramp = spec["ramp_time"]
        vc = v / 10.0
        T = ramp + travel * d / vc
        path = out / f"v{v:g}.h5"
        t0 = time.perf_counter()
        res = SW.run_specs([spec] * len(seeds), seeds, sweep_options(
            duration=T, warmup=0.0, out=str(path), overwrite=True, chunk_steps=2000,
            progress=False, verbose=False,
            save=jg.Save(every=travel * d / vc / 100.0, fields=("pos", "vel"))))
        walls[f"{v:g}"] = time.perf_counter() - t0
        snaps = res.snapshots
        cover_y = np.asarray(res.signals["cover_height"], np.float64)
        for k, seed in enumerate(seeds):
            tt = np.asarray(snaps["time"][k], np.float64)
            x = np.where(tt >= ramp * (1 - 1e-9), after_ramp(tt, vc, ramp) / d, -np.inf)
            pos, vel = np.asarray(snaps["pos"][k]), np.asarray(snaps["vel"][k])
            mask = np.arange(pos.shape[1]) < spec["N"]
            y_max = float(np.nanmax(pos[..., 1])) + d
            blade_top = float(np.nanmean(cover_y[k])) - spec["h"]
            for j, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
                last = j == len(edges) - 2
                sel = in_window(x, lo, hi, last) & np.isfinite(pos[:, :, 1]).all(1)
                if sel.sum() < 2:
                    continue
                nums, prof = structure(pos[sel], vel[sel], mask, d, y_max, vc, blade_top)
                rows.append(dict(velocity_mm_s=v, seed=seed, window_d=[lo, hi],
                                 n_frames=int(sel.sum()), **nums))
                profiles.setdefault((v, lo, hi), []).append(
                    (prof["velocity_centres_d"], prof["vx_mean"] / vc))
    summary = []
    for v in rates:
        for lo, hi in zip(edges[:-1], edges[1:]):
            rs = [r for r in rows if r["velocity_mm_s"] == v and r["window_d"] == [lo, hi]]
            if not rs:
                continue
            s = dict(velocity_mm_s=v, window_d=[lo, hi], n=len(rs))
            for k in NUMBERS:
                x = np.array([r[k] for r in rs], np.float64)
                ok = np.isfinite(x)
                s[k] = float(x[ok].mean()) if ok.any() else float("nan")
                s[k + "_se"] = float(x[ok].std(ddof=1) / math.sqrt(ok.sum())) if ok.sum() > 1 \
                    else float("nan")
                s[k + "_n"] = int(ok.sum())
            summary.append(s)
    res = dict(preset=preset, rates=rates, seeds=seeds, travel_d=travel, windows_d=edges,
               wall_s=walls, rows=rows, summary=summary,
               date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    (out / "equal_strain.json").write_text(json.dumps(RL.json_safe(res), indent=1,
                                                      allow_nan=False))
    _figure(summary, profiles, rates, edges, out)
    g = lambda x: "-" if not np.isfinite(x) else f"{x:.4g}"
    print("| v (mm/s) | travel window (d) | packings | layering height (d) | shear band (d) "
          "| backward fraction, bottom | backward fraction, bulk |")
    print("| ---: | --- | ---: | ---: | ---: | ---: | ---: |")
    for s in summary:
        cell = lambda k: f"{g(s[k])} +- {g(s[k + '_se'])}" + (
            f" ({s[k + '_n']} of {s['n']})" if s[k + "_n"] < s["n"] else "")
        print(f"| {s['velocity_mm_s']:g} | {s['window_d'][0]:g}-{s['window_d'][1]:g} | {s['n']} | "
              f"{cell('layering_height_d')} | {cell('shear_band_width_d')} | "
              f"{cell('backward_fraction_bottom')} | {cell('backward_fraction_bulk')} |")
    print(f"wrote {out / 'equal_strain.json'}")
    return res


def _figure(summary, profiles, rates, edges, out):
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 4, figsize=(17, 4))
    for j, v in enumerate(rates):
        ss = [s for s in summary if s["velocity_mm_s"] == v]
        mid = [0.5 * sum(s["window_d"]) for s in ss]
        for ax, k in zip(axes[:3], ("layering_height_d", "shear_band_width_d",
                                    "backward_fraction_bottom")):
            ax.errorbar(mid, [s[k] for s in ss], yerr=np.nan_to_num([s[k + "_se"] for s in ss]),
                        fmt="o-", color=f"C{j}", capsize=3, label=f"{v:g} mm/s")
        last = profiles.get((v, edges[-2], edges[-1]), [])
        if last:
            n = min(len(c) for c, _ in last)
            c = last[0][0][:n]
            with warnings.catch_warnings():       # bins above the pile are empty
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean([p[:n] for _, p in last], axis=0)
            axes[3].plot(mean, c, color=f"C{j}", label=f"{v:g} mm/s")
    for ax, lab in zip(axes[:3], ("layering height [d]", "shear band 10-90 % [d]",
                                  "backward fraction below 5 d")):
        ax.set_xlabel("cover travel, window centre [d]"); ax.set_ylabel(lab)
        ax.legend(fontsize=7)
    axes[3].set_xlabel(f"<v_x> / v, travel {edges[-2]:g}-{edges[-1]:g} d")
    axes[3].set_ylabel("height [d]")
    axes[3].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig_equal_strain.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
