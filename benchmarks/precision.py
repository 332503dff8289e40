"""float32 against float64 over a run: the same statistics, within their errors.

    python benchmarks/precision.py [--quick] [--seeds 4] [--velocity 8]
        [--warmup 0.05] [--duration 0.2] [--preset paper-720-weak] [--json]

Runs the same seeds (settled packings) in float32 and in float64 as two
batches and compares, after the warm-up, per-seed means of: the effective
friction of the cover -<F_x>/<F_y>, the cover height, and the number of
contacts. Trajectories of a sheared granular pile are chaotic, so the two
precisions diverge in detail within a few thousand steps; what must agree are
the statistics. Error of a mean: standard error over seeds; z = difference /
combined error. (The energy balance in float32 is tests/test_energy.py.)
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jaxgran as jg
import numpy as np


def run(dtype, a, seeds):
    batch = jg.build_batch([a.preset] * len(seeds), [a.velocity] * len(seeds), seeds=seeds,
                           overrides=[("dtype", dtype)])
    t0 = time.perf_counter()
    res = jg.run(batch, duration=a.duration, warmup=a.warmup, verbose=False, progress=False)
    wall = time.perf_counter() - t0
    s = res.signals
    fx, fy = np.asarray(s["cover_force_x"], float), np.asarray(s["cover_force_y"], float)
    return dict(mu_eff=jg.effective_friction(fx, fy, axis=1),
                cover_height_d=np.asarray(s["cover_height"], float).mean(1) / batch.spec["d"],
                n_contacts=np.asarray(s["n_contacts"], float).mean(1), wall_s=wall)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 seeds, 0.01 s + 0.02 s")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--preset", default="paper-720-weak")
    ap.add_argument("--velocity", type=float, default=8.0, help="mm/s")
    ap.add_argument("--warmup", type=float, default=0.05)
    ap.add_argument("--duration", type=float, default=0.2)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.seeds, a.warmup, a.duration = 2, 0.01, 0.02
    seeds = list(range(a.seeds))
    r32, r64 = run("float32", a, seeds), run("float64", a, seeds)
    out = dict(preset=a.preset, velocity_mm_s=a.velocity, seeds=seeds, warmup_s=a.warmup,
               duration_s=a.duration, wall_s=dict(float32=r32["wall_s"], float64=r64["wall_s"]),
               results={}, command=" ".join(sys.argv))
    for k in ("mu_eff", "cover_height_d", "n_contacts"):
        x, y = r32[k], r64[k]
        se = lambda v: float(np.std(v, ddof=1) / np.sqrt(len(v)))
        z = (x.mean() - y.mean()) / np.hypot(se(x), se(y))
        out["results"][k] = dict(float32=float(x.mean()), float32_se=se(x), float64=float(y.mean()),
                                 float64_se=se(y), z=float(z), float32_per_seed=x.tolist(),
                                 float64_per_seed=y.tolist())
        if not a.json:
            print(f"{k:15s} float32 {x.mean():.4f} ± {se(x):.4f}   float64 {y.mean():.4f} ± {se(y):.4f}"
                  f"   z = {z:+.2f}")
    if a.json:
        print(json.dumps(out))
    else:
        print(f"wall: float32 {r32['wall_s']:.0f} s, float64 {r64['wall_s']:.0f} s")
    return out


if __name__ == "__main__":
    main()
