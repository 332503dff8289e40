"""How a batch runs on this CPU: members mapped one after another, or vmapped.

    python benchmarks/batch_mode.py [--quick] [--out DIR] [--reps 3] [--batch 16]

``jaxgran.engine.batching`` runs a batch either as one vmapped program
(``JAXGRAN_BATCH=vmap``) or as the members one after another, each an
unbatched program (``lax.map``, ``JAXGRAN_BATCH=map``), in both cases split
over the CPU devices. This times both on the same batches, each repetition
in a fresh process (so both modes pay the same start-up, and the modes
alternate, repetition by repetition, to share the machine's drifts):

* paper-720, cohesionless (K = 0), B systems at 0.2 ... 30 mm/s: the batch of
  docs/performance.md's LAMMPS comparison;
* the same with cohesion on (the preset's K).

Each figure is ``benchmarks/step_time.bench`` (a driver chunk of 2000 steps,
after compilation and one chunk): particle-steps per second. Writes
``DIR/batch_mode.json``: every repetition, the medians and the ratio map /
vmap per case.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

CHILD = """
import json, sys
sys.path.insert(0, {bench!r})
import numpy as np, jaxgran as jg
from step_time import bench
B, K, steps = {batch}, {K}, {steps}
ov = [] if K is None else [("K", K)]
s = jg.build_batch(["paper-720"] * B, list(np.geomspace(0.2, 30, B)), overrides=ov)
r = bench(s, steps, 1)
import jax
r["devices"] = len(jax.devices())
print("RESULT " + json.dumps(r))
"""


def one(mode: str, batch: int, K, steps: int) -> dict:
    code = CHILD.format(bench=str(HERE), batch=batch, K=K, steps=steps)
    env = dict(os.environ, JAXGRAN_BATCH=mode)
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=1800)
    if p.returncode:
        raise SystemExit(f"batch_mode: the {mode} run failed:\n{p.stderr[-2000:]}")
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="B = 2, 200 steps, one repetition")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--out", default=None, help="write batch_mode.json here")
    a = ap.parse_args(argv)
    if a.quick:
        a.reps, a.batch, a.steps = 1, 2, 200
    if a.reps < 1 or a.batch < 1 or a.steps < 1:
        ap.error("--reps, --batch and --steps must be >= 1")
    cases = {"paper-720 K=0": 0.0, "paper-720 cohesion on": None}
    runs = {c: {"map": [], "vmap": []} for c in cases}
    devices = set()
    for rep in range(a.reps):
        for case, K in cases.items():
            for mode in (("map", "vmap") if rep % 2 == 0 else ("vmap", "map")):
                r = one(mode, a.batch, K, a.steps)
                runs[case][mode].append(r["particle_steps_per_s"])
                devices.add(r["devices"])
                print(f"{case:24s} {mode:5s} rep {rep}: {r['particle_steps_per_s']:.4g} "
                      "particle-steps/s", flush=True)
    summary = {}
    for case, by in runs.items():
        med = {m: statistics.median(v) for m, v in by.items()}
        summary[case] = dict(median_particle_steps_per_s=med, map_over_vmap=med["map"] / med["vmap"],
                             runs=by)
        print(f"{case}: map {med['map']:.4g}, vmap {med['vmap']:.4g}, "
              f"map / vmap {med['map'] / med['vmap']:.3f}")
    out = dict(batch=a.batch, steps=a.steps, reps=a.reps, devices=sorted(devices),
               cases=summary)
    if a.out:
        Path(a.out).mkdir(parents=True, exist_ok=True)
        (Path(a.out) / "batch_mode.json").write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
