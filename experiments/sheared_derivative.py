"""The pathwise derivative of a sheared protocol against common-random-
number differences at several steps (docs/calibration.md 14.6).

    python experiments/sheared_derivative.py --out FILE.json [--record-s 0.004]

Steady shear at 4 mm/s under one cover weight of extra load, from packing 0
of the small cell settled in float64; the statistics ``log force_x_mean``
and ``log height_mean`` of the record; ``jax.jacfwd`` through the protocol
in ``log K``, ``log mu``, ``log gamma`` against central differences from the
same state with steps ``h`` of 1e-3 .. 1e-7 in log units. Where no discrete
event (a bond's rupture, a contact's first step) moves between two time
steps within ``+-h`` the two agree; where one does, the difference carries
its jump, of order ``jump / h``, which the pathwise derivative does not see.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import numpy as np

from jaxgran.calibration.protocol_stats import statistics_fn
from jaxgran.engine import protocols as PR

NAMES = ("K", "mu", "gamma")
STEPS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--record-s", type=float, default=0.004)
    a = ap.parse_args(argv)
    if not a.record_s > 0:
        print(f"sheared_derivative.py: error: --record-s must be > 0, got {a.record_s}",
              file=sys.stderr)
        return 2
    t0 = time.time()
    jax.config.update("jax_enable_x64", True)
    prot = PR.SteadyShear(4.0, load_dyn=541.5, warmup_s=0.0, record_s=a.record_s)
    system, _ = PR.build_members("small", prot, [0], overrides=[("dtype", "float64")])
    f = statistics_fn(system, prot)
    x0 = np.log([float(system.specs[0][k]) for k in NAMES])

    def stats(lx):
        st, _ = f({k: jax.numpy.exp(lx[i]) for i, k in enumerate(NAMES)})
        return jax.numpy.log(jax.numpy.stack([st["force_x_mean"][0], st["height_mean"][0]]))
    J = np.asarray(jax.jacfwd(stats)(jax.numpy.asarray(x0)))
    res = dict(command="python experiments/sheared_derivative.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), record_s=a.record_s, dt=system.spec["dt"],
        names=list(NAMES), rows=["log force_x_mean", "log height_mean"],
        jacfwd=J.tolist(), differences={})
    for h in STEPS:
        fd = np.stack([(np.asarray(stats(x0 + h * e)) - np.asarray(stats(x0 - h * e))) / (2 * h)
                       for e in np.eye(len(NAMES))], 1)
        res["differences"][f"{h:g}"] = dict(value=fd.tolist(),
                                            abs_error=np.abs(fd - J).tolist())
        print(f"h = {h:g}: largest |difference - jacfwd| per parameter",
              np.abs(fd - J).max(0), flush=True)
    res["wall_s"] = time.time() - t0
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
