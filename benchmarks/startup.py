"""Start-up cost of `jaxgran run`: cold versus warm persistent compilation
cache, and no recompilation between chunks or between runs of one shape.

    python benchmarks/startup.py [--json]

1. ``jaxgran run --out run.h5 --quiet`` (the README's small default) three
   times in fresh processes, the packing already cached: with an empty XLA
   cache directory (cold), again with that directory (warm), and with the
   cache off (JAXGRAN_XLA_CACHE=0). Wall time of each process.
2. In one process: a Runner advancing chunk after chunk; the wall time of
   each chunk, and the number of XLA compilations (jax's compile log) after
   the first chunk, then for a second Runner of the same shapes.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed_run(env, out):
    t0 = time.perf_counter()
    r = subprocess.run(["jaxgran", "run", "--out", out, "--quiet"], env=env, capture_output=True,
                       text=True)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return time.perf_counter() - t0


def chunks_and_compiles(n_chunks=5):
    import jaxgran as jg
    import jax
    from jaxgran.engine.runner import Runner

    compiles = []

    class H(logging.Handler):
        def emit(self, rec):
            if "Compiling" in rec.getMessage() or "Finished XLA compilation" in rec.getMessage():
                compiles.append(rec.getMessage()[:80])

    jax.config.update("jax_log_compiles", True)
    lg = logging.getLogger("jax")
    lg.addHandler(H())
    lg.setLevel(logging.WARNING)
    system = jg.build_system("paper-720", velocity_mm_s=8)
    out = {}
    for label in ("first runner", "second runner"):
        r = Runner(system, verbose=False)
        times, counts = [], []
        for _ in range(n_chunks):
            c0 = len(compiles)
            t0 = time.perf_counter()
            r.chunk(100)
            jax.block_until_ready(system.state.pos)
            times.append(time.perf_counter() - t0)
            counts.append(len(compiles) - c0)
        out[label] = dict(chunk_s=times, compile_log_lines=counts)
    jax.config.update("jax_log_compiles", False)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, JAXGRAN_XLA_CACHE_DIR=str(Path(tmp) / "xla"))
        subprocess.run(["jaxgran", "run", "--out", str(Path(tmp) / "w.h5"), "--quiet"],
                       env=dict(env, JAXGRAN_XLA_CACHE="0"), capture_output=True)  # packing cached
        res["cold_cache_s"] = timed_run(env, str(Path(tmp) / "a.h5"))
        res["warm_cache_s"] = timed_run(env, str(Path(tmp) / "b.h5"))
        res["no_cache_s"] = timed_run(dict(env, JAXGRAN_XLA_CACHE="0"), str(Path(tmp) / "c.h5"))
    res["in_process"] = chunks_and_compiles()
    res["command"] = " ".join(sys.argv)
    if a.json:
        print(json.dumps(res))
    else:
        print(f"jaxgran run --out run.h5: cold cache {res['cold_cache_s']:.1f} s, warm cache "
              f"{res['warm_cache_s']:.1f} s, cache off {res['no_cache_s']:.1f} s")
        for k, v in res["in_process"].items():
            print(f"{k}: chunk times " + ", ".join(f"{t:.2f}" for t in v["chunk_s"])
                  + " s; compile log lines per chunk " + ", ".join(map(str, v["compile_log_lines"])))
    return res


if __name__ == "__main__":
    main()
