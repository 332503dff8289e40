"""A matched pair: jaxgran and LAMMPS at the same mu and gamma, on the same
packings, with the same protocol (issue 11, docs/calibration.md section 11,
blocker 3).

    python experiments/lammps_matched.py [--out docs/calibration/lammps_matched]
        [--seeds 7,8,9,10] [--velocities 4,12,24]
        [--targets docs/calibration/lammps_repeats] [--mus 0.3169,0.34]
        [--points "mu=0.3169,gamma=116.8"]
        [--variants kept_springs,blade,half_step,half_step+blade,wrap_reset,
                    half_step+blade+wrap_reset,float64]
        [--check-steps 4000] [--no-lammps-check] [--no-setup-mimic] [--quick]
    python experiments/lammps_matched.py --reanalyze DIR/matched.json --out DIR

The LAMMPS side is the existing target (``--targets``: ``seed{S}/lammps_v{V}.csv``
and ``seed{S}/lammps_target.json``, made by experiments/lammps_target.py):
preset small, K = 0, gamma = 1.5 x the preset's (181.865 cm/s), mu = 0.3,
dt = 3.616e-6 s, jaxgran's settled packing of seed S, 0.05 s of warm-up
(13,840 steps) and 0.35 s of records (96,800 steps), one record per 20 steps.

The jaxgran side runs the same spec (dt taken from the target's JSON, and
checked against make_spec's), from the same packings (the settled packing of
the mu = 0.3 spec, checked against the target's ``data.shear``, for every
variant: a variant changes the physics, never the start), with the same
step count: 692 warm-up records, then 4840 records, so that every jaxgran
record ends on the same step as a LAMMPS record and averages the same 20
steps (LAMMPS: ``fix ave/time 1 20 20`` of the cover walls' force, the steps
ending at the sample; jaxgran's /signals: the mean of the 20 steps of the
record; cover height instantaneous at the sample step in both). The driver
is jaxgran's own Runner (what ``jaxgran.run`` uses), called chunk by chunk,
so that no rounding of the warm-up to whole chunks shifts the records. All
members of a batch advance together (one batch per step function and dtype).

The start follows LAMMPS's: the forces of the first half-kick are those of
a LAMMPS setup, i.e. at rest (in.shear's moving regions have zero velocity
at a setup: measured, the cover blades' dashpot is absent from the setup
step's cover force) and without advancing the springs. in.shear does a
second setup between the warm-up and the records (its second ``run``);
jaxgran does the same there unless ``--no-setup-mimic``.

Variants (``--variants``, components joined by '+' combine):

* ``matched`` (always): tangential springs zeroed at the start (LAMMPS's
  data file carries none), jaxgran's step as it is (normal dashpot on the
  predicted velocity v_n + dt a_n), float32, blades as segments.
* ``mu=<value>`` for each of ``--mus``: as matched at another mu, same
  packing; with matched, per-seed lines <Fx>(mu), whose slope gives the mu
  at which jaxgran's <Fx> equals LAMMPS's.
* ``point(mu=.. gamma=..)`` for each of ``--points`` (default: the
  calibration's whole estimate, mu = 0.3169 with gamma = 116.8): as matched
  at that mu and gamma (same packing, same dt).
* ``kept_springs``: the settled packing's tangential springs kept
  (jaxgran's default start; difference (a)).
* ``half_step``: the normal dashpot on the half-step velocity v_{n+1/2} (and
  the cover's half-step vy), as LAMMPS's velocity Verlet evaluates it
  (difference (b)): the spec switch ``half_step_dashpot=1``
  (``Config.half_step_dashpot``).
* ``blade``: blade_thickness = 2 x 1e-4 d = 4e-6 cm, the width of the
  deck's blade blocks (make_inputs.EPS; capsules instead of square-ended
  blocks, the same to 2e-6 cm at the tips; difference (c)).
* ``wrap_reset``: found while comparing the codes step by step: in in.shear
  a disk touching the cover blade that sits on the periodic boundary loses
  that contact's tangential spring when LAMMPS wraps it across x = 0 (each
  blade copy, at x and x + L, is a fix of its own). This variant does the
  same in jaxgran, the spec switch ``cover_blade_wrap_reset=1``
  (``Config.cover_blade_wrap_reset``): the spring of the cover-blade slot is
  set to 0 when a disk wraps.
* ``float64``: dtype float64 (LAMMPS computes in double); its batch runs last.

Compared per velocity, over seeds: <Fx>, <Fy>, <h>, mu_eff = -<Fx>/<Fy>, and
the standard deviations of Fx, Fy, h over the records of a run; mean over
seeds with the standard error over seeds; z of the difference, unpaired
(the two codes' s.e. combined) and paired (the per-seed difference: the same
packing in both codes). Record by record, how long the two codes' Fx stay
the same trajectory. And a deterministic check (``--check-steps``): LAMMPS
is rerun here from each packing, without warm-up, and every variant's first
records are compared with it record by record.

Writes ``DIR/matched.json`` (every number, commands, wall times) and
``DIR/SECTION.md`` (the section text for docs/calibration.md; its tables are
the JSON's ``tables``, the numbers formatted there once), and the LAMMPS
check runs' inputs and outputs in ``DIR/lammps_check/`` with
``--keep-lammps-check`` (else in a temporary folder, removed). ``--reanalyze``
redoes the comparisons, tables and text from a stored matched.json (its
per-run numbers), without simulating.

Significance: with S seeds the standard errors have S - 1 degrees of
freedom; the text calls a difference significant where |z| passes the 95 %
quantile of Student's t (3.18 for 4 seeds), not 2.

``--quick``: seed 7, 12 mm/s, 0.01 s of records after the same 0.05 s of
warm-up (compared with the target's records of the same steps), variants
matched, mu=0.3169 and half_step+blade+wrap_reset, a 400-step check;
under a minute.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
import jaxgran  # noqa: E402

jaxgran.configure()  # first: XLA's log level, CPU devices, compilation cache
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxgran.model import params as P  # noqa: E402
from jaxgran.engine.runner import Runner  # noqa: E402
from jaxgran.model.step import make_step  # noqa: E402
from jaxgran.engine.system import assemble, make_spec  # noqa: E402
from jaxgran.engine.packing import settled_packing

PRESET = "small"
MU_TRUE = 0.3
MU_CALIBRATED = 0.3169            # docs/calibration.md section 10, four packings
# The whole estimate of that fit (docs/calibration/lammps_fit_repeats.json).
FIT_POINT = "mu=0.3169,gamma=116.8"
GAMMA_FACTOR = 1.5
EPS_D = 1e-4                      # benchmarks/lammps/make_inputs.EPS: blade half-width in d
DEFAULT_TARGETS = ROOT / "docs" / "calibration" / "lammps_repeats"
DEFAULT_OUT = ROOT / "docs" / "calibration" / "lammps_matched"
VARIANT_DOC = {
    "matched": "tangential springs zeroed at the start, predicted-velocity dashpot, float32, segment blades",
    "mu": "as matched, another mu (same packing)",
    "point": "as matched, another mu and gamma (same packing, same dt)",
    "kept_springs": "as matched, the settled packing's tangential springs kept",
    "blade": "as matched, blade_thickness = 4e-6 cm (the deck's blocks are 2 x 1e-4 d wide)",
    "half_step": "as matched, normal dashpot on the half-step velocity (LAMMPS's)",
    "wrap_reset": "as matched, a cover-blade contact's spring reset when its disk crosses x = 0 (in.shear's blade copies)",
    "float64": "as matched, float64",
}
OBS = ("fx", "fy", "h", "mu_eff", "sd_fx", "sd_fy", "sd_h")
# Two-sided 95 % quantiles of Student's t by degrees of freedom (seeds - 1):
# with 4 seeds the s.e. over seeds has 3 degrees of freedom, and |z| must
# pass 3.18, not 2, to be a 95 % significant difference.
T_CRIT_95 = {1: 12.71, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
             9: 2.262, 10: 2.228}
OBS_DOC = {"fx": "<Fx> [dyn]", "fy": "<Fy> [dyn]", "h": "<h> [cm]",
           "mu_eff": "mu_eff = -<Fx>/<Fy>", "sd_fx": "sd(Fx) [dyn]", "sd_fy": "sd(Fy) [dyn]",
           "sd_h": "sd(h) [cm]"}


def source_info() -> dict:
    """Which jaxgran ran: the git commit of ROOT and whether jaxgran/ differs
    from it, or (ROOT not a git checkout, e.g. a ``git archive`` export) the
    commit named by the environment variable JAXGRAN_SOURCE_COMMIT."""
    import os
    import subprocess
    info = dict(root=str(ROOT), jaxgran_file=jaxgran.__file__)
    try:
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=30)
        if head.returncode == 0:
            st = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "jaxgran"],
                                capture_output=True, text=True, timeout=30)
            info.update(git_head=head.stdout.strip(), jaxgran_modified=bool(st.stdout.strip()))
            return info
    except (OSError, subprocess.SubprocessError):
        pass
    info.update(git_head=os.environ.get("JAXGRAN_SOURCE_COMMIT"), jaxgran_modified=None,
                note="not a git checkout (an export of the commit named)")
    return info


def vtag(v: float) -> str:
    return f"{v:g}"


# ---------------------------------------------------------------------------
# LAMMPS side
# ---------------------------------------------------------------------------

def read_csv(path: Path) -> dict:
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    head = lines[0].split(",")
    a = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])
    return {k: a[:, i] for i, k in enumerate(head)}


def load_targets(tdir: Path, seeds, velocities):
    out, info = {}, {}
    for s in seeds:
        j = json.loads((tdir / f"seed{s}" / "lammps_target.json").read_text())
        info[s] = j
        for v in velocities:
            out[(s, v)] = read_csv(tdir / f"seed{s}" / f"lammps_v{vtag(v)}.csv")
    return out, info


def data_positions(path: Path, n: int):
    """Disk centres and the cover atom's height from a deck's data.shear."""
    rows = {}
    lines = path.read_text().splitlines()
    i = lines.index("Atoms # sphere") + 2
    for ln in lines[i:]:
        tok = ln.split()
        if len(tok) < 7:
            break
        rows[int(tok[0])] = (float(tok[4]), float(tok[5]))
    pos = np.array([rows[k + 1] for k in range(n)])
    return pos, rows[n + 1][1]


# ---------------------------------------------------------------------------
# jaxgran side
# ---------------------------------------------------------------------------

def make_member(name: str, mu: float, spec_base, v: float, seed: int, start: dict, *,
                zero_springs=True, blade=0.0, dashpot="predicted", wrap_reset=False,
                dtype="float32", gamma=None):
    # The two LAMMPS choices are switches of the model (params.Config).
    ov = spec_base + [("mu", mu), ("cover_velocity", v / 10.0), ("blade_thickness", blade),
                      ("dtype", dtype), ("half_step_dashpot", dashpot == "half"),
                      ("cover_blade_wrap_reset", bool(wrap_reset))] + (
        [("gamma", gamma)] if gamma is not None else [])
    return dict(name=name, seed=seed, v=v, mu=mu, zero_springs=zero_springs, blade=blade,
                dashpot=dashpot, wrap_reset=wrap_reset, dtype=dtype, spec=make_spec(PRESET, ov),
                start=start)


def largest_divisor(n: int, cap: int) -> int:
    for k in range(min(n, cap), 0, -1):
        if n % k == 0:
            return k
    return 1


def setup_params(params):
    """The parameters of a LAMMPS setup force evaluation (``run`` command):
    the moving regions' velocity is 0 there (in.shear's region velocity is
    a finite difference that LAMMPS restarts at every run: measured, the
    cover blades' dashpot vanishes from the setup step's cover force) and
    the tangential springs are not advanced (dt = 0 in the increment)."""
    return P.substitute(params, {"cover_velocity": 0.0, "dt": 0.0})


def run_batch(members, n_warm: int, n_main: int, n_check: int, label: str, log, *,
              setup_mimic: bool = True):
    """One jaxgran batch: every member from its start, springs zeroed where
    asked, then n_warm + n_main records in chunks that end on the same steps
    as LAMMPS's records. Returns per-member signals.

    The forces of the first half-kick are those of LAMMPS's setup: at rest
    (no wall velocity), with the springs as given (zeroed: no tangential
    force). ``setup_mimic``: the same again between the warm-up and the
    records, where in.shear's second ``run`` command does a setup (LAMMPS's
    velocity-Verlet then starts the records from those forces)."""
    dashpot = {m["dashpot"] for m in members}
    wrap = {m["wrap_reset"] for m in members}
    dtype = {m["dtype"] for m in members}
    assert len(dashpot) == 1 and len(dtype) == 1 and len(wrap) == 1, (dashpot, wrap, dtype)
    t0 = time.perf_counter()
    specs = [m["spec"] for m in members]
    sysm = assemble(specs, [m["seed"] for m in members], [m["start"] for m in members],
                    batched=True)
    st = sysm.state
    keep = jnp.asarray([0.0 if m["zero_springs"] else 1.0 for m in members], st.hist.dtype)
    st = st.set(hist=st.hist * keep[:, None, None], wall_hist=st.wall_hist * keep[:, None, None])
    stages = make_step(sysm.config, sysm.builder)
    setup = jax.jit(jax.vmap(stages.initial_forces))
    sysm.state = setup(setup_params(sysm.params), st)
    jax.block_until_ready(sysm.state.force)
    build_s = time.perf_counter() - t0
    runner = Runner(sysm, verbose=False)
    parts_w, parts_m = [], []
    t1 = time.perf_counter()
    cw = largest_divisor(n_warm, 700)
    done = 0
    first_s = None
    while done < n_warm:
        parts_w.append(runner.chunk(cw))
        done += cw
        if first_s is None:
            first_s = time.perf_counter() - t1
    if setup_mimic:
        sysm.state = setup(setup_params(sysm.params), sysm.state)
    cm = largest_divisor(n_main, 500)
    done = 0
    while done < n_main:
        parts_m.append(runner.chunk(cm))
        done += cm
        log(f"  [{label}] {done}/{n_main} records, {time.perf_counter() - t1:.0f} s")
    run_s = time.perf_counter() - t1
    cat = lambda parts: {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}
    w, s = cat(parts_w), cat(parts_m)
    out = []
    for b, m in enumerate(members):
        out.append(dict(
            time=s["time"][b], fx=s["cover_force_x"][b].astype(np.float64),
            fy=s["cover_force_y"][b].astype(np.float64), h=s["cover_height"][b].astype(np.float64),
            check=dict(time=w["time"][b][:n_check], fx=w["cover_force_x"][b][:n_check].astype(float),
                       fy=w["cover_force_y"][b][:n_check].astype(float),
                       h=w["cover_height"][b][:n_check].astype(float))))
    steps = (n_warm + n_main) * members[0]["spec"]["record_every"]
    timing = dict(label=label, members=len(members), dashpot=dashpot.pop(), wrap_reset=wrap.pop(),
                  dtype=dtype.pop(),
                  build_s=build_s, first_chunk_s_incl_compile=first_s, run_s=run_s,
                  steps=steps, chunk_records=dict(warmup=cw, main=cm),
                  us_per_system_step=1e6 * run_s / steps / len(members),
                  cpu_devices=len(jax.devices()))
    log(f"  [{label}] {len(members)} systems x {steps} steps in {run_s:.1f} s "
        f"(+ {build_s:.1f} s build; first chunk incl. compile {first_s:.1f} s)")
    return out, timing


# ---------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------

def per_run(fx, fy, h) -> dict:
    return dict(fx=float(np.mean(fx)), fy=float(np.mean(fy)), h=float(np.mean(h)),
                mu_eff=float(jaxgran.effective_friction(fx, fy)), sd_fx=float(np.std(fx, ddof=1)),
                sd_fy=float(np.std(fy, ddof=1)), sd_h=float(np.std(h, ddof=1)))


def track_stats(fx_j, fx_l, dt_rec: float) -> dict:
    """How long the recorded Fx of the two codes stay the same trajectory:
    the rms difference relative to LAMMPS's rms Fx over the first 50 records
    and over all, the correlation over all, and the time (from the first
    record) at which the rms difference over a moving window of 50 records
    first exceeds half of LAMMPS's sd(Fx) (None: never)."""
    e = np.asarray(fx_j, float) - np.asarray(fx_l, float)
    scale = float(np.sqrt(np.mean(np.asarray(fx_l, float) ** 2)))
    k = min(50, len(e))
    mov = np.sqrt(np.convolve(e * e, np.ones(k) / k, mode="valid"))
    over = np.nonzero(mov > 0.5 * np.std(fx_l))[0]
    return dict(fx_rel_rms_first_50=float(np.sqrt(np.mean(e[:k] ** 2)) / scale),
                fx_rel_rms_all=float(np.sqrt(np.mean(e ** 2)) / scale),
                fx_corr_all=float(np.corrcoef(fx_j, fx_l)[0, 1]),
                separated_after_s=float((over[0] + k) * dt_rec) if len(over) else None)


def mean_se(x):
    x = np.asarray(x, float)
    se = float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else float("nan")
    return float(x.mean()), se


def compare(jx, lx) -> dict:
    """jaxgran and LAMMPS per-seed values of one observable (same seed order)."""
    mj, sj = mean_se(jx)
    ml, sl = mean_se(lx)
    d = np.asarray(jx, float) - np.asarray(lx, float)
    md, sd_ = mean_se(d)
    comb = math.sqrt(sj ** 2 + sl ** 2) if len(jx) > 1 else float("nan")
    return dict(jaxgran=mj, jaxgran_se=sj, lammps=ml, lammps_se=sl, diff=mj - ml,
                diff_se=comb, z=(mj - ml) / comb if comb > 0 else float("nan"),
                rel_diff=(mj - ml) / ml if ml else float("nan"),
                paired_diff_se=sd_, paired_z=md / sd_ if sd_ > 0 else float("nan"),
                jaxgran_per_seed=[float(x) for x in jx], lammps_per_seed=[float(x) for x in lx])


def mu_match(mus, fx_by_mu, fx_lammps) -> dict:
    """Per-seed least-squares lines <Fx>(mu) (the same packing at each mu);
    the mu at which jaxgran's mean <Fx> meets LAMMPS's mean, with a
    delta-method error from the slope's and the difference's standard
    errors over seeds: ``mu_match_se`` with the unpaired s.e. of the
    difference, ``mu_match_se_paired`` with the s.e. of the per-seed
    difference (same packing in both codes)."""
    mus = np.asarray(mus, float)
    F = np.asarray(fx_by_mu, float)                 # [n_mu, S]
    slopes = np.polyfit(mus, F, 1)[0] if len(mus) > 1 else np.full(F.shape[1], np.nan)
    slopes = np.atleast_1d(slopes)
    k, k_se = mean_se(slopes)
    i0 = int(np.argmin(np.abs(mus - MU_TRUE)))
    f0, f0_se = mean_se(F[i0])
    fl, fl_se = mean_se(fx_lammps)
    dF = fl - f0
    dF_se = math.sqrt(f0_se ** 2 + fl_se ** 2) if F.shape[1] > 1 else float("nan")
    dF_se_p = mean_se(np.asarray(fx_lammps, float) - F[i0])[1]
    mu_star = float(mus[i0] + dF / k)
    mu_star_se = float(math.sqrt((dF_se / k) ** 2 + (dF * k_se / k ** 2) ** 2)) \
        if F.shape[1] > 1 else float("nan")
    mu_star_se_p = float(math.sqrt((dF_se_p / k) ** 2 + (dF * k_se / k ** 2) ** 2)) \
        if F.shape[1] > 1 else float("nan")
    return dict(mus=mus.tolist(), slope_dfx_dmu=k, slope_se=k_se,
                slope_per_seed=[float(x) for x in slopes],
                fx_at_mu_true=f0, fx_at_mu_true_se=f0_se, fx_lammps=fl, fx_lammps_se=fl_se,
                mu_match=mu_star, mu_match_se=mu_star_se, mu_match_se_paired=mu_star_se_p,
                mu_match_rel=(mu_star - MU_TRUE) / MU_TRUE,
                mean_fx_by_mu=[float(x) for x in F.mean(1)])


def check_stats(jc: dict, lc: dict, rec: int) -> dict:
    """Record-by-record agreement of a variant's first records with LAMMPS's
    from the same start: the relative difference of the 20-step mean Fx (to
    the rms of LAMMPS's Fx over the compared records) and of the height
    change since the start (to its largest value)."""
    n = min(len(jc["fx"]), len(lc["fx"]))
    ej = np.abs(jc["fx"][:n] - lc["fx"][:n])
    scale = float(np.sqrt(np.mean(lc["fx"][:n] ** 2)))
    e = ej / scale
    dh_l = lc["h"][:n] - lc["h0"]
    dh_j = jc["h"][:n] - lc["h0"]
    eh = np.abs(dh_j - dh_l) / max(float(np.max(np.abs(dh_l))), 1e-30)
    out = dict(records=n)
    for k in (1, 5, 25, 100):
        if k <= n:
            out[f"fx_rel_rms_first_{k * rec}_steps"] = float(np.sqrt(np.mean(e[:k] ** 2)))
            out[f"h_rel_max_first_{k * rec}_steps"] = float(np.max(eh[:k]))
    for thr in (1e-3, 1e-2, 1e-1):
        bad = np.nonzero(e > thr)[0]
        out[f"fx_first_step_off_by_{thr:g}"] = int((bad[0] + 1) * rec) if len(bad) else None
    return out


# ---------------------------------------------------------------------------
# The deterministic check: LAMMPS from the start
# ---------------------------------------------------------------------------

def lammps_check(spec: dict, start: dict, n_check_steps: int, workdir: Path, log) -> dict:
    """in.shear from the packing, without warm-up (``run 0``: a second setup
    at step 0, the same forces as the first, so no setup inside the compared
    steps), then n_check_steps with the 20-step force means (steps 20, 40,
    ...) and the instantaneous height every 20 steps (thermo): aligned with
    jaxgran's records 1, 2, ..."""
    from benchmarks.compare_lammps import run_lammps
    from experiments.lammps_target import parse_thermo
    rec = spec["record_every"]
    t0 = time.perf_counter()
    loop_s, steps, stdout = run_lammps(spec, start, workdir, ranks=1, n_warm=0,
                                       n_run=n_check_steps, thermo_every=rec,
                                       dump_every=10 * n_check_steps + 1, out="chk", timeout=600)
    wall = time.perf_counter() - t0
    f = np.loadtxt(workdir / "chk.forces.txt", comments="#", ndmin=2)
    th = parse_thermo(stdout)
    stp = f[:, 0].astype(np.int64)
    cy0 = float(start["cover_y"])
    h = np.array([th[s]["v_cy"] for s in stp]) + cy0
    dump = workdir / "chk.dump"
    if dump.exists() and dump.stat().st_size == 0:
        dump.unlink()
    return dict(step=stp, fx=f[:, 1], fy=f[:, 2], h=h, h0=cy0, wall_s=wall, loop_s=loop_s)


# ---------------------------------------------------------------------------
# Output
# ---------------------------------------------------------------------------

def fmt(x, sig=4):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{sig}g}"


def fmt_pm(m, se, sig=4):
    return f"{fmt(m, sig)} ± {fmt(se, 2)}"


def build_tables(res: dict) -> dict:
    """The tables of SECTION.md, as the strings it prints (4 significant
    digits for values, 2 for errors and z)."""
    T = {}
    vel = res["velocities_mm_s"]
    rows = []
    for v in vel:
        c = res["comparison"]["matched"][vtag(v)]
        for o in ("mu_eff", "fx", "fy", "h", "sd_fx", "sd_fy", "sd_h"):
            r = c[o]
            # <Fx> is negative (the drag on the cover): shown as -<Fx>, so that
            # every column of the row has the sign of jaxgran - LAMMPS.
            sg = -1.0 if o == "fx" else 1.0
            rows.append([f"{v:g}", "-<Fx> [dyn]" if o == "fx" else OBS_DOC[o],
                         fmt_pm(sg * r["lammps"], r["lammps_se"]),
                         fmt_pm(sg * r["jaxgran"], r["jaxgran_se"]), f"{100 * r['rel_diff']:+.3g} %",
                         fmt(sg * r["z"], 2), fmt(sg * r["paired_z"], 2)])
    T["matched"] = dict(header=["v [mm/s]", "observable", "LAMMPS", "jaxgran (matched)",
                                "jaxgran / LAMMPS - 1", "z", "paired z"], rows=rows)
    rows = []
    for name in res["variant_names"]:
        for v in vel + ["all"]:
            c = res["comparison"][name][vtag(v) if v != "all" else "all"]
            r = c["mu_eff"]
            rf = c["fx"]
            rows.append([name, f"{v:g}" if v != "all" else "all", fmt_pm(r["jaxgran"], r["jaxgran_se"]),
                         fmt_pm(r["lammps"], r["lammps_se"]), f"{100 * r['rel_diff']:+.3g} %",
                         fmt(r["z"], 2), fmt(r["paired_z"], 2), f"{100 * rf['rel_diff']:+.3g} %"])
    T["variants"] = dict(header=["variant", "v [mm/s]", "mu_eff jaxgran", "mu_eff LAMMPS",
                                 "mu_eff: jaxgran / LAMMPS - 1", "z", "paired z",
                                 "<Fx>: jaxgran / LAMMPS - 1"], rows=rows)
    rows = []
    for v in vel + ["all"]:
        m = res["mu_match"][vtag(v) if v != "all" else "all"]
        rows.append([f"{v:g}" if v != "all" else "all", fmt_pm(m["slope_dfx_dmu"], m["slope_se"]),
                     fmt_pm(m["fx_at_mu_true"], m["fx_at_mu_true_se"]),
                     fmt_pm(m["fx_lammps"], m["fx_lammps_se"]),
                     fmt_pm(m["mu_match"], m["mu_match_se"]), fmt(m["mu_match_se_paired"], 2),
                     f"{100 * m['mu_match_rel']:+.3g} %"])
    T["mu_match"] = dict(header=["v [mm/s]", "d<Fx>/dmu [dyn]", "jaxgran <Fx> at mu = 0.3",
                                 "LAMMPS <Fx>", "mu where jaxgran meets LAMMPS (± unpaired s.e.)",
                                 "paired s.e.", "vs 0.3"], rows=rows)
    rows = []
    for name in res["variant_names"]:
        if name == "matched" or name.startswith("mu=") or name.startswith("point("):
            continue
        for v in vel + ["all"]:
            r = res["vs_matched"][name][vtag(v) if v != "all" else "all"]["mu_eff"]
            rows.append([name, f"{v:g}" if v != "all" else "all",
                         f"{r['diff']:+.3g} ± {fmt(r['paired_diff_se'], 2)}",
                         f"{100 * r['rel_diff']:+.3g} %", fmt(r["paired_z"], 2)])
    T["vs_matched"] = dict(header=["variant", "v [mm/s]", "mu_eff(variant) - mu_eff(matched)",
                                   "relative", "paired z"], rows=rows)
    rows = []
    for name in res["variant_names"]:
        tr = list(res["tracking"][name].values())
        f50 = [t["fx_rel_rms_first_50"] for t in tr]
        fal = [t["fx_rel_rms_all"] for t in tr]
        cor = [t["fx_corr_all"] for t in tr]
        sep = [t["separated_after_s"] for t in tr]
        nsep = sum(x is not None for x in sep)
        rows.append([name, fmt(float(np.median(f50)), 2), fmt(float(np.median(fal)), 2),
                     fmt(float(np.median(cor)), 2),
                     (fmt(float(np.median([x for x in sep if x is not None])), 2) + " s"
                      if nsep else "never") + f" ({nsep} of {len(sep)} runs)"])
    T["tracking"] = dict(header=["variant", "rms dFx / rms Fx, first 50 records",
                                 "rms dFx / rms Fx, all records", "corr(Fx), all records",
                                 "separated after (median)"], rows=rows)
    if res.get("check"):
        rows = []
        for name in res["variant_names"]:
            cs = res["check"]["by_variant"].get(name)
            if not cs:
                continue
            keys = [k for k in cs[0] if k.startswith("fx_rel_rms_first_")]
            for k in keys:
                vals = [c[k] for c in cs]
                rows.append([name, k.replace("fx_rel_rms_first_", "").replace("_steps", ""),
                             fmt(float(np.median(vals)), 2), fmt(float(np.max(vals)), 2)])
            offs = [c["fx_first_step_off_by_0.01"] for c in cs]
            offs = [o if o is not None else res["check"]["steps"] for o in offs]
            rows.append([name, "first step with Fx off by > 1 %", f"{int(np.median(offs))}",
                         f"{int(np.min(offs))} (min)"])
        T["check"] = dict(header=["variant", "over the first N steps: rms dFx / rms Fx", "median over runs",
                                  "max over runs"], rows=rows)
    return T


def md_table(t: dict) -> str:
    lines = ["| " + " | ".join(t["header"]) + " |", "| " + " | ".join("---" for _ in t["header"]) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in t["rows"]]
    return "\n".join(lines)


def write_section(res: dict, path: Path):
    T = res["tables"]
    cmd = res["command"]
    S = len(res["seeds"])
    src = res.get("source", {})
    txt = [
        "### 10.x A matched pair: jaxgran and LAMMPS at the same mu and gamma",
        "",
        "```bash",
        cmd,
        "```",
        "",
    ]
    if res.get("reanalysis_command"):
        txt += [f"(tables and text: `python experiments/lammps_matched.py --reanalyze {res['json']}`, "
                "from the run's per-run numbers)", ""]
    pdiff = res["packing_check"]["max_abs_pos_diff_cm"]
    txt += [
        f"jaxgran ran the LAMMPS target's settings (preset small, K = 0, gamma = "
        f"{res['spec']['gamma']:.6g} cm/s, mu = {MU_TRUE}, dt = {res['spec']['dt']:.6g} s) from the "
        f"same packings (seeds {', '.join(map(str, res['seeds']))}; positions "
        + ("identical to the target's data.shear" if pdiff == 0 else
           f"equal to the target's data.shear to {pdiff:.2g} cm")
        + (f"; jaxgran at commit {src['git_head'][:7]}" if src.get("git_head") else "")
        + "), with the same "
        f"protocol: {res['n_warm_records']} warm-up records ({res['n_warm_records'] * 20} steps), then "
        f"{res['n_main_records']} records of 20 steps, each ending on the same step as a LAMMPS record. "
        "The tangential springs were zeroed at the start, as LAMMPS starts without them. Each seed "
        f"is an independent run, so errors are standard errors over the {S} seeds; z = difference / "
        "combined error; paired z uses the per-seed difference (same packing in both codes).",
        "",
        "Matched runs, per velocity:",
        "",
        md_table(T["matched"]),
        "",
        "Variants (mu_eff = -<Fx>/<Fy>; 'all': mean over the velocities, per seed):",
        "",
        md_table(T["variants"]),
        "",
        "Each variant against matched (jaxgran only, the same packing: paired over seeds):",
        "",
        md_table(T["vs_matched"]),
        "",
        "The mu at which jaxgran's <Fx> equals LAMMPS's (per-seed lines through "
        f"mu = {', '.join(f'{m:g}' for m in res['mu_match'][vtag(res['velocities_mm_s'][0])]['mus'])}, "
        "same packing; error by the delta method from the slope's and the difference's s.e.):",
        "",
        md_table(T["mu_match"]),
        "",
    ]
    txt += [
        "Record by record, the same runs (medians over the seeds and velocities; 'separated': the "
        "rms difference over 50 records first exceeds half of LAMMPS's sd(Fx), time from the first "
        "record):",
        "",
        md_table(T["tracking"]),
        "",
    ]
    if "check" in T:
        txt += [
            f"Same start, first {res['check']['steps']} steps: LAMMPS rerun here from each packing "
            "(in.shear without warm-up), and every variant's first records compared with it, record "
            "by record (20-step means of Fx):",
            "",
            md_table(T["check"]),
            "",
        ]
    txt += res.get("verdict_md", [])
    W = res["wall_s"]
    parts = [f"{t['label']} ({t['members']} systems) {t['run_s']:.0f} s" for t in W["batches"]]
    if W.get("lammps_check"):
        parts.append(f"LAMMPS check {W['lammps_check']:.0f} s")
    note = f" {res['wall_note']}" if res.get("wall_note") else ""
    txt += ["", f"Wall time: {W['total']:.0f} s here ({'; '.join(parts)}).{note} "
            f"`{res['json']}` holds every number.", ""]
    path.write_text("\n".join(txt))


def verdict(res: dict) -> list[str]:
    """Plain sentences from the numbers. Significance: |z| against the 95 %
    quantile of Student's t with (seeds - 1) degrees of freedom."""
    tc = res.get("t_crit_95") or 2.0
    S = len(res["seeds"])
    out = []
    if S < 2:
        return [f"One seed ({res['seeds'][0]}): no standard errors over seeds; a check of the "
                "pipeline, not a measurement."]
    allc = res["comparison"]["matched"]["all"]["mu_eff"]
    mm = res["mu_match"]["all"]
    cal = res["comparison"].get(f"mu={MU_CALIBRATED:g}", {}).get("all", {}).get("mu_eff")
    per_v = [res["comparison"]["matched"][vtag(v)]["mu_eff"] for v in res["velocities_mm_s"]]
    sig = lambda r: abs(r["paired_z"]) > tc or abs(r["z"]) > tc
    pv_diff = ", ".join(f"{100 * r['rel_diff']:+.3g} %" for r in per_v)
    pv_z = ", ".join(fmt(r["paired_z"], 2) for r in per_v)
    out.append(
        f"**What was measured.** At the same mu (0.3) and gamma, from the same packings and with "
        f"the same protocol, jaxgran's mu_eff, over the velocities, is "
        f"{fmt_pm(allc['jaxgran'], allc['jaxgran_se'])} against LAMMPS's "
        f"{fmt_pm(allc['lammps'], allc['lammps_se'])}: {100 * allc['rel_diff']:+.3g} % (z = "
        f"{fmt(allc['z'], 2)}, paired z = {fmt(allc['paired_z'], 2)}; with {S} seeds a difference "
        f"is 95 % significant above |z| = {tc:g}, Student's t with {S - 1} degrees of freedom). Per "
        f"velocity the difference is {pv_diff} (paired z {pv_z}). "
        + ("At matched mu the two codes' cover forces agree within these errors."
           if not sig(allc) and not any(sig(r) for r in per_v) else
           "The difference at matched mu is significant somewhere (see the table)."))
    out.append("")
    line = (f"**What it means for the +5.6 %.** jaxgran's <Fx> equals LAMMPS's at mu = "
            f"{fmt(mm['mu_match'])} ± {fmt(mm['mu_match_se'], 2)} (paired: ± "
            f"{fmt(mm['mu_match_se_paired'], 2)}), {100 * mm['mu_match_rel']:+.3g} % from the true 0.3")
    if cal:
        line += (f"; at the calibrated mu = {MU_CALIBRATED}, jaxgran's mu_eff differs from "
                 f"LAMMPS's by {100 * cal['rel_diff']:+.3g} % (z = {fmt(cal['z'], 2)}, paired z = "
                 f"{fmt(cal['paired_z'], 2)})")
    line += ". "
    for n in res["variant_names"]:
        if n.startswith("point("):
            r = res["comparison"][n]["all"]["mu_eff"]
            g = float(dict(kv.split("=") for kv in n[6:-1].split(" "))["gamma"])
            dg = 100 * (g / res["spec"]["gamma"] - 1)
            line += (f"At the calibration's whole estimate, {n[6:-1].replace(' ', ', ')} (gamma "
                     f"{dg:+.3g} % from the true one), jaxgran's mu_eff differs from LAMMPS's by "
                     f"{100 * r['rel_diff']:+.3g} % (z = {fmt(r['z'], 2)}, paired z = "
                     f"{fmt(r['paired_z'], 2)}). ")
    lo_p = mm["mu_match"] - tc * mm["mu_match_se_paired"]
    hi_p = mm["mu_match"] + tc * mm["mu_match_se_paired"]
    line += (f"The 95 % interval of that mu (paired s.e., Student's t) is {fmt(lo_p)} - {fmt(hi_p)}; "
             f"it {'holds' if lo_p <= MU_CALIBRATED <= hi_p else 'excludes'} {MU_CALIBRATED}, "
             f"since the delta method carries the slope's {100 * abs(mm['slope_se'] / mm['slope_dfx_dmu']):.2g} % "
             "error. ")
    cal_over = cal is not None and cal["paired_z"] > tc
    if not sig(allc) and (cal_over or MU_CALIBRATED > hi_p):
        line += ("So the calibration's +5.6 % is not explained by a difference of the codes' <Fx> "
                 f"at matched mu: that difference is {100 * allc['rel_diff']:+.3g} % in mu_eff, within "
                 "the errors"
                 + (", and of the sign that asks for a lower mu, not a higher one; "
                    if allc["rel_diff"] > 0 else "; ")
                 + ("and jaxgran run at the calibrated mu overshoots LAMMPS significantly (the direct "
                    "test, sharper than the interval). "
                    if cal_over else "the calibrated mu lies above the interval. ")
                 + "The offset must then come from the calibrator's side of the comparison, not from "
                 "the physics of the two codes: its members' packings, start and shear history are "
                 "not the target's, and it fits several statistics at once, not <Fx> alone (section "
                 "11, blocker 2). Which of these it is, this pair does not test.")
    else:
        line += ("At this precision the pair cannot tell whether the +5.6 % is a code difference "
                 "or noise.")
    out.append(line)
    out.append("")
    parts = []
    known = [n for n in res["variant_names"]
             if n != "matched" and not n.startswith("mu=") and not n.startswith("point(")]
    for n in known:
        r = res["vs_matched"][n]["all"]["mu_eff"]
        parts.append(f"{n} {100 * r['rel_diff']:+.3g} % (paired z = {fmt(r['paired_z'], 2)})")
    n_sig = sum(abs(res["vs_matched"][n]["all"]["mu_eff"]["paired_z"]) > tc for n in known)
    per_tests = [(n, v) for n in known for v in res["velocities_mm_s"]]
    per_sig = [(n, v) for n, v in per_tests
               if abs(res["vs_matched"][n][vtag(v)]["mu_eff"]["paired_z"]) > tc]
    out.append("**The known differences, one at a time** (mu_eff of the variant against matched, "
               "over the velocities, paired): " + "; ".join(parts) + ". "
               + (f"Per velocity, {len(per_sig)} of the {len(per_tests)} tests "
                  f"pass{'es' if len(per_sig) == 1 else ''} |z| = {tc:g} ("
                  + ", ".join(f"{n} at {v:g} mm/s" for n, v in per_sig)
                  + f"), about the {0.05 * len(per_tests):.2g} that {len(per_tests)} tests pass by "
                  "chance at 95 %. " if per_sig else "")
               + (("None of them moves mu_eff by a significant amount"
                   + ("; none is needed to bring jaxgran onto LAMMPS, since at matched mu there is "
                      "no significant gap to close." if not sig(allc) else "."))
                  if n_sig == 0 else f"{n_sig} of them move mu_eff significantly (table)."))
    if res.get("check"):
        chk = res["check"]["by_variant"]
        med = lambda n, k: float(np.median([c.get(k, np.nan) for c in chk[n]])) if n in chk else float("nan")
        k500 = "fx_rel_rms_first_500_steps"
        k100 = "fx_rel_rms_first_100_steps"
        best = min(chk, key=lambda n: med(n, k100))
        seps = [t["separated_after_s"] for t in res["tracking"]["matched"].values()
                if t["separated_after_s"] is not None]
        sep_med = float(np.median(seps)) if seps else float("nan")
        out.append("")
        jumps = [f"seed {c['seed']}, {c['velocity_mm_s']:g} mm/s at step {c['fx_first_step_off_by_0.1']}"
                 for c in chk[best] if c.get("fx_first_step_off_by_0.1") is not None]
        out.append(
            f"**Same start, step by step.** Rerun from the packings, LAMMPS's 20-step means of Fx "
            f"are reproduced by `{best}` to {fmt(med(best, k100), 2)} (median rms over the first 100 "
            f"steps; {fmt(med(best, k500), 2)} over 500), by matched to {fmt(med('matched', k100), 2)} "
            f"({fmt(med('matched', k500), 2)}). The decks then differ by nothing else at that "
            "resolution than the named variants"
            + (f", and one found here: in {len(jumps)} run(s) ({'; '.join(jumps)}) every variant "
               "leaves LAMMPS by more than 10 % at once, at a cover travel of about 0.1 d. That is "
               "in.shear's wrap of a disk touching the cover blade on the periodic boundary, which "
               "starts that contact's tangential spring anew (wrap_reset; jaxgran resets at the "
               "crossing, LAMMPS at its next re-neighbouring, so the two still differ in timing). "
               if jumps else ". ")
            + (f"The records separate from LAMMPS's within {fmt(sep_med, 2)} s of the first "
               "record (median, matched), so each seed's 0.35 s means are two independent "
               "samples of the same physics; the paired z still gains from the common start."
               if seps else "The records do not separate from LAMMPS's within the record."))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(DEFAULT_OUT.relative_to(ROOT)), help="output folder")
    ap.add_argument("--targets", default=str(DEFAULT_TARGETS.relative_to(ROOT)),
                    help="folder of the LAMMPS targets (seed{S}/lammps_v{V}.csv)")
    ap.add_argument("--seeds", default="7,8,9,10")
    ap.add_argument("--velocities", default="4,12,24", help="mm/s")
    ap.add_argument("--mus", default=f"{MU_CALIBRATED},0.34",
                    help="other mu values, besides 0.3, for d<Fx>/dmu (same packings)")
    ap.add_argument("--points", default=FIT_POINT,
                    help="other (mu, gamma) points, ';'-separated 'mu=...,gamma=...' (default: the "
                         "calibration's estimate); as matched otherwise, the same dt")
    ap.add_argument("--variants", default="kept_springs,blade,half_step,half_step+blade,wrap_reset,"
                                          "half_step+blade+wrap_reset,float64",
                    help="variants besides matched (always run) and the --mus ones: kept_springs, "
                         "blade, half_step, wrap_reset, float64, or several joined by '+'")
    ap.add_argument("--duration", type=float, default=None,
                    help="recorded time, s (default: the target's)")
    ap.add_argument("--check-steps", type=int, default=4000,
                    help="steps of the deterministic check against LAMMPS from the start")
    ap.add_argument("--no-lammps-check", action="store_true", help="skip the deterministic check")
    ap.add_argument("--keep-lammps-check", action="store_true",
                    help="keep the check's LAMMPS inputs and outputs in DIR/lammps_check (default: a "
                         "temporary folder, removed)")
    ap.add_argument("--no-setup-mimic", action="store_true",
                    help="no LAMMPS-like setup (forces at rest) between the warm-up and the records")
    ap.add_argument("--reanalyze", metavar="JSON", default=None,
                    help="redo the comparisons, tables and SECTION.md from a matched.json "
                         "(no simulation); writes into --out")
    ap.add_argument("--wall-note", default=None,
                    help="a sentence on the machine's load, printed after the wall time")
    ap.add_argument("--quick", action="store_true",
                    help="seed 7, 12 mm/s, 0.01 s of records, matched + mu=0.3169 + half_step")
    a = ap.parse_args(argv)
    if a.quick:
        a.seeds, a.velocities, a.duration = a.seeds.split(",")[0], "12", 0.01
        a.mus, a.variants, a.check_steps = f"{MU_CALIBRATED}", "half_step+blade+wrap_reset", 400
        a.points = ""
    t_all = time.perf_counter()
    log = lambda *x: print(*x, flush=True)
    if a.reanalyze:
        res = json.loads(Path(a.reanalyze).read_text())
        if "mus" not in res:                  # a matched.json of the first version
            res["mus"] = res["mu_match"]["all"]["mus"]
        for k in ("comparison", "vs_matched", "mu_match", "tables", "verdict_md", "t_crit_95"):
            res.pop(k, None)
        import shlex
        res["reanalysis_command"] = shlex.join(["python", "experiments/lammps_matched.py"]
                                               + (sys.argv[1:] if argv is None else list(argv)))
        if a.wall_note:
            res["wall_note"] = a.wall_note
        out = Path(a.out)
        out = out if out.is_absolute() else ROOT / out
        out.mkdir(parents=True, exist_ok=True)
        finish(res, out, log)
        return 0
    src_info = source_info()
    seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
    vels = [float(v) for v in a.velocities.split(",") if v.strip()]
    mus_extra = [float(m) for m in a.mus.split(",") if m.strip()]
    variants = ["matched"] + [v for v in a.variants.split(",") if v.strip() and v != "matched"]
    bad = [v for v in variants if any(c not in VARIANT_DOC or c in ("mu", "matched")
                                      for c in v.split("+")) and v != "matched"]
    if bad:
        print(f"lammps_matched: unknown variant(s) {bad}; allowed: matched and "
              "kept_springs, blade, half_step, wrap_reset, float64, or several joined by '+'",
              file=sys.stderr)
        return 2
    out = Path(a.out)
    if not out.is_absolute():
        out = ROOT / out
    out.mkdir(parents=True, exist_ok=True)
    tdir = Path(a.targets)
    if not tdir.is_absolute():
        tdir = ROOT / tdir

    L, linfo = load_targets(tdir, seeds, vels)
    j0 = linfo[seeds[0]]
    dt = float(j0["spec"]["dt"])
    for s in seeds:
        js = linfo[s]
        assert js["spec"]["dt"] == dt and js["spec"]["mu"] == MU_TRUE and js["spec"]["K"] == 0.0, s
        assert js["sample_steps"] == 20
    gamma0 = P.preset(PRESET)["gamma"]
    gamma = GAMMA_FACTOR * gamma0
    assert gamma == j0["spec"]["gamma"], (gamma, j0["spec"]["gamma"])
    auto = make_spec(PRESET, [("K", 0.0), ("gamma", gamma), ("mu", MU_TRUE), ("cover_velocity", 1.2)])
    dt_check = dict(target_dt=dt, make_spec_dt=auto["dt"], equal=auto["dt"] == dt)
    log(f"dt: target {dt!r}, make_spec {auto['dt']!r} ({'equal' if dt_check['equal'] else 'DIFFERENT'}); "
        "dt passed explicitly")
    base = [("K", 0.0), ("gamma", gamma), ("dt", dt)]
    rec = auto["record_every"]
    n_warm = int(j0["n_warm"]) // rec
    n_main_full = int(j0["n_run"]) // rec
    n_main = n_main_full if a.duration is None else int(math.ceil(a.duration / dt / rec))
    n_main = min(n_main, n_main_full)
    n_check = 0 if a.no_lammps_check else max(1, a.check_steps // rec)

    # Packings: the mu = 0.3 spec's (the LAMMPS data files were written from them).
    spec03 = make_spec(PRESET, base + [("mu", MU_TRUE), ("cover_velocity", 1.2)])
    starts, pk = {}, dict(max_abs_pos_diff_cm=0.0, max_abs_cover_y_diff_cm=0.0, compared=[])
    for s in seeds:
        starts[s] = settled_packing(spec03, s, verbose=False)
        for v in vels:
            dfile = tdir / f"seed{s}" / "lammps_work" / f"v{vtag(v)}" / "data.shear"
            if dfile.exists():
                pos, cy = data_positions(dfile, spec03["N"])
                dp = float(np.max(np.abs(pos - np.asarray(starts[s]["pos"], float)[:spec03["N"]])))
                dc = abs(cy - float(starts[s]["cover_y"]))
                pk["max_abs_pos_diff_cm"] = max(pk["max_abs_pos_diff_cm"], dp)
                pk["max_abs_cover_y_diff_cm"] = max(pk["max_abs_cover_y_diff_cm"], dc)
                pk["compared"].append(str(dfile.relative_to(ROOT)))
        assert float(starts[s]["cover_y"]) == float(linfo[s]["cover_y0"]), s
    log(f"packings: {len(pk['compared'])} data files compared, max |dpos| = "
        f"{pk['max_abs_pos_diff_cm']:.3g} cm, max |d cover_y| = {pk['max_abs_cover_y_diff_cm']:.3g} cm")
    if pk["max_abs_pos_diff_cm"] > 1e-9:
        raise RuntimeError("jaxgran's packing differs from the LAMMPS data file")

    # Members, grouped into batches by step function and dtype.
    mus_all = [MU_TRUE] + mus_extra
    points = []
    for pt in [x for x in a.points.split(";") if x.strip()]:
        vals = {k.strip(): float(v) for k, v in (kv.split("=") for kv in pt.split(","))}
        if set(vals) != {"mu", "gamma"}:
            print(f"lammps_matched: --points wants mu=...,gamma=..., got {pt!r}", file=sys.stderr)
            return 2
        points.append(f"point(mu={vals['mu']:g} gamma={vals['gamma']:g})")
    vnames = (["matched"] + [f"mu={m:g}" for m in mus_extra] + points
              + [v for v in variants if v != "matched"])
    groups = {}
    for name in vnames:
        kw = {}
        mu = MU_TRUE
        if name.startswith("mu="):
            mu = float(name[3:])
        elif name.startswith("point("):
            vals = dict(kv.split("=") for kv in name[6:-1].split(" "))
            mu = float(vals["mu"])
            kw["gamma"] = float(vals["gamma"])
        elif name != "matched":
            for comp in name.split("+"):
                if comp == "kept_springs":
                    kw["zero_springs"] = False
                elif comp == "blade":
                    kw["blade"] = 2 * EPS_D * spec03["d"]
                elif comp == "half_step":
                    kw["dashpot"] = "half"
                elif comp == "wrap_reset":
                    kw["wrap_reset"] = True
                elif comp == "float64":
                    kw["dtype"] = "float64"
        key = (kw.get("dashpot", "predicted"), kw.get("wrap_reset", False), kw.get("dtype", "float32"))
        for s in seeds:
            for v in vels:
                groups.setdefault(key, []).append(make_member(name, mu, base, v, s, starts[s], **kw))
    order = sorted(groups, key=lambda k: (k[2] == "float64", k[0] != "predicted", k[1]))
    log(f"{len(vnames)} variants x {len(seeds)} seeds x {len(vels)} velocities in {len(order)} "
        f"batch(es); {n_warm} + {n_main} records of {rec} steps")

    J, timings = {}, []
    for key in order:
        mem = groups[key]
        label = f"dashpot={key[0]}" + (",wrap_reset" if key[1] else "") + f",{key[2]}"
        res_b, tm = run_batch(mem, n_warm, n_main, n_check, label, log,
                              setup_mimic=not a.no_setup_mimic)
        timings.append(tm)
        for m, r in zip(mem, res_b):
            J[(m["name"], m["seed"], m["v"])] = r

    # The LAMMPS records on the same steps.
    Lsel = {}
    for (s, v), d in L.items():
        tj = J[("matched", s, v)]["time"]
        steps_l = np.rint(d["time"] / dt).astype(np.int64)
        steps_j = np.rint(tj / dt).astype(np.int64)
        idx = np.searchsorted(steps_l, steps_j)
        if np.any(idx >= len(steps_l)) or not np.array_equal(steps_l[idx], steps_j):
            raise RuntimeError(f"seed {s}, {v:g} mm/s: jaxgran's record steps are not LAMMPS's")
        Lsel[(s, v)] = {k: d[k][idx] for k in ("cover_force_x", "cover_force_y", "cover_height")}
    steps_first_last = [int(np.rint(J[("matched", seeds[0], vels[0])]["time"][i] / dt)) for i in (0, -1)]

    # Per-run statistics, comparisons.
    runs_L = {(s, v): per_run(Lsel[(s, v)]["cover_force_x"], Lsel[(s, v)]["cover_force_y"],
                              Lsel[(s, v)]["cover_height"]) for s in seeds for v in vels}
    runs_J = {k: per_run(r["fx"], r["fy"], r["h"]) for k, r in J.items()}
    track = {k: track_stats(r["fx"], Lsel[(k[1], k[2])]["cover_force_x"], rec * dt)
             for k, r in J.items()}

    # The deterministic check.
    check = None
    lam_check_s = 0.0
    if n_check:
        log(f"deterministic check: LAMMPS from the start, {n_check * rec} steps per run")
        import shutil
        import tempfile
        check_root = out / "lammps_check" if a.keep_lammps_check else \
            Path(tempfile.mkdtemp(prefix="lammps_matched_check_"))
        by_var = {n: [] for n in vnames}
        runs = []
        for s in seeds:
            for v in vels:
                wd = check_root / f"seed{s}_v{vtag(v)}"
                sp = make_spec(PRESET, base + [("mu", MU_TRUE), ("cover_velocity", v / 10.0)])
                lc = lammps_check(sp, starts[s], n_check * rec, wd, log)
                lam_check_s += lc["wall_s"]
                off = int(lc["step"][0] // rec) - 1         # 0: LAMMPS's first record ends at step 20
                lc_al = dict(fx=lc["fx"], fy=lc["fy"], h=lc["h"], h0=lc["h0"])
                row = dict(seed=s, velocity_mm_s=v, lammps_wall_s=lc["wall_s"],
                           first_lammps_step=int(lc["step"][0]))
                for n in vnames:
                    jc = J[(n, s, v)]["check"]
                    jal = {k: jc[k][off:off + len(lc["fx"])] for k in ("fx", "fy", "h")}
                    cs = check_stats(jal, lc_al, rec)
                    cs.update(seed=s, velocity_mm_s=v)
                    by_var[n].append(cs)
                    row[n] = cs
                runs.append(row)
                log(f"  seed {s}, {v:g} mm/s: LAMMPS {lc['wall_s']:.1f} s; Fx within 1 % for "
                    + ", ".join(f"{n} {row[n]['fx_first_step_off_by_0.01']}" for n in vnames) + " steps")
        check = dict(steps=n_check * rec, by_variant=by_var,
                     workdir=str(check_root) if a.keep_lammps_check else None,
                     note="steps counted from the start of shear; the first compared record is the "
                          f"mean of steps 1-{rec}; None: never off by that much within the compared steps")
        if not a.keep_lammps_check:
            shutil.rmtree(check_root, ignore_errors=True)

    total = time.perf_counter() - t_all
    res = dict(
        command=" ".join(["python", "experiments/lammps_matched.py"]
                         + (sys.argv[1:] if argv is None else list(argv))),
        date=time.strftime("%Y-%m-%d %H:%M:%S"), machine=platform.processor() or platform.machine(),
        jax_version=jax.__version__, cpu_devices=len(jax.devices()), source=src_info,
        json=str((out / "matched.json").relative_to(ROOT)) if out.is_relative_to(ROOT) else str(out / "matched.json"),
        targets=str(tdir.relative_to(ROOT)) if tdir.is_relative_to(ROOT) else str(tdir),
        lammps_version=j0.get("lammps_version"), preset=PRESET, seeds=seeds, velocities_mm_s=vels,
        spec={k: spec03[k] for k in ("N", "L", "h", "d", "n_blades", "Y", "kt_ratio", "gamma", "mu",
                                     "K", "dt", "record_every", "rebuild_every", "skin", "ramp_time",
                                     "cover_mass", "disk_mass", "dtype")},
        dt_check=dt_check, packing_check=pk, n_warm_records=n_warm, n_main_records=n_main,
        record_steps_first_last=steps_first_last, quick=a.quick,
        setup_mimic=not a.no_setup_mimic,
        variant_names=vnames,
        variants={n: VARIANT_DOC["mu"] if n.startswith("mu=") else VARIANT_DOC["point"]
                  if n.startswith("point(") else
                  " + ".join(VARIANT_DOC[c] for c in n.split("+")) for n in vnames},
        blade_thickness_cm=2 * EPS_D * spec03["d"],
        per_run=dict(lammps={f"seed{s}_v{vtag(v)}": runs_L[(s, v)] for s in seeds for v in vels},
                     jaxgran={n: {f"seed{s}_v{vtag(v)}": runs_J[(n, s, v)] for s in seeds for v in vels}
                              for n in vnames}),
        mus=mus_all, check=check,
        tracking={n: {f"seed{s}_v{vtag(v)}": track[(n, s, v)] for s in seeds for v in vels}
                  for n in vnames},
        lammps_target_wall_s={str(s): linfo[s].get("wall_s") for s in seeds},
        wall_s=dict(total=total, batches=timings, lammps_check=lam_check_s),
        wall_note=a.wall_note)
    finish(res, out, log)
    log(f"({total:.0f} s)")
    return 0


def analyze(res: dict) -> dict:
    """Every comparison, from the per-run numbers ``res['per_run']`` (so that
    ``--reanalyze`` can redo it from a stored matched.json): jaxgran against
    LAMMPS per variant, each variant against matched (paired: the same
    packing in both), and the mu at which jaxgran meets LAMMPS."""
    seeds, vels, vnames = res["seeds"], res["velocities_mm_s"], res["variant_names"]
    RL, RJ = res["per_run"]["lammps"], res["per_run"]["jaxgran"]
    key = lambda s, v: f"seed{s}_v{vtag(v)}"
    vsets = [(vtag(v), [v]) for v in vels] + [("all", vels)]

    def per_seed(R, o, vv):
        return [float(np.mean([R[key(s, w)][o] for w in vv])) for s in seeds]
    comparison, vs_matched = {}, {}
    for name in vnames:
        comparison[name], vs_matched[name] = {}, {}
        for tag, vv in vsets:
            comparison[name][tag] = {o: compare(per_seed(RJ[name], o, vv), per_seed(RL, o, vv))
                                     for o in OBS}
            if name != "matched":
                vs_matched[name][tag] = {o: compare(per_seed(RJ[name], o, vv),
                                                    per_seed(RJ["matched"], o, vv)) for o in OBS}
    mu_names = ["matched"] + [f"mu={m:g}" for m in res["mus"][1:]]
    mm = {}
    for tag, vv in vsets:
        F = [per_seed(RJ[n], "fx", vv) for n in mu_names]
        mm[tag] = mu_match(res["mus"], F, per_seed(RL, "fx", vv))
    return dict(comparison=comparison, vs_matched=vs_matched, mu_match=mm,
                t_crit_95=T_CRIT_95.get(len(seeds) - 1))


def finish(res: dict, out: Path, log):
    """Comparisons, tables, verdict; writes matched.json and SECTION.md."""
    res.update(analyze(res))
    res["tables"] = build_tables(res)
    res["verdict_md"] = verdict(res)
    (out / "matched.json").write_text(json.dumps(res, indent=1))
    write_section(res, out / "SECTION.md")
    for row in res["tables"]["variants"]["rows"]:
        log("  " + " | ".join(row))
    for row in res["tables"]["mu_match"]["rows"]:
        log("  " + " | ".join(row))
    log(f"wrote {out / 'matched.json'} and {out / 'SECTION.md'}")


if __name__ == "__main__":
    sys.exit(main())
