"""How far the normal dashpot's velocity -- the full step (jaxgran's
default) or the half step (LAMMPS's, ``Config.half_step_dashpot``) --
moves gamma, as a target's ringdowns see it (issue 31).

    python experiments/dashpot_shift.py --target T.h5 --at gamma=G[,mu=M,...]
        [--set NAME=VALUE ...] [--seeds 0,1,2,3,4,5] [--step 0.1] --out FILE.json

The ringdown experiments of the protocol target T.h5 run on member
packings ``--seeds`` at the constants ``--at`` (over the target's cell and
``--set``), each settled and run there as a fit's members are
(protocol_fit.member_statistics): with the full-step dashpot, with the
half-step one, and with the half-step one at gamma times ``exp(--step)``,
every run on the same packings (common random numbers). Per ringdown
statistic: ``change`` = the mean over packings of ``log s_full - log
s_half`` with its se, the ``slope`` ``d mean log s / d log gamma`` from the
gamma step, and ``gamma_shift`` = ``-change / slope`` (log units) with its
se from the change's: to first order, how much lower a fit with the
full-step dashpot puts gamma than one with the half-step dashpot, on
the same data. Runs a few ringdowns; no fit.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from jaxgran.calibration.protocol_fit import member_statistics
from jaxgran.calibration.protocol_targets import ProtocolTarget, read_protocol_target
from jaxgran.cli import common
from jaxgran.model import params as P


def parse_values(text: str) -> dict:
    """``{name: value}`` from ``NAME=VALUE[,NAME=VALUE]`` (the CLI's
    ``--init`` reading and check), gamma among them."""
    out = common.values(text, "at")
    P.check_positive(out, "--at:")
    if "gamma" not in out:
        raise P.ParameterError("--at must give gamma (and the other calibrated constants)")
    return out


def shift(full, half, stepped, step: float) -> dict:
    """Per row of the ``[R, n]`` statistics: the change, its se, the slope
    and the gamma shift (module docstring)."""
    lf, lh, lg = (np.log(np.abs(np.asarray(a, np.float64))) for a in (full, half, stepped))
    d = lf - lh
    n = d.shape[-1]
    change, se = d.mean(-1), d.std(-1, ddof=1) / math.sqrt(n)
    slope = (lg - lh).mean(-1) / step
    return dict(change=change.tolist(), change_se=se.tolist(), slope=slope.tolist(),
                gamma_shift=(-change / slope).tolist(),
                gamma_shift_se=(se / np.abs(slope)).tolist())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", required=True)
    ap.add_argument("--at", required=True, metavar="gamma=G[,mu=M]")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="NAME=VALUE")
    ap.add_argument("--seeds", default="0,1,2,3,4,5")
    ap.add_argument("--step", type=float, default=0.1)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    try:
        values = parse_values(a.at)
        seeds = common.check_packings(common.csv(a.seeds, "seeds", int), a.seeds)
        if not 0 < abs(a.step) <= 0.5:
            raise P.ParameterError(f"--step must be in 0 < |step| <= 0.5 (log units), got {a.step}")
        if any(o.split("=", 1)[0].strip() == "half_step_dashpot" for o in a.overrides):
            raise P.ParameterError("--set half_step_dashpot=...: this study sets it both ways")
        target = read_protocol_target(a.target)
        ring = [e for e in target.experiments if e.protocol.kind == "ringdown"]
        if not ring:
            raise P.ParameterError(f"{a.target} has no ringdown experiment")
    except ValueError as e:                    # ParameterError is one
        print(f"dashpot_shift.py: error: {e}", file=sys.stderr)
        return 2
    sub = ProtocolTarget(ring, preset=target.preset, source=target.source)
    t0 = time.time()

    def run(vals, half):
        rows, per, ov = member_statistics(sub, vals, seeds=seeds, overrides=[
            *a.overrides, f"half_step_dashpot={int(half)}"])
        return rows, per, float(np.max(ov))
    rows, full, ov_f = run(values, False)
    _, half, ov_h = run(values, True)
    _, stepped, ov_s = run(dict(values, gamma=values["gamma"] * math.exp(a.step)), True)
    res = dict(command="python experiments/dashpot_shift.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), target=a.target, at=values,
        overrides=a.overrides, seeds=seeds, step=a.step, rows=rows,
        full=full.tolist(), half=half.tolist(), stepped=stepped.tolist(),
        max_overlap_d=max(ov_f, ov_h, ov_s), **shift(full, half, stepped, a.step),
        wall_s=time.time() - t0)
    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=1)
    for i, r in enumerate(rows):
        print(f"{r}: full - half {res['change'][i]:+.4f} +- {res['change_se'][i]:.4f} (log), "
              f"slope {res['slope'][i]:.3f}: gamma {100 * res['gamma_shift'][i]:+.2f} +- "
              f"{100 * res['gamma_shift_se'][i]:.2f} % (log) with the full-step dashpot; "
              f"{res['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
