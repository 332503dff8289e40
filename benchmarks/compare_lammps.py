"""jaxgran against LAMMPS on the same shear cell, side by side.

    python benchmarks/compare_lammps.py [--quick] [--json] [--reps 3] [--steps 2000]

Needs the bench extra (``pip install -e ".[bench]"``: LAMMPS from PyPI with
its MPI runtime). The LAMMPS deck is ``benchmarks/lammps/in.shear``; its
inputs are written from the same settled packing jaxgran starts from
(``benchmarks/lammps/make_inputs.py``). Cohesion is off (K = 0) in both codes.

Cases (particle-steps per second = disks x steps / wall time of the steps):

* ``paper-720``, ``paper-1080``: one system at 8 mm/s. LAMMPS on 1 MPI rank
  and on 2; jaxgran with B = 1.
* ``paper-720`` batches: jaxgran advancing B = 1, 8, 16, 32, 64 systems at
  once (a sweep of cover velocities 0.2 ... 30 mm/s), against the same
  LAMMPS single-system numbers (LAMMPS runs one system per process).
* ``--pinned B:P``: jaxgran's batch of B as P processes at once, each
  pinned to a core with one XLA device and a batch of B/P members (its own
  sweep of velocities 0.2 ... 30 mm/s)
  (benchmarks/pinned_worker.py), the aggregate summed as for LAMMPS's
  concurrent single-rank processes; ``1:1`` is one system on one core, as
  a single-rank LAMMPS process runs.
* ``wide-K``: the paper-720 cell tiled K times in x (N = 720 K disks,
  L = 0.8 K cm, 4 K blades per plate), up to ~1e5 disks.
* ``--members B``: a protocol fit's members (benchmarks/members_speed.py):
  the load-series program of ``calibration.protocol_fit`` for B members
  of the small cell against the driver's chunk on the same system (code
  ``jaxgran-members``; the ratio ``members: protocol / runner``).

LAMMPS and jaxgran alternate, repetition by repetition, after a warm-up (for
jaxgran: compilation and one chunk, reported as ``compile_s``; for LAMMPS: a
200-step run inside the same process before the timed run). Each reported
number is the median over the repetitions; ``spread`` is (max - min) / median.

``--json`` prints one JSON object: ``{"info": ..., "results": [{"code":
"jaxgran" | "lammps", "case", "batch", "n", "particle_steps_per_s", ...}],
"ratios": [...]}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

import jaxgran as jg

jg.configure()  # before jax loads: XLA's log level, devices, compilation cache
import jax  # noqa: E402
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.lammps.make_inputs import DECK, DISKS_DECK, write_inputs, write_inputs_disks  # noqa: E402
from jaxgran.engine.runner import Runner  # noqa: E402
from jaxgran.engine.system import assemble, make_spec  # noqa: E402
from jaxgran.engine.packing import settled_packing

COHESIONLESS = [("K", 0.0)]
VELOCITY = 0.8          # cm/s (8 mm/s) for the single-system cases


# ---------------------------------------------------------------------------
# Systems
# ---------------------------------------------------------------------------

def wide_spec_and_start(k: int, velocity: float = VELOCITY, seed: int = 0, blade_thickness=0.0):
    """The settled paper-720 packing tiled k times in x (x is periodic, so
    the tiling is itself a settled packing of the wider cell)."""
    extra = [("blade_thickness", blade_thickness)] if blade_thickness else []
    base = make_spec("paper-720", COHESIONLESS + [("cover_velocity", velocity)] + extra)
    pk = settled_packing(base, seed, verbose=False)
    L0 = base["L"]
    pos = np.concatenate([np.asarray(pk["pos"]) + np.array([i * L0, 0.0]) for i in range(k)])
    spec = make_spec("paper-720", COHESIONLESS + extra + [
        ("cover_velocity", velocity), ("N", 720 * k), ("L", L0 * k), ("n_blades", 4 * k)])
    return spec, dict(pos=pos, cover_y=float(pk["cover_y"]))


def jaxgran_system(case: str, batch: int, dtype: str = "float32"):
    """jaxgran's system(s) for a case, and the spec and start of the one
    system LAMMPS runs for it (8 mm/s, the same settled packing)."""
    ov = COHESIONLESS + [("dtype", dtype)]
    if case.startswith("wide-"):
        spec, start = wide_spec_and_start(int(case.split("-")[1]))
        spec = {**spec, "dtype": dtype}
        return assemble([spec], [0], [start], batched=False), spec, start
    if batch == 1:
        s = jg.build_system(case, velocity_mm_s=10 * VELOCITY, overrides=ov)
    else:
        s = jg.build_batch([case] * batch, list(np.geomspace(0.2, 30.0, batch)), overrides=ov)
    spec = make_spec(case, ov + [("cover_velocity", VELOCITY)])
    return s, spec, settled_packing(spec, 0, verbose=False)


# ---------------------------------------------------------------------------
# Timing
# ---------------------------------------------------------------------------

class JaxgranCase:
    def __init__(self, case, batch, steps, dtype="float32"):
        self.system, self.spec, self.start = jaxgran_system(case, batch, dtype)
        self.runner = Runner(self.system, verbose=False)
        rec = self.system.config.record_every
        per = self.runner.records_multiple
        self.n_rec = max(per, steps // rec // per * per)
        self.steps = self.n_rec * rec
        self.n_particles = sum(sp["N"] for sp in self.system.specs)
        t0 = time.perf_counter()
        self._chunk()
        self.first_s = time.perf_counter() - t0

    def _chunk(self):
        self.runner.chunk(self.n_rec)
        jax.block_until_ready(self.system.state.pos)

    def time_once(self) -> float:
        t0 = time.perf_counter()
        self._chunk()
        return self.n_particles * self.steps / (time.perf_counter() - t0)


class PinnedJaxgran:
    """``processes`` jaxgran processes at once, each pinned to a core of its
    own with one XLA device and ``batch // processes`` of the members
    (benchmarks/pinned_worker.py): for jaxgran what LAMMPS's concurrent
    single-rank processes are for LAMMPS. ``time_once`` times one chunk in
    every process at the same moment and returns the sum of their rates,
    as run_lammps_concurrent's aggregate is summed."""

    def __init__(self, case, batch, steps, processes, dtype="float32"):
        # main() has checked that the batch splits evenly over at most one
        # process per core (--pinned).
        cores = sorted(os.sched_getaffinity(0))
        worker = Path(__file__).with_name("pinned_worker.py")
        self.procs = [subprocess.Popen(
            [sys.executable, str(worker), str(cores[c]), case, str(batch // processes),
             str(steps), dtype], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            for c in range(processes)]
        ready = [p.stdout.readline().split() for p in self.procs]
        if any(not r or r[0] != "ready" for r in ready):
            self.close()
            raise RuntimeError(f"a pinned jaxgran worker did not start ({case}, B={batch})")
        self.first_s = max(float(r[1]) for r in ready)
        self.steps = int(ready[0][2])

    def time_once(self) -> float:
        for p in self.procs:
            p.stdin.write("time\n")
            p.stdin.flush()
        return sum(float(p.stdout.readline()) for p in self.procs)

    def close(self):
        for p in self.procs:
            if p.stdin:
                p.stdin.close()
            p.wait(timeout=120)


def lammps_env():
    env = dict(os.environ)
    lib = sysconfig.get_config_var("LIBDIR")
    env["LD_LIBRARY_PATH"] = f"{lib}:{env['LD_LIBRARY_PATH']}" if env.get("LD_LIBRARY_PATH") else lib
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def lammps_command(ranks: int) -> list[str]:
    lmp = shutil.which("lmp") or str(Path(sys.executable).with_name("lmp"))
    if ranks == 1:
        return [lmp]
    mpirun = shutil.which("mpirun") or str(Path(sys.executable).with_name("mpirun"))
    return [mpirun, "-np", str(ranks), lmp]


_LOOP = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")

# The two LAMMPS decks (docs/performance.md, section 1): "region", jaxgran's
# exact geometry with one fix wall/gran/region per blade and cover part;
# "disks", the cell as LAMMPS users build it, walls of frozen disks and the
# cover a rigid body of disks, all contacts done by the pair style.
DECKS = ("region", "disks")


def deck_spec(spec: dict, deck: str) -> dict:
    """The jaxgran spec whose settled packing a deck starts from: the disks
    deck's blades are d wide, so its packing is settled with capsule blades
    of thickness d (which contain the columns of wall disks)."""
    if deck not in DECKS:
        raise ValueError(f"deck must be one of {DECKS}, got {deck!r}")
    return spec if deck == "region" else {**spec, "blade_thickness": spec["d"]}


def deck_start(case: str, deck: str, seed: int = 0):
    """(spec, settled packing) of a case's one system (8 mm/s) that a deck
    starts from; see deck_spec."""
    if case.startswith("wide-"):
        return wide_spec_and_start(int(case.split("-")[1]), seed=seed,
                                   blade_thickness=0.0 if deck == "region"
                                   else make_spec("paper-720")["d"])
    sp = deck_spec(make_spec(case, COHESIONLESS + [("cover_velocity", VELOCITY)]), deck)
    return sp, settled_packing(sp, seed, verbose=False)


def launch_lammps(spec, start, workdir, *, ranks, n_warm, n_run, deck="region", suffix=None,
                  blades=True, dump_every=0, thermo_every=1000, out="lmp"):
    """Write a deck's inputs and start LAMMPS; returns the Popen (stdout piped).

    ``suffix="omp"``: the OPENMP package's styles (``-sf omp -pk omp 1``,
    one thread), which LAMMPS's users take on CPUs where they are faster."""
    if deck == "region":
        args = write_inputs(spec, start, workdir, n_warm=n_warm, n_run=n_run, blades=blades,
                            thermo_every=thermo_every, dump_every=dump_every, out=out)
        path = DECK
    else:
        args = write_inputs_disks(spec, start, workdir, n_warm=n_warm, n_run=n_run,
                                  thermo_every=thermo_every, dump_every=dump_every, out=out)
        path = DISKS_DECK
    cmd = lammps_command(ranks) + ["-in", str(path), "-log", "none", "-nocite", *args]
    if suffix:
        cmd += ["-sf", suffix, "-pk", suffix, "1"]
    proc = subprocess.Popen(cmd, cwd=workdir, env=lammps_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.cmd = cmd
    return proc


def finish_lammps(proc, timeout=3600):
    """Wait for a launched LAMMPS; return (loop time of the measured run [s],
    its steps, stdout)."""
    out, err = proc.communicate(timeout=timeout)
    loops = _LOOP.findall(out)
    if proc.returncode != 0 or len(loops) < 2:
        tail = "\n".join((out + err).splitlines()[-15:])
        raise RuntimeError(f"LAMMPS failed (rc {proc.returncode}): {' '.join(proc.cmd[:4])} ...\n{tail}")
    t, procs, steps, atoms = loops[-1]
    return float(t), int(steps), out


def run_lammps(spec, start, workdir, *, ranks, n_warm, n_run, timeout=3600, **kw):
    """Run a deck (keywords of launch_lammps); return finish_lammps's tuple."""
    return finish_lammps(launch_lammps(spec, start, workdir, ranks=ranks, n_warm=n_warm,
                                       n_run=n_run, **kw), timeout=timeout)


def run_lammps_concurrent(spec, start, workdir, *, copies, n_warm, n_run, timeout=3600, **kw):
    """``copies`` single-rank processes of the same system at once, as a user
    sweeping on this machine runs them (one per core); returns each one's
    (loop time, steps)."""
    procs = [launch_lammps(spec, start, Path(workdir) / f"copy{c}", ranks=1, n_warm=n_warm,
                           n_run=n_run, **kw) for c in range(copies)]
    return [finish_lammps(p, timeout=timeout)[:2] for p in procs]


def lammps_label(deck, ranks, suffix, copies) -> str:
    what = f"{deck} deck" + (f", -sf {suffix}" if suffix else "")
    if copies > 1:
        return f"{what}, {copies} single-rank processes at once (aggregate)"
    return f"{what}, {ranks} rank(s)"


def _median(xs):
    m = statistics.median(xs)
    return m, (max(xs) - min(xs)) / m if m else float("nan")


def steps_for(n_total, steps, floor=200):
    """Fewer steps for big systems: at least floor, about 2e7 particle-steps."""
    s = min(steps, max(floor, int(2e7 / n_total)))
    return max(20, s // 20 * 20)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="paper-720 only, B = 1 and 16, one wide cell, 2 repetitions (a few minutes)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batches", default="1,8,16,32,64")
    ap.add_argument("--wide", default="4,16,64,128", help="tiling factors of the wide cell")
    ap.add_argument("--lammps-wide-max", type=int, default=16,
                    help="largest tiling run in LAMMPS (its region walls cost N x blades)")
    ap.add_argument("--out", default=None, help="write compare.json and compare.png here")
    ap.add_argument("--ranks", default="1,2", help="LAMMPS MPI ranks ('' = do not run LAMMPS)")
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"),
                    help="jaxgran's precision (LAMMPS computes in float64)")
    ap.add_argument("--decks", default="region,disks",
                    help="LAMMPS decks: region (in.shear), disks (in.shear_disks)")
    ap.add_argument("--copies", type=int, default=2,
                    help="also run this many single-rank LAMMPS processes at once (the aggregate "
                         "of a user's sweep on this machine); 0: do not")
    ap.add_argument("--pinned", default="1:1,16:2",
                    help="jaxgran as processes pinned to one core each, B:P[,B:P...]: B members "
                         "split over P processes at once ('' = none; paper-720 only)")
    ap.add_argument("--lammps-ref", type=float, default=None,
                    help="a single-rank LAMMPS paper-720 throughput measured elsewhere (particle-"
                         "steps/s), e.g. on the CPU machine, for ratios where LAMMPS is not run "
                         "(benchmarks/gpu_bench.sh)")
    ap.add_argument("--members", type=int, default=0,
                    help="also time a protocol fit's B members against the driver's chunk on "
                         "the same batch (benchmarks/members_speed.py; 0: do not)")
    a = ap.parse_args(argv)
    if a.members < 0:
        ap.error(f"--members must be >= 0, got {a.members}")
    if a.quick:
        a.reps, a.steps, a.batches, a.wide = 2, 1000, "1,16", "4"
    batches = [int(b) for b in a.batches.split(",") if b]
    try:
        pinned = [tuple(int(x) for x in q.split(":")) for q in a.pinned.split(",") if q]
        if any(len(q) != 2 or q[0] < 1 or q[1] < 1 or q[0] % q[1] for q in pinned):
            raise ValueError
        cores = len(os.sched_getaffinity(0))
        if any(q[1] > cores for q in pinned):
            ap.error(f"--pinned {a.pinned}: at most {cores} processes here (one per core); "
                     "pass --pinned '' to leave them out")
    except ValueError:
        ap.error(f"--pinned: expected B:P pairs with B a multiple of P, e.g. 1:1,16:2; got {a.pinned!r}")
    wide = [int(k) for k in a.wide.split(",") if k]
    ranks = [int(r) for r in a.ranks.split(",") if r]
    decks = [d for d in a.decks.split(",") if d]
    bad = [d for d in decks if d not in DECKS]
    if bad:
        ap.error(f"--decks: unknown deck(s) {bad}; allowed: {', '.join(DECKS)}")
    # LAMMPS set-ups timed per case: (deck, ranks, suffix, concurrent copies).
    # The disks deck runs with and without the OPENMP styles (one thread);
    # the concurrent copies use the faster of the two.
    setups = []
    for deck in decks:
        for suffix in ((None,) if deck == "region" else (None, "omp")):
            setups += [(deck, rk, suffix, 1) for rk in ranks]
    if ranks and a.copies > 1:
        setups += [(decks[-1], 1, None if decks[-1] == "region" else "omp", a.copies)]
    log = (lambda *x: print(*x, file=sys.stderr, flush=True)) if a.json else \
        (lambda *x: print(*x, flush=True))

    plan = [("paper-720", batches)]
    if not a.quick:
        plan.append(("paper-1080", [1]))
    plan += [(f"wide-{k}", [1]) for k in wide]
    results = []
    tmp = Path(tempfile.mkdtemp(prefix="jaxgran-lammps-"))
    for case, bs in plan:
        k_wide = int(case.split("-")[1]) if case.startswith("wide-") else 0
        n_case = 720 * k_wide if k_wide else make_spec(case)["N"]
        jcases = {}
        for B in bs:
            st = steps_for(n_case * B, a.steps)
            jc = JaxgranCase(case, B, st, a.dtype)
            jcases[(B, 0)] = jc
            log(f"[{case}] jaxgran B={B}: compile + first chunk {jc.first_s:.1f} s ({jc.steps} steps)")
        for B, P in (pinned if case == "paper-720" else ()):
            jc = PinnedJaxgran(case, B, steps_for(n_case * B // P, a.steps), P, a.dtype)
            jcases[(B, P)] = jc
            log(f"[{case}] jaxgran B={B} as {P} pinned processes: compile + first chunk "
                f"{jc.first_s:.1f} s ({jc.steps} steps)")
        do_lammps = bool(ranks) and (not k_wide or k_wide <= a.lammps_wide_max)
        starts = {deck: deck_start(case, deck) for deck in decks} if do_lammps else {}
        lsteps = steps_for(n_case, a.steps)
        samples = {}
        for rep in range(a.reps):
            for setup in (setups if do_lammps else ()):
                deck, rk, suffix, copies = setup
                sp, st = starts[deck]
                wd = tmp / f"{case}-{deck}-{rk}-{suffix}-{copies}"
                if copies == 1:
                    t, nst, _ = run_lammps(sp, st, wd, ranks=rk, n_warm=200, n_run=lsteps,
                                           deck=deck, suffix=suffix)
                    rate = sp["N"] * nst / t
                else:
                    rate = sum(sp["N"] * nst / t for t, nst in run_lammps_concurrent(
                        sp, st, wd, copies=copies, n_warm=200, n_run=lsteps, deck=deck,
                        suffix=suffix))
                samples.setdefault(("lammps", setup), []).append(rate)
            for key, jc in jcases.items():
                samples.setdefault(("jaxgran", key), []).append(jc.time_once())
            log(f"[{case}] repetition {rep + 1}/{a.reps} done")
        for (code, x), vals in samples.items():
            med, spread = _median(vals)
            r = dict(code=code, case=case, n=n_case, particle_steps_per_s=med, spread=spread,
                     reps=len(vals), samples=vals)
            if code == "lammps":
                deck, rk, suffix, copies = x
                r.update(batch=1, ranks=rk, deck=deck, suffix=suffix or "", copies=copies,
                         steps=lsteps, label=lammps_label(deck, rk, suffix, copies))
            elif x[1]:
                jc = jcases[x]
                r.update(batch=x[0], processes=x[1], pinned=True, devices=x[1], steps=jc.steps,
                         first_chunk_s=jc.first_s, dtype=a.dtype,
                         label=f"B = {x[0]} as {x[1]} pinned single-device processes at once")
                jc.close()
            else:
                jc = jcases[x]
                r.update(batch=x[0], processes=1, pinned=False, devices=jc.runner.n_devices,
                         steps=jc.steps,
                         compile_s=max(0.0, jc.first_s - jc.n_particles * jc.steps / med),
                         first_chunk_s=jc.first_s, dtype=jc.spec["dtype"],
                         label=f"B = {x[0]}, one process, {jc.runner.n_devices} device(s)")
            results.append(r)
            log(f"  {code:8s} {case:10s} B={r['batch']:3d} n={r['n']:6d} " + r["label"]
                + f": {med:.3e} particle-steps/s (spread {100 * spread:.0f} %)")
    ratios = []
    for r in results:
        if r["code"] != "jaxgran":
            continue
        for l in results:
            if l["code"] == "lammps" and l["case"] == r["case"]:
                ratios.append(dict(case=r["case"], batch=r["batch"], jaxgran=r["label"],
                                   lammps=l["label"],
                                   lammps_ranks=l["ranks"], deck=l["deck"], copies=l["copies"],
                                   ratio=r["particle_steps_per_s"] / l["particle_steps_per_s"]))
    if a.members:
        from benchmarks.members_speed import measure as measure_members
        m = measure_members(a.members, a.reps)
        for prog in ("protocol", "runner"):
            results.append(dict(code="jaxgran-members", case="small", batch=a.members,
                                n=m["disks"], steps=m["steps"], reps=m["reps"], program=prog,
                                label=f"B = {a.members} calibration members, {prog}",
                                **{k: m[prog][k] for k in ("particle_steps_per_s", "spread")}))
            log(f"  jaxgran-members small B={a.members} {prog}: "
                f"{m[prog]['particle_steps_per_s']:.3e} particle-steps/s")
        ratios.append(dict(case="small", batch=a.members, jaxgran="members: protocol",
                           lammps="members: runner", lammps_ranks="",
                           ratio=m["ratio_protocol_to_runner"]))
    if a.lammps_ref:
        for r in results:
            if r["code"] == "jaxgran":
                ratios.append(dict(case=r["case"], batch=r["batch"], lammps="ref",
                                   lammps_ranks="ref", ratio=r["particle_steps_per_s"] / a.lammps_ref))
    log("\njaxgran / LAMMPS (particle-steps per second):")
    for q in ratios:
        log(f"  {q['case']:10s} {q.get('jaxgran', '')} vs LAMMPS {q['lammps']}: {q['ratio']:.3f}")
    info = dict(machine=platform.processor() or platform.machine(), cpus=os.cpu_count(),
                jax=jax.__version__, devices=[str(d) for d in jax.devices()],
                date=time.strftime("%Y-%m-%d"), command=" ".join(sys.argv))
    shutil.rmtree(tmp, ignore_errors=True)
    if a.out:
        write_report(Path(a.out), dict(info=info, results=results, ratios=ratios))
    if a.json:
        print(json.dumps(dict(info=info, results=results, ratios=ratios)))
    return dict(info=info, results=results, ratios=ratios)


def write_report(out: Path, res: dict):
    """compare.json, and compare.png: throughput against B (paper-720) and
    against N (one system: paper-720, paper-1080, wide cells)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(json.dumps(res, indent=1))
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    R = res["results"]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    jb = sorted((r["batch"], r["particle_steps_per_s"]) for r in R
                if r["code"] == "jaxgran" and r["case"] == "paper-720" and not r.get("pinned"))
    if jb:
        ax[0].plot(*zip(*jb), "o-", color="C0", label="jaxgran, B systems at once")
    jp = sorted((r["batch"], r["particle_steps_per_s"]) for r in R
                if r["code"] == "jaxgran" and r["case"] == "paper-720" and r.get("pinned"))
    if jp:
        ax[0].plot(*zip(*jp), "D", color="C1", label="jaxgran, one pinned process per core")
    styles = ["-", "--", ":", "-.", (0, (5, 1)), (0, (1, 3))]
    lam = [r for r in R if r["code"] == "lammps" and r["case"] == "paper-720"]
    for k, r in enumerate(lam):
        ax[0].axhline(r["particle_steps_per_s"], color="C3" if r.get("deck") == "region" else "C2",
                      ls=styles[k % len(styles)], label="LAMMPS, " + r.get("label", ""))
    ax[0].set_xscale("log", base=2)
    ax[0].set_xlabel("batch size B (paper-720 systems)")
    ax[0].set_ylabel("particle-steps / s")
    ax[0].set_ylim(0, None)
    ax[0].legend(fontsize=8)
    single = lambda r: r["batch"] == 1 and r["case"] != "paper-1080"
    pts = sorted((r["n"], r["particle_steps_per_s"]) for r in R
                 if r["code"] == "jaxgran" and single(r) and not r.get("pinned"))
    if pts:
        ax[1].plot(*zip(*pts), "o-", color="C0", label="jaxgran, one system")
    for k, label in enumerate(sorted({r["label"] for r in R if r["code"] == "lammps"})):
        pts = sorted((r["n"], r["particle_steps_per_s"]) for r in R
                     if r["code"] == "lammps" and single(r) and r["label"] == label)
        if pts:
            ax[1].plot(*zip(*pts), "s", ls=styles[k % len(styles)],
                       color="C3" if label.startswith("region") else "C2", label="LAMMPS, " + label)
    ax[1].set_xscale("log")
    ax[1].set_xlabel("disks N (one system: paper-720 tiled in x)")
    ax[1].set_ylabel("particle-steps / s")
    ax[1].set_ylim(0, None)
    ax[1].legend(fontsize=8)
    fig.suptitle(f"{res['info'].get('machine')} x {res['info'].get('cpus')} cores, {res['info'].get('date')}")
    fig.tight_layout()
    fig.savefig(out / "compare.png", dpi=110)


if __name__ == "__main__":
    main()
