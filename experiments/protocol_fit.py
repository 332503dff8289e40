"""gamma from a ringdown target: a synthetic truth, its packings' records
written as a protocol target, and the Gauss-Newton fit with jacfwd through
the protocol from starts off by 2x (issue 31; docs/calibration.md 12).

    python experiments/protocol_fit.py --out DIR [--truth-factor 1.3]
        [--target-seeds 8] [--seeds 8] [--quick]

The truth is the small preset with gamma times ``--truth-factor``; the
target is its ringdown (engine.protocols.Ringdown defaults) on packings
100.. (settled at the preset's constants, relaxed at the truth's), of which
only the recorded signals are written (DIR/target.h5, read back before the
fit). The fit runs on packings 0.. of its own. Writes DIR/protocol_fit.json:
per start the estimate, its 68 % interval, the error, the iterations and
the wall time. ``--quick``: 3 target and 3 member packings, 0.05 s records.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from jaxgran.calibration import protocol_targets as T
from jaxgran.calibration.protocol_fit import fit_ringdown
from jaxgran.engine import protocols as PR
from jaxgran.engine import system as S


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--truth-factor", type=float, default=1.3)
    ap.add_argument("--target-seeds", type=int, default=8)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.target_seeds, a.seeds = 3, 3
    if a.target_seeds < 2 or a.seeds < 2 or not a.truth_factor > 0:
        print("protocol_fit.py: error: --target-seeds and --seeds must be >= 2, "
              "--truth-factor > 0", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    prot = PR.Ringdown(record_s=0.05 if a.quick else 0.1)
    g0 = S.make_spec("small")["gamma"]
    truth = g0 * a.truth_factor
    t0 = time.time()
    tseeds = list(range(100, 100 + a.target_seeds))
    system, params = PR.build_members("small", prot, tseeds,
                                      values=[{"gamma": truth}] * len(tseeds))
    run = PR.make_protocol(system, prot)
    sig, _ = run(params)
    sig = jax.tree.map(np.asarray, sig)
    target = T.ProtocolTarget([T.Experiment(prot, T.records_from_run(prot, sig, range(len(tseeds))),
                                            "ringdown")], preset="small")
    T.write_protocol_target(out / "target.h5", target)
    target = T.read_protocol_target(out / "target.h5")
    target_wall = time.time() - t0
    res = dict(command="python experiments/protocol_fit.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), truth={"gamma": truth},
        preset_gamma=g0, target_seeds=tseeds, seeds=list(range(a.seeds)),
        target_wall_s=target_wall, starts=[])
    for factor in (2.0, 0.5):
        r = fit_ringdown(target, names=("gamma",), init={"gamma": truth * factor},
                         seeds=range(a.seeds), iterations=a.iterations, verbose=True)
        lo, hi = r.interval_68["gamma"]
        row = dict(init_factor=factor, **r.as_json(),
                   error_rel=r.estimate["gamma"] / truth - 1,
                   truth_inside_68=bool(lo <= truth <= hi),
                   truth_inside_95=bool(abs(np.log(truth / r.estimate["gamma"]))
                                        <= 1.96 * np.log(hi / r.estimate["gamma"])))
        res["starts"].append(row)
        print(f"start x{factor}: gamma = {r.estimate['gamma']:.5g} (truth {truth:.5g}, "
              f"{100 * row['error_rel']:+.2f} %), 68 % [{lo:.5g}, {hi:.5g}], {r.wall_s:.0f} s",
              flush=True)
    (out / "protocol_fit.json").write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
