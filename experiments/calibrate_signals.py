"""Recovery of K and gamma from signals alone (docs/calibration.md, section 6).

Makes the synthetic truth with the ordinary driver (a sweep of the small
cell at 4, 12 and 24 mm/s, packing seed 7, which no calibrator replica
uses), strips the file to /signals and /systems, and calibrates from four
starts off by 2x in each parameter with each method. Writes
``OUT/signals_recovery.json`` (every result, with the command) and one
history file per run.

    python experiments/calibrate_signals.py --out docs/calibration [--methods surrogate,eki]
    python experiments/calibrate_signals.py --quick --out /tmp/cs      # one start, short
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

TRUE = {"K": 310500.0, "gamma": 121.24}
STARTS = [(2.0, 2.0), (0.5, 0.5), (2.0, 0.5), (0.5, 2.0)]


def make_truth(out: Path, *, duration, warmup, velocities, seed=7, repeats=1):
    """The truth: one ordinary run of every velocity x ``repeats`` packing
    seeds (seed, seed + 1, ...: none of them a calibrator's), stripped."""
    from jaxgran.calibration import targets as measured
    from jaxgran.engine import packing
    from jaxgran.engine import system as Sy
    from jaxgran.engine.api import run
    full, stripped = out / "signals_truth.h5", out / "signals_target.h5"
    if not stripped.exists():
        specs = [Sy.make_spec("small", [(k, v) for k, v in TRUE.items()] +
                              [("cover_velocity", v / 10.0)]) for v in velocities
                 for _ in range(repeats)]
        seeds = [seed + j for _ in velocities for j in range(repeats)]
        t0 = time.time()
        run(packing.build_from_specs(specs, seeds), duration=duration, warmup=warmup,
            out=str(full), overwrite=True, progress=False, verbose=False)
        print(f"truth: {time.time() - t0:.1f} s", flush=True)
        measured.strip_to_signals(full, stripped)
        full.unlink()
    return stripped


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--methods", default="surrogate,eki")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--starts", default="0,1,2,3",
                    help="which of the four starts (2K,2g), (K/2,g/2), (2K,g/2), (K/2,2g)")
    ap.add_argument("--window", default=None, metavar="T0,T1",
                    help="use only the target's records with T0 <= time <= T1 (s)")
    ap.add_argument("--duration", type=float, default=1.0,
                    help="s of records of the truth (after its warm-up)")
    ap.add_argument("--repeats", type=int, default=1,
                    help="records per velocity in the truth (packing seeds 7, 8, ...)")
    ap.add_argument("--replicas", type=int, default=3, help="calibrator packings per point")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--scan-gamma", action="store_true",
                    help="no fit: the statistics along gamma (gamma*/2 .. 2 gamma*, 7 points) at "
                         "K*, on packings settled at the truth, against the (windowed) target")
    ap.add_argument("--reanalyze", action="store_true",
                    help="recompute every run's estimate and uncertainty from its history file "
                         "with this version's fit_signals.final_estimate (no simulation)")
    ap.add_argument("--table", action="store_true",
                    help="print OUT/signals_recovery.json as the markdown table of "
                         "docs/calibration.md (with OUT/profile/profile_TAG.json where present)")
    a = ap.parse_args(argv)
    from jaxgran.calibration import signals as F
    from jaxgran.calibration import targets as measured
    out = Path(a.out)
    if a.reanalyze:
        return reanalyze(out, F)
    if a.table:
        return table(out)
    out.mkdir(parents=True, exist_ok=True)
    vel = (4.0, 12.0, 24.0)
    dur, warm = (0.15, 0.03) if a.quick else (a.duration, 0.05)
    target = measured.read_target(str(make_truth(out, duration=dur, warmup=warm, velocities=vel,
                                                 repeats=a.repeats)))
    if a.window:
        target = target.window(*(float(x) for x in a.window.split(",")))
    if a.scan_gamma:
        return scan_gamma(out, target, F, argv)
    starts = STARTS[2:3] if a.quick else [STARTS[int(i)] for i in a.starts.split(",")]
    path = out / "signals_recovery.json"
    runs = json.loads(path.read_text())["runs"] if path.exists() and not a.quick else []
    done = {r["tag"] for r in runs}
    for method in a.methods.split(","):
        for fK, fg in starts:
            init = {"K": fK * TRUE["K"], "gamma": fg * TRUE["gamma"]}
            tag = f"{method}_K{fK:g}_g{fg:g}"
            if tag in done:
                continue
            res = F.fit(target, preset="small", init=init, true=TRUE,
                        config=F.FitConfig(method=method, replicas=a.replicas,
                                           iterations=4 if a.quick else a.iterations),
                        progress=sys.stderr.isatty())
            F.save_history(out / f"history_signals_{tag}.h5", res)
            info = res.as_json()
            info["tag"] = tag
            # Another process may be fitting other starts into the same file
            # (--starts 0,1 and --starts 2,3 side by side): merge by tag.
            if path.exists() and not a.quick:
                runs = [r for r in json.loads(path.read_text())["runs"] if r["tag"] != tag]
            runs.append(info)
            print(tag, json.dumps({k: info[k] for k in ("estimate", "uncertainty",
                                                        "relative_error", "true_inside_2sd",
                                                        "identifiable", "wall_s")}), flush=True)
            path.write_text(json.dumps(dict(command="python experiments/calibrate_signals.py " +
                                            " ".join(argv if argv is not None else sys.argv[1:]),
                                            true=TRUE, velocities_mm_s=vel,
                                            target_seconds=dur, target_warmup=warm,
                                            target_repeats=a.repeats, replicas=a.replicas,
                                            window=a.window, runs=runs), indent=1,
                                       default=float))
    print(f"wrote {path}")


def scan_gamma(out: Path, target, F, argv, *, evaluations: int = 6):
    """Is gamma identifiable from these statistics at all? One batch: 7
    values of gamma at K*, 3 velocities, 2 packings, all settled at the
    truth; the statistics averaged over ``evaluations`` continued
    evaluations, and set against the target's with the target's error."""
    import numpy as np
    grid = TRUE["gamma"] * np.exp(np.linspace(np.log(0.5), np.log(2.0), 7))
    pts = np.log(np.stack([np.full(7, TRUE["K"]), grid], 1))
    t0 = time.time()
    pop = F.Population("small", target.rates, ("K", "gamma"), pts, replicas=2,
                       overrides=[("K", TRUE["K"]), ("gamma", TRUE["gamma"])],
                       measure_seconds=0.03, warmup_seconds=0.05)
    rows = []
    for _ in range(evaluations):
        memb, _, ok = pop.evaluate(pts)
        rows.append(memb)
    stats = F.DEFAULT_STATISTICS
    tm, tse, _ = target.statistics(stats, 0.01)
    res = {}
    for k in stats:
        v = np.stack([r[k] for r in rows])                    # [E, P, R, M]
        mean = v.mean((0, 3))
        # error of the mean: spread of the per-packing means over 2 packings
        # and of the evaluations (conservative: the larger)
        se = np.fmax(v.mean(0).std(-1, ddof=1) / np.sqrt(2),
                     v.mean(3).std(0, ddof=1) / np.sqrt(evaluations))
        res[k] = dict(mean=mean.tolist(), se=se.tolist(), target=tm[k].tolist(),
                      target_se=tse[k].tolist(),
                      z_vs_target=((mean - tm[k]) / np.sqrt(se ** 2 + tse[k] ** 2)).tolist())
    d = dict(command="python experiments/calibrate_signals.py " + " ".join(argv or sys.argv[1:]),
             gamma=grid.tolist(), K=TRUE["K"], velocities_mm_s=target.rates.tolist(),
             evaluations=evaluations, seconds=time.time() - t0, statistics=res)
    path = out / "signals_scan_gamma.json"
    path.write_text(json.dumps(d, indent=1, default=float))
    print(f"wrote {path} ({d['seconds']:.0f} s)")


def table(out: Path):
    """The study's rows as docs/calibration.md prints them. A run whose
    profile check was rerun afterwards (experiments/profile_check.py) shows
    that check's interval and verdict, flagged 'post hoc'."""
    d = json.loads((out / "signals_recovery.json").read_text())
    fmt = lambda x: "open" if x is None else f"{x:.4g}"
    print("| start | K | K error | K 2-sd interval | K truth inside | gamma | gamma error | "
          "gamma 2-sd interval | gamma truth inside | identifiable | Birge | wall | profile check |")
    print("| --- | ---: | ---: | --- | --- | ---: | ---: | --- | --- | --- | ---: | ---: | --- |")
    for r in d["runs"]:
        how = "in the fit"
        prof = out / "profile" / f"profile_{r['tag'].split('_', 1)[1]}.json"
        if prof.exists():
            r = dict(r, **{k: v for k, v in json.loads(prof.read_text()).items()
                           if k in ("interval_2sd", "identifiable", "true_inside_2sd",
                                    "uncertainty")})
            how = "post hoc"
        cells = [r["tag"].split("_", 1)[1]]
        for k in ("K", "gamma"):
            lo, hi = r["interval_2sd"][k]
            cells += [f"{r['estimate'][k]:.4g}", f"{100 * r['relative_error'][k]:+.1f} %",
                      f"{fmt(lo)} - {fmt(hi)}", "yes" if r["true_inside_2sd"][k] else "no"]
        ids = [k for k in ("K", "gamma") if r["identifiable"][k]]
        cells += [", ".join(ids) or "-", f"{r['birge_ratio']:.2f}", f"{r['wall_s']:.0f} s", how]
        print("| " + " | ".join(cells) + " |")


def reanalyze(out: Path, F):
    """Histories written before the rows' scalars were stored lack them; they
    are the fit's defaults for these runs: the target's shortest record, the
    measured 354 records of 8.48e-5 s, the last 5 iterations of 472 records
    each, the box of a factor 8 around the start."""
    import math
    import numpy as np
    path = out / "signals_recovery.json"
    d = json.loads(path.read_text())
    from jaxgran.calibration import targets as measured
    t = measured.read_target(str(out / "signals_target.h5"))
    ts = t.record_seconds()
    dt_rec = 20 * 4.240314776518928e-06
    for r in d["runs"]:
        init = np.log([r["initial"][k] for k in r["params"]])
        fill = dict(target_seconds=ts, member_seconds=354 * dt_rec, span_seconds=5 * 472 * dt_rec,
                    lo=init - math.log(8.0), hi=init + math.log(8.0))
        info = F.reanalyze(out / f"history_signals_{r['tag']}.h5", **fill)
        r.update({k: info[k] for k in ("estimate", "uncertainty", "interval_2sd", "identifiable",
                                       "correlation", "birge_ratio", "jacobian_t", "recovered",
                                       "relative_error", "true_inside_2sd")})
        r["reanalyzed"] = True
    path.write_text(json.dumps(d, indent=1, default=float))
    print(f"rewrote {path}")


if __name__ == "__main__":
    main()
