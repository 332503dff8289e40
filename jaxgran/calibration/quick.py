"""The quick calibrations: known truths on the small cell, to fit back.

``jaxgran calibrate --quick`` is a protocol fit: a ringdown and a
normal-load series run at a known K, gamma and mu, written as a protocol
target of what the experiments record, fitted from a start off the truth
(:func:`quick_protocol_problem`; :data:`PROTOCOL_SERIES` is also the
set-up of ``experiments/protocol_fit.py``). ``--quick-signals`` is the
signals-only recovery: a short sweep at known K and gamma, stripped to what
an experiment records (the cover's signals), fitted from a start off the
truth (:func:`quick_signals_problem`).
``--quick-oracle`` and ``--make-target`` are the oracle check of the
window-gradient optimiser: windows restarted from the truth's own states,
never a calibration result (:func:`quick_oracle_problem`,
:func:`synthetic_truth`). Each returns the problem, ready for
:func:`jaxgran.calibration.signals.fit` or
:func:`jaxgran.calibration.oracle.calibrate`; nothing here fits.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from jaxgran.calibration import oracle as C
from jaxgran.calibration import protocol_targets as PT
from jaxgran.calibration import targets
from jaxgran.calibration.signals import FitConfig
from jaxgran.engine import packing
from jaxgran.engine import protocols as PR
from jaxgran.engine import system as S
from jaxgran.engine.api import run
from jaxgran.model import params as P
from jaxgran.model.params import check_positive

__all__ = ["QUICK_OVERRIDES", "QUICK_SIGNALS", "PROTOCOL_SERIES", "QUICK_PROTOCOLS",
           "protocol_series", "make_protocol_target", "ProtocolProblem",
           "quick_protocol_problem", "synthetic_truth",
           "starting_point", "SignalsProblem", "quick_signals_problem", "quick_oracle_problem"]

# The cell of the oracle's synthetic targets (--quick-oracle, and
# experiments/calibrate_k_gamma.py): float64, so that the oracle check can
# recover the truth to many digits; a short start-up ramp.
QUICK_OVERRIDES = [("dtype", "float64"), ("ramp_time", 0.005)]

# The signals-only --quick: truth, cell and budget (docs/calibration.md).
QUICK_SIGNALS = dict(true={"K": 310500.0, "gamma": 121.24}, velocities=(12.0, 24.0),
                     duration=0.15, warmup=0.03, seed=7, iterations=4,
                     fit=dict(replicas=2, measure_seconds=0.02, warmup_seconds=0.03,
                              probe_rounds=1, probe_evaluations=2))

# The protocol target of the joint fit (docs/calibration.md 14): a ringdown,
# and steady shear at 4 mm/s under extra loads of 0, 1 and 2 cover weights
# (at 12 mm/s and 1-3 weights the largest overlap passed the 0.25 d stop
# bound), 0.1 s of warm-up and 0.3 s recorded: with the target's own
# preparation the shear force carries K and mu only after some grain
# diameters of travel (0.05 + 0.1 s, the set-up before 14.6, carried
# neither); the truth is the small preset times ``truth_factors``; the fit's
# box is the preset times ``box``; ``starts`` are factors on the truth.
PROTOCOL_SERIES = dict(truth_factors={"K": 1.3, "gamma": 0.8, "mu": 0.8},
                       box={"K": (0.3, 3.0), "gamma": (0.3, 2.0), "mu": (0.3, 2.0)},
                       starts=((2, 0.5, 2), (0.5, 2, 0.5), (2, 2, 0.5), (0.5, 0.5, 2)),
                       velocity_mm_s=4.0, loads_mg=(0.0, 1.0, 2.0), ringdown_s=0.1,
                       warmup_s=0.1, record_s=0.3, target_seeds=100)

# ``--quick``: PROTOCOL_SERIES with the ringdown at half length and the
# shear at 0.1875 of it (0.01875 + 0.05625 s, the 0.075 s of the quick
# before 14.6) under the lightest and the heaviest of its loads only (it
# fits K and gamma with mu known: the load series' middle load serves mu,
# and costs a third of the shear's members), three target and three member
# packings, the first start, four iterations.
QUICK_PROTOCOLS = dict(scale=0.5, shear_scale=0.1875, loads_mg=(0.0, 2.0), target_packings=3,
                       packings=3, iterations=4)


def protocol_series(base: dict, *, scale: float = 1.0, shear_scale: float | None = None,
                    warmup_s: float | None = None, record_s: float | None = None,
                    loads_mg=None) -> list:
    """``[(label, protocol)]`` of PROTOCOL_SERIES for the cell ``base``
    (its cover weight sets the loads), the ringdown's duration times
    ``scale``, the shear's times ``shear_scale`` (default ``scale``) from
    PROTOCOL_SERIES' ``warmup_s`` and ``record_s`` or the ones given, at its
    ``loads_mg`` (in cover weights) or the ones given."""
    q = dict(PROTOCOL_SERIES, **({} if loads_mg is None else {"loads_mg": tuple(loads_mg)}))
    mg = base["cover_mass"] * base["gravity"]
    v = q["velocity_mm_s"]
    ss = scale if shear_scale is None else shear_scale
    out = [("ringdown", PR.Ringdown(record_s=q["ringdown_s"] * scale))]
    shear = PR.load_series(v, [f * mg for f in q["loads_mg"]],
                           warmup_s=(q["warmup_s"] if warmup_s is None else warmup_s) * ss,
                           record_s=(q["record_s"] if record_s is None else record_s) * ss)
    out += [(f"shear_{v:g}mm_s_load_{f:g}Mg", p) for f, p in zip(q["loads_mg"], shear)]
    return out


def make_protocol_target(path, truth: dict, protocols, seeds, *, preset: str = "small",
                         source: str = "", report=None, dt: float | None = None
                         ) -> PT.ProtocolTarget:
    """Run the truth through each ``(label, protocol)`` on packings
    ``seeds`` (settled at the truth's constants), write only what the
    experiments record to ``path`` (HDF5) and read it back, as a user's
    target would be. ``report(label, max_overlap_d)`` is called per
    experiment. ``dt``: the step of the runs and (times the settling's
    factor) of the settling; None, the truth's automatic one."""
    exps = []
    for label, prot in protocols:
        system, params = PR.build_members(preset, prot, seeds, overrides=list(truth.items()),
                                          dt=dt)
        sig, health = PR.make_protocol(system, prot)(params)
        sig = jax.tree.map(np.asarray, sig)
        if report is not None:
            report(label, float(np.max(health["overlap"])))
        exps.append(PT.Experiment(prot, PT.records_from_run(prot, sig, range(len(seeds))), label))
    PT.write_protocol_target(path, PT.ProtocolTarget(exps, preset=preset, source=source))
    return PT.read_protocol_target(path)


class ProtocolProblem(NamedTuple):
    """A protocol fit ready to run: ``protocol_fit.fit_protocols(target,
    preset=preset, names=..., init=init, box=box, seeds=range(packings),
    iterations=iterations)``; ``true`` to compare with."""
    target: object
    init: dict
    true: dict
    box: dict
    preset: str
    packings: int
    iterations: int


def quick_protocol_problem(names, true=None, *, path, report=None) -> ProtocolProblem:
    """The protocol fit of ``jaxgran calibrate --quick``: the truth is
    PROTOCOL_SERIES' for ``names`` (the small preset times
    ``truth_factors``) and the preset's for the rest; ``true`` replaces
    values, and a name outside ``names`` sets the truth's cell without
    being fitted. Its target is QUICK_PROTOCOLS' (written to ``path``), the
    start the first of ``starts`` (2 K*, gamma*/2, 2 mu*; 2x for a name
    outside K, gamma, mu)."""
    q, qq = PROTOCOL_SERIES, QUICK_PROTOCOLS
    base = P.preset("small")
    truth = {k: float(base[k] * q["truth_factors"].get(k, 1.0)) for k in names}
    truth.update(true or {})
    check_positive(truth, "true:")
    start = dict(zip(("K", "gamma", "mu"), q["starts"][0]))
    seeds = range(q["target_seeds"], q["target_seeds"] + qq["target_packings"])
    target = make_protocol_target(path, truth, protocol_series(base, scale=qq["scale"],
                                                               shear_scale=qq["shear_scale"],
                                                               loads_mg=qq["loads_mg"]),
                                  seeds,
                                  source="jaxgran calibrate --quick", report=report)
    fitted = {k: truth[k] for k in names}
    return ProtocolProblem(target=target, init={k: v * start.get(k, 2.0) for k, v in fitted.items()},
                           true=truth,
                           box={k: (base[k] * lo, base[k] * hi)
                                for k, (lo, hi) in q["box"].items() if k in names},
                           preset="small", packings=qq["packings"], iterations=qq["iterations"])


def synthetic_truth(names, preset: str = "small", overrides=(), given=None) -> dict:
    """The true values of a synthetic target: ``preset``'s (with
    ``overrides``) for each of ``names``, replaced by ``given`` where it
    names them; every key of ``given`` must be one of ``names``."""
    base = P.apply_overrides(P.preset(preset), overrides)
    true = {k: float(base[k]) for k in names}
    true.update(given or {})
    C.check_allowed(true, names, "true:")
    check_positive(true, "true:")
    return true


def starting_point(true: dict, names) -> dict:
    """Where a quick fit starts: off the truth by 2x and 1/2x, alternately
    (K twice its true value, gamma half of its own)."""
    return {k: (2.0 if i % 2 == 0 else 0.5) * true[k] for i, k in enumerate(names)}


class SignalsProblem(NamedTuple):
    """A signals fit ready to run: ``signals.fit(target, preset=preset,
    names=..., init=init, overrides=overrides, config=config, true=true)``."""
    target: object
    init: dict
    true: dict
    preset: str
    overrides: list
    config: FitConfig


def quick_signals_problem(names, true=None, velocities=None) -> SignalsProblem:
    """The signals-only recovery of ``jaxgran calibrate --quick-signals``, as a
    :class:`SignalsProblem`.

    ``true``: values on top of QUICK_SIGNALS' truth (the small preset's
    for the other ``names``; a name outside ``names`` sets the truth's cell
    without being fitted); ``velocities`` (mm/s, default QUICK_SIGNALS').
    The truth is an ordinary run of the small cell at those values,
    stripped to its signals (:func:`targets.strip_to_signals`) and read as
    an experiment's :class:`targets.SignalTarget`; ``init`` is
    :func:`starting_point`; the config is QUICK_SIGNALS' budget."""
    q = QUICK_SIGNALS
    small = P.preset("small")
    truth = {k: float(q["true"].get(k, small[k])) for k in names}
    truth.update(true or {})
    check_positive(truth, "true:")
    vel = q["velocities"] if velocities is None else velocities
    specs = [S.make_spec("small", list(truth.items()) + [("cover_velocity", v / 10.0)])
             for v in vel]
    system = packing.build_from_specs(specs, [q["seed"]] * len(specs))
    # The truth is an ordinary run, stripped to what an experiment has.
    with tempfile.TemporaryDirectory(prefix="jaxgran-quick-") as tmp:
        full, path = Path(tmp) / "truth.h5", Path(tmp) / "signals.h5"
        run(system, duration=q["duration"], warmup=q["warmup"], out=str(full),
            progress=False, verbose=False)
        targets.strip_to_signals(full, path)
        target = targets.read_target(str(path))
    return SignalsProblem(target=target, init=starting_point(truth, names), true=truth,
                          preset="small", overrides=[],
                          config=FitConfig(iterations=q["iterations"], **q["fit"]))


def quick_oracle_problem(names, true=None, velocities=None, *, overrides=(), **target_kw):
    """The oracle check of ``jaxgran calibrate --quick-oracle``: ``(target,
    init, true)``, a synthetic target (:func:`oracle.make_target`) on the
    small cell with QUICK_OVERRIDES (and ``overrides``) at
    :func:`synthetic_truth`, and :func:`starting_point`; ``velocities``
    (mm/s) and ``target_kw`` (n_windows, n_records, seed, progress): as
    make_target, whose defaults apply where they are not given."""
    overrides = QUICK_OVERRIDES + list(overrides)
    truth = synthetic_truth(names, "small", overrides, true)
    if velocities is not None:
        target_kw["velocities_mm_s"] = velocities
    target = C.make_target("small", true=truth, overrides=overrides, **target_kw)
    target.source = "--quick"
    return target, starting_point(truth, names), truth
