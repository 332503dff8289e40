"""One jaxgran timing process pinned to one core (compare_lammps.py's
``--pinned`` set-ups; not meant to be run by hand).

    python benchmarks/pinned_worker.py CORE CASE BATCH STEPS DTYPE

The process binds itself to CPU ``CORE`` and to one XLA CPU device before
JAX starts, builds compare_lammps's system for ``CASE`` with ``BATCH``
members (a batch of its own: velocities 0.2 ... 30 mm/s, geometric),
compiles it and runs one chunk, then prints its ready line. Each line ``time`` on its standard input runs one chunk of
about ``STEPS`` steps and prints its particle-steps per second; end of input
ends it. The ready line is ``ready FIRST_CHUNK_S STEPS DEVICES``.

Why pinned: on this 2-core machine XLA runs a small program's independent
kernels on both cores, and one paper-720 system then advanced at 98-115
us per step against 61.93 us on one core (docs/performance.md 3.4, 4.3). A LAMMPS
user sweeping runs one single-rank process per core; these workers are the
same set-up for jaxgran, each with its share of the batch.
"""

from __future__ import annotations

import os
import sys


def main(argv):
    core, case, batch, steps, dtype = argv
    os.sched_setaffinity(0, {int(core)})
    os.environ["JAXGRAN_CPU_DEVICES"] = "1"
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from benchmarks.compare_lammps import JaxgranCase

    jc = JaxgranCase(case, int(batch), int(steps), dtype)
    print(f"ready {jc.first_s:.3f} {jc.steps} {jc.runner.n_devices}", flush=True)
    for line in sys.stdin:
        if line.strip() == "time":
            print(f"{jc.time_once():.6e}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
