"""Which protocol and which statistic pins which parameter (issue 31, item 1).

    python experiments/protocol_sensitivity.py --out DIR [--seeds 6] [--factor 1.4]
        [--quick]

On the small cell, every parameter of ``--params`` (default K, gamma, mu,
Y) is set to its preset value times ``1/factor`` and ``factor`` in turn, the
others at the preset's, and every setting runs the same packings (seeds
0..S-1, settled at the preset's constants: common random numbers, so the
differences between settings are not differences between packings).
Protocols (jaxgran.engine.protocols):

* a ringdown (the cover at rest kicked upward by 0.01 cm/s after 0.03 s of
  overdamped relaxation at the member's constants, 0.1 s recorded):
  the mode's frequency ``f``, damping ratio ``zeta`` and ``beta = 2 sigma /
  omega^2`` (sigma the decay rate, omega = 2 pi f): for stiffness-
  proportional damping C = beta K every mode has sigma = beta omega^2 / 2,
  and the contact law's c_n / k_n = gamma m_eff / (Y r_eff^2) is the same
  for every pair of equal disks, so beta carries gamma / Y with the
  packing's geometry largely divided out;
* a normal-load series: steady shear at 12 mm/s under extra loads 0, 2 and
  5 cover weights (0.05 s warm-up, 0.1 s recorded): the mean shear force
  ``-<F_x>`` at each load, and the line through them against the normal
  force ``M g + load`` -- slope (an effective friction) and intercept (the
  cohesion's share);
* a velocity step 12 -> 48 -> 12 mm/s (0.05 s warm-up, 0.02 s before, 0.05 s
  at 48, 0.05 s after): the force before, at the new rate (its second half)
  and after the return (its second half), and the transient: the mean
  force over the first 5 ms after the step up minus the new rate's.

For each statistic and parameter: the logarithmic sensitivity ``S = d ln
stat / d ln param`` from the two settings, its standard error over the
packings (from the per-packing differences), and ``|S| / (rel. sd of the
statistic between packings)``, how many packings' spread a doubling of the
parameter moves it (the table of docs/calibration.md section 12).
Writes DIR/protocol_sensitivity.json. ``--quick``: 2 seeds, short records.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import jax
import numpy as np

from jaxgran.calibration.protocol_stats import protocol_statistics
from jaxgran.engine import protocols as PR
from jaxgran.engine import system as S

PRESET = "small"


def settings(names, factor, base):
    out = [("base", {})]
    for n in names:
        for f in (1.0 / factor, factor):
            out.append((f"{n}x{f:.4g}", {n: base[n] * f}))
    return out


def common_dt(sets, protocol):
    """The smallest automatic dt of the settings (one step for the batch)."""
    return min(S.make_spec(PRESET, list(v.items()) + protocol.overrides())["dt"]
               for _, v in sets)


def run_batch(protocol, sets, seeds, dt):
    seeds_all = [sd for _ in sets for sd in seeds]
    values = [v for _, v in sets for _ in seeds]
    t0 = time.time()
    system, params = PR.build_members(PRESET, protocol, seeds_all, values=values, dt=dt)
    run = PR.make_protocol(system, protocol)
    sig, health = run(params)
    sig = jax.tree.map(np.asarray, sig)
    health = jax.tree.map(np.asarray, health)
    return sig, health, run, time.time() - t0


def statistics(protocol, sig, run) -> dict:
    """The protocol's statistics per member, float64 (protocol_stats)."""
    st = protocol_statistics(protocol, {k: np.asarray(v, np.float64) for k, v in sig.items()},
                             run.record_dt)
    return {k: np.asarray(v, np.float64) for k, v in st.items()}


def per_setting(x, n_sets, n_seeds):
    return np.asarray(x, np.float64).reshape(n_sets, n_seeds)


def sensitivities(stats: dict, sets, names, factor, n_seeds):
    """{stat: {param: dict(S, se, spread_rel, moved_in_spreads)}}."""
    labels = [s for s, _ in sets]
    out = {}
    for k, v in stats.items():
        v = per_setting(v, len(sets), n_seeds)
        base = v[0]
        rel_sd = float(np.std(base, ddof=1) / abs(np.mean(base))) if n_seeds > 1 else math.nan
        row = {}
        for n in names:
            lo = v[labels.index(f"{n}x{1 / factor:.4g}")]
            hi = v[labels.index(f"{n}x{factor:.4g}")]
            if np.any(lo * hi <= 0):
                # A statistic that changes sign: the difference in units of the base.
                d = (hi - lo) / np.mean(np.abs(base)) / (2 * math.log(factor))
            else:
                d = (np.log(np.abs(hi)) - np.log(np.abs(lo))) / (2 * math.log(factor))
            Sv = float(np.mean(d))
            se = float(np.std(d, ddof=1) / math.sqrt(n_seeds)) if n_seeds > 1 else math.nan
            row[n] = dict(S=Sv, se=se, moved_in_spreads=float(abs(Sv) * math.log(2) / rel_sd)
                          if rel_sd > 0 else math.nan)
        out[k] = dict(base_mean=float(np.mean(base)), base_rel_sd=rel_sd, by_param=row)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--factor", type=float, default=1.4)
    ap.add_argument("--params", default="K,gamma,mu,Y")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    if a.seeds < 2 or not a.factor > 1:
        print("protocol_sensitivity.py: error: --seeds must be >= 2 and --factor > 1",
              file=sys.stderr)
        return 2
    names = a.params.split(",")
    base = S.make_spec(PRESET)
    for n in names:
        if n not in base:
            print(f"protocol_sensitivity.py: error: --params: {n!r} is not a parameter",
                  file=sys.stderr)
            return 2
    seeds = list(range(2 if a.quick else a.seeds))
    sets = settings(names, a.factor, base)
    M_g = base["cover_mass"] * base["gravity"]
    short = 0.25 if a.quick else 1.0
    rd = PR.Ringdown(record_s=0.1 * (0.5 if a.quick else 1.0))
    loads = [0.0, 2 * M_g, 5 * M_g]
    shear = dict(warmup_s=0.05 * short, record_s=0.1 * short)
    vstep = PR.VelocityStep(12.0, 48.0, warmup_s=0.05 * short, before_s=0.02 * short,
                            step_s=0.05 * short, after_s=0.05 * short)
    res = dict(command="python experiments/protocol_sensitivity.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), preset=PRESET, seeds=seeds,
        factor=a.factor, settings=[s for s, _ in sets], protocols={})
    nS, nK = len(sets), len(seeds)

    # Ringdown.
    dt = common_dt(sets, rd)
    sig, health, run, wall = run_batch(rd, sets, seeds, dt)
    stats = statistics(rd, sig, run)
    res["protocols"]["ringdown"] = dict(
        protocol=PR.as_dict(rd), dt=dt, wall_s=wall, max_overlap_d=float(health["overlap"].max()),
        overlap_d=per_setting(health["overlap"], nS, nK).tolist(),
        values={k: per_setting(v, nS, nK).tolist() for k, v in stats.items()},
        sensitivities=sensitivities(stats, sets, names, a.factor, nK))
    print("ringdown", f"{wall:.1f} s", flush=True)

    # Normal-load series: one batch, the load a leaf of each member.
    prot = PR.SteadyShear(12.0, **shear)
    dt = common_dt(sets, prot)
    sets_l = [(f"{s}|{f}", dict(v, cover_load=f)) for s, v in sets for f in loads]
    sig, health, run, wall = run_batch(prot, sets_l, seeds, dt)
    fx = statistics(prot, sig, run)["force_x_mean"].reshape(nS, len(loads), nK)
    normal = M_g + np.asarray(loads)
    A = np.stack([np.ones_like(normal), normal], 1)
    coef = np.einsum("ij,sjk->sik", np.linalg.pinv(A), fx)        # [nS, 2, nK]
    stats = {f"shear_force_at_load_{i}": fx[:, i].reshape(-1) for i in range(len(loads))}
    stats["slope"] = coef[:, 1].reshape(-1)
    stats["intercept_dyn"] = coef[:, 0].reshape(-1)
    res["protocols"]["load_series"] = dict(
        protocol=PR.as_dict(prot), loads_dyn=loads, normal_force_dyn=normal.tolist(), dt=dt,
        wall_s=wall, max_overlap_d=float(health["overlap"].max()),
        overlap_d=np.asarray(health["overlap"], np.float64).reshape(nS, len(loads), nK).tolist(),
        values={k: per_setting(v, nS, nK).tolist() for k, v in stats.items()},
        sensitivities=sensitivities(stats, sets, names, a.factor, nK))
    print("load series", f"{wall:.1f} s", flush=True)

    # Velocity step.
    dt = common_dt(sets, vstep)
    sig, health, run, wall = run_batch(vstep, sets, seeds, dt)
    stats = statistics(vstep, sig, run)
    res["protocols"]["velocity_step"] = dict(
        protocol=PR.as_dict(vstep), dt=dt, wall_s=wall,
        max_overlap_d=float(health["overlap"].max()),
        overlap_d=per_setting(health["overlap"], nS, nK).tolist(),
        values={k: per_setting(v, nS, nK).tolist() for k, v in stats.items()},
        sensitivities=sensitivities(stats, sets, names, a.factor, nK))
    print("velocity step", f"{wall:.1f} s", flush=True)

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "protocol_sensitivity.json").write_text(json.dumps(res, indent=1))
    for pname, pr in res["protocols"].items():
        for k, v in pr["sensitivities"].items():
            cells = "  ".join(f"{n}: {d['S']:+.2f}+-{d['se']:.2f} ({d['moved_in_spreads']:.1f})"
                              for n, d in v["by_param"].items())
            print(f"{pname:14s} {k:24s} sd {v['base_rel_sd']:.3f}  {cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
