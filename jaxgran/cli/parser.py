"""The ``jaxgran`` command line's parser: one subcommand per task.

Builds without loading JAX (``jaxgran --help`` is quick): what the help
needs from the package (the presets' table) is looked up only when that
help is printed, and an option whose default is the package's is None
here, filled in by the command (jaxgran.cli.common).
"""

from __future__ import annotations

import argparse
import copy

DEFAULT_VELOCITY = 8.0      # mm/s
DEFAULT_DURATION = 0.01     # s (after the warm-up)
DEFAULT_WARMUP = 0.01       # s (covers the presets' 10 ms start-up ramp)


class _Formatter(argparse.HelpFormatter):
    """Help text that may be a function, called only when help is printed:
    the presets' table comes from jaxgran.model.params, which loads JAX, and
    ``jaxgran --help`` need not."""

    def _format_action(self, action):
        if callable(action.help):
            action = copy.copy(action)
            action.help = action.help()
        return super()._format_action(action)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *a, **kw):
        kw.setdefault("formatter_class", _Formatter)
        super().__init__(*a, **kw)

    def error(self, message):
        self.exit(2, f"jaxgran: error: {message}\n")


def _presets_help():
    from jaxgran.model.params import DEFAULT_PRESET, PRESET_DOC
    presets = "; ".join(f"{k}: {v}" for k, v in PRESET_DOC.items())
    return f"parameter preset (default {DEFAULT_PRESET}). {presets}"


def _sweep_presets_help():
    from jaxgran.model.params import DEFAULT_PRESETS
    return f"comma-separated presets (default {','.join(DEFAULT_PRESETS)})"


def _add_system_args(p):
    # default None: jaxgran.model.params.DEFAULT_PRESET (common.preset_name).
    p.add_argument("--preset", default=None, help=_presets_help)
    p.add_argument("--velocity", type=float, default=None, metavar="MM_PER_S",
                   help=f"cover velocity in mm/s, as in the paper (default {DEFAULT_VELOCITY:g})")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter, repeatable; values in CGS units (cm, g, s); "
                        "`jaxgran presets --params` lists the names, units and ranges")
    p.add_argument("--seed", type=int, default=0, help="packing seed (default 0)")


def _add_run_args(p, *, duration, chunk, frame_steps):
    """Options shared by run and sweep: times, output, resume, chunking.
    ``chunk`` and ``frame_steps`` repeat the API's defaults for the help
    (tests/test_cli.py checks them)."""
    if duration is None:
        p.add_argument("--duration", type=float, required=True, metavar="SECONDS",
                       help="simulated time recorded after the warm-up, in s")
    else:
        p.add_argument("--duration", type=float, default=duration, metavar="SECONDS",
                       help=f"simulated time recorded after the warm-up, in s (default {duration:g})")
    # default None: the summary words its advice by whether the user chose
    # the warm-up (common.run_options fills in DEFAULT_WARMUP).
    p.add_argument("--warmup", type=float, default=None, metavar="SECONDS",
                   help=f"simulated shearing time before recording, in s (default {DEFAULT_WARMUP:g})")
    p.add_argument("--out", required=True, metavar="FILE.h5", help="HDF5 output file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing result file")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run from its checkpoint (FILE.h5.ckpt.npz)")
    # default None: the API's own (engine.options: RUN_CHUNK_STEPS, SWEEP_CHUNK_STEPS).
    p.add_argument("--chunk-steps", type=int, default=None, metavar="STEPS",
                   help="steps per compiled chunk between checks/appends, a performance "
                        f"setting (default {chunk})")
    p.add_argument("--save-every", default=None, metavar="SECONDS",
                   help="simulated time between two saved frames of the disks (default: one "
                        f"frame per {frame_steps} steps)")
    p.add_argument("--save", default=None, metavar="FIELDS",
                   help="comma-separated fields of each frame: pos, vel, omega, force, contacts "
                        "(with bonds); 'none' saves no frames (default pos,vel)")
    p.add_argument("--no-cache", action="store_true", help="settle afresh, ignore the packing cache")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_process_args(p):
    """A multi-process job (jax.distributed): run and sweep. Under SLURM
    (``srun``) none is needed: the job step's environment says it."""
    g = p.add_argument_group("multi-process job (docs/scaling.md)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="address of process 0 of the job (or JAXGRAN_COORDINATOR)")
    g.add_argument("--num-processes", default=None, metavar="N",
                   help="processes in the job (or JAXGRAN_NUM_PROCESSES)")
    g.add_argument("--process-id", default=None, metavar="I",
                   help="this process's index, 0..N-1 (or JAXGRAN_PROCESS_ID); 0 writes the files")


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
    _add_run_args(r, duration=DEFAULT_DURATION, chunk=10000, frame_steps=10000)
    _add_process_args(r)

    sw = sub.add_parser("sweep", help="run a grid of presets x cover velocities as one vmapped batch",
                        description="Every (preset, velocity) pair of the grid as one system of a "
                        "vmapped batch (one batch per disk count, sharded over the visible "
                        "devices), with the chunked "
                        "driver of `run`. All systems share the warm-up and duration (in s): slow "
                        "shear rates cover less cover travel; `jaxgran analyze` flags them; "
                        "--passages gives each rate a duration that fits it. A system "
                        "that fails a check is stopped (NaN records, reason in the file) and the "
                        "others go on, unless --stop-on-failure.")
    # default None: jaxgran.model.params.DEFAULT_PRESETS (common.sweep_presets).
    sw.add_argument("--presets", default=None, metavar="A,B", help=_sweep_presets_help)
    sw.add_argument("--velocities", default="0.2,1,2,4,8,16,30,60,120", metavar="V1,V2",
                    help="comma-separated cover velocities in mm/s (default 0.2,1,2,4,8,16,30,60,120)")
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                    help="override a parameter of every system, repeatable (CGS units)")
    sw.add_argument("--seed", type=int, default=None, help="packing seed (default 0)")
    sw.add_argument("--seeds", default=None, metavar="S1,S2",
                    help="replicates: every (preset, velocity) once on each of these packing "
                    "seeds (instead of --seed); the file's /systems table holds each system's seed")
    _add_run_args(sw, duration=None, chunk=2000, frame_steps=2000)
    _add_process_args(sw)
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

    ca = sub.add_parser("calibrate", help="fit K, gamma, mu (Y, ...) to what experiments "
                        "record (protocol targets, run/sweep files, CSV)",
                        description="Calibrate model constants against what an experiment "
                        "records. --target: a protocol target (a ringdown, a load series, ...; "
                        "docs/output.md), fitted by Levenberg-Marquardt with each protocol's "
                        "derivative and an emulator posterior (docs/calibration.md, Part C); or "
                        "the cover forces and height against time at each velocity (a run or "
                        "sweep file, of which only /signals and /systems are read, or CSV files, "
                        "one per velocity), with the cell given by --preset and --set (Part B). "
                        "Either result has error bars and says which parameter the statistics "
                        "cannot pin down. --quick: a protocol fit on the small cell; --quick-signals: a "
                        "signals-only recovery. --make-target / --quick-oracle: "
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
                     help="a protocol fit on the small cell (a few minutes): a ringdown and a "
                          "load series at known K, gamma, written as a protocol target, "
                          "fitted from one start (2 K*, gamma*/2)")
    src.add_argument("--quick-signals", action="store_true",
                     help="signals-only recovery on the small cell: a short sweep at known "
                          "values, stripped to its signals, fitted from one start (2 K*, gamma*/2)")
    src.add_argument("--quick-oracle", action="store_true",
                     help="the oracle check of the optimiser: windows restarted from the "
                          "target's own states (not a calibration result)")
    # default None: K,gamma (signals, oracle) or K,gamma,mu (protocol targets).
    ca.add_argument("--params", default=None, metavar="K,gamma",
                    help="parameters to fit (default K,gamma; protocol targets K,gamma,mu, "
                         "--quick K,gamma); "
                         "allowed: K, gamma, mu, kt_ratio, Y, cover_mass")
    ca.add_argument("--init", default=None, metavar="K=...,gamma=...",
                    help="initial values (CGS; default: the target preset's values)")
    ca.add_argument("--true", default=None, metavar="K=...,gamma=...",
                    help="true values of a synthetic target (--make-target, --quick*; default: "
                         "the preset's, --quick: 1.3 K, 0.8 gamma, 0.8 mu of the preset)")
    # default None: the calibrator's own (signals.fit, oracle.calibrate).
    ca.add_argument("--steps", type=int, default=None,
                    help="iterations (signals: default 10; oracle: at most, default 200; "
                         "protocol targets: at most, default 8, --quick 4)")
    ca.add_argument("--method", default=None, choices=("surrogate", "eki", "gauss-newton", "adam"),
                    help="signals targets: surrogate (local response surface, default) or eki "
                         "(ensemble Kalman inversion); oracle targets: gauss-newton (default) or adam")
    ca.add_argument("--preset", default=None,
                    help="the target's cell (signals targets; default: the file's /systems/preset) "
                         "or the preset of --make-target (default small)")
    ca.add_argument("--velocities", default=None, metavar="V1,V2",
                    help="cover velocities of --make-target / --quick-signals in mm/s (default "
                         "4,12,24; --quick-signals: 12,24)")
    ca.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                    help="the target's cell: override a preset parameter that is not calibrated "
                         "(signals targets, --make-target), repeatable (CGS units)")
    ca.add_argument("--windows", type=int, default=None,
                    help="windows per rate of --make-target / --quick-oracle, or of a run-file "
                         "target (default 2)")
    ca.add_argument("--records", type=int, default=None,
                    help="records per window (default 10, i.e. 200 steps)")
    ca.add_argument("--seed", type=int, default=None,
                    help="packing seed of rate 0 (default 0)")
    ca.add_argument("--packings", type=int, default=None, metavar="N",
                    help="protocol targets: the calibrator's own packings, seeds 0..N-1 "
                         "(default 6; --quick 3)")
    ca.add_argument("--design", type=int, default=None, metavar="N",
                    help="protocol targets: N space-filling points over the box evaluated before "
                         "the iteration, which starts from the best of them and the initial "
                         "values (default 0)")
    ca.add_argument("--screen", type=float, default=None, metavar="THRESHOLD",
                    help="protocol targets: the superposition screen of ringdowns that differ "
                         "only in their kick; packings whose displacement-per-kick defect is "
                         "THRESHOLD or more (e.g. 0.1) are left out, in the target and the "
                         "members (docs/calibration.md 14.17; default: no screen)")
    ca.add_argument("--screen-swaps", type=int, default=None, metavar="N",
                    help="with --screen: how many times members failing the screen at the "
                         "estimate are replaced by pool packings that pass there, the fit "
                         "going on from the estimate (default 1; 0: a warning only)")
    ca.add_argument("--stats", action="append", default=None, metavar="KIND=STAT,STAT",
                    help="protocol targets: the statistics fitted for one protocol kind "
                         "(ringdown, steady, velocity_step), repeatable, replacing that kind's "
                         "default (ringdown=beta, steady=force_x_mean,height_mean, "
                         "velocity_step=force_before,force_stepped); e.g. "
                         "--stats steady=force_x_mean fits the shear force alone")
    ca.add_argument("--experiments", default=None, metavar="LABEL,LABEL",
                    help="protocol targets: fit only these of the target's experiments (their "
                         "labels), e.g. its steady shears alone: what they pin and what not "
                         "(--screen then sees only these)")
    ca.add_argument("--window", default=None, metavar="T0,T1",
                    help="signals targets: use only the records with T0 <= time <= T1 (s, the "
                         "target's own time axis)")
    ca.add_argument("--out", default=None, metavar="FILE.h5",
                    help="history file (default: <target>.calibration.h5, protocol targets "
                         "<target>.calibration.json; --quick*: none unless given)")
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
