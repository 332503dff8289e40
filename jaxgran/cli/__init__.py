"""Command line: ``jaxgran run | sweep | analyze | reproduce | calibrate | presets | diagnose``.

Bad input ends with one line naming the parameter and the allowed range,
exit code 2, no traceback. A run that goes wrong (NaN, explosion, skin
violation) ends with exit code 3 and a message naming the step; what was
written before stays in the file. A run whose output cannot be written (a
full disk) ends with exit code 4 and a message saying what its checkpoint
holds: free space and rerun with --resume (docs/output.md).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from jaxgran.engine.runtime import before_jax

before_jax()        # a program: its XLA log level before JAX loads (jaxgran.engine.runtime)

from jaxgran.model.params import DEFAULT_PRESET, DEFAULT_PRESETS  # noqa: E402
DEFAULT_VELOCITY = 8.0      # mm/s
DEFAULT_DURATION = 0.01     # s (after the warm-up)
DEFAULT_WARMUP = 0.01       # s (covers the presets' 10 ms start-up ramp)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"jaxgran: error: {message}\n")


def _add_system_args(p):
    from jaxgran.model.params import PRESET_DOC
    presets = "; ".join(f"{k}: {v}" for k, v in PRESET_DOC.items())
    p.add_argument("--preset", default=DEFAULT_PRESET,
                   help=f"parameter preset (default {DEFAULT_PRESET}). {presets}")
    p.add_argument("--velocity", type=float, default=None, metavar="MM_PER_S",
                   help=f"cover velocity in mm/s, as in the paper (default {DEFAULT_VELOCITY:g})")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter, repeatable; values in CGS units (cm, g, s); "
                        "`jaxgran presets --params` lists the names, units and ranges")
    p.add_argument("--seed", type=int, default=0, help="packing seed (default 0)")


def _add_run_args(p, *, duration, chunk):
    """Options shared by run and sweep: times, output, resume, chunking."""
    if duration is None:
        p.add_argument("--duration", type=float, required=True, metavar="SECONDS",
                       help="simulated time recorded after the warm-up, in s")
    else:
        p.add_argument("--duration", type=float, default=duration, metavar="SECONDS",
                       help=f"simulated time recorded after the warm-up, in s (default {duration:g})")
    # default None: the summary words its advice by whether the user chose
    # the warm-up (_check_run_args fills in DEFAULT_WARMUP).
    p.add_argument("--warmup", type=float, default=None, metavar="SECONDS",
                   help=f"simulated shearing time before recording, in s (default {DEFAULT_WARMUP:g})")
    p.add_argument("--out", required=True, metavar="FILE.h5", help="HDF5 output file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing result file")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run from its checkpoint (FILE.h5.ckpt.npz)")
    p.add_argument("--chunk-steps", type=int, default=chunk, metavar="STEPS",
                   help="steps per compiled chunk between checks/appends, a performance "
                        f"setting (default {chunk})")
    every = "one frame per 10000 steps" if chunk == 10000 else f"one frame per {chunk} steps"
    p.add_argument("--save-every", default=None, metavar="SECONDS",
                   help=f"simulated time between two saved frames of the disks (default: {every})")
    p.add_argument("--save", default=None, metavar="FIELDS",
                   help="comma-separated fields of each frame: pos, vel, omega, force, contacts "
                        "(with bonds); 'none' saves no frames (default pos,vel)")
    p.add_argument("--no-cache", action="store_true", help="settle afresh, ignore the packing cache")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_frames_args(p):
    """The saved frames of one system of a file: animate and export."""
    p.add_argument("file", metavar="FILE.h5")
    p.add_argument("--system", type=int, default=0, metavar="B", help="system of a sweep (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser():
    """The ``jaxgran`` command line's parser: one subcommand per task (run, sweep, analyze,
    show, animate, export, calibrate, reproduce, presets, diagnose)."""
    ap = _Parser(prog="jaxgran", description="2D cohesive frictional disks in a bladed shear cell "
                 "(Olivi-Tran, Pozo, Fraysse), in JAX.")
    sub = ap.add_subparsers(dest="cmd", parser_class=_Parser)
    r = sub.add_parser("run", help="settle (or load a cached packing), warm up, record a run",
                       description="Run one system. With only --out: a short paper-720 run at "
                       f"{DEFAULT_VELOCITY:g} mm/s ({DEFAULT_WARMUP:g} s warm-up, "
                       f"{DEFAULT_DURATION:g} s recorded).")
    _add_system_args(r)
    _add_run_args(r, duration=DEFAULT_DURATION, chunk=10000)

    sw = sub.add_parser("sweep", help="run a grid of presets x cover velocities as one vmapped batch",
                        description="Every (preset, velocity) pair of the grid as one system of a "
                        "vmapped batch (one batch per disk count, sharded over the visible "
                        "devices), with the chunked "
                        "driver of `run`. All systems share the warm-up and duration (in s): slow "
                        "shear rates cover less cover travel; `jaxgran analyze` flags them; "
                        "--passages gives each rate a duration that fits it. A system "
                        "that fails a check is stopped (NaN records, reason in the file) and the "
                        "others go on, unless --stop-on-failure.")
    sw.add_argument("--presets", default=",".join(DEFAULT_PRESETS), metavar="A,B",
                    help=f"comma-separated presets (default {','.join(DEFAULT_PRESETS)})")
    sw.add_argument("--velocities", default="0.2,1,2,4,8,16,30,60,120", metavar="V1,V2",
                    help="comma-separated cover velocities in mm/s (default 0.2,1,2,4,8,16,30,60,120)")
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                    help="override a parameter of every system, repeatable (CGS units)")
    sw.add_argument("--seed", type=int, default=None, help="packing seed (default 0)")
    sw.add_argument("--seeds", default=None, metavar="S1,S2",
                    help="replicates: every (preset, velocity) once on each of these packing "
                    "seeds (instead of --seed); the file's /systems table holds each system's seed")
    _add_run_args(sw, duration=None, chunk=2000)
    sw.add_argument("--stop-on-failure", action="store_true",
                    help="stop the whole sweep when one system fails a check")
    sw.add_argument("--passages", type=float, default=None, metavar="P",
                    help="durations by rate: each system records the shortest of --duration x "
                    "1, 2, 4, ... that covers P blade passages (L / n_blades of cover travel), "
                    "at most --max-duration; systems run in batches by disk count and "
                    "duration, a shorter system's records end in NaN in the merged file")
    sw.add_argument("--max-duration", type=float, default=None, metavar="SECONDS",
                    help="with --passages: the longest recorded duration of any system")
    sw.add_argument("--pad", action="store_true",
                    help="run every system in one batch padded to the largest disk count "
                    "(default: one batch per disk count, one after the other, merged into "
                    "one file)")

    an = sub.add_parser("analyze", help="spectra, peak test, profiles of a run or sweep file",
                        description="Per system: power spectrum of the cover force, the red-noise "
                        "peak test and characteristic frequency, density and velocity profiles, "
                        "layering height and shear-band width. Stored under /analysis in the file.")
    an.add_argument("file", metavar="FILE.h5")
    an.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    an.add_argument("--significance", type=float, default=0.99,
                    help="confidence level of the peak test (default 0.99)")
    an.add_argument("--no-store", action="store_true", help="do not write /analysis into the file")
    an.add_argument("--surrogates", type=int, default=None, metavar="N",
                    help="phase-randomised surrogates per record that calibrate the slip "
                    "verdicts (default 19: a 5 %% rank test; 0: the raw detector)")

    rp = sub.add_parser("reproduce", help="run the paper's sweep and draw Figures 2-6",
                        description="Runs the sweep of the paper (both boxes, both cohesion readings), "
                        "analyses it and writes the figures and their data into DIR. --quick: a "
                        "short, smaller sweep (a couple of minutes on a 2-core CPU).")
    rp.add_argument("--out", required=True, metavar="DIR", help="output folder")
    rp.add_argument("--quick", action="store_true", help="small, short sweep (smoke test)")
    rp.add_argument("--resume", action="store_true",
                    help="continue an interrupted sweep (a complete one is reused)")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")

    ca = sub.add_parser("calibrate", help="fit K, gamma (and mu, Y, ...) to measured cover "
                        "signals (run/sweep files, CSV)",
                        description="Calibrate model constants against what an experiment "
                        "records: the cover forces and height against time at each velocity "
                        "(--target: a run or sweep file, of which only /signals and /systems are "
                        "read, or CSV files, one per velocity), with the cell given by --preset "
                        "and --set. A population of parameter points runs as one batch with "
                        "continuation; the result has error bars and says which parameter the "
                        "statistics cannot pin down (docs/calibration.md, Part B). --quick: a "
                        "signals-only recovery on the small cell. --make-target / --quick-oracle: "
                        "the oracle check of the window-gradient optimiser (windows restarted from "
                        "the truth's own states; never a calibration result).")
    src = ca.add_mutually_exclusive_group()
    src.add_argument("--target", metavar="FILE",
                     help="what to fit: a run or sweep file (only /signals and /systems are "
                          "read), or CSV files A.csv,B.csv (one per velocity, docs/calibration.md), "
                          "or an oracle target of --make-target")
    src.add_argument("--make-target", metavar="FILE.h5",
                     help="write a synthetic target at --true, then stop")
    src.add_argument("--quick", action="store_true",
                     help="signals-only recovery on the small cell: a short sweep at known "
                          "values, stripped to its signals, fitted from one start (2 K*, gamma*/2)")
    src.add_argument("--quick-oracle", action="store_true",
                     help="the oracle check of the optimiser: windows restarted from the "
                          "target's own states (not a calibration result)")
    ca.add_argument("--params", default="K,gamma", metavar="K,gamma",
                    help="parameters to fit (default K,gamma); allowed: "
                         "K, gamma, mu, kt_ratio, Y, cover_mass")
    ca.add_argument("--init", default=None, metavar="K=...,gamma=...",
                    help="initial values (CGS; default: the target preset's values)")
    ca.add_argument("--true", default=None, metavar="K=...,gamma=...",
                    help="true values of a synthetic target (--make-target; default: the preset's)")
    ca.add_argument("--steps", type=int, default=200,
                    help="iterations (signals: default 10; oracle: at most, default 200)")
    ca.add_argument("--method", default=None, choices=("surrogate", "eki", "gauss-newton", "adam"),
                    help="signals targets: surrogate (local response surface, default) or eki "
                         "(ensemble Kalman inversion); oracle targets: gauss-newton (default) or adam")
    ca.add_argument("--preset", default=None,
                    help="the target's cell (signals targets; default: the file's /systems/preset) "
                         "or the preset of --make-target (default small)")
    ca.add_argument("--velocities", default=None, metavar="V1,V2",
                    help="cover velocities of --make-target / --quick in mm/s (default 4,12,24; "
                         "--quick: 12,24)")
    ca.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                    help="the target's cell: override a preset parameter that is not calibrated "
                         "(signals targets, --make-target), repeatable (CGS units)")
    ca.add_argument("--windows", type=int, default=None,
                    help="windows per rate of --make-target / --quick, or of a run-file "
                         "target (default 2)")
    ca.add_argument("--records", type=int, default=None,
                    help="records per window (default 10, i.e. 200 steps)")
    ca.add_argument("--seed", type=int, default=None,
                    help="packing seed of rate 0 (default 0)")
    ca.add_argument("--window", default=None, metavar="T0,T1",
                    help="signals targets: use only the records with T0 <= time <= T1 (s, the "
                         "target's own time axis)")
    ca.add_argument("--out", default=None, metavar="FILE.h5",
                    help="history file (default: <target>.calibration.h5; --quick: none unless given)")
    ca.add_argument("--overwrite", action="store_true", help="replace existing output files")
    ca.add_argument("--json", action="store_true", help="print one JSON object with the result")
    ca.add_argument("--quiet", action="store_true", help="no progress bar")

    pr = sub.add_parser("presets", help="list presets (and parameters with --params)",
                        description="List the presets; with --params, every parameter with its unit and range.")
    pr.add_argument("--params", action="store_true", help="list parameter names, units and ranges")

    sh = sub.add_parser("show", help="a summary and the standard figures of a run or sweep file",
                        description="Prints the analysis table and writes, per system, the cover "
                        "force, its spectrum, the profiles and a frame of the cell (PNG) into DIR "
                        "(jaxgran.viz.plot.show).")
    sh.add_argument("file", metavar="FILE.h5")
    sh.add_argument("--out", required=True, metavar="DIR", help="folder of the figures")
    sh.add_argument("--system", type=int, default=None, metavar="B",
                    help="only system B of a sweep (default: every system)")

    am = sub.add_parser("animate", help="an animation of the saved frames (.gif or .mp4)",
                        description="Disks coloured by v_x / v, blades and bonds drawn, the time in "
                        "the title; one animation frame per saved frame (--save-every of the run).")
    _add_frames_args(am)
    am.add_argument("--out", required=True, metavar="CELL.gif|CELL.mp4")
    am.add_argument("--fps", type=int, default=10, help="frames per second (default 10)")

    ex = sub.add_parser("export", help="the saved frames as a VTK series for ParaView / OVITO",
                        description="One .vtu file per saved frame (points with radius, velocity, "
                        "contact force, ...) and a .pvd collection that ParaView opens as a time "
                        "series (jaxgran.io.export).")
    _add_frames_args(ex)
    ex.add_argument("--vtk", required=True, metavar="DIR", help="output folder")

    dg = sub.add_parser("diagnose", help="print the pre-run diagnostics of a preset, run nothing",
                        description="Time steps per contact, expected overlap, restitution, "
                        "capillary force / weight for a preset with overrides.")
    _add_system_args(dg)
    return ap


def _spec_overrides(args):
    ov = list(args.overrides)
    from jaxgran.model.params import check_velocity
    v = DEFAULT_VELOCITY if args.velocity is None else args.velocity
    check_velocity(v)
    ov.append(f"cover_velocity={v / 10.0!r}")
    return ov


def _cmd_run(args):
    import jaxgran as jg
    from jaxgran.engine import packing
    from jaxgran.engine import system as S
    spec = S.make_spec(args.preset, _spec_overrides(args))
    _check_run_args(args)
    print(f"jaxgran {jg.__version__}: preset {args.preset}, v = {10 * spec['cover_velocity']:g} mm/s, "
          f"N = {spec['N']}, seed {args.seed}", flush=True)
    system = packing.build_from_specs([spec], [args.seed], cache=not args.no_cache, verbose=True, batched=False)
    jg.run(system, duration=args.duration, warmup=args.warmup, out=args.out, resume=args.resume,
           overwrite=args.overwrite, chunk_steps=args.chunk_steps, progress=not args.quiet,
           warmup_is_default=args.warmup_is_default, save=args.save_policy)
    print(f"wrote {args.out}")
    return 0


def _csv(text, name, conv=str):
    from jaxgran.model.params import ParameterError
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ParameterError(f"--{name} needs at least one value")
    try:
        return [conv(t) for t in items]
    except ValueError:
        raise ParameterError(f"--{name}: cannot read {text!r} as comma-separated numbers") from None


def _check_run_args(args):
    """The shared options of run and sweep; refuses to clobber a result file
    before any time is spent on settling."""
    from jaxgran.engine.api import check_run_options
    args.warmup_is_default = args.warmup is None
    if args.warmup is None:
        args.warmup = DEFAULT_WARMUP
    check_run_options(duration=args.duration, warmup=args.warmup, chunk_steps=args.chunk_steps,
                      flags=True)
    from jaxgran.io.save import Save
    # None: the front end's default (run: Save(); sweep: its own cadence).
    args.save_policy = None if args.save_every is None and args.save is None else \
        Save.parse(args.save_every, args.save)
    from jaxgran.io import hdf5 as jio
    jio.check_output(args.out, overwrite=args.overwrite, resume=args.resume)


def _cmd_sweep(args):
    from jaxgran.engine.sweep import run_sweep
    presets = _csv(args.presets, "presets")
    velocities = _csv(args.velocities, "velocities", float)
    seeds = None
    if args.seeds is not None:
        from jaxgran.model.params import ParameterError
        if args.seed is not None:
            raise ParameterError("give --seed or --seeds, not both")
        seeds = _csv(args.seeds, "seeds", int)
        from jaxgran.engine.sweep import replicate
        replicate([], seeds)               # bad seeds fail before any settling
    _check_run_args(args)
    run_sweep(presets, velocities, duration=args.duration, warmup=args.warmup, out=args.out,
              overrides=args.overrides, seed=args.seed or 0, seeds=seeds, resume=args.resume,
              overwrite=args.overwrite, chunk_steps=args.chunk_steps,
              keep_going=not args.stop_on_failure, cache=not args.no_cache,
              progress=not args.quiet, group=not args.pad, save=args.save_policy,
              passages=args.passages, max_duration=args.max_duration)
    print(f"wrote {args.out}")
    return 0


def _cmd_show(args):
    from jaxgran.viz import plot
    from jaxgran.analysis.report import analyze_file, format_table
    import matplotlib
    matplotlib.use("Agg")
    print(format_table(analyze_file(args.file, store=False)))
    for p in plot.show(args.file, args.out,
                       systems=None if args.system is None else [args.system]):
        print(f"wrote {p}")
    return 0


def _cmd_animate(args):
    from jaxgran.viz import plot
    import matplotlib
    matplotlib.use("Agg")
    if args.fps < 1:
        from jaxgran.model.params import ParameterError
        raise ParameterError(f"--fps must be >= 1, got {args.fps}")
    n = plot.animate(args.file, args.out, system=args.system, fps=args.fps,
                     progress=not args.quiet)
    print(f"wrote {args.out} ({n} frames)")
    return 0


def _cmd_export(args):
    from jaxgran.io.export import to_vtk
    pvd = to_vtk(args.file, args.vtk, system=args.system, progress=not args.quiet)
    print(f"wrote {pvd}")
    return 0


def _cmd_analyze(args):
    import json
    from jaxgran.model.params import ParameterError
    from jaxgran.analysis.report import analyze_file, format_table
    if not (0.0 < args.significance < 1.0):
        raise ParameterError(f"--significance must be in (0, 1), got {args.significance}")
    from jaxgran.analysis.slips import N_SURROGATES
    n_sur = N_SURROGATES if args.surrogates is None else args.surrogates
    if n_sur < 0:
        raise ParameterError(f"--surrogates must be >= 0, got {n_sur}")
    from pathlib import Path
    if not Path(args.file).exists():
        raise FileNotFoundError(f"{args.file}: no such file")
    from jaxgran.io import hdf5 as jio
    store, lock = not args.no_store, None
    if store:
        # Stored only where a run may write: not into a read-only file, nor
        # into one a running run is appending to (its lock).
        why = f"{args.file} is read-only" if jio.is_read_only(args.file) else None
        if why is None:
            try:
                lock = jio.OutputLock(args.file)
            except jio.OutputLockedError:
                why = f"{args.file} is being written by a running jaxgran run"
        if why:
            print(f"note: {why}: the analysis is printed, not stored in the file "
                  "(--no-store says so without this note)", file=sys.stderr)
            store = False
    try:
        res = analyze_file(args.file, significance=args.significance, store=store,
                           surrogates=n_sur)
    finally:
        if lock is not None:
            lock.release()
    from jaxgran.analysis.report import frequency_fits
    res["frequency_fits"] = frequency_fits(res)
    if args.json:
        print(json.dumps(_json_safe(res), indent=1, allow_nan=False))
    else:
        print(format_table(res))
    return 0


def _json_safe(x):
    """NaN/inf -> null, numpy scalars -> Python (strict JSON for other tools)."""
    import math
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if hasattr(x, "item"):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _values(text, name):
    """``K=1e6,gamma=120`` -> {"K": 1e6, "gamma": 120.0}."""
    from jaxgran.model.params import ParameterError
    out = {}
    for item in [t.strip() for t in text.split(",") if t.strip()]:
        if "=" not in item:
            raise ParameterError(f"--{name}: expected NAME=VALUE pairs, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise ParameterError(f"--{name}: {k.strip()} must be a number, got {v!r}") from None
    return out


# The synthetic target of --quick and of experiments/calibrate_k_gamma.py.
QUICK_OVERRIDES = [("dtype", "float64"), ("ramp_time", 0.005)]


def _is_oracle_target(path) -> bool:
    """An oracle target (``--make-target``) rather than signals (run, sweep, CSV)."""
    if "," in path or path.lower().endswith(".csv"):
        return False
    from jaxgran.io.hdf5 import open_hdf5
    with open_hdf5(path) as f:
        return "calibration_target" in f


def _cmd_calibrate(args):
    from jaxgran.model import params as P
    if args.quick or (args.target and not _is_oracle_target(args.target)):
        return _cmd_calibrate_signals(args)
    if args.method in ("surrogate", "eki"):
        raise P.ParameterError(f"--method {args.method} applies to signals targets (run, sweep "
                               "or CSV files) and --quick")
    args.method = args.method or "gauss-newton"
    args.quick = args.quick_oracle
    return _cmd_calibrate_oracle(args)


def _common_calibrate_checks(args):
    from jaxgran.calibration import oracle as C
    from jaxgran.model import params as P
    names = _csv(args.params, "params")
    C._check_names(names, C.CALIBRATABLE, "--params:")
    if args.steps < 1:
        raise P.ParameterError(f"--steps must be >= 1, got {args.steps}")
    if len(set(names)) != len(names):
        raise P.ParameterError(f"--params must be distinct, got {args.params}")
    given = _values(args.init, "init") if args.init else {}
    C._check_names(given, names, "--init:")
    for k, v in given.items():
        if not v > 0:
            raise P.ParameterError(f"--init: {k} must be > 0 (fitted in log space), got {v:g}")
    velocities = _csv(args.velocities or "4,12,24", "velocities", float)
    if any(not v > 0 for v in velocities):
        raise P.ParameterError(f"--velocities must be > 0 mm/s, got {args.velocities}")
    return names, given, velocities


def _check_history_out(out, overwrite):
    """Before a calibration: its history file may be written (folder,
    writability, lock) and is not replaced without --overwrite, so minutes
    of fitting do not end in a file that cannot be written."""
    if not out:
        return
    from jaxgran.io.hdf5 import OutputExistsError, check_output
    if Path(out).exists() and not overwrite:
        raise OutputExistsError(f"{out} exists; pass --overwrite")
    check_output(out, overwrite=True)


# The signals-only --quick: truth, cell and budget (docs/calibration.md).
QUICK_SIGNALS = dict(true={"K": 310500.0, "gamma": 121.24}, velocities=(12.0, 24.0),
                     duration=0.15, warmup=0.03, seed=7, iterations=4,
                     fit=dict(replicas=2, measure_seconds=0.02, warmup_seconds=0.03,
                              probe_rounds=1, probe_evaluations=2))


def _cmd_calibrate_signals(args):
    import json
    import tempfile
    from pathlib import Path
    from jaxgran.calibration import signals as F
    from jaxgran.calibration import targets as measured
    from jaxgran.model import params as P
    names, given, velocities = _common_calibrate_checks(args)
    oracle_only = [f"--{n.replace('_', '-')}" for n in ("windows", "records", "make_target")
                   if getattr(args, n, None) is not None]
    if oracle_only:
        raise P.ParameterError(f"{oracle_only[0]} applies to oracle targets (--make-target, "
                               "--quick-oracle) only")
    if args.method in ("gauss-newton", "adam"):
        raise P.ParameterError(f"--method {args.method} applies to oracle targets only; signals "
                               "targets use surrogate or eki")
    method = args.method or "surrogate"
    true = None
    its = args.steps if args.steps != 200 else 10
    out = args.out or (None if args.quick else str(Path(_csv(args.target, "target")[0])
                                                    .with_suffix("")) + ".calibration.h5")
    _check_history_out(out, args.overwrite)
    if args.quick:
        if args.preset is not None or args.overrides:
            raise P.ParameterError("--preset and --set do not apply to --quick: it uses the "
                                   "small cell")
        q = QUICK_SIGNALS
        true = {k: float(q["true"].get(k, P.preset("small")[k])) for k in names}
        if args.true:
            true.update(_values(args.true, "true"))
        for k, v in true.items():
            if not v > 0:
                raise P.ParameterError(f"--true: {k} must be > 0, got {v:g}")
        vel = velocities if args.velocities else q["velocities"]
        from jaxgran.engine.api import run
        from jaxgran.engine import packing
        from jaxgran.engine import system as Sy
        specs = [Sy.make_spec("small", [(k, v) for k, v in true.items()] +
                              [("cover_velocity", v / 10.0)]) for v in vel]
        sysm = packing.build_from_specs(specs, [q["seed"]] * len(specs))
        # The truth is an ordinary run, stripped to what an experiment has.
        with tempfile.TemporaryDirectory(prefix="jaxgran-quick-") as tmp:
            full, path = Path(tmp) / "truth.h5", Path(tmp) / "signals.h5"
            run(sysm, duration=q["duration"], warmup=q["warmup"], out=str(full),
                progress=False, verbose=False)
            measured.strip_to_signals(full, path)
            target = measured.read_target(str(path))
        preset, overrides = "small", []
        init = {k: (2.0 if i % 2 == 0 else 0.5) * true[k] for i, k in enumerate(names)}
        its = args.steps if args.steps != 200 else q["iterations"]
        fit_kw = q["fit"]
    else:
        if args.true or args.velocities:
            raise P.ParameterError("--true and --velocities do not apply to a target file: "
                                   "its velocities are its own")
        target = measured.read_target(_csv(args.target, "target"))
        preset = args.preset or target.preset
        if preset is None:
            raise P.ParameterError(f"{args.target} does not name its cell: give --preset "
                                   "(and --set NAME=VALUE for what differs from it)")
        P.preset(preset)
        overrides = list(args.overrides)
        base = P.apply_overrides(P.preset(preset), overrides)
        for k in names:
            if any(o.split("=", 1)[0].strip() == k for o in overrides):
                raise P.ParameterError(f"--set {k}=... : {k} is being calibrated; give its "
                                       "starting value with --init")
        init = {k: float(base[k]) for k in names}
        fit_kw = {}
    init.update(given)
    if args.window:
        win = _csv(args.window, "window", float)
        if len(win) != 2:
            raise P.ParameterError(f"--window must be T0,T1 in s, got {args.window}")
        target = target.window(*win)
    res = F.fit(target, preset=preset, names=names, init=init, overrides=overrides,
                config=F.FitConfig(method=method, iterations=its, **fit_kw), true=true,
                progress=not args.quiet)
    if out:
        F.save_history(out, res)
    info = res.as_json()
    info["history"] = out
    if args.json:
        print(json.dumps(_json_safe(info), allow_nan=False))
    else:
        print(f"calibration from signals ({method}): {res.iterations} iterations, "
              f"{res.wall_s:.1f} s, {res.failures} failed points")
        for k in names:
            u = res.uncertainty[k]
            line = (f"  {k:10s} initial {res.initial[k]:12.6g}  estimate {res.recovered[k]:12.6g}"
                    f"  +- {100 * u:.1f} % (1 sd)")
            lo, hi = res.interval[k]
            if not res.identifiable[k]:
                line += "  NOT IDENTIFIABLE from these statistics"
                if (lo is None) != (hi is None):
                    line += (f" (bounded {'below' if hi is None else 'above'} by "
                             f"{lo if hi is None else hi:.4g})")
            if true and k in true:
                line += f"  true {true[k]:12.6g}  error {100 * res.errors()[k]:+.2f} %"
            print(line)
        if out:
            print(f"history in {out}")
    return 0


def _cmd_calibrate_oracle(args):
    import json
    from pathlib import Path
    from jaxgran.calibration import oracle as C
    from jaxgran.model import params as P
    names, given, velocities = _common_calibrate_checks(args)
    if args.target:
        extra = [f"--{n.replace('_', '-')}" for n in ("preset", "velocities", "true")
                 if getattr(args, n) is not None] + (["--set"] if args.overrides else [])
        if extra:
            raise P.ParameterError(f"{extra[0]} applies to --make-target and --quick-oracle only: "
                                   "an oracle target file fixes its own cell, rates and values")
    if args.quick and args.preset is not None:
        raise P.ParameterError("--preset applies to --make-target only: --quick-oracle uses the "
                               "small cell")
    window_flags = [f"--{n.replace('_', '-')}" for n in ("windows", "records", "seed")
                    if getattr(args, n) is not None]
    args.windows = 2 if args.windows is None else args.windows
    args.records = 10 if args.records is None else args.records
    args.seed = 0 if args.seed is None else args.seed
    if args.windows < 1 or args.records < 1:
        raise P.ParameterError(f"--windows and --records must be >= 1, got {args.windows} "
                               f"and {args.records}")
    if not (args.quick or args.make_target or args.target):
        raise P.ParameterError("give --target FILE.h5, --make-target FILE.h5, --quick or "
                               "--quick-oracle")
    if args.quick or args.make_target:
        preset = "small" if args.quick else (args.preset or "small")
        overrides = QUICK_OVERRIDES + list(args.overrides) if args.quick else list(args.overrides)
        base = P.apply_overrides(P.preset(preset), overrides)
        true = {k: float(base[k]) for k in names}
        if args.true:
            true.update(_values(args.true, "true"))
        C._check_names(true, names, "--true:")
        for k, v in true.items():
            if not v > 0:
                raise P.ParameterError(f"--true: {k} must be > 0, got {v:g}")
        if args.make_target and Path(args.make_target).exists() and not args.overwrite:
            from jaxgran.io.hdf5 import OutputExistsError
            raise OutputExistsError(f"{args.make_target} exists; pass --overwrite")
        target = C.make_target(preset, velocities, true=true, overrides=overrides,
                               n_windows=args.windows, n_records=args.records, seed=args.seed,
                               progress=not args.quiet)
        if args.make_target:
            target.save(args.make_target, overwrite=args.overwrite)
            print(f"wrote {args.make_target}: {len(velocities)} rates x {args.windows} windows, "
                  f"{args.records} records each, true " +
                  ", ".join(f"{k} = {v:.6g}" for k, v in true.items()))
            return 0
        target.source = "--quick"
        init = {k: (2.0 if i % 2 == 0 else 0.5) * true[k] for i, k in enumerate(names)}
        out = args.out
    elif args.target:
        # Only oracle targets come here (_cmd_calibrate sends signals on).
        if window_flags:
            raise P.ParameterError(f"{window_flags[0]} does not apply to {args.target}: a "
                                   "calibration target carries its own windows")
        target = C.load_target(args.target)
        preset = target.specs[0].get("preset", "small")
        init = {k: float(P.preset(preset)[k]) for k in names}
        out = args.out or str(Path(args.target).with_suffix("")) + ".calibration.h5"
    init.update(given)
    _check_history_out(out, args.overwrite)
    res = C.calibrate(target, params=names, init=init, steps=args.steps, method=args.method,
                      progress=not args.quiet, out=out, overwrite=args.overwrite)
    info = res.as_json()
    info["history"] = out
    if args.json:
        print(json.dumps(_json_safe(info), allow_nan=False))
    else:
        how = ("converged" if res.converged else "stalled (damping saturated)" if res.stalled
               else "ran all iterations" if res.method == "adam" else "NOT converged")
        print(f"calibration ({res.method}): {res.iterations} iterations, {how}, "
              f"loss {res.loss:.3e}, {res.seconds:.1f} s")
        for msg in res.failures[:3]:
            print(f"  rejected or failed: {msg}")
        for k in names:
            line = f"  {k:10s} initial {res.initial[k]:12.6g}  recovered {res.recovered[k]:12.6g}"
            if res.true and k in res.true:
                line += f"  true {res.true[k]:12.6g}  error {100 * res.errors()[k]:+.4f} %"
            print(line)
        if out:
            print(f"history in {out}")
    return 0


def _cmd_reproduce(args):
    import matplotlib
    matplotlib.use("Agg")                   # files only, as show and animate
    from jaxgran.viz.reproduce import reproduce
    reproduce(args.out, quick=args.quick, resume=args.resume, progress=not args.quiet)
    return 0


def _cmd_presets(args):
    from jaxgran.model.params import CONFIG_DOC, PARAM_DOC, PRESET_DOC
    for k, v in PRESET_DOC.items():
        print(f"{k:20s} {v}")
    if args.params:
        print("\nparameters (--set NAME=VALUE, CGS units):")
        print(f"  {'N':16s} {'-':12s} number of disks (>= 2)")
        for k, (unit, doc, rng) in {**PARAM_DOC, **CONFIG_DOC}.items():
            r = ""
            if rng:
                lo, hi = rng
                r = "" if lo is None else f" [{lo}, {'inf' if hi is None else hi})"
            print(f"  {k:16s} {unit:12s} {doc}{r}")
    return 0


def _cmd_diagnose(args):
    from jaxgran.engine import system as S
    from jaxgran.engine.api import print_diagnostics
    spec = S.make_spec(args.preset, _spec_overrides(args))
    print_diagnostics([spec])
    return 0


def _terminate_now(args):
    """The SIGTERM handler where driver.StopSignals is not in charge
    (start-up, settling, compiling, a run without an output file, the final
    write): one line, then exit 143 at once. An exception raised from a
    handler can be swallowed (Python drops one raised inside a garbage-
    collection callback), and SIGTERM's default is to end the process
    anyway; what a run has written survives this as it survives kill -9
    (docs/output.md)."""
    def handler(signum, frame):
        try:
            sys.stdout.flush()
        except Exception:
            pass
        try:
            sys.stderr.write(f"\njaxgran: SIGTERM received{_resume_hint(args)}\n")
            sys.stderr.flush()
        finally:
            os._exit(128 + signum)
    return handler


def _resume_hint(args) -> str:
    """How to go on after a signal: for run and sweep, --resume only where a
    checkpoint exists (a sweep of several batches keeps its checkpoints and
    finished batches in OUT.parts/)."""
    out = getattr(args, "out", None)
    if args.cmd == "reproduce":
        return "; rerun with --resume to continue"
    if args.cmd not in ("run", "sweep") or not out:
        return ""
    from jaxgran.io.hdf5 import checkpoint_path
    parts = Path(str(out) + ".parts")
    if checkpoint_path(out).exists() or (parts.is_dir() and any(parts.iterdir())):
        return "; rerun the same command with --resume to continue"
    again = " with --overwrite" if Path(out).exists() else ""
    return f"; nothing was checkpointed yet: rerun the same command{again}"


def main(argv=None):
    """The ``jaxgran`` command: returns its exit status (0 done, 2 bad input in one line, 3
    a run stopped by a check, 130 after Ctrl-C; SIGTERM exits 143)."""
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.cmd is None:
        ap.print_help()
        return 2
    from jaxgran.engine.runner import RunInterrupted, SimulationError
    from jaxgran.io.hdf5 import OutputExistsError, OutputWriteError
    from jaxgran.model.params import ParameterError
    from jaxgran.engine.batching import batch_mode
    from jaxgran.engine.runtime import ensure_configured
    import signal
    import threading
    installed, old_term = False, None
    if threading.current_thread() is threading.main_thread():
        old_term, installed = signal.signal(signal.SIGTERM, _terminate_now(args)), True
    try:
        ensure_configured()  # devices and compilation cache (jaxgran.engine.runtime)
        batch_mode()        # a bad JAXGRAN_BATCH is refused before any work
        return {"run": _cmd_run, "sweep": _cmd_sweep, "analyze": _cmd_analyze,
                "reproduce": _cmd_reproduce, "presets": _cmd_presets,
                "diagnose": _cmd_diagnose, "calibrate": _cmd_calibrate, "show": _cmd_show,
                "animate": _cmd_animate, "export": _cmd_export}[args.cmd](args)
    except (ParameterError, OutputExistsError, FileNotFoundError) as e:
        print(f"jaxgran: error: {e}", file=sys.stderr)
        return 2
    except SimulationError as e:
        print(f"\njaxgran: run stopped: {e}", file=sys.stderr)
        return 3
    except OutputWriteError as e:
        print(f"\njaxgran: run stopped: {e}", file=sys.stderr)
        return 4
    except RunInterrupted as e:
        print(f"\njaxgran: {e}", file=sys.stderr)
        return 128 + int(e.signum)
    except RuntimeError as e:
        from jaxgran.calibration.history import CalibrationError
        if not isinstance(e, CalibrationError):
            raise
        print(f"\njaxgran: calibration stopped: {e}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"\njaxgran: interrupted (SIGINT){_resume_hint(args)}", file=sys.stderr)
        return 130
    finally:
        if installed:   # (None: a handler not set from Python; the default stands in)
            signal.signal(signal.SIGTERM, signal.SIG_DFL if old_term is None else old_term)


if __name__ == "__main__":
    sys.exit(main())
