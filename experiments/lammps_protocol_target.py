"""A protocol target from LAMMPS: jaxgran's protocols run by another code
(issue 31).

    python experiments/lammps_protocol_target.py --out T.h5 [--preset small]
        [--set gamma=VALUE,mu=VALUE ...] [--seeds 100,101,102,103]
        [--protocols FILE.json] [--quick]
    jaxgran calibrate --target T.h5 --params gamma,mu --set K=0

Each (protocol, packing) is one LAMMPS run of benchmarks/lammps/in.protocol
(its header gives the model and protocol mapping), inputs written by
benchmarks/lammps/make_inputs.write_protocol_inputs from jaxgran's settled
packing of the protocol's spec and seed (protocols.protocol_specs and
packing.settled_packing: the packing jaxgran's own target of these
constants starts from, cached), for the record counts jaxgran runs
(protocols.protocol_records at the spec's record interval, record_every
steps of jaxgran's automatic dt at these constants). Cohesion is off: K = 0
(the deck has no capillary bonds; a nonzero K is refused).

Constants (default): the truth of quick.PROTOCOL_SERIES with K = 0, i.e.
the preset's gamma and mu times PROTOCOL_SERIES' truth_factors (0.8, 0.8);
``--set NAME=VALUE[,NAME=VALUE...]`` (repeatable) replaces or adds spec
values (not cover_velocity, cover_load, drag or the drive schedule, which
are the protocols').

Protocols (default): quick.protocol_series of the preset with K = 0: a
ringdown (0.1 s recorded after its 0.03 s relaxation) and steady shear at
4 mm/s under extra loads of 0, 1 and 2 cover weights (0.1 s of warm-up,
0.3 s recorded). ``--protocols FILE.json``: a JSON list of protocol objects
(docs/output.md, "Protocol targets": ``kind`` and its fields), each with an
optional ``label``; ``steady`` and ``ringdown`` only (in.protocol has no
velocity steps).

Records, per (protocol, packing), as jaxgran's (in.protocol's header):
``time`` = step * dt from the start of the protocol (its preparation
included), the record only (after the warm-up or the relaxation);
``cover_force_x``, ``cover_force_y``: the force of the disks on the cover,
means over the record_every steps ending at the sample; ``cover_height``:
instantaneous at the sample.

Writes ``T.h5`` (the protocol target, HDF5 form; attributes ``preset`` and
``source``: LAMMPS version, deck and this script), ``T.json`` (spec values,
constants, every LAMMPS -var of every run, step counts, wall times, the
LAMMPS version) and ``T_lammps/<label>/seed<S>/`` (the inputs, the two
output files, the head and tail of the screen output).

``--quick``: the first two seeds, every record 0.005 s (and the steady
warm-up 0.005 s; the ringdown's relaxation as it is): a pipeline check
(tests/test_lammps_protocols.py).

Known differences from jaxgran at the same constants: docs/performance.md,
"Physics agreement", and the deck's header; the largest for a ringdown is
that LAMMPS's data file cannot carry the settled packing's tangential
springs, so that the relaxation ends in a slightly different bed
(measured by tests/test_lammps_protocols.py on the --quick packings, jaxgran
in float64 with ``half_step_dashpot``, springs zeroed: the covers 0.7-2.2e-6
cm apart after the 0.03 s relaxation, the kicked trace relative to its
start the same to 4-7e-5 of its range over 2 ms). The steady records start
after a warm-up in which both beds first slump (springs zeroed, a load put
on a settled bed) and diverge as sheared granular packings do: compare
them statistically, over packings, not record by record.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from benchmarks.compare_lammps import lammps_command, lammps_env  # noqa: E402  (imports jaxgran first)
from benchmarks.lammps.make_inputs import PROTOCOL_DECK, constants, write_protocol_inputs  # noqa: E402
from jaxgran.calibration import protocol_targets as PT  # noqa: E402
from jaxgran.calibration import quick as Q  # noqa: E402
from jaxgran.engine import protocols as PR  # noqa: E402
from jaxgran.engine.packing import settled_packing  # noqa: E402
from jaxgran.engine.system import assemble  # noqa: E402
from jaxgran.model import params as P  # noqa: E402
from jaxgran.model.advance import records_multiple  # noqa: E402

PRESET = "small"
SEEDS = (100, 101, 102, 103)
QUICK_RECORD_S = 0.005
# Set by the protocols (their overrides) or meaningless here.
NOT_SETTABLE = ("cover_velocity", "cover_load", "drag", *P.SCHEDULE)
DECK_NAME = "benchmarks/lammps/in.protocol"


def default_constants(preset: str = PRESET) -> list:
    """``[(name, value)]``: quick.PROTOCOL_SERIES' truth with K = 0 (the
    preset's gamma and mu times its truth_factors)."""
    base = P.preset(preset)
    f = Q.PROTOCOL_SERIES["truth_factors"]
    return [("K", 0.0), ("gamma", float(base["gamma"] * f["gamma"])),
            ("mu", float(base["mu"] * f["mu"]))]


def default_protocols(preset: str = PRESET, quick: bool = False) -> list:
    """``[(label, protocol)]``: quick.protocol_series of ``preset`` (its
    cover weight sets the loads); ``quick``: every record and the steady
    warm-up QUICK_RECORD_S; every one with ``zero_springs`` (what LAMMPS
    runs: its data file has no springs)."""
    out = [(lab, dataclasses.replace(p, zero_springs=True))
           for lab, p in Q.protocol_series(P.preset(preset))]
    return [(lab, quick_version(p)) for lab, p in out] if quick else out


def quick_version(protocol):
    """``protocol`` with its record (and a steady warm-up) QUICK_RECORD_S."""
    extra = {"warmup_s": QUICK_RECORD_S} if protocol.kind == "steady" else {}
    return dataclasses.replace(protocol, record_s=QUICK_RECORD_S, **extra)


def read_protocols(path) -> list:
    """``[(label, protocol)]`` from a JSON list of protocol objects with an
    optional ``label`` each (default: ``<kind>_<i>``); ParameterError naming
    the file and the entry."""
    try:
        items = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise P.ParameterError(f"{path}: not a JSON file: {e}") from None
    if not isinstance(items, list) or not items:
        raise P.ParameterError(f"{path}: expected a non-empty JSON list of protocol objects")
    out = []
    for i, d in enumerate(items):
        if not isinstance(d, dict):
            raise P.ParameterError(f"{path} entry {i}: not a JSON object")
        d = dict(d)
        label = str(d.pop("label", f"{d.get('kind')}_{i}"))
        try:
            out.append((label, PR.from_dict(d)))
        except (P.ParameterError, TypeError) as e:
            raise P.ParameterError(f"{path} entry {i}: {e}") from None
    return out


def check_protocols(protocols) -> None:
    labels = [lab for lab, _ in protocols]
    if len(set(labels)) != len(labels):
        raise P.ParameterError(f"protocol labels must be distinct, got {labels}")
    for lab, p in protocols:
        if p.kind not in ("steady", "ringdown"):
            raise P.ParameterError(f"protocol {lab!r}: in.protocol runs steady and ringdown "
                                   f"protocols, not {p.kind}")
        if not re.fullmatch(r"[A-Za-z0-9_.+-]+", lab):
            raise P.ParameterError(f"protocol label {lab!r}: letters, digits and _.+- only "
                                   "(it names a folder)")


def parse_sets(items) -> list:
    """``NAME=VALUE`` strings from ``--set`` options, each possibly a comma
    list; ParameterError for a name the protocols set."""
    out = []
    for item in items:
        for part in item.split(","):
            part = part.strip()
            if not part:
                continue
            name = part.split("=", 1)[0].strip()
            if name in NOT_SETTABLE:
                raise P.ParameterError(f"--set {part}: {name} is set by the protocols "
                                       "(give them with --protocols)")
            out.append(part)
    return out


def parse_lammps_file(path, n_prep: int, n_rec: int, every: int) -> np.ndarray:
    """``[n_rec, columns]``: the rows of a fix ave/time file (``step
    values...``) at the record's steps ``n_prep + every * (1..n_rec)``
    (a row at the run's first step, which fix ave/time writes for
    instantaneous values, is left out); RuntimeError if one is missing."""
    a = np.loadtxt(path, comments="#", ndmin=2)
    a = a[a[:, 0] > n_prep]
    expect = n_prep + every * np.arange(1, n_rec + 1)
    if len(a) != n_rec or not np.array_equal(a[:, 0].astype(np.int64), expect):
        raise RuntimeError(f"{path}: steps {a[:3, 0]}... ({len(a)} rows) != expected "
                           f"{expect[:3]}... ({n_rec})")
    return a


def run_one(spec: dict, start: dict, protocol, n_prep: int, n_rec: int, work: Path,
            timeout: float = 6 * 3600) -> dict:
    """One LAMMPS run of ``protocol`` from ``start`` in ``work``: ``{record,
    vars, wall_s, version}`` (``record``: the protocol's signals, float64)."""
    args = write_protocol_inputs(spec, start, work, protocol, n_prep=n_prep, n_rec=n_rec)
    cmd = lammps_command(1) + ["-in", str(PROTOCOL_DECK), "-log", "none", "-nocite", *args]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=work, env=lammps_env(), capture_output=True, text=True,
                       timeout=timeout)
    wall = time.perf_counter() - t0
    lines = (r.stdout + r.stderr).splitlines()
    (work / "lammps_screen_head_tail.txt").write_text(
        "\n".join(lines[:60] + ["[...]"] + lines[-30:]) + "\n")
    if r.returncode != 0:
        raise RuntimeError(f"LAMMPS failed (rc {r.returncode}) in {work}:\n"
                           + "\n".join(lines[-15:]))
    m = re.search(r"LAMMPS \(([^)]*)\)", r.stdout)
    every = int(spec["record_every"])
    f = parse_lammps_file(work / "lmp.forces.txt", n_prep * every, n_rec, every)
    h = parse_lammps_file(work / "lmp.height.txt", n_prep * every, n_rec, every)
    sig = dict(time=f[:, 0] * spec["dt"], cover_force_x=f[:, 1], cover_force_y=f[:, 2],
               cover_height=float(start["cover_y"]) + h[:, 1])
    return dict(record={k: np.asarray(sig[k], np.float64) for k in protocol.signals},
                vars=dict(zip(args[1::3], args[2::3])), wall_s=wall,
                version=m.group(1) if m else "unknown")


def record_counts(preset: str, protocol, overrides, seeds) -> tuple:
    """``(specs, starts, n_prep, n_rec)`` of ``protocol`` on packings
    ``seeds``: the protocol's specs, jaxgran's settled packings of them
    (cached) and the record counts of make_protocol for that batch."""
    specs = PR.protocol_specs(preset, protocol, len(seeds), overrides=overrides)
    starts = [settled_packing(sp, sd, verbose=False) for sp, sd in zip(specs, seeds)]
    cfg = assemble(specs, list(seeds), starts, batched=True).config
    rec_dt = specs[0]["record_every"] * specs[0]["dt"]
    n_prep, n_rec = PR.protocol_records(protocol, rec_dt, records_multiple(cfg))
    return specs, starts, n_prep, n_rec


def jaxgran_records(preset: str, protocol, overrides, seeds, starts, *, switches=()) -> list:
    """jaxgran's records of ``protocol`` from ``starts`` (the LAMMPS runs'
    packings, not re-settled) at ``overrides`` plus ``switches`` (e.g.
    ``[("half_step_dashpot", True), ("dtype", "float64")]``), the tangential
    springs zeroed where the protocol's ``zero_springs`` says (a LAMMPS
    target's do: its data file has none); a list of ``{signal: [T]}``, one
    per seed."""
    import jax
    specs = PR.protocol_specs(preset, protocol, len(seeds),
                              overrides=list(overrides) + list(switches))
    system = assemble(specs, list(seeds), list(starts), batched=True)
    sig, _ = PR.make_protocol(system, protocol)(system.params)
    sig = jax.tree.map(np.asarray, sig)
    return PT.records_from_run(protocol, sig, range(len(seeds)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="the target file (HDF5, .h5)")
    ap.add_argument("--preset", default=PRESET)
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="NAME=VALUE[,NAME=VALUE]",
                    help="spec values over the defaults (K=0, gamma and mu 0.8x the preset's)")
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="packing seeds")
    ap.add_argument("--protocols", default=None, metavar="FILE.json",
                    help="a JSON list of protocol objects with optional labels (default: "
                         "quick.protocol_series with K = 0)")
    ap.add_argument("--quick", action="store_true",
                    help=f"two packings, records of {QUICK_RECORD_S} s")
    a = ap.parse_args(argv)
    out = Path(a.out)
    try:
        if a.preset not in P.PRESETS:
            raise P.ParameterError(f"--preset must be one of {', '.join(P.PRESETS)}, "
                                   f"got {a.preset!r}")
        overrides = default_constants(a.preset) + parse_sets(a.overrides)
        try:
            seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
        except ValueError:
            raise P.ParameterError(f"--seeds must be integers, got {a.seeds!r}") from None
        for s in seeds:
            P.check_seed(s, "--seeds")
        if a.quick:
            seeds = seeds[:2]
        if not seeds:
            raise P.ParameterError("--seeds: give at least one seed")
        protocols = (read_protocols(a.protocols) if a.protocols
                     else default_protocols(a.preset, a.quick))
        check_protocols(protocols)
        if a.quick and a.protocols:
            protocols = [(lab, quick_version(p)) for lab, p in protocols]
        # LAMMPS's data file carries no tangential springs: the target says
        # so, and a fit's members start the same way (protocols.zero_springs).
        protocols = [(lab, dataclasses.replace(p, zero_springs=True)) for lab, p in protocols]
        specs0 = [PR.protocol_specs(a.preset, p, 1, overrides=overrides)[0] for _, p in protocols]
        for sp in specs0:
            constants(sp)                       # what the deck cannot run: K, rotation, ...
    except (P.ParameterError, ValueError) as e:
        print(f"lammps_protocol_target: {e}", file=sys.stderr)
        return 2
    out.parent.mkdir(parents=True, exist_ok=True)
    workroot = out.with_name(out.stem + "_lammps")
    sp0 = specs0[0]
    print(f"{a.preset}: K = {sp0['K']:g}, gamma = {sp0['gamma']:.6g}, mu = {sp0['mu']:g}, "
          f"dt = {sp0['dt']:.6g} s, record every {sp0['record_every']} steps; seeds {seeds}; "
          f"{len(protocols)} protocol(s)", flush=True)
    t_all = time.perf_counter()
    exps, runs, version = [], [], "unknown"
    for label, prot in protocols:
        t0 = time.perf_counter()
        specs, starts, n_prep, n_rec = record_counts(a.preset, prot, overrides, seeds)
        settle_s = time.perf_counter() - t0
        recs = []
        for sp, st, sd in zip(specs, starts, seeds):
            r = run_one(sp, st, prot, n_prep, n_rec, workroot / label / f"seed{sd}")
            version = r["version"]
            recs.append(r["record"])
            runs.append(dict(label=label, seed=sd, n_prep_records=n_prep, n_records=n_rec,
                             wall_s=r["wall_s"], lammps_vars=r["vars"]))
        walls = [x["wall_s"] for x in runs if x["label"] == label]
        print(f"  {label}: {n_prep} + {n_rec} records x {len(seeds)} packings, LAMMPS "
              f"{sum(walls):.1f} s (packings {settle_s:.1f} s)", flush=True)
        exps.append(PT.Experiment(prot, recs, label))
    source = (f"LAMMPS {version}, {DECK_NAME}, experiments/lammps_protocol_target.py; "
              f"preset {a.preset}, K = {sp0['K']!r}, gamma = {sp0['gamma']!r}, mu = {sp0['mu']!r}, "
              f"dt = {sp0['dt']!r} s; seeds {seeds}")
    PT.write_protocol_target(out, PT.ProtocolTarget(exps, preset=a.preset, source=source))
    back = PT.read_protocol_target(out)                    # as a user would read it
    keys = ("preset", "N", "L", "h", "d", "n_blades", "Y", "kt_ratio", "gamma", "mu", "K", "dt",
            "record_every", "gravity", "disk_mass", "cover_mass", "ramp_time", "dtype")
    info = dict(command=" ".join([Path(sys.executable).name] + sys.argv),
                date=time.strftime("%Y-%m-%d %H:%M:%S"),
                machine=platform.processor() or platform.machine(), deck=DECK_NAME,
                lammps_version=version, source=source, seeds=seeds, quick=a.quick,
                overrides=[list(o) if isinstance(o, tuple) else o for o in overrides],
                spec={k: sp0[k] for k in keys},
                lammps_constants={k: v for k, v in constants(sp0).items()
                                  if k not in ("vx", "load")},
                protocols=[dict(label=lab, **PR.as_dict(p)) for lab, p in protocols],
                runs=runs, wall_s=time.perf_counter() - t_all)
    out.with_suffix(".json").write_text(json.dumps(info, indent=1))
    print(f"wrote {out} ({len(back.experiments)} experiments: {', '.join(back.kinds())}; "
          f"{sum(len(e.records) for e in back.experiments)} records), "
          f"{out.with_suffix('.json')}, {workroot}/ in {info['wall_s']:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
