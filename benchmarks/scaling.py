"""Speed of `jaxgran sweep` as a job of 1, 2 and 4 local processes
(docs/scaling.md).

    python benchmarks/scaling.py --out docs/performance/scaling.json [--quick]
        [--processes 1,2,4] [--systems 64] [--short 0.004] [--long 0.012]

One sweep of ``--systems`` paper-720 systems (velocities spread over
0.2-120 mm/s, K = 0), started from the command line as a job of P processes
(``--coordinator localhost:PORT --num-processes P --process-id I``), each
process with ``cores / P`` CPU devices (at least one), so that every job
uses the same cores. Each job runs three times: once untimed (to fill the
compilation and packing caches: a job of P processes compiles its own
programs), then with ``--duration`` SHORT and LONG (``--warmup 0.002``,
frames off); the difference of the two wall times is the cost of the extra
records without start-up, settling or compilation:

    rate = systems * N * (records_LONG - records_SHORT) * record_every / (wall_LONG - wall_SHORT)

with the record counts read from the files. Also the start-up of each job
(``wall_SHORT`` less the SHORT records at that rate) and the file's size.
The jobs alternate, so that slow phases of the machine hit all of them.
``--quick``: the small cell, 4 systems, tiny durations (a smoke test of the
script; its rates mean nothing).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def job(args, n: int, devices: int) -> float:
    """Wall time of one job of ``n`` processes (every one must exit 0)."""
    env = dict(os.environ, JAXGRAN_CPU_DEVICES=str(devices))
    port = _free_port()
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-m", "jaxgran.cli", *args]
                              + ([] if n == 1 else ["--coordinator", f"localhost:{port}",
                                                    "--num-processes", str(n),
                                                    "--process-id", str(i)]),
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True) for i in range(n)]
    errs = [p.communicate()[1] for p in procs]
    wall = time.perf_counter() - t0
    for p, e in zip(procs, errs):
        if p.returncode != 0:
            raise SystemExit(f"scaling.py: a job of {n} failed (exit {p.returncode}): "
                             f"{e.strip().splitlines()[-1] if e.strip() else ''}")
    return wall


def records(path) -> int:
    with h5py.File(path, "r") as f:
        return int(f["signals/time"].shape[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--processes", default="1,2,4")
    ap.add_argument("--systems", type=int, default=64)
    ap.add_argument("--short", type=float, default=0.004)
    ap.add_argument("--long", type=float, default=0.012)
    ap.add_argument("--rounds", type=int, default=1)
    a = ap.parse_args(argv)
    preset = "paper-720"
    if a.quick:
        preset, a.systems, a.short, a.long, a.processes = "small", 4, 0.001, 0.002, "1,2"
    counts = [int(x) for x in a.processes.split(",")]
    cores = len(os.sched_getaffinity(0))
    velocities = ",".join(f"{v:.5g}" for v in np.geomspace(0.2, 120, a.systems))
    base = ["sweep", "--presets", preset, "--set", "K=0", "--velocities", velocities,
            "--warmup", "0.002", "--save", "none", "--quiet", "--overwrite"]
    import jaxgran as jg
    from jaxgran.engine import system as S
    spec = S.make_spec(preset)
    tmp = Path(tempfile.mkdtemp(prefix="jaxgran-scaling-"))
    rows = {n: [] for n in counts}
    for n in counts:                                   # caches: compile and settle
        job(base + ["--duration", str(a.short), "--out", str(tmp / f"warm{n}.h5")], n,
            max(1, cores // n))
    for _ in range(a.rounds):
        for n in counts:
            dev = max(1, cores // n)
            w = {}
            for tag, T in (("short", a.short), ("long", a.long)):
                out = tmp / f"{tag}{n}.h5"
                w[tag] = (job(base + ["--duration", str(T), "--out", str(out)], n, dev),
                          records(out), out.stat().st_size)
            d_rec = w["long"][1] - w["short"][1]
            d_wall = w["long"][0] - w["short"][0]
            rate = a.systems * spec["N"] * d_rec * spec["record_every"] / d_wall
            per_rec = d_wall / d_rec
            rows[n].append(dict(processes=n, devices_per_process=dev, wall_short_s=w["short"][0],
                                wall_long_s=w["long"][0], records_short=w["short"][1],
                                records_long=w["long"][1], particle_steps_per_s=rate,
                                startup_s=w["short"][0] - per_rec * w["short"][1],
                                file_bytes=w["long"][2]))
            print(f"{n} processes x {dev} devices: {rate:.4g} particle-steps/s, start-up "
                  f"{rows[n][-1]['startup_s']:.1f} s", flush=True)
    summary = dict(command="python benchmarks/scaling.py " + " ".join(
        sys.argv[1:] if argv is None else argv), preset=preset, systems=a.systems,
        disks=spec["N"], cores=cores, jaxgran=jg.__version__, rows=rows)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
