"""The calibrator's members at benchmark speed (issue 31, item 5): the
particle-steps per second of a protocol fit's shear program against the
driver's chunk (the path ``benchmarks/compare_lammps.py`` times) on the
same cell and batch.

    python benchmarks/members_speed.py [--members 18] [--reps 5] [--record-s 0.05] [--json]

The batch is what ``calibration.protocol_fit`` runs for the load series of
``quick.PROTOCOL_SERIES``: ``--members`` members of the small cell (the
calibration's cell, cohesion on) at 4 mm/s, as six packings at each of
the three extra loads, settled at the preset and run at the fit's common
step (``protocol_fit.fit_dt`` over the series' box). Two programs on that
one system:

* ``protocol``: ``engine.protocols.make_protocol`` (the window that the
  fit's ``statistics_fn`` calls; no warm-up, ``--record-s`` recorded);
* ``runner``: ``engine.runner.Runner.chunk`` of the same number of records.

Each is compiled and run once, then timed ``--reps`` times; the medians
are reported with their spread, (max - min) / median. Particle-steps =
disks x members x steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time

import jaxgran as jg

jg.configure()
import jax  # noqa: E402
import numpy as np  # noqa: E402

from jaxgran.calibration.protocol_fit import fit_dt  # noqa: E402
from jaxgran.calibration.quick import PROTOCOL_SERIES, protocol_series  # noqa: E402
from jaxgran.engine import protocols as PR  # noqa: E402
from jaxgran.engine import system as S  # noqa: E402
from jaxgran.engine.runner import Runner  # noqa: E402
from jaxgran.model import params as P  # noqa: E402


def _median(xs):
    m = statistics.median(xs)
    return m, (max(xs) - min(xs)) / m


def measure(members: int = 18, reps: int = 5, record_s: float = 0.05) -> dict:
    base = S.make_spec("small")
    box = {k: (base[k] * lo, base[k] * hi) for k, (lo, hi) in PROTOCOL_SERIES["box"].items()}
    series = protocol_series(base)
    loads = [p.load_dyn for _, p in series[1:]]
    shear = dataclasses.replace(series[1][1], load_dyn=0.0, warmup_s=0.0, record_s=record_s)
    dt = fit_dt("small", [], box, [p for _, p in series])
    seeds = [i % 6 for i in range(members)]
    system, _ = PR.build_members("small", shear, seeds, dt=dt)
    leaf = np.resize(np.repeat(np.asarray(loads), 6), members)
    params = P.substitute(system.params, {"cover_load": jax.numpy.asarray(leaf)})
    system = dataclasses.replace(system, params=params)
    run = PR.make_protocol(system, shear)
    n_rec = run.n_records
    steps = n_rec * system.config.record_every
    n_part = sum(sp["N"] for sp in system.specs)

    def time_protocol():
        t0 = time.perf_counter()
        sig, _ = run(params)
        jax.block_until_ready(sig)
        return time.perf_counter() - t0

    runner = Runner(system, verbose=False)

    def time_runner():
        t0 = time.perf_counter()
        runner.chunk(n_rec)
        jax.block_until_ready(system.state.pos)
        return time.perf_counter() - t0

    out = dict(members=members, disks=system.specs[0]["N"], steps=steps, records=n_rec,
               dt=dt, reps=reps)
    for name, fn in (("protocol", time_protocol), ("runner", time_runner)):
        first = fn()
        ts = [fn() for _ in range(reps)]
        rates = [n_part * steps / t for t in ts]
        med, spread = _median(rates)
        out[name] = dict(particle_steps_per_s=med, spread=spread, first_s=first,
                         wall_s=statistics.median(ts))
    out["ratio_protocol_to_runner"] = (out["protocol"]["particle_steps_per_s"]
                                       / out["runner"]["particle_steps_per_s"])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=18)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--record-s", type=float, default=0.05)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.members < 1 or a.reps < 1 or not a.record_s > 0:
        print("members_speed.py: error: --members and --reps must be >= 1, --record-s > 0",
              file=sys.stderr)
        return 2
    res = measure(a.members, a.reps, a.record_s)
    res["command"] = "python benchmarks/members_speed.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    if a.json:
        print(json.dumps(res))
    else:
        for k in ("protocol", "runner"):
            r = res[k]
            print(f"{k:9s} {r['particle_steps_per_s']:.4g} particle-steps/s "
                  f"(spread {100 * r['spread']:.0f} %, first {r['first_s']:.1f} s)")
        print(f"protocol / runner: {res['ratio_protocol_to_runner']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
