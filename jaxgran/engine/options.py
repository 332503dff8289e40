"""The options of a run, as one object (after diffrax's ``SaveAt``).

    opts = RunOptions(duration=0.05, warmup=0.02, out="run.h5", save=jg.Save(every=1e-3))
    jg.run(system, options=opts)              # the same as jg.run(system, duration=0.05, ...)
    jg.run_sweep(presets, velocities, options=sweep_options(duration=0.1, warmup=0.01, out=...))

The front ends (``jaxgran.run``, ``jaxgran.run_sweep``, the command line)
build one :class:`RunOptions`, :func:`check_run_options` refuses a bad one
before any work, and the object travels down the chain (``run_sweep`` ->
``run_specs`` -> ``run``) as it is; where a stage changes a setting (a
sweep's batch writes its own part file, a system of a sweep with
durations by rate records its own duration) it hands on a copy,
``options.replace(...)``.

The defaults of :class:`RunOptions` are those of ``jaxgran.run``;
:func:`sweep_options` gives a sweep's (longer-lived batches: chunks of
SWEEP_CHUNK_STEPS steps, ``keep_going``).
"""

from __future__ import annotations

import dataclasses as _dc
import inspect
import math
import numbers
import os

from jaxgran.io.save import Save
from jaxgran.model import params as P

# The default chunks of a single run and of a sweep, as each front end had
# them before the options were one object (records do not depend on them).
RUN_CHUNK_STEPS = 10000
SWEEP_CHUNK_STEPS = 2000


@_dc.dataclass(frozen=True)
class RunOptions:
    """What a run records and where it writes; the system is not part of it.

    Attributes:
      duration: simulated time recorded after the warm-up [s].
      warmup: simulated shearing time before recording (under /warmup) [s].
      save: the frames to keep (``jaxgran.Save``); None: the front end's
        default (a run: ``Save()``; a sweep: one frame per
        ``sweep.SWEEP_SAVE_STEPS`` steps).
      out: the HDF5 output file; None: in memory only.
      resume: continue an interrupted run of ``out`` from its checkpoint.
      overwrite: replace an existing ``out``.
      chunk_steps: steps per compiled chunk between checks and appends (a
        performance setting: records and frames do not depend on it).
      keep_going: a system of a batch that fails a check is stopped and the
        others go on; without it the first failure stops the run.
      progress: a progress bar.
      verbose: diagnostics, the header lines and the summary.
      remat: ``jax.checkpoint`` around every rebuild block (memory of a
        backward pass).
      warmup_is_default: the warm-up is a front end's default rather than
        the user's choice (the summary's advice is worded by it).
    """
    duration: float
    warmup: float = 0.0
    save: Save | None = None
    out: str | os.PathLike | None = None
    resume: bool = False
    overwrite: bool = False
    chunk_steps: int = RUN_CHUNK_STEPS
    keep_going: bool = False
    progress: bool = True
    verbose: bool = True
    remat: bool = False
    warmup_is_default: bool = False

    def replace(self, **changes) -> "RunOptions":
        """A copy with ``changes`` (the object itself is never changed)."""
        return _dc.replace(self, **changes)

    def for_this_process(self) -> "RunOptions":
        """These options as this process of a multi-process job runs them:
        process 0 speaks for all, the others print nothing (docs/scaling.md);
        unchanged in one process."""
        from jaxgran.io.host import is_main
        return self if is_main() else self.replace(verbose=False, progress=False)


def sweep_options(**settings) -> RunOptions:
    """RunOptions with a sweep's defaults (``chunk_steps`` SWEEP_CHUNK_STEPS,
    ``keep_going``) where ``settings`` do not say otherwise."""
    return RunOptions(**{"chunk_steps": SWEEP_CHUNK_STEPS, "keep_going": True, **settings})


def _is_default(value, default) -> bool:
    # The same object, or an equal one of the same type: 0 for a default of
    # 0.0 counts as given.
    return value is default or (type(value) is type(default) and value == default)


def keyword_defaults(fn) -> dict:
    """``{name: default}`` of ``fn``'s keyword arguments: a front end's
    defaults, read once from its signature (the one place they are
    written) for :func:`options_or_keywords`."""
    return {k: p.default for k, p in inspect.signature(fn).parameters.items()
            if p.default is not inspect.Parameter.empty}


def options_or_keywords(options, keywords: dict, defaults: dict, *, who: str) -> RunOptions:
    """The RunOptions of a public function ``who`` that takes either
    ``options`` or the same settings as keyword arguments (``jaxgran.run``,
    ``run_sweep``): ``options`` as given, else ``RunOptions(**keywords)``.
    A keyword that differs from its default (``defaults``) beside
    ``options`` is refused: one of the two would be silently ignored."""
    if options is None:
        return RunOptions(**keywords)
    if not isinstance(options, RunOptions):
        raise P.ParameterError(f"options must be a jaxgran.RunOptions, got "
                               f"{type(options).__name__}")
    given = [k for k, v in keywords.items() if not _is_default(v, defaults[k])]
    if given:
        raise P.ParameterError(f"{who}: give options= or {', '.join(given)}=, not both "
                               "(options holds every run setting)")
    return options


def check_run_options(options: RunOptions, *, specs=None, flags: bool = False) -> None:
    """The one check of a run's options, before any work (``run``,
    ``run_specs``, and the command line before any settling): its times
    and chunking, the save policy, an output to resume (``resume`` needs
    ``out``), and, given the ``specs`` of a batch or sweep, one dt for
    every system. ``flags``: name the settings as command-line options."""
    name = (lambda n: "--" + n.replace("_", "-")) if flags else (lambda n: n)
    o = options
    for key, what in (("duration", "the simulated time to record"),
                      ("warmup", "the simulated time before recording, 0 for none")):
        if getattr(o, key) is None:
            raise P.ParameterError(f"{name(key)} is needed: {what}, in s")
    if not (_number(o.duration) and o.duration > 0 and math.isfinite(o.duration)):
        raise P.ParameterError(f"{name('duration')} must be > 0 s and finite, got {o.duration}")
    if not (_number(o.warmup) and o.warmup >= 0):
        raise P.ParameterError(f"{name('warmup')} must be >= 0 s, got {o.warmup}")
    if not (_number(o.chunk_steps) and o.chunk_steps >= 1):
        raise P.ParameterError(f"{name('chunk_steps')} must be >= 1, got {o.chunk_steps}")
    if o.save is not None and not isinstance(o.save, Save):
        raise P.ParameterError(f"save must be a jaxgran.Save, got {type(o.save).__name__}")
    dts = sorted({sp["dt"] for sp in specs or ()})
    if len(dts) > 1:
        raise P.ParameterError(f"dt must be the same for every system of a batch or sweep (got "
                               f"{dts}); set it with --set dt=...")
    if o.resume and o.out is None:
        raise P.ParameterError("--resume needs --out")


def _number(x) -> bool:
    # numbers.Real takes numpy's scalars too; a bool is no duration.
    return isinstance(x, numbers.Real) and not isinstance(x, bool)
