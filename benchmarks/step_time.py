"""Microseconds per step and particle-steps per second, single and batched.

    python benchmarks/step_time.py [--quick] [--json] [--batch 8] [--steps 2000]

For paper-720 and paper-1080: one system at 8 mm/s, and a batch of B systems
(a sweep of cover velocities from 0.2 to --vmax mm/s, default 8) advanced as
one vmapped call. (At 120 mm/s the rescaled presets stop after ~2800 steps
with an overlap above 25% of d: see docs/performance.md.) Each
case is compiled and run once before timing (compile time reported apart),
then timed over --repeat runs of --steps steps; the median is reported.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import jaxgran as jg

jg.configure()  # before jax loads: XLA's log level, devices, compilation cache
import jax  # noqa: E402
import numpy as np
from jaxgran.engine.runner import Runner


def bench(system, steps, repeat):
    runner = Runner(system, verbose=False)
    rec = system.config.record_every
    n_rec = max(runner.records_multiple, steps // rec // runner.records_multiple * runner.records_multiple)
    t0 = time.perf_counter()
    runner.chunk(n_rec)
    jax.block_until_ready(system.state.pos)
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        runner.chunk(n_rec)
        jax.block_until_ready(system.state.pos)
        times.append(time.perf_counter() - t0)
    t = statistics.median(times)
    n_steps = n_rec * rec
    B = system.size
    n = sum(sp["N"] for sp in system.specs)
    return dict(us_per_step=1e6 * t / n_steps, particle_steps_per_s=n * n_steps / t,
                compile_and_first_s=compile_s, steps=n_steps, batch=B, n=system.specs[0]["N"],
                capacity=system.builder.capacity)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--presets", default="paper-720,paper-1080")
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--vmax", type=float, default=8.0, help="largest cover velocity of the batch, mm/s")
    a = ap.parse_args(argv)
    steps, repeat = (400, 1) if a.quick else (a.steps, a.repeat)
    vels = np.geomspace(0.2, a.vmax, a.batch)
    results = []
    for preset in a.presets.split(","):
        ov = [("dtype", a.dtype)]
        single = jg.build_system(preset, velocity_mm_s=8, overrides=ov)
        r = bench(single, steps, repeat)
        r.update(case=preset, mode="single")
        results.append(r)
        batch = jg.build_batch([preset] * a.batch, list(vels), overrides=ov)
        r = bench(batch, steps, repeat)
        r.update(case=preset, mode=f"batch{a.batch}")
        results.append(r)
        if not a.json:
            for r in results[-2:]:
                print(f"{r['case']:11s} {r['mode']:8s} B={r['batch']:3d} N={r['n']:5d}: "
                      f"{r['us_per_step']:9.1f} us/step  {r['particle_steps_per_s']:.3e} particle-steps/s"
                      f"  (compile+first chunk {r['compile_and_first_s']:.1f} s, capacity {r['capacity']})",
                      flush=True)
    info = dict(machine=platform.processor() or platform.machine(), cpus=__import__("os").cpu_count(),
                jax=jax.__version__, device=str(jax.devices()[0]), dtype=a.dtype)
    if a.json:
        print(json.dumps(dict(info=info, results=results)))
    else:
        print(info)


if __name__ == "__main__":
    main()
