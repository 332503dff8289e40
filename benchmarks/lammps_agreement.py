"""Physics agreement of jaxgran and LAMMPS on the cohesionless paper-720 cell.

    python benchmarks/lammps_agreement.py [--quick] [--seeds 6] [--velocity 8]
        [--warmup 0.05] [--duration 0.3] [--deck region|disks] [--out DIR] [--json]

Both codes start from the same settled packings (one per seed; K = 0), at
rest and without tangential springs (LAMMPS cannot be given jaxgran's), and
run the same cell: ``--deck region`` (benchmarks/lammps/in.shear, jaxgran's
exact walls) or ``--deck disks`` (in.shear_disks, walls of disks as LAMMPS
users build them; jaxgran then runs capsule blades d thick, the blades'
width in that deck, on packings settled with them, and LAMMPS runs with the
OPENMP styles, as it is timed). Compared, after the warm-up:

* the effective friction of the cover, mu_eff = -<F_x> / <F_y> (force of the
  disks on the cover, means over the recorded time of each run);
* the mean cover height (dilation);
* the density of disk centres versus height, in bins of 1 d, from position
  snapshots every 2000 steps.

Errors: each seed is an independent run, so the error of a code's mean is
the standard error over seeds (s / sqrt(S)); the difference of the two codes
is judged by z = (a - b) / sqrt(se_a^2 + se_b^2) (|z| < 2: agreement within
the statistical errors). Writes ``agreement.json`` and ``agreement.png`` into
``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jaxgran as jg
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.compare_lammps import COHESIONLESS, DECKS, deck_spec, run_lammps  # noqa: E402
from jaxgran.analysis.spectra import density_profile  # noqa: E402
from jaxgran.engine.system import make_spec  # noqa: E402
from jaxgran.engine.packing import settled_packing

SNAP_EVERY = 2000


def _stats(per_seed):
    x = np.asarray(per_seed, float)
    return float(x.mean(0)) if x.ndim == 1 else x.mean(0), x.std(0, ddof=1) / np.sqrt(len(x))


def run_jaxgran(specs, seeds, warmup, duration, workdir, fresh_history=True):
    extra = [("blade_thickness", specs[0]["blade_thickness"])] if specs[0]["blade_thickness"] else []
    batch = jg.build_batch(["paper-720"] * len(seeds), [10 * sp["cover_velocity"] for sp in specs],
                           seeds=seeds, overrides=COHESIONLESS + extra)
    if fresh_history:
        # LAMMPS starts its contacts without tangential springs: so does jaxgran
        # here (the settled packing's springs otherwise hold the pile for a while).
        st = batch.state
        batch.state = st.set(hist=st.hist * 0, wall_hist=st.wall_hist * 0)
    out = Path(workdir) / "jaxgran.h5"
    t0 = time.perf_counter()
    res = jg.run(batch, duration=duration, warmup=warmup, out=str(out), overwrite=True,
                 chunk_steps=SNAP_EVERY, verbose=False, progress=False)
    wall = time.perf_counter() - t0
    import h5py
    with h5py.File(out, "r") as f:
        snap_t = f["snapshots/time"][...]
        pos = f["snapshots/pos"][...]            # [B, S, N, 2]
    sig = res.signals
    fx, fy, cy = (np.asarray(sig[k]) for k in ("cover_force_x", "cover_force_y", "cover_height"))
    t_rec0 = float(np.asarray(sig["time"])[0, 0])
    keep = snap_t[0] >= t_rec0 - 1e-12
    return dict(fx=fx, fy=fy, cy=cy, y=pos[:, keep, :, 1], wall_s=wall)


def run_lammps_seed(spec, start, warmup, duration, workdir, deck="region"):
    n_warm = int(round(warmup / spec["dt"]))
    n_run = int(round(duration / spec["dt"]))
    t0 = time.perf_counter()
    run_lammps(spec, start, workdir, ranks=1, n_warm=n_warm, n_run=n_run,
               dump_every=SNAP_EVERY, thermo_every=10000, out="lmp", timeout=7200,
               deck=deck, suffix=None if deck == "region" else "omp")
    wall = time.perf_counter() - t0
    f = np.loadtxt(Path(workdir) / "lmp.forces.txt", comments="#")
    # Snapshots: LAMMPS dumps at every multiple of SNAP_EVERY of the run.
    ys, cur, n_expect = [], [], spec["N"]
    with open(Path(workdir) / "lmp.dump") as fh:
        lines = fh.read().splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("ITEM: TIMESTEP"):
            step = int(lines[i + 1])
            n = int(lines[i + 3])
            rows = np.array([l.split() for l in lines[i + 9:i + 9 + n]], float)
            if step >= n_warm:
                ys.append(rows[np.argsort(rows[:, 0]), 2])
            i += 9 + n
        else:
            i += 1
    return dict(fx=f[:, 1], fy=f[:, 2], cy=f[:, 3], y=np.array(ys), wall_s=wall)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 seeds, 0.02 s warm-up, 0.05 s")
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--velocity", type=float, default=8.0, help="cover velocity, mm/s")
    ap.add_argument("--warmup", type=float, default=0.05)
    ap.add_argument("--duration", type=float, default=0.3)
    ap.add_argument("--deck", default="region", choices=DECKS)
    ap.add_argument("--out", default="lammps-agreement")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.seeds, a.warmup, a.duration = 2, 0.02, 0.05
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(a.seeds))
    specs = [deck_spec(make_spec("paper-720", COHESIONLESS + [("cover_velocity", a.velocity / 10.0)]),
                       a.deck) for _ in seeds]
    spec = specs[0]
    starts = [settled_packing(spec, s, verbose=False) for s in seeds]
    J = run_jaxgran(specs, seeds, a.warmup, a.duration, out)
    Ls = [run_lammps_seed(spec, st, a.warmup, a.duration, out / f"lammps-seed{s}", a.deck)
          for s, st in zip(seeds, starts)]
    d = spec["d"]
    y_max = float(max(np.nanmax(J["cy"]), max(np.max(l["cy"]) + starts[0]["cover_y"] for l in Ls)))

    def per_code(fx, fy, cy, ys):
        mu = [jg.effective_friction(a_, b_) for a_, b_ in zip(fx, fy)]
        prof = []
        for y in ys:
            c, rho = density_profile(y, d, y_max, bin_width=1.0)
            prof.append(np.asarray(rho))
        return np.array(mu), np.array([np.mean(c_) for c_ in cy]), np.array(prof), np.asarray(c)

    cy0 = np.array([st["cover_y"] for st in starts])
    muJ, hJ, pJ, centres = per_code(J["fx"], J["fy"], J["cy"], J["y"])
    muL, hL, pL, _ = per_code([l["fx"] for l in Ls], [l["fy"] for l in Ls],
                              [l["cy"] + c for l, c in zip(Ls, cy0)], [l["y"] for l in Ls])

    def compare(a_, b_):
        ma, sa = _stats(a_)
        mb, sb = _stats(b_)
        z = (ma - mb) / np.sqrt(sa ** 2 + sb ** 2)
        return ma, sa, mb, sb, z

    rows = {}
    for name, a_, b_ in (("mu_eff", muJ, muL), ("cover_height_d", hJ / d, hL / d)):
        ma, sa, mb, sb, z = compare(a_, b_)
        rows[name] = dict(jaxgran=ma, jaxgran_se=sa, lammps=mb, lammps_se=sb, z=z,
                          jaxgran_per_seed=list(map(float, a_)), lammps_per_seed=list(map(float, b_)))
    ma, sa, mb, sb, z = compare(pJ, pL)
    filled = (ma > 0.5) | (mb > 0.5)
    chi2 = float(np.nansum(np.where(filled, z ** 2, 0.0)))
    rows["density_profile"] = dict(
        centres_d=centres.tolist(), jaxgran=ma.tolist(), jaxgran_se=sa.tolist(),
        lammps=mb.tolist(), lammps_se=sb.tolist(), z=np.where(filled, z, np.nan).tolist(),
        bins_compared=int(filled.sum()), chi2=chi2, max_abs_z=float(np.nanmax(np.abs(z[filled]))))
    res = dict(deck=a.deck, blade_thickness=spec["blade_thickness"], velocity_mm_s=a.velocity, seeds=seeds, warmup_s=a.warmup, duration_s=a.duration,
               steps_recorded=int(round(a.duration / spec["dt"])), N=spec["N"],
               wall_s=dict(jaxgran_batch=J["wall_s"], lammps_total=sum(l["wall_s"] for l in Ls)),
               results=rows, command=" ".join(sys.argv))
    (out / "agreement.json").write_text(json.dumps(res, indent=1))
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        r = rows["density_profile"]
        for code, col in (("jaxgran", "C0"), ("lammps", "C3")):
            m_, s_ = np.array(r[code]), np.array(r[code + "_se"])
            ax[0].errorbar(m_, centres, xerr=2 * s_, color=col, label=code, capsize=2)
        ax[0].set_xlabel("disk centres per d of height per snapshot")
        ax[0].set_ylabel("height y / d")
        ax[0].legend()
        ax[0].set_title(f"density profile, {a.velocity:g} mm/s (bars: 2 s.e.)")
        for k, (code, col) in enumerate((("jaxgran", "C0"), ("lammps", "C3"))):
            v = rows["mu_eff"][code + "_per_seed"]
            ax[1].plot(np.full(len(v), k) + 0.05 * np.arange(len(v)), v, "o", color=col)
            ax[1].errorbar([k + 0.3], [rows["mu_eff"][code]], yerr=[2 * rows["mu_eff"][code + "_se"]],
                           fmt="s", color=col, capsize=4)
        ax[1].set_xticks([0, 1], ["jaxgran", "LAMMPS"])
        ax[1].set_ylabel("mu_eff = -<F_x>/<F_y> on the cover")
        ax[1].set_title("per seed (dots), mean ± 2 s.e.")
        fig.tight_layout()
        fig.savefig(out / "agreement.png", dpi=110)
    except ImportError:
        pass
    if a.json:
        print(json.dumps(res))
    else:
        for name in ("mu_eff", "cover_height_d"):
            r = rows[name]
            print(f"{name:15s} jaxgran {r['jaxgran']:.4f} ± {r['jaxgran_se']:.4f}   "
                  f"LAMMPS {r['lammps']:.4f} ± {r['lammps_se']:.4f}   z = {r['z']:+.2f}")
        r = rows["density_profile"]
        print(f"density profile: {r['bins_compared']} bins of 1 d, chi2 = {r['chi2']:.1f}, "
              f"max |z| = {r['max_abs_z']:.2f}")
        print(f"wall: jaxgran {J['wall_s']:.0f} s (batch of {len(seeds)}), "
              f"LAMMPS {res['wall_s']['lammps_total']:.0f} s (sequential)")
    return res


if __name__ == "__main__":
    main()
