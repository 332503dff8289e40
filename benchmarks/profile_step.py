"""Where the time of a step goes: each stage timed in isolation.

    python benchmarks/profile_step.py [--preset paper-720] [--batch 1] [--json]

On the settled packing (cohesionless, 8 mm/s), after compilation, each
timed over a lax.scan of 500 iterations (median of 3) that moves the disks
by a tiny amount every iteration (or XLA would hoist the work out of the
loop):

* step: one full velocity-Verlet step (integrate: forces + kicks + drift),
  without rebuild, with the wall list of the settled packing;
* forces: the contact forces alone (pair + walls + gravity);
* rebuild: the neighbour-list rebuild with the remap of the tangential
  history and bond flags, and the contact lists (on demand on CPU, else
  every rebuild_every steps);
* chunk: a whole driver chunk per step (steps, rebuilds, skin checks, a
  record every 20 steps), as a run pays it; on CPU the list is rebuilt on
  demand (Config.rebuild_on_demand), and the rebuilds are then in "rest".
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import jaxgran as jg
import jax
import jax.numpy as jnp
import numpy as np
from jaxgran.engine.runner import Runner
from jaxgran.model.step import make_step

ITERS = 500


def _time(f, *args, reps=3):
    out = f(*args)
    jax.block_until_ready(out)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts) / ITERS


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper-720")
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--wide", type=int, default=0,
                    help="instead of --preset: the paper-720 packing tiled WIDE times in x")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    ov = [("K", 0.0)]
    if a.wide:
        import sys
        from pathlib import Path
        sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
        from benchmarks.compare_lammps import wide_spec_and_start
        from jaxgran.engine.system import assemble
        spec, start = wide_spec_and_start(a.wide)
        system = assemble([spec], [0], [start], batched=False)
        a.preset = f"wide-{a.wide}"
    elif a.batch == 1:
        system = jg.build_system(a.preset, velocity_mm_s=8, overrides=ov)
    else:
        system = jg.build_batch([a.preset] * a.batch, list(np.geomspace(0.2, 30, a.batch)), overrides=ov)
    cfg, p, s0 = system.config, system.params, system.state
    stages = make_step(cfg, system.builder)
    vm = (lambda f: jax.vmap(f)) if system.batched else (lambda f: f)

    def looped(stage):
        def body(s, _):
            s = s.set(pos=s.pos + 1e-9)        # defeat loop-invariant hoisting
            return stage(s), None

        def run(p, s):
            return jax.lax.scan(body, s, None, length=ITERS)[0]
        return run

    # The steps between two rebuilds use the contact lists made at the rebuild.
    lists = jax.jit(vm(lambda p, s: stages.contact_lists(p, s)[1]))(p, s0)

    def forces_stage(p, w):
        return lambda s: stages.forces(p, s, s.vel, s.omega, s.cover_x, lists=w)[0]

    res = {}
    step = jax.jit(vm(lambda p, s, w: looped(lambda s: stages.integrate(p, s, w)[0])(p, s)))
    res["step"] = _time(step, p, s0, lists)
    forces = jax.jit(vm(lambda p, s, w: looped(forces_stage(p, w))(p, s)))
    res["forces"] = _time(forces, p, s0, lists)
    rebuild = jax.jit(vm(lambda p, s: looped(
        lambda s: stages.contact_lists(p, stages.rebuild(p, s))[0])(p, s)))
    res["rebuild"] = _time(rebuild, p, s0)
    runner = Runner(system, verbose=False)
    n_rec = 100
    runner.chunk(n_rec)
    jax.block_until_ready(system.state.pos)
    ts = []
    for _ in range(3):
        t0 = time.perf_counter()
        runner.chunk(n_rec)
        jax.block_until_ready(system.state.pos)
        ts.append(time.perf_counter() - t0)
    res["chunk_per_step"] = statistics.median(ts) / (n_rec * cfg.record_every)
    us = {k: 1e6 * v for k, v in res.items()}
    # (Pair and wall kernels cannot be told apart by emptying the list: the
    # dense kernels compute every slot, valid or not.)
    # On demand (the CPU's automatic policy) the rebuilds happen when the
    # path bound asks for them: their cost is part of "rest", not a cadence.
    per_rb = 0.0 if cfg.rebuild_on_demand else us["rebuild"] / cfg.rebuild_every
    derived = dict(integration=us["step"] - us["forces"], rebuild_per_step=per_rb,
                   rest=us["chunk_per_step"] - us["step"] - per_rb)
    out = dict(preset=a.preset, batch=a.batch, n=cfg.n, capacity=cfg.capacity,
               devices=len(jax.devices()), rebuild_on_demand=cfg.rebuild_on_demand,
               us=us, derived_us=derived)
    if a.json:
        print(json.dumps(out))
    else:
        print(f"{a.preset}, B = {a.batch}, n = {cfg.n}, {cfg.capacity} neighbour slots per disk "
              f"(microseconds per step, whole batch):")
        for k, v in us.items():
            print(f"  {k:16s} {v:9.1f}")
        for k, v in derived.items():
            print(f"  = {k:14s} {v:9.1f}")
    return out


if __name__ == "__main__":
    main()
