"""Gradient of a window statistic vs the differentiated horizon, and its memory.

For one steady window of the small cell (float64, 12 mm/s, the --quick
target's material) and horizons of 100 ... 5000 steps:

* the reverse-mode gradient of the mean cover force w.r.t. log K and
  log gamma, against central differences at steps 1e-3 and 1e-6;
* the memory XLA plans for the backward pass (``memory_analysis()`` of the
  compiled gradient: temporaries + outputs), with ``jax.checkpoint`` on
  every rebuild block (remat) and without.

    python benchmarks/grad_horizon.py [--quick] [--json] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jaxgran

jaxgran.configure()  # before jax loads: XLA's log level, devices, compilation cache
import jax  # noqa: E402
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxgran.calibration.oracle as C  # noqa: E402
from jaxgran.calibration.quick import QUICK_OVERRIDES  # noqa: E402
import jaxgran.model.params as P  # noqa: E402
from jaxgran.model.advance import Differentiable, make_advance  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="horizons 100-1000 steps only")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", default=None, help="folder for grad_horizon.json and .png")
    args = ap.parse_args(argv)
    horizons = [100, 200, 500, 1000] if args.quick else [100, 200, 500, 1000, 2000, 5000]
    win = C.steady_windows("small", [12.0], overrides=QUICK_OVERRIDES, n_windows=1)
    sysm = win.system
    rec = sysm.config.record_every
    rows = []
    for H in horizons:
        n_rec = H // rec
        row = dict(steps=H)
        for remat in (True, False):
            # vmapped below: the fixed cadence (on demand, vmap would rebuild
            # at every step).
            cfg = dataclasses.replace(sysm.config, rebuild_on_demand=False)
            adv, _ = make_advance(cfg, sysm.builder, Differentiable(remat=remat))
            p0, s0 = sysm.params, sysm.state

            def f(theta, adv=adv):
                p = P.substitute(p0, {"K": jnp.exp(theta[0]), "gamma": jnp.exp(theta[1])})
                _, sig = jax.vmap(lambda p, s: adv(p, s, n_rec))(p, s0)
                return jnp.mean(sig["cover_force_x"])
            theta = jnp.log(jnp.array([float(p0.K[0]), float(p0.gamma[0])]))
            t = time.time()
            comp = jax.jit(jax.grad(f)).lower(theta).compile()
            mem = comp.memory_analysis()
            row[f"compile_s_{'remat' if remat else 'plain'}"] = time.time() - t
            row[f"memory_mb_{'remat' if remat else 'plain'}"] = (
                (mem.temp_size_in_bytes + mem.output_size_in_bytes) / 2**20)
            if remat:
                t = time.time()
                g = np.asarray(comp(theta))
                row["grad_s"] = time.time() - t
                row["grad"] = g.tolist()
                fj = jax.jit(f)
                for h in (1e-3, 1e-6):
                    fd = []
                    for i in range(2):
                        e = jnp.zeros(2).at[i].set(h)
                        fd.append((float(fj(theta + e)) - float(fj(theta - e))) / (2 * h))
                    row[f"fd_{h:g}"] = fd
                    row[f"rel_error_{h:g}"] = (np.abs(g - fd) / np.abs(fd)).tolist()
        rows.append(row)
        print(f"{H:5d} steps: grad {np.round(row['grad'], 3).tolist()}  rel.err vs FD(1e-3) "
              f"{np.round(row['rel_error_0.001'], 4).tolist()}  FD(1e-6) "
              f"{np.round(row['rel_error_1e-06'], 6).tolist()}  memory remat "
              f"{row['memory_mb_remat']:.1f} MB, plain {row['memory_mb_plain']:.1f} MB",
              file=sys.stderr, flush=True)
    res = dict(cell="small", dtype="float64", velocity_mm_s=12.0, rows=rows,
               command="python benchmarks/grad_horizon.py" + (" --quick" if args.quick else ""))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "grad_horizon.json").write_text(json.dumps(res, indent=1))
        try:
            import matplotlib
            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
            fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
            H = [r["steps"] for r in rows]
            ax[0].loglog(H, [r["memory_mb_remat"] for r in rows], "o-", label="remat (per block)")
            ax[0].loglog(H, [r["memory_mb_plain"] for r in rows], "s-", label="no remat")
            ax[0].set_xlabel("differentiated steps")
            ax[0].set_ylabel("planned memory of grad [MB]")
            ax[0].legend()
            for i, name in enumerate(("log K", "log gamma")):
                ax[1].loglog(H, [max(r["rel_error_0.001"][i], 1e-12) for r in rows], "o-",
                             label=f"{name}, FD step 1e-3")
                ax[1].loglog(H, [max(r["rel_error_1e-06"][i], 1e-12) for r in rows], "s--",
                             label=f"{name}, FD step 1e-6")
            ax[1].set_xlabel("differentiated steps")
            ax[1].set_ylabel("|grad - FD| / |FD|")
            ax[1].legend(fontsize=7)
            fig.tight_layout()
            fig.savefig(out / "grad_horizon.png", dpi=120)
        except ImportError:
            pass
    if args.json:
        print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
