"""A calibration target from LAMMPS: the cover signals of the small cell.

    python experiments/lammps_target.py --out DIR [--velocities 4,12,24]
        [--set gamma=VALUE --set mu=VALUE ...] [--duration 0.5] [--warmup 0.05]
        [--seed 7] [--quick]

LAMMPS runs jaxgran's cell (benchmarks/lammps/in.shear, inputs written by
benchmarks/lammps/make_inputs.py from jaxgran's settled packing of the same
spec and seed) with cohesion off (K = 0: the deck has no capillary bonds)
and, by default, damping and friction off the preset's: gamma = 1.5 x the
small preset's (121.24 -> 181.87 cm/s), mu = 0.3 (preset 0.5). The time
step is jaxgran's automatic dt for those parameters (make_spec), so the
target is what jaxgran at the true parameters should reproduce up to the
differences listed in docs/performance.md, "Physics agreement".

Writes, per cover velocity V (mm/s), ``DIR/lammps_v{V}.csv`` in the format of
jaxgran.calibration.targets.read_csv (CGS; ``time, cover_force_x, cover_force_y,
cover_height, cover_x``), one row per record_every (20) steps, the warm-up
left out and time counted from the start of the shear:

* cover_force_x/y: the force of the disks on the cover (the deck's v_fcx,
  v_fcy: minus the cover walls' forces on the disks), means over the 20
  steps ending at the sample (the deck's fix ave/time 1 20 20), as jaxgran's
  /signals (window means);
* cover_height: the height of the cover plate's lower face, cy0 + cy (cy:
  the deck's displacement from the start), instantaneous at the sample step
  (thermo output), as jaxgran's /signals;
* cover_x: the imposed cover displacement at the sample step (the deck's
  v_cx, not wrapped), computed here from the same closed form.

And ``DIR/lammps_target.json``: the spec values, every -var passed to
LAMMPS, the geometry include, the LAMMPS version, wall time per velocity.
The LAMMPS inputs and the head and tail of its screen output stay in
``DIR/lammps_work/v{V}/``.

``--quick``: 12 mm/s only, 0.02 s warm-up, 0.05 s recorded (a pipeline check).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from benchmarks.compare_lammps import run_lammps  # noqa: E402  (imports jaxgran first)
from benchmarks.lammps.make_inputs import DECK, constants, write_inputs  # noqa: E402
from jaxgran.model import params as P  # noqa: E402
from jaxgran.engine.system import make_spec  # noqa: E402
from jaxgran.engine.packing import settled_packing

PRESET = "small"
GAMMA_FACTOR = 1.5
MU = 0.3
# in.shear averages the cover forces with "fix ave/time 1 20 20" (written
# only when dump_every > 0): the sample interval is fixed at 20 steps.
DECK_AVERAGE_STEPS = 20


def _vtag(v: float) -> str:
    return f"{v:g}"


def cover_x_imposed(spec: dict, t):
    """The deck's v_cx (make_inputs.write_inputs): v t^2 / (2 t_r) during the
    ramp, v (t - t_r / 2) after; not wrapped into [0, L)."""
    t = np.asarray(t, np.float64)
    v, tr = spec["cover_velocity"], spec["ramp_time"]
    if tr <= 0:
        return v * t
    return v * np.where(t < tr, t * t / (2 * tr), t - 0.5 * tr)


def parse_thermo(stdout: str) -> dict:
    """{step: [columns]} of every thermo row (header ``Step ...``) in ``stdout``."""
    rows, header = {}, None
    for line in stdout.splitlines():
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "Step":
            header = tok
            continue
        if header is None:
            continue
        if line.startswith("Loop time"):
            header = None
            continue
        if len(tok) == len(header):
            try:
                vals = [float(x) for x in tok]
            except ValueError:
                continue
            rows[int(vals[0])] = dict(zip(header, vals))
    return rows


def _parse_vars(args: list) -> dict:
    out = {}
    for i in range(0, len(args), 3):
        assert args[i] == "-var"
        k, v = args[i + 1], args[i + 2]
        try:
            out[k] = int(v)
        except ValueError:
            try:
                out[k] = float(v)
            except ValueError:
                out[k] = v
    return out


def run_velocity(spec: dict, start: dict, v_mm_s: float, n_warm: int, n_run: int, out: Path,
                 seed: int) -> dict:
    """One LAMMPS run; writes the CSV and returns its record for the JSON."""
    rec = spec["record_every"]
    work = out / "lammps_work" / f"v{_vtag(v_mm_s)}"
    # The deck writes the averaged forces only when dump_every > 0: a dump
    # period longer than the whole run keeps the dump file empty.
    dump_every = 2 * (n_warm + n_run) + 1
    kw = dict(n_warm=n_warm, n_run=n_run, thermo_every=rec, dump_every=dump_every, out="lmp")
    # The -var list LAMMPS gets (run_lammps writes the same files again).
    args = write_inputs(spec, start, work, **kw)
    t0 = time.perf_counter()
    loop_s, steps, stdout = run_lammps(spec, start, work, ranks=1, timeout=6 * 3600, **kw)
    wall = time.perf_counter() - t0
    assert steps == n_run, (steps, n_run)
    m = re.search(r"LAMMPS \(([^)]*)\)", stdout)
    version = m.group(1) if m else "unknown"
    lines = stdout.splitlines()
    (work / "lammps_screen_head_tail.txt").write_text(
        "\n".join(lines[:80] + ["[... thermo rows left out ...]"] + lines[-40:]) + "\n")
    dump = work / "lmp.dump"
    if dump.exists() and dump.stat().st_size == 0:
        dump.unlink()

    f = np.loadtxt(work / "lmp.forces.txt", comments="#", ndmin=2)   # step fcx fcy <cy>
    steps_f = f[:, 0].astype(np.int64)
    expect = n_warm + rec * np.arange(1, n_run // rec + 1)
    if not np.array_equal(steps_f, expect):
        raise RuntimeError(f"{work}/lmp.forces.txt: steps {steps_f[:3]}... != expected {expect[:3]}...")
    thermo = parse_thermo(stdout)
    missing = [s for s in steps_f if s not in thermo]
    if missing:
        raise RuntimeError(f"thermo rows missing for steps {missing[:5]} (of {len(missing)})")
    cy = np.array([thermo[s]["v_cy"] for s in steps_f])
    cy0 = float(start["cover_y"])
    t = steps_f * spec["dt"]
    sig = dict(time=t, cover_force_x=f[:, 1], cover_force_y=f[:, 2], cover_height=cy0 + cy,
               cover_x=cover_x_imposed(spec, t))
    csv = out / f"lammps_v{_vtag(v_mm_s)}.csv"
    head = [f"# velocity_mm_s = {v_mm_s!r}",
            "# units = cgs",
            f"# source = LAMMPS {version}, benchmarks/lammps/in.shear, experiments/lammps_target.py",
            f"# cell = jaxgran preset {spec['preset']}, K = {spec['K']!r}, gamma = {spec['gamma']!r}, "
            f"mu = {spec['mu']!r}, dt = {spec['dt']!r} s, packing seed {seed}",
            f"# force = mean over {rec} steps (fix ave/time 1 {rec} {rec}, the steps ending at the "
            "sample; 6 significant digits, the %g of fix ave/time); force of the disks on the cover",
            f"# cover_height = instantaneous at the sample step: cover_y0 {cy0!r} cm + the deck's cy",
            "# cover_x = imposed cover displacement at the sample step (not wrapped)",
            f"# time = step * dt from the start of the shear; warm-up ({n_warm} steps) not written",
            "time,cover_force_x,cover_force_y,cover_height,cover_x"]
    cols = ("time", "cover_force_x", "cover_force_y", "cover_height", "cover_x")
    body = "\n".join(",".join(f"{sig[c][i]:.12g}" for c in cols) for i in range(len(t)))
    csv.write_text("\n".join(head) + "\n" + body + "\n")
    means = {k: float(np.mean(sig[k])) for k in ("cover_force_x", "cover_force_y", "cover_height")}
    print(f"  {v_mm_s:g} mm/s: {len(t)} samples, wall {wall:.1f} s (loop {loop_s:.1f} s); "
          f"<Fx> {means['cover_force_x']:.4g} dyn, <Fy> {means['cover_force_y']:.4g} dyn, "
          f"<h> {means['cover_height']:.5g} cm -> {csv}", flush=True)
    return dict(velocity_mm_s=v_mm_s, csv=csv.name, workdir=str(work.relative_to(out)),
                n_samples=int(len(t)), wall_s=wall, lammps_loop_s=loop_s, lammps_version=version,
                lammps_vars=_parse_vars(args),
                geom_in=(work / "geom.in").read_text().splitlines(),
                walls_in=(work / "walls.in").read_text().splitlines(),
                means=means)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--velocities", default="4,12,24", help="cover velocities, mm/s (comma-separated)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                    help="jaxgran spec override (after the defaults K=0, gamma=1.5x preset, mu=0.3)")
    ap.add_argument("--duration", type=float, default=0.5, help="recorded time, s")
    ap.add_argument("--warmup", type=float, default=0.05, help="warm-up (not written), s")
    ap.add_argument("--seed", type=int, default=7, help="packing seed")
    ap.add_argument("--quick", action="store_true", help="12 mm/s, 0.02 s warm-up, 0.05 s")
    a = ap.parse_args(argv)
    if a.quick:
        a.velocities, a.warmup, a.duration = "12", 0.02, 0.05
    for item in a.overrides:
        name, _, text = item.partition("=")
        name = name.strip()
        if name == "K":
            try:
                k_val = float(text)
            except ValueError:
                k_val = float("nan")
            if k_val != 0.0:
                print(f"lammps_target: K must be 0 (in.shear has no cohesion), got --set {item}",
                      file=sys.stderr)
                return 2
        if name == "cover_velocity":
            print("lammps_target: give the cover velocities with --velocities, not --set",
                  file=sys.stderr)
            return 2
    velocities = [float(x) for x in a.velocities.split(",") if x.strip()]
    if not velocities or any(not (math.isfinite(v) and v > 0) for v in velocities):
        print(f"lammps_target: --velocities must be positive mm/s, got {a.velocities!r}", file=sys.stderr)
        return 2
    if a.warmup <= 0 or a.duration <= 0:
        print("lammps_target: --warmup and --duration must be > 0 s", file=sys.stderr)
        return 2

    gamma0 = P.preset(PRESET)["gamma"]
    base = [("K", 0.0), ("gamma", GAMMA_FACTOR * gamma0), ("mu", MU)] + list(a.overrides)
    specs = {v: make_spec(PRESET, base + [("cover_velocity", v / 10.0)]) for v in velocities}
    spec0 = specs[velocities[0]]
    constants(spec0)                        # refuses what the deck cannot run (rotation, ...)
    rec = spec0["record_every"]
    if rec != DECK_AVERAGE_STEPS:
        print(f"lammps_target: record_every must be {DECK_AVERAGE_STEPS} (the deck's fix ave/time), "
              f"got {rec}", file=sys.stderr)
        return 2
    dt = spec0["dt"]
    n_warm = rec * int(math.ceil(a.warmup / dt / rec))
    n_run = rec * int(math.ceil(a.duration / dt / rec))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"{PRESET}: K = {spec0['K']:g}, gamma = {spec0['gamma']:.6g}, mu = {spec0['mu']:g}, "
          f"dt = {dt:.6g} s; warm-up {n_warm} steps, recorded {n_run} steps "
          f"({n_run // rec} samples of {rec} steps) per velocity", flush=True)
    t0 = time.perf_counter()
    start = settled_packing(spec0, a.seed, verbose=False)     # independent of cover_velocity
    settle_s = time.perf_counter() - t0
    runs = [run_velocity(specs[v], start, v, n_warm, n_run, out, a.seed) for v in velocities]
    keys = ("preset", "N", "L", "h", "d", "n_blades", "blade_thickness", "Y", "kt_ratio", "gamma",
            "mu", "K", "cover_load", "dt", "record_every", "gravity", "disk_mass", "cover_mass",
            "ramp_time", "rotation", "dtype")
    info = dict(
        command=" ".join([Path(sys.executable).name] + sys.argv),
        date=time.strftime("%Y-%m-%d %H:%M:%S"), machine=platform.processor() or platform.machine(),
        deck=str(DECK.relative_to(ROOT)), lammps_version=runs[0]["lammps_version"], mpi_ranks=1,
        preset=PRESET, seed=a.seed, velocities_mm_s=velocities, warmup_s=a.warmup,
        duration_s=a.duration, n_warm=n_warm, n_run=n_run, sample_steps=rec,
        sample_dt_s=rec * dt, overrides=[list(o) if isinstance(o, tuple) else o for o in base],
        spec={k: spec0[k] for k in keys}, preset_gamma=gamma0, preset_mu=P.preset(PRESET)["mu"],
        lammps_constants={k: v for k, v in constants(spec0).items() if k != "vx"},
        cover_y0=float(start["cover_y"]), settle_s=settle_s,
        wall_s={_vtag(r["velocity_mm_s"]): r["wall_s"] for r in runs},
        runs=runs)
    (out / "lammps_target.json").write_text(json.dumps(info, indent=1))
    print(f"wrote {len(runs)} CSV file(s) and lammps_target.json into {out} "
          f"(LAMMPS {sum(r['wall_s'] for r in runs):.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
