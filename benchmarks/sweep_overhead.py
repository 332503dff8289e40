"""Where a `jaxgran sweep`'s recording time goes: in the chunks the
benchmark times, or around them (docs/performance.md, section 9.3).

    python benchmarks/sweep_overhead.py --out docs/performance/sweep_overhead.json
        [--velocities 0.2,1,2,4,8,16,30,60] [--duration 0.1] [--presets A,B] [--quick]

Runs one `jaxgran sweep` in-process under cProfile (default presets, HDF5
output, default snapshots and checkpoints) and reports the cumulative time
of ``driver.Runner.record`` (the whole recording loop of every group:
chunks, frames, appends, checkpoints) and of ``driver.Runner.chunk`` (the
compiled advance with its checks and host transfers -- what
benchmarks/sweep_speed.py's in-process benchmark and compare_lammps.py
time; only the calls made by ``record``, and each batch's first call
includes loading its compiled program), and their difference, the sweep's
own cost per record. Unlike a
difference of two wall times this share does not move with the machine's
slow phases: both parts are timed in the same run. The fixed costs of a
sweep (start-up, settling or loading packings, compiling, the final merge)
are reported beside it. ``--quick``: the small cell, two velocities, tiny
duration (a smoke test).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import tempfile
import time
from pathlib import Path

FUNCS = {  # (file, function) -> key
    ("runner.py", "record"): "record_loop_s",
    ("runner.py", "chunk"): "chunks_s",
    ("hdf5.py", "append_signals"): "hdf5_signal_appends_s",
    ("hdf5.py", "append_frame"): "hdf5_frame_appends_s",
    ("hdf5.py", "save_checkpoint"): "checkpoints_s",
    ("packing.py", "build_from_specs"): "build_batches_s",
    ("sweep.py", "merge_results"): "merge_s",
    ("app.py", "main"): "command_s",
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--velocities", default="0.2,1,2,4,8,16,30,60")
    ap.add_argument("--presets", default=None, help="default: the sweep's default presets")
    ap.add_argument("--duration", type=float, default=0.1)
    ap.add_argument("--warmup", type=float, default=0.005)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    from jaxgran import cli
    args = ["--velocities", a.velocities, "--duration", repr(a.duration),
            "--warmup", repr(a.warmup)]
    if a.presets:
        args = ["--presets", a.presets] + args
    if a.quick:
        args = ["--presets", "small", "--velocities", "8,120", "--duration", "0.002",
                "--warmup", "0.0005"]
    with tempfile.TemporaryDirectory() as tmp:
        argv_sweep = ["sweep", *args, "--out", str(Path(tmp) / "s.h5"), "--overwrite", "--quiet"]
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        rc = cli.main(argv_sweep)
        prof.disable()
        wall = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"the sweep failed (exit {rc})")
    out = dict(command="python benchmarks/sweep_overhead.py "
               + " ".join(argv if argv is not None else sys.argv[1:]),
               sweep="jaxgran " + " ".join(argv_sweep[:-3] + ["TMP/s.h5", "--overwrite", "--quiet"]),
               date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), wall_s=wall)
    for (fname, line, func), (_, ncalls, _, cum, callers) in pstats.Stats(prof).stats.items():
        key = FUNCS.get((Path(fname).name, func))
        if key and "jaxgran" in fname:
            if key == "chunks_s":
                # Only the chunks of the recording loop (settling runs chunks too).
                calls = [v for (f, _, fn), v in callers.items()
                         if Path(f).name == "driver.py" and fn == "record"]
                ncalls, cum = sum(v[1] for v in calls), sum(v[3] for v in calls)
            out[key] = out.get(key, 0.0) + cum
            out[key[:-2] + "_calls"] = ncalls
    out["outside_chunks_s"] = out["record_loop_s"] - out["chunks_s"]
    out["outside_chunks_fraction"] = out["outside_chunks_s"] / out["record_loop_s"]
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    print(f"recording loop {out['record_loop_s']:.2f} s, of which chunks {out['chunks_s']:.2f} s "
          f"and the rest {out['outside_chunks_s']:.3f} s ({out['outside_chunks_fraction']:.2%}); "
          f"the whole command {out['command_s']:.2f} s")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
