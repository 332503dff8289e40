"""Speed of `jaxgran sweep` as users run it (docs/performance.md, section 9.1).

    python benchmarks/sweep_speed.py --out docs/performance/sweep_speed.json [--quick]

Each configuration runs three times from the command line: once untimed
(to fill the compilation and packing caches), then with ``--duration``
SHORT and LONG (``--warmup 0.005``, default chunks, snapshots and HDF5
output, packings cached); the difference of the two wall times is the cost
of the extra records without start-up, settling or compilation. Real
particle-steps count the real disks, not padded slots:

    rate = sum_b N_b * (records_LONG - records_SHORT) * record_every / (wall_LONG - wall_SHORT)

with the record counts read from the two files. Beside it, the benchmark's
figure for the same systems (``benchmark_rate``: the same batches advanced
in-process by the driver's Runner, no output) at the start of shear, and
over the same stretch of the run as the sweep's difference, and the ratios. The configurations are the
one-box sweeps, the mixed paper-720 + paper-1080 sweep (reading C1),
cohesionless and with cohesion, and the default presets (reading C3, what
``jaxgran sweep`` runs without ``--presets``), each grouped by disk count
(the default) and as one padded batch (``--pad``), alternating so that slow
phases of the machine hit both.
``--quick``: the small cell, two velocities, tiny durations (a smoke test of
the script; its rates mean nothing).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

V8 = "0.2,1,2,4,8,16,30,60"
V16 = ",".join(f"{v:.4g}" for v in np.geomspace(0.2, 30, 16))
FULL = [
    ("paper-720, K=0, 16 velocities", ["--presets", "paper-720", "--set", "K=0",
                                       "--velocities", V16]),
    ("paper-720 + paper-1080, K=0, grouped", ["--presets", "paper-720,paper-1080", "--set", "K=0",
                                              "--velocities", V8]),
    ("paper-720 + paper-1080, K=0, padded", ["--presets", "paper-720,paper-1080", "--set", "K=0",
                                             "--velocities", V8, "--pad"]),
    ("paper-720 + paper-1080, cohesion, grouped", ["--presets", "paper-720,paper-1080",
                                                   "--velocities", V8]),
    ("paper-720 + paper-1080, cohesion, padded", ["--presets", "paper-720,paper-1080",
                                                  "--velocities", V8, "--pad"]),
    # What `jaxgran sweep` runs without --presets: the default reading C3
    # (paper-720-spring + paper-1080-spring, cohesion on; docs/model.md).
    ("default presets (C3, cohesion), grouped", ["--velocities", V8]),
    ("default presets (C3, cohesion), padded", ["--velocities", V8, "--pad"]),
]
QUICK = [("small, 2 velocities, grouped", ["--presets", "small", "--velocities", "8,120"])]


def timed_sweep(args, out, duration, warmup):
    cmd = ["jaxgran", "sweep", *args, "--duration", repr(duration), "--warmup", repr(warmup),
           "--out", str(out), "--overwrite", "--quiet"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    with h5py.File(out, "r") as f:
        records = int(f["signals/time"].shape[1])
        n = [int(x) for x in f["systems/N"][()]]
        rec_every = int(f.attrs["record_every"])
    return dict(command=" ".join(cmd), wall_s=wall, records=records, N=n, record_every=rec_every)


def benchmark_rate(cfg, chunk_steps=2000, repeat=2, window=None):
    """The benchmark's figure for the same systems: each batch of the
    sweep (one per disk count, or one padded batch with --pad) advanced by
    the driver's Runner in-process, compiled and run once, then timed over
    ``repeat`` chunks of ``chunk_steps`` steps, no output; real
    particle-steps over the summed time of the batches.

    ``window = (t0, t1)`` (s): instead, advanced untimed to t0 and timed
    from there to t1, in chunks of ``chunk_steps`` -- the stretch of the run
    that the sweep's difference of two durations times (the rebuild
    frequency, and stopped members, change along a run)."""
    from jaxgran.engine import sweep as SW     # first: it quiets jaxlib's cache-load log
    from jaxgran.engine import packing
    from jaxgran.engine import system as S
    from jaxgran.engine.runner import Runner
    import jax
    from jaxgran.model.params import DEFAULT_PRESETS
    opts = dict(zip(cfg[0::2], cfg[1::2]))
    presets = opts.get("--presets", ",".join(DEFAULT_PRESETS)).split(",")
    vels = [float(v) for v in opts["--velocities"].split(",")]
    ov = [opts["--set"]] if "--set" in opts else []
    specs = [S.make_spec(p, ov + [f"cover_velocity={v / 10.0!r}"]) for p, v in SW.grid(presets, vels)]
    groups = [list(range(len(specs)))] if "--pad" in cfg else SW.size_groups(specs)
    total_t, total_ps = 0.0, 0.0
    for g in groups:
        system = packing.build_from_specs([specs[i] for i in g], [0] * len(g), verbose=False, batched=True)
        # keep_going: a member that fails (a rescaled preset with cohesion at
        # 60 mm/s can) is stopped and refilled, as in the sweep.
        runner = Runner(system, verbose=False, keep_going=True)
        n_rec = max(1, chunk_steps // system.config.record_every)
        n_rec = -(-n_rec // runner.records_multiple) * runner.records_multiple
        steps_chunk = n_rec * system.config.record_every
        dt = max(specs[i]["dt"] for i in g)
        n_untimed, n_timed = 1, repeat
        if window is not None:
            n_untimed = max(1, round(window[0] / dt / steps_chunk))
            n_timed = max(1, round((window[1] - window[0]) / dt / steps_chunk))
        for _ in range(n_untimed):
            runner.chunk(n_rec)
        jax.block_until_ready(system.state.pos)
        for _ in range(n_timed):
            t0 = time.perf_counter()
            runner.chunk(n_rec)
            jax.block_until_ready(system.state.pos)
            total_t += time.perf_counter() - t0
            total_ps += sum(specs[i]["N"] for i in g) * n_rec * system.config.record_every
    return total_ps / total_t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--quick", action="store_true", help="small cell, tiny durations")
    ap.add_argument("--short", type=float, default=0.02, help="first duration, s (default 0.02)")
    ap.add_argument("--long", type=float, default=0.06, help="second duration, s (default 0.06)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="rounds over all configurations (default 1)")
    ap.add_argument("--only", default="",
                    help="semicolon-separated parts of the labels of the configurations to run "
                         "(default: all)")
    args = ap.parse_args(argv)
    configs, warmup = (QUICK, 0.0005) if args.quick else (FULL, 0.005)
    if args.only:
        keys = [k.strip() for k in args.only.split(";") if k.strip()]
        configs = [c for c in configs if any(k in c[0] for k in keys)]
        if not configs:
            ap.error(f"--only {args.only!r} matches no configuration; labels: "
                     + "; ".join(c[0] for c in (QUICK if args.quick else FULL)))
    short, long_ = (0.0005, 0.001) if args.quick else (args.short, args.long)
    meta = dict(date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), quick=args.quick,
                python=sys.version.split()[0], command="python benchmarks/sweep_speed.py "
                + " ".join(argv if argv is not None else sys.argv[1:]))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def best(rows):
        """Per configuration, over its rounds: the shortest wall time of each
        duration and the benchmark's highest rate (the least disturbed
        measurements of a noisy machine, docs/performance.md 9.2)."""
        out = []
        for label in dict.fromkeys(r["label"] for r in rows):
            rs = [r for r in rows if r["label"] == label]
            ws = min(r["short"]["wall_s"] for r in rs)
            wl = min(r["long"]["wall_s"] for r in rs)
            rate = sum(rs[0]["disks"]) * rs[0]["extra_steps"] / (wl - ws)
            bench = max(r["benchmark_particle_steps_per_s"] for r in rs)
            same = max(r["same_window_particle_steps_per_s"] for r in rs)
            out.append(dict(label=label, rounds=len(rs), best_short_wall_s=ws,
                            best_long_wall_s=wl, real_particle_steps_per_s=rate,
                            benchmark_particle_steps_per_s=bench, sweep_over_benchmark=rate / bench,
                            same_window_particle_steps_per_s=same,
                            sweep_over_same_window=rate / same))
        return out

    def write(rows):
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps(dict(meta=meta, rows=rows, best_of_rounds=best(rows)), indent=1))
        tmp.replace(out)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rnd in range(args.repeat):
            for label, cfg in configs:
                # Untimed first run: fills the persistent compilation cache
                # and the packing cache, so both timed runs start alike.
                timed_sweep(cfg, Path(tmp) / "a.h5", short, warmup)
                a = timed_sweep(cfg, Path(tmp) / "a.h5", short, warmup)
                b = timed_sweep(cfg, Path(tmp) / "b.h5", long_, warmup)
                steps = (b["records"] - a["records"]) * b["record_every"]
                rate = sum(b["N"]) * steps / (b["wall_s"] - a["wall_s"])
                chunk = 200 if args.quick else 2000
                bench = benchmark_rate(cfg, chunk_steps=chunk)
                same = benchmark_rate(cfg, chunk_steps=chunk,
                                      window=(warmup + short, warmup + long_))
                rows.append(dict(label=label, round=rnd, systems=len(b["N"]), disks=b["N"],
                                 short=a, long=b, extra_steps=steps,
                                 real_particle_steps_per_s=rate,
                                 benchmark_particle_steps_per_s=bench,
                                 sweep_over_benchmark=rate / bench,
                                 same_window_particle_steps_per_s=same,
                                 sweep_over_same_window=rate / same))
                write(rows)             # after every row: a crash keeps what was measured
                print(f"{label} (round {rnd}): {a['wall_s']:.2f} / {b['wall_s']:.2f} s, "
                      f"{steps} steps more, {rate:.4g} real particle-steps/s; benchmark "
                      f"{bench:.4g} (start of shear), ratio {rate / bench:.3f}; {same:.4g} (same "
                      f"stretch of the run), ratio {rate / same:.3f}", flush=True)
    write(rows)
    for b in best(rows):
        print(f"{b['label']}, best of {b['rounds']}: {b['real_particle_steps_per_s']:.4g} against "
              f"{b['benchmark_particle_steps_per_s']:.4g} (start of shear), ratio "
              f"{b['sweep_over_benchmark']:.3f}; {b['same_window_particle_steps_per_s']:.4g} (same "
              f"stretch), ratio {b['sweep_over_same_window']:.3f}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
