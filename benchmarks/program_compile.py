"""Compile and run time of one protocol program: what the step's copies in
a compiled graph cost.

    python benchmarks/program_compile.py [--protocol steady|ringdown] [--reps 3]
        [--record-s 0.3] [--out F.json] [--quick]

A protocol on three packings of the small preset -- steady shear at 4 mm/s
after 0.01 s of warm-up, or the ringdown after 0.01 s of relaxation, 0.02 s
recorded -- lowered and compiled once (its compile time; the persistent
compilation cache is off in this process, ``JAXGRAN_XLA_CACHE=0``, unless
the environment sets it), run once, and its records summed (two builds
of the program that take the same steps give the same sums); then the same
protocol with ``--record-s`` recorded (and no warm-up for the shear), run
``--reps`` times after a first run (its run time). Prints
and writes one JSON object (``--out``). ``--quick``: 0.005 s recorded,
one repetition (tests/test_studies.py).
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import os

# Before JAX loads: no persistent compilation cache in this process, so
# that the compile timed is a compile (jax decides once per process whether
# the cache is used). Not when imported (a test process, whose children
# would inherit it).
if __name__ == "__main__":
    os.environ.setdefault("JAXGRAN_XLA_CACHE", "0")

import jax  # noqa: E402
import numpy as np  # noqa: E402

import jaxgran  # noqa: E402
from jaxgran.engine import protocols as PR  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", choices=("steady", "ringdown"), default="steady")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--record-s", type=float, default=0.3)
    ap.add_argument("--out", default=None)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.reps, a.record_s = 1, 0.005
    if a.reps < 1 or not a.record_s > 0:
        ap.error("--reps must be >= 1 and --record-s > 0")
    seeds = [0, 1, 2]
    if a.protocol == "steady":
        prot = PR.SteadyShear(4.0, warmup_s=0.01, record_s=0.02)
        long = PR.SteadyShear(4.0, warmup_s=0.0, record_s=a.record_s)
    else:
        prot = PR.Ringdown(relax_s=0.01, record_s=0.02)
        long = PR.Ringdown(record_s=a.record_s)
    system, params = PR.build_members("small", prot, seeds)
    run = PR.make_protocol(system, prot)
    t = time.perf_counter()
    compiled = jax.jit(lambda p, s: run(p, s)).lower(params, system.state).compile()
    compile_s = time.perf_counter() - t
    sig, _ = compiled(params, system.state)
    sums = {k: float(np.asarray(sig[k], np.float64).sum()) for k in prot.signals
            if k != "time"}
    system, params = PR.build_members("small", long, seeds)
    run = PR.make_protocol(system, long)
    jax.block_until_ready(run(params))
    times = []
    for _ in range(a.reps):
        t = time.perf_counter()
        jax.block_until_ready(run(params))
        times.append(time.perf_counter() - t)
    root = Path(jaxgran.__file__).resolve().parent.parent
    commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip()
    res = dict(command="python benchmarks/program_compile.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), protocol=a.protocol, jaxgran=str(root),
        commit=commit,
        cpu=platform.processor() or platform.machine(), compile_s=compile_s, sums=sums,
        run_records=run.n_records, run_s=times, run_median_s=float(np.median(times)))
    print(json.dumps(res))
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
