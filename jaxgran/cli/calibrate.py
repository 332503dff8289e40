"""``jaxgran calibrate``: fit model constants to a target.

Three kinds of target, told apart by the file: a protocol target
(docs/output.md; --quick builds one) goes to
:func:`jaxgran.calibration.protocol_fit.fit_protocols`; signals (a run or
sweep file, of which only /signals and /systems are read, or CSV files;
--quick-signals builds one) to :func:`jaxgran.calibration.signals.fit`; an
oracle target (--make-target; --quick-oracle builds one) to
:func:`jaxgran.calibration.oracle.calibrate`. The quick problems are the
package's (:mod:`jaxgran.calibration.quick`); this module checks the
options of each kind, calls, and prints.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

from jaxgran.calibration import oracle as C
from jaxgran.calibration import protocol_targets as PT
from jaxgran.calibration.protocol_stats import STATISTICS
from jaxgran.calibration import signals as F
from jaxgran.calibration import targets
from jaxgran.calibration.quick import (quick_oracle_problem, quick_protocol_problem,
                                       quick_signals_problem, synthetic_truth)
from jaxgran.cli import common
from jaxgran.io.hdf5 import OutputExistsError, open_hdf5
from jaxgran.io.progress import Progress
from jaxgran.model import params as P


def command(args) -> int:
    """Send the target to the calibrator of its kind (protocols, signals or
    oracle)."""
    if args.quick or (args.target and PT.is_protocol_target(common.csv(args.target, "target"))):
        return _protocols(args)
    for flag in ("packings", "design", "screen", "screen_swaps", "stats", "experiments"):
        if getattr(args, flag, None) is not None:
            raise P.ParameterError(f"--{flag.replace('_', '-')} applies to protocol "
                                   "targets and --quick only")
    args.params = args.params or "K,gamma"
    if args.quick_signals or (args.target and not _is_oracle_target(args.target)):
        return _signals(args)
    if args.method in ("surrogate", "eki"):
        raise P.ParameterError(f"--method {args.method} applies to signals targets (run, sweep "
                               "or CSV files) and --quick-signals")
    return _oracle(args)


def _stats(given) -> dict | None:
    """``{kind: (statistic, ...)}`` from ``--stats KIND=S1,S2`` (repeatable),
    checked against ``protocol_stats.STATISTICS``; None when not given."""
    if not given:
        return None
    out = {}
    for item in given:
        kind, _, names = item.partition("=")
        kind = kind.strip()
        if kind not in STATISTICS:
            raise P.ParameterError(f"--stats {item!r}: the kind must be one of: "
                                   f"{', '.join(STATISTICS)} (KIND=STAT,STAT)")
        if kind in out:
            raise P.ParameterError(f"--stats: {kind} given twice")
        picked = tuple(n.strip() for n in names.split(",") if n.strip())
        if not picked:
            raise P.ParameterError(f"--stats {item!r} names no statistic; allowed for {kind}: "
                                   f"{', '.join(STATISTICS[kind])}")
        C.check_allowed(picked, STATISTICS[kind], f"--stats {kind}: statistic")
        out[kind] = picked
    return out


def _is_oracle_target(path) -> bool:
    """An oracle target (``--make-target``) rather than signals (run, sweep, CSV)."""
    if "," in path or path.lower().endswith(".csv"):
        return False
    with open_hdf5(path) as f:
        return "calibration_target" in f


def _given(**settings) -> dict:
    """The settings the user gave (not None): the rest keep the
    calibrator's defaults."""
    return {k: v for k, v in settings.items() if v is not None}


def _flag(name) -> str:
    return "--" + name.replace("_", "-")


def _target_cell(args, target, names):
    """``(preset, overrides, init)`` of a target file: the cell it names
    (or --preset) with --set, which must not set a calibrated parameter,
    and the start at that cell's values of ``names``."""
    preset = args.preset or target.preset
    if preset is None:
        raise P.ParameterError(f"{args.target} does not name its cell: give --preset "
                               "(and --set NAME=VALUE for what differs from it)")
    overrides = list(args.overrides)
    for k in names:
        if any(o.split("=", 1)[0].strip() == k for o in overrides):
            raise P.ParameterError(f"--set {k}=... : {k} is being calibrated; give its "
                                   "starting value with --init")
    base = P.apply_overrides(P.preset(preset), overrides)
    return preset, overrides, {k: float(base[k]) for k in names}


def _common_checks(args):
    """The options every kind checks alike: ``(names, init values given,
    velocities given or None, --true values given)``."""
    names = common.csv(args.params, "params")
    C.check_allowed(names, C.CALIBRATABLE, "--params:")
    if args.steps is not None and args.steps < 1:
        raise P.ParameterError(f"--steps must be >= 1, got {args.steps}")
    if len(set(names)) != len(names):
        raise P.ParameterError(f"--params must be distinct, got {args.params}")
    given = common.values(args.init, "init") if args.init else {}
    C.check_allowed(given, names, "--init:")
    P.check_positive(given, "--init:")
    velocities = None
    if args.velocities:
        velocities = common.csv(args.velocities, "velocities", float)
        if any(not v > 0 for v in velocities):
            raise P.ParameterError(f"--velocities must be > 0 mm/s, got {args.velocities}")
    true = common.values(args.true, "true") if args.true else {}
    return names, given, velocities, true


def _signals(args) -> int:
    names, given, velocities, true = _common_checks(args)
    oracle_only = [_flag(n) for n in ("windows", "records", "make_target")
                   if getattr(args, n, None) is not None]
    if oracle_only:
        raise P.ParameterError(f"{oracle_only[0]} applies to oracle targets (--make-target, "
                               "--quick-oracle) only")
    if args.method in ("gauss-newton", "adam"):
        raise P.ParameterError(f"--method {args.method} applies to oracle targets only; signals "
                               "targets use surrogate or eki")
    window = None
    if args.window:
        window = common.csv(args.window, "window", float)
        if len(window) != 2:
            raise P.ParameterError(f"--window must be T0,T1 in s, got {args.window}")
    out = args.out or (None if args.quick_signals else str(
        Path(common.csv(args.target, "target")[0]).with_suffix("")) + ".calibration.h5")
    common.check_history_out(out, args.overwrite)
    if args.quick_signals:
        if args.preset is not None or args.overrides:
            raise P.ParameterError("--preset and --set do not apply to --quick-signals: it uses "
                                   "the small cell")
        P.check_positive(true, "--true:")
        target, init, true, preset, overrides, config = quick_signals_problem(
            names, true, velocities)
    else:
        if args.true or args.velocities:
            raise P.ParameterError("--true and --velocities do not apply to a target file: "
                                   "its velocities are its own")
        true = None
        target = targets.read_target(common.csv(args.target, "target"))
        preset, overrides, init = _target_cell(args, target, names)
        config = F.FitConfig()
    init.update(given)
    if window is not None:
        target = target.window(*window)
    config = config.replace(**_given(iterations=args.steps, method=args.method))
    res = F.fit(target, preset=preset, names=names, init=init, overrides=overrides,
                config=config, true=true, progress=not args.quiet)
    if out:
        F.save_history(out, res)
    info = res.as_json()
    info["history"] = out
    if args.json:
        print(json.dumps(common.json_safe(info), allow_nan=False))
        return 0
    print(f"calibration from signals ({res.method}): {res.iterations} iterations, "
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


def _oracle(args) -> int:
    names, given, velocities, true = _common_checks(args)
    quick = args.quick_oracle
    if args.target:
        extra = [_flag(n) for n in ("preset", "velocities", "true")
                 if getattr(args, n) is not None] + (["--set"] if args.overrides else [])
        if extra:
            raise P.ParameterError(f"{extra[0]} applies to --make-target and --quick-oracle only: "
                                   "an oracle target file fixes its own cell, rates and values")
    if quick and args.preset is not None:
        raise P.ParameterError("--preset applies to --make-target only: --quick-oracle uses the "
                               "small cell")
    # The windows of a synthetic target (make_target's defaults where not given).
    windows = _given(n_windows=args.windows, n_records=args.records, seed=args.seed)
    window_flags = [_flag(n) for n in ("windows", "records", "seed")
                    if getattr(args, n) is not None]
    for flag, v in (("--windows", args.windows), ("--records", args.records)):
        if v is not None and v < 1:
            raise P.ParameterError(f"--windows and --records must be >= 1, got {flag} {v}")
    if args.seed is not None:
        P.check_seed(args.seed, "--seed")
    if not (quick or args.make_target or args.target):
        raise P.ParameterError("give --target FILE, --make-target FILE.h5, --quick, "
                               "--quick-signals or --quick-oracle")
    if quick or args.make_target:
        C.check_allowed(true, names, "--true:")
        P.check_positive(true, "--true:")
        if args.make_target and Path(args.make_target).exists() and not args.overwrite:
            raise OutputExistsError(f"{args.make_target} exists; pass --overwrite")
        if args.make_target:
            preset = args.preset or "small"
            true = synthetic_truth(names, preset, args.overrides, true)
            target = C.make_target(preset, true=true, overrides=list(args.overrides),
                                   progress=not args.quiet,
                                   **_given(velocities_mm_s=velocities), **windows)
            target.save(args.make_target, overwrite=args.overwrite)
            print(f"wrote {args.make_target}: {len(target.velocities)} rates x "
                  f"{target.n_windows} windows, {target.n_records} records each, true " +
                  ", ".join(f"{k} = {v:.6g}" for k, v in true.items()))
            return 0
        target, init, _ = quick_oracle_problem(names, true, velocities, overrides=args.overrides,
                                               progress=not args.quiet, **windows)
        out = args.out
    else:
        # Only oracle targets come here (command sends signals on).
        if window_flags:
            raise P.ParameterError(f"{window_flags[0]} does not apply to {args.target}: a "
                                   "calibration target carries its own windows")
        target = C.load_target(args.target)
        preset = target.specs[0].get("preset", "small")
        init = {k: float(P.preset(preset)[k]) for k in names}
        out = args.out or str(Path(args.target).with_suffix("")) + ".calibration.h5"
    init.update(given)
    common.check_history_out(out, args.overwrite)
    res = C.calibrate(target, params=names, init=init, progress=not args.quiet, out=out,
                      overwrite=args.overwrite, **_given(steps=args.steps, method=args.method))
    info = res.as_json()
    info["history"] = out
    if args.json:
        print(json.dumps(common.json_safe(info), allow_nan=False))
        return 0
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


def _lognormal(estimate: dict, sd_log: dict) -> dict:
    z = {"q02.5": -1.959964, "q16": -1.0, "q50": 0.0, "q84": 1.0, "q97.5": 1.959964}
    return {k: {q: v * math.exp(s * sd_log[k]) if s else v for q, s in z.items()}
            for k, v in estimate.items()}


def _fit_posteriors(res) -> dict:
    """The fit's own posteriors, log-normal around the estimate: the
    bootstrap's sd (the fit's interval, when it ran one) and the linearised
    (Laplace) one, each with the estimator of every statistic."""
    out = {}
    if res.bootstrap:
        out["bootstrap"] = dict(
            method=f"bootstrap: the fit's iteration rerun {res.bootstrap['replicates']} times on "
                   "a model of its statistics built from its own evaluations "
                   "(protocol_bootstrap)",
            quantiles=_lognormal(res.estimate, res.sd_log), estimators=res.estimators)
    out["laplace"] = dict(method="laplace: Gauss-Newton (J^T J)^-1 in log space at the estimate",
                          quantiles=_lognormal(res.estimate, res.linearised_sd_log),
                          estimators=res.estimators)
    return out


def _protocols(args) -> int:
    """A protocol target (docs/output.md), or --quick's
    (``quick.quick_protocol_problem``): ``protocol_fit.fit_protocols``."""
    from jaxgran.calibration.emulator import emulator_posterior, truth_inside
    from jaxgran.calibration.protocol_fit import fit_protocols
    # --quick fits what its protocols pin under the target's own preparation
    # (docs/calibration.md 14: its load series does not pin mu).
    args.params = args.params or ("K,gamma" if args.quick else "K,gamma,mu")
    names, given, _, true = _common_checks(args)
    what = "--quick" if args.quick else "a protocol target"
    other = [_flag(n) for n in ("velocities", "windows", "records", "seed", "window", "method")
             + (() if args.quick else ("true",)) if getattr(args, n, None) is not None]
    if other:
        raise P.ParameterError(f"{other[0]} does not apply to {what}: its protocols and records "
                               "are its own")
    if args.packings is not None and args.packings < 2:
        raise P.ParameterError(f"--packings must be >= 2 (an error bar), got {args.packings}")
    if args.design is not None and args.design < 0:
        raise P.ParameterError(f"--design must be >= 0, got {args.design}")
    if args.screen is not None and not (math.isfinite(args.screen) and args.screen > 0):
        raise P.ParameterError(f"--screen must be a threshold > 0 (e.g. 0.1), got {args.screen}")
    if args.screen_swaps is not None and args.screen is None:
        raise P.ParameterError("--screen-swaps applies with --screen")
    if args.screen_swaps is not None and args.screen_swaps < 0:
        raise P.ParameterError(f"--screen-swaps must be >= 0, got {args.screen_swaps}")
    stats = _stats(args.stats)
    box = None
    if args.quick:
        if args.screen is not None:
            raise P.ParameterError("--screen does not apply to --quick: its target has one "
                                   "ringdown, no pair of kicks to screen with")
        if args.preset is not None or args.overrides:
            raise P.ParameterError("--preset and --set do not apply to --quick: it uses the "
                                   "small cell")
        if args.experiments is not None:
            raise P.ParameterError("--experiments does not apply to --quick: its target's "
                                   "experiments are all fitted")
        P.check_positive(true, "--true:")
        common.check_history_out(args.out, args.overwrite)
        say = (lambda label, ov: None) if args.quiet else (lambda label, ov: print(
            f"target {label}: written (max overlap {ov:.3f} d)", file=sys.stderr, flush=True))
        with tempfile.TemporaryDirectory(prefix="jaxgran-quick-") as tmp:
            prob = quick_protocol_problem(names, true, path=Path(tmp) / "target.h5", report=say)
        target, init, true, box, preset = prob.target, prob.init, prob.true, prob.box, prob.preset
        overrides, n_pack, steps = [], prob.packings, prob.iterations
        out = args.out
    else:
        paths = common.csv(args.target, "target")
        target = PT.read_protocol_target(paths if len(paths) > 1 else paths[0])
        if args.experiments is not None:
            target = PT.select_experiments(target, common.csv(args.experiments, "experiments"))
        preset, overrides, init = _target_cell(args, target, names)
        true, n_pack, steps = None, 6, 8
        out = args.out or str(Path(paths[0]).with_suffix("")) + ".calibration.json"
        common.check_history_out(out, args.overwrite)
    init.update(given)
    n_pack = args.packings or n_pack
    steps = args.steps or steps
    bar = Progress(steps, "calibrate", enabled=not args.quiet)
    res = fit_protocols(target, preset=preset, names=names, init=init, overrides=overrides,
                        box=box, seeds=range(n_pack), iterations=steps,
                        design=args.design or 0, screen=args.screen, stats=stats,
                        screen_swaps=1 if args.screen_swaps is None else args.screen_swaps,
                        progress=lambda it, v, r: bar.update(it + 1, f"|r| = {r:.3g}"))
    bar.close()
    info = res.as_json()
    if out:
        Path(out).write_text(json.dumps(common.json_safe(info), allow_nan=False))
    info.pop("evaluations")
    info.pop("history")
    info["init"] = init
    post = dict(_fit_posteriors(res), emulator=emulator_posterior(res, res.box))
    if true:
        info["true"] = {k: true[k] for k in names}
        info["error_rel"] = {k: res.estimate[k] / true[k] - 1 for k in names}
        for p in post.values():
            p.update(truth_inside(p["quantiles"], info["true"]))
    info["posterior"] = post
    info["history"] = out
    if args.json:
        print(json.dumps(common.json_safe(info), allow_nan=False))
        return 0
    print(f"calibration from a protocol target ({', '.join(sorted(set(target.kinds())))}): "
          f"{sum(1 for h in res.history if h['iteration'] > 0)} iterations, "
          f"{res.program_runs} program runs, "
          f"{res.wall_s:.1f} s")
    for k in names:
        lo, hi = res.interval_68[k]
        q = post["emulator"]["quantiles"][k]
        line = (f"  {k:10s} initial {init[k]:12.6g}  estimate {res.estimate[k]:12.6g}  "
                f"68 % [{lo:.6g}, {hi:.6g}]  (+- {100 * res.sd_log[k]:.1f} % in log, "
                f"{'bootstrap' if res.bootstrap else 'linearised'})  "
                f"emulator 68 % [{q['q16']:.6g}, {q['q84']:.6g}]")
        if true:
            line += f"  true {true[k]:12.6g}  error {100 * info['error_rel'][k]:+.2f} %"
        if not res.identifiable[k]:
            line += "  NOT PINNED DOWN (see the warning)"
        print(line)
    for row in res.rows:
        print(f"  statistic {row}: {res.estimators[row]}")
    if res.screen:
        sc, tg = res.screen, res.screen["target"]
        print(f"  screen (defect < {sc['threshold']:g}, by {', '.join(tg['screening'])}): target "
              f"packings {len(tg['passed'])} of {len(tg['defect'])} kept, members "
              f"{sc['members']['chosen']} of the pool {sc['members']['pool']}")
        for r in sc["members"]["rounds"][:-1]:
            print(f"  screen: members {r['failing_at_estimate']} failed at "
                  + ", ".join(f"{k} = {v:.6g}" for k, v in r["estimate"].items())
                  + "; replaced, and the fit went on from there")
        if len(sc["members"]["rounds"]) > 1:
            print(f"  screen: final members {sc['members']['members']}")
    for w in res.warnings:
        print(f"  WARNING: {w}")
    if out:
        print(f"result and every evaluation in {out}")
    return 0
