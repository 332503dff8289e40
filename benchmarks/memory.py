"""Peak memory (RSS) versus the number of disks and versus trajectory length.

    python benchmarks/memory.py [--quick] [--json] [--out DIR]

Each point is a fresh process (so peaks do not mix) that runs the chunked
driver with HDF5 output, as ``jaxgran run`` does, and reports its peak RSS
(``resource.getrusage``), and the RSS after ``import jaxgran`` alone.

* versus N: the settled paper-720 packing tiled K times in x (N = 720 K,
  L = 0.8 K cm, 4 K blades per plate; cohesionless), 2 chunks of 400 steps;
* versus steps: paper-720 (N = 720) recorded for 1, 4 and 16 chunks of
  10,000 steps (with 0 warm-up): a chunked run must not grow with its length.

Writes ``memory.json`` and ``memory.png`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {root!r})
import jaxgran as jg
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
from jaxgran.engine.system import assemble
from benchmarks.compare_lammps import wide_spec_and_start
mode, value, out = {mode!r}, {value!r}, {out!r}
if mode == "n":
    spec, start = wide_spec_and_start(value)
    system = assemble([spec], [0], [start], batched=False)
    steps, chunk = 800, 400
else:
    system = jg.build_system("paper-720", velocity_mm_s=8, overrides=[("K", 0.0)])
    spec = system.spec
    chunk = 10000
    steps = value * chunk
t0 = time.perf_counter()
jg.run(system, duration=steps * spec["dt"], out=out, overwrite=True, chunk_steps=chunk,
       verbose=False, progress=False)
print(json.dumps(dict(mode=mode, value=value, n=spec["N"], steps=steps,
                      import_rss_mb=base, peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      wall_s=time.perf_counter() - t0)))
"""


def measure(mode, value, tmp):
    code = _CHILD.format(root=str(ROOT), mode=mode, value=value, out=str(Path(tmp) / f"m-{mode}-{value}.h5"))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"memory point {mode}={value} failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N up to 11,520; 1 and 4 chunks")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", default="memory-bench")
    a = ap.parse_args(argv)
    ks = [1, 4, 16] if a.quick else [1, 4, 16, 64, 128]
    chunks = [1, 4] if a.quick else [1, 4, 16]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res = dict(vs_n=[], vs_steps=[], command=" ".join(sys.argv))
    with tempfile.TemporaryDirectory() as tmp:
        for k in ks:
            res["vs_n"].append(measure("n", k, tmp))
            if not a.json:
                print(res["vs_n"][-1], flush=True)
        for c in chunks:
            res["vs_steps"].append(measure("steps", c, tmp))
            if not a.json:
                print(res["vs_steps"][-1], flush=True)
    # Linear fit of peak RSS in N over the measured points.
    import numpy as np
    n = np.array([r["n"] for r in res["vs_n"]], float)
    m = np.array([r["peak_rss_mb"] for r in res["vs_n"]], float)
    slope, icpt = np.polyfit(n, m, 1)
    res["fit_vs_n"] = dict(mb_per_disk=float(slope), intercept_mb=float(icpt),
                           max_rel_residual=float(np.max(np.abs(m - (slope * n + icpt)) / m)))
    (out / "memory.json").write_text(json.dumps(res, indent=1))
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        ax[0].plot(n, m, "o-", label="peak RSS")
        ax[0].plot(n, slope * n + icpt, "k--", lw=0.8,
                   label=f"fit: {icpt:.0f} MB + {1024 * slope:.1f} kB/disk")
        ax[0].set_xscale("log")
        ax[0].set_xlabel("disks N (one system)")
        ax[0].set_ylabel("peak RSS [MB]")
        ax[0].legend()
        st = [r["steps"] for r in res["vs_steps"]]
        ax[1].plot(st, [r["peak_rss_mb"] for r in res["vs_steps"]], "o-")
        ax[1].set_xscale("log")
        ax[1].set_ylim(0, None)
        ax[1].set_xlabel("steps run (paper-720, chunks of 10,000)")
        ax[1].set_ylabel("peak RSS [MB]")
        fig.tight_layout()
        fig.savefig(out / "memory.png", dpi=110)
    except ImportError:
        pass
    if a.json:
        print(json.dumps(res))
    else:
        f = res["fit_vs_n"]
        print(f"peak RSS = {f['intercept_mb']:.0f} MB + {1024 * f['mb_per_disk']:.2f} kB x N "
              f"(largest relative residual {100 * f['max_rel_residual']:.1f} %)")
    return res


if __name__ == "__main__":
    main()
