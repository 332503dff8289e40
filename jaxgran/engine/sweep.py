"""Parameter sweeps: a grid of presets x cover velocities as batches.

``run_sweep(presets, velocities, duration=..., out=...)`` builds every
(preset, velocity) pair as one member of a batch and runs it with the
chunked driver of :func:`jaxgran.engine.api.run`: one compilation per batch, one
``lax.scan`` per chunk over the batch (:func:`jaxgran.engine.batching.over_batch`:
members mapped one after another on CPU, vmapped on accelerators), progress
bar, overflow recovery, NaN / explosion checks, HDF5 append and ``--resume``.

* Batches by disk count: systems with different N (paper-720 and
  paper-1080) run as one batch per N, one after the other
  (:func:`size_groups`), each into its own part file, merged into one file
  and one Result in grid order (:func:`merge_results`; layout:
  docs/output.md). A batch padded to the largest N costs every member the
  largest member's step: measured, the mixed paper sweep ran at half the
  speed of each box alone (docs/performance.md, section 9.1). ``group=False``
  (``--pad``) keeps the single padded batch.
* Sharding: when several devices are visible (GPUs, or one CPU device per
  core, jaxgran's default) the batch axis is sharded over them
  (:func:`jaxgran.engine.batching.batch_sharding`: a 1-D ``batch`` mesh, the
  largest device count that divides the batch); each device advances its
  own systems, results equal the unsharded run.
* Failures: a member that fails a check is stopped and the others go on
  (``keep_going``); its records are NaN from the failing chunk on and the
  reason is stored in the file (attribute ``stopped_json``).
* Duration: every member runs the same simulated time (they advance in
  lockstep in one batch).  The cover travel ``v * duration`` therefore
  differs by the velocity ratio (600x between 0.2 and 120 mm/s); the analysis
  (:mod:`jaxgran.analysis.report`) reports each system's travel in disk diameters and
  blade spacings and flags records too short for a spectrum (fewer than one
  blade passage).  Run the slow rates as a separate, longer sweep when their
  spectra matter.

Output layout: docs/output.md (leading system axis on every dataset,
``/systems`` table with preset, velocity, N, L, h, seed).

In-graph statistics: :func:`make_block_statistics` advances a batch and
reduces its cover signals to block statistics (means, spreads, band powers,
the soft peak frequency: :mod:`jaxgran.analysis.sigstats`) in ONE jitted, vmapped
function of ``(params, state)``, so that a sweep's spectra come back as
device arrays, differentiable in the parameter leaves, with no signal
leaving the device. The signals calibrator (:mod:`jaxgran.calibration.signals`)
runs on it.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import h5py
import jax
import numpy as np

from jaxgran.engine import api
from jaxgran.io import hdf5 as jio
from jaxgran.model import params as P
from jaxgran.engine import system as S
from jaxgran.engine.windows import make_window
from jaxgran.engine.batching import batch_sharding
from jaxgran.engine.options import (SWEEP_CHUNK_STEPS, RunOptions, check_run_options,
                                    keyword_defaults, options_or_keywords)
from jaxgran.io.save import Save
from jaxgran.io.host import barrier, is_main
from jaxgran.analysis.sigstats import block_statistics
from jaxgran.engine.runner import plan_run
from jaxgran.analysis.steady import steady_report
from jaxgran.model.advance import Forward, Policy, records_multiple
from jaxgran.engine import packing
from jaxgran.io.result import Result, load


def grid(presets, velocities_mm_s):
    """The (preset, velocity) pairs of a sweep, presets outermost."""
    for name in presets:
        P.preset(name)          # unknown names fail here, with the allowed list
    for v in velocities_mm_s:
        P.check_velocity(v, "--velocities")
    return [(p, float(v)) for p in presets for v in velocities_mm_s]


def grid_specs(presets, velocities_mm_s, overrides=()) -> list:
    """The spec of every (preset, velocity) pair of :func:`grid`."""
    return [S.make_spec(p, P.override_items(overrides) + [f"cover_velocity={v / 10.0!r}"])
            for p, v in grid(presets, velocities_mm_s)]


def replicate(specs, seeds) -> tuple[list, list]:
    """Every spec once per packing seed of ``seeds`` (replicates: the
    seeds innermost, so the packings of one grid point sit together);
    returns ``(specs, seeds)``, one seed per system."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise P.ParameterError("seeds: give at least one packing seed")
    if len(set(seeds)) != len(seeds):
        raise P.ParameterError(f"seeds must differ (each is one packing), got {seeds}")
    for s in seeds:
        P.check_seed(s, "seeds")
    return [sp for sp in specs for _ in seeds], [s for _ in specs for s in seeds]


def build_sweep(presets, velocities_mm_s, *, overrides=(), seed: int = 0, seeds=None,
                cache: bool = True, verbose: bool = True):
    """The settled, padded batch of a sweep (one packing per preset and
    seed; ``seeds``: every grid point once per seed, :func:`replicate`)."""
    specs, sds = replicate(grid_specs(presets, velocities_mm_s, overrides),
                           [seed] if seeds is None else seeds)
    return packing.build_from_specs(specs, sds, cache=cache, verbose=verbose, batched=True)


def size_groups(specs, durations=None) -> list[list[int]]:
    """The systems of a sweep grouped by disk count (and by recorded
    duration, where ``durations`` gives one per system): lists of indices
    into ``specs``, in order of first appearance, each list in order."""
    groups: dict[tuple, list[int]] = {}
    for i, sp in enumerate(specs):
        key = (int(sp["N"]), None if durations is None else float(durations[i]))
        groups.setdefault(key, []).append(i)
    return list(groups.values())


def rate_durations(specs, *, duration: float, passages: float,
                   max_duration: float | None = None) -> list[float]:
    """Per system, a recorded duration that fits its rate: the shortest of
    ``duration`` x 1, 2, 4, ... that gives ``passages`` blade passages (a
    cover travel of ``passages`` L / n_blades at its velocity), or
    ``max_duration`` where that is shorter (a system at velocity 0 needs
    it). Durations are powers of two of ``duration`` so that
    the systems fall into a few velocity classes, each run as one batch:
    a system does not run on as padding of a slower one."""
    if not (passages > 0 and math.isfinite(passages)):
        raise P.ParameterError(f"passages must be a finite number > 0, got {passages}")
    if max_duration is not None and not max_duration >= duration:
        raise P.ParameterError(f"max_duration must be >= duration ({duration:g} s), got "
                               f"{max_duration}")
    out = []
    for sp in specs:
        if not sp["cover_velocity"] > 0:
            if max_duration is None:
                raise P.ParameterError("passages: a cover at rest passes no blade; give "
                                       "max_duration for the systems at velocity 0")
            out.append(max_duration)
            continue
        need = passages * sp["L"] / sp["n_blades"] / sp["cover_velocity"]
        T = duration
        while T < need * (1.0 - 1e-12) and (max_duration is None or T < max_duration):
            T *= 2.0
        out.append(T if max_duration is None else min(T, max_duration))
    return out


def run_sweep(presets, velocities_mm_s, *, options: RunOptions | None = None,
              duration: float | None = None, warmup: float | None = None, out=None,
              overrides=(), seed: int = 0, seeds=None, resume: bool = False,
              overwrite: bool = False, chunk_steps: int = SWEEP_CHUNK_STEPS,
              keep_going: bool = True, cache: bool = True, progress: bool = True,
              verbose: bool = True, group: bool = True, save=None,
              passages: float | None = None, max_duration: float | None = None) -> Result:
    """Build and run a sweep; returns the :class:`jaxgran.io.result.Result`.

    The run settings come as keywords (``duration``, ``warmup``, ``out``
    and the rest of :class:`jaxgran.engine.options.RunOptions`' fields, with
    a sweep's defaults: :func:`jaxgran.engine.options.sweep_options`) or as
    one ``options``, not both.

    ``seeds`` (None: ``seed`` alone): replicates, every (preset, velocity)
    once on each of these packings (:func:`replicate`: seeds innermost, so
    system ``i * len(seeds) + k`` is grid point ``i`` on ``seeds[k]``); the
    file's /systems table holds each system's seed.

    ``passages`` (None: every system records ``duration``): each system
    records the duration of :func:`rate_durations` (at least ``duration``,
    enough for ``passages`` blade passages, at most ``max_duration``); the
    systems run in batches by disk count and duration, and the records of
    the shorter ones end in NaN in the merged file (``jaxgran analyze``
    reads each system's own records).

    ``save`` (``jaxgran.Save``): the frames to keep; default: positions and
    velocities every SWEEP_SAVE_STEPS steps.

    ``group`` (default): systems with different disk counts run as separate
    batches, one after the other (:func:`size_groups`), each padded only to
    its own N; the results are merged into one file and one Result, in grid
    order, as if they had run as one batch. ``group=False`` runs the whole
    grid as one batch padded to the largest N (one compilation instead of
    one per group). Measured on paper-720 + paper-1080: docs/performance.md,
    section 9.1."""
    options = options_or_keywords(options, dict(
        duration=duration, warmup=warmup, out=out, resume=resume, overwrite=overwrite,
        chunk_steps=chunk_steps, keep_going=keep_going, progress=progress, verbose=verbose,
        save=save), _SWEEP_DEFAULTS, who="run_sweep")
    options = options.for_this_process()
    specs, sds = replicate(grid_specs(presets, velocities_mm_s, overrides),
                           [seed] if seeds is None else seeds)
    durations = None
    if passages is not None:
        check_run_options(options)          # rate_durations needs a valid duration
        durations = rate_durations(specs, duration=options.duration, passages=passages,
                                   max_duration=max_duration)
    elif max_duration is not None:
        raise P.ParameterError("max_duration applies with passages only")
    if options.verbose:
        reps = "" if seeds is None else f" x {len(set(sds))} packings"
        print(f"sweep: {len(specs)} systems ({len(presets)} presets x {len(velocities_mm_s)} "
              f"velocities{reps})", flush=True)
        if durations is not None:
            print("sweep: recorded durations by rate: " + ", ".join(
                f"{10 * sp['cover_velocity']:g} mm/s {T:g} s" for sp, T in
                dict(((sp["cover_velocity"], sp["N"]), (sp, T))
                     for sp, T in zip(specs, durations)).values()), flush=True)
    return run_specs(specs, sds, options, cache=cache, group=group, durations=durations)


_SWEEP_DEFAULTS = keyword_defaults(run_sweep)


# A sweep's default frame cadence: the one its default chunk (2000 steps)
# gave before frames had their own policy, so the profiles of `jaxgran
# analyze` keep their sampling.
SWEEP_SAVE_STEPS = 2000


def run_specs(specs, seeds, options: RunOptions, *, cache: bool = True, group: bool = True,
              durations=None) -> Result:
    """:func:`run_sweep` for any list of specs (one packing seed each) with
    the run settings ``options`` (:func:`jaxgran.engine.options.sweep_options`
    gives a sweep's defaults); ``durations``: one recorded duration per
    system (None: ``options.duration`` for all)."""
    check_run_options(options, specs=specs)
    options = options.for_this_process()
    if durations is not None:
        if len(durations) != len(specs):
            raise P.ParameterError(f"durations: one per system ({len(specs)}), got "
                                   f"{len(durations)}")
        for T in durations:
            check_run_options(options.replace(duration=T))
        if len(set(durations)) == 1:
            options, durations = options.replace(duration=float(durations[0])), None
        elif not group:
            raise P.ParameterError("durations by rate need batches by duration; drop --pad")
    groups = size_groups(specs, durations) if group else [list(range(len(specs)))]
    save = options.save
    if save is None or save.every is None:
        # The sweep's own default cadence, with the fields asked for.
        save = Save(every=SWEEP_SAVE_STEPS * specs[0]["dt"],
                    **({} if save is None else dict(fields=save.fields, final=save.final)))
    options = options.replace(save=save)
    if len(groups) == 1:
        system = packing.build_from_specs(specs, list(seeds), cache=cache,
                                          verbose=options.verbose, batched=True)
        if options.verbose:
            ns = sorted({sp["N"] for sp in specs})
            size = f"padded to {ns[-1]}" if len(ns) > 1 else f"of {ns[0]}"
            print(f"sweep: one batch of {system.size} systems {size} disks, dt = "
                  f"{system.spec['dt']:.4g} s", flush=True)
        return api.run(system, options=options)
    return _run_groups(specs, list(seeds), groups, options, cache=cache, durations=durations)


def _part_paths(out: Path, n_groups: int) -> list[Path]:
    folder = out.with_name(out.name + ".parts")
    return [folder / f"group{k}.h5" for k in range(n_groups)]


def _run_groups(specs, seeds, groups, options: RunOptions, *, cache, durations=None) -> Result:
    """Run each group of ``groups`` as its own batch, then merge (run_sweep).

    With ``out``, group k writes ``<out>.parts/group<k>.h5`` (an ordinary
    run file, with its own checkpoint), and ``out`` is written from the
    parts when all are complete; the parts are then deleted. ``resume``
    goes on from the parts: complete ones are kept, an interrupted one
    resumes from its checkpoint, missing ones run. A merge that was
    interrupted is redone from the parts."""
    verbose, out, resume = options.verbose, options.out, options.resume
    # The durations by rate as the file stores them (None: one for all).
    durations_json = None if durations is None else json.dumps([float(T) for T in durations])
    # Each group's own duration (durations by rate), else the sweep's.
    group_opts = [options if durations is None else options.replace(duration=float(durations[g[0]]))
                  for g in groups]
    systems = [packing.build_from_specs([specs[i] for i in g], [seeds[i] for i in g], cache=cache,
                             verbose=verbose, batched=True) for g in groups]
    if verbose:
        sizes = ", ".join(f"{len(g)} x {specs[g[0]]['N']}" + (
            "" if durations is None else f" ({o.duration:g} s)") for g, o in
            zip(groups, group_opts))
        by = "disk count" if durations is None else "disk count and duration"
        print(f"sweep: {len(specs)} systems in {len(groups)} batches by {by} ({sizes} "
              f"disks), dt = {specs[0]['dt']:.4g} s", flush=True)
    if out is None:
        results = [api.run(sysm, options=o) for sysm, o in zip(systems, group_opts)]
        merged = merge_results(results, groups, specs, ragged=durations is not None)
        steady = steady_report(merged["warmup"])
        return Result(signals=merged["signals"], warmup=merged["warmup"], steady=steady,
                          path=None, specs=specs, final_state=merged["final_state"],
                          trajectory=merged["snapshots"], stopped=merged["stopped"])
    out = Path(out)
    parts = _part_paths(out, len(groups))
    if resume and jio.is_complete(out) and not parts[0].parent.exists():
        mult = records_multiple(systems[0].config)
        n_main = max(plan_run(specs[0], mult, duration=o.duration, warmup=o.warmup,
                              chunk_steps=o.chunk_steps).n_main for o in group_opts)
        # The header check (same parameters) of the writer, the durations
        # by rate asked for (the header holds the specs only), the length.
        with h5py.File(out, "r") as f:
            stored = f.attrs.get("durations_json")
        stored = None if stored is None else str(stored)
        if stored != durations_json:
            raise P.ParameterError(
                f"--resume: {out} is complete with recorded durations "
                f"{stored or 'the same for every system'}, but these options ask for "
                f"{durations_json or 'the same for every system'} (--duration, --passages, "
                "--max-duration)")
        with jio.open_writer(out, specs, seeds, batched=True, resume=True):
            return api.complete_result(out, n_main, verbose=verbose)
    # The sweep's own file first: refuses to clobber results (or checks that
    # --resume continues the same sweep) before anything runs, and holds the
    # file's lock until the merge is written.
    with jio.open_writer(out, specs, seeds, batched=True, overwrite=options.overwrite,
                         resume=resume) as writer:
        results = []
        for k, (g, sysm, part) in enumerate(zip(groups, systems, parts)):
            ckpt = jio.checkpoint_path(part)
            again = resume and part.exists() and (jio.is_complete(part) or ckpt.exists())
            if verbose:
                print(f"sweep batch {k + 1}/{len(groups)}: {len(g)} systems of "
                      f"{specs[g[0]]['N']} disks -> {part}", flush=True)
            api.run(sysm, options=group_opts[k].replace(out=part, resume=again,
                                                         overwrite=not again))
            results.append(load(part))
        merged = merge_results(results, groups, specs, ragged=durations is not None)
        steady = steady_report(merged["warmup"])
        # A merge that was interrupted is redone from the header.
        writer.truncate({"warmup": 0, "signals": 0, "snapshots": 0})
        for phase in ("warmup", "signals"):
            if merged[phase]:
                writer.append_signals(phase, merged[phase])
        if merged["snapshots"]:
            writer.append_signals("snapshots", merged["snapshots"])
        attrs = {"steady_json": json.dumps(steady),
                 "stopped_json": json.dumps({str(b): v for b, v in merged["stopped"].items()})}
        if durations_json is not None:
            attrs["durations_json"] = durations_json
        writer.finish(merged["final_state"], attrs)
    # Every process has read the parts (api.run waits for each to be
    # written); the main one removes them, and the others read the merged
    # file once it is there.
    barrier(f"jaxgran-merged:{out}")
    if is_main():
        shutil.rmtree(parts[0].parent)
    if verbose:
        api.summary(merged["signals"], steady, specs, batched=True, stopped=merged["stopped"])
    return load(out)


# Fill of the slots and list columns that a merged group did not have
# (state.State; the index sentinel is the slot count, as in the padded batch).
_NAN_FILL = ("pos", "vel", "pos_ref", "pos_lo")


def _pad_to(a, shape, fill):
    if a.shape == tuple(shape):
        return a
    out = np.full(shape, fill, dtype=a.dtype)
    out[tuple(slice(0, n) for n in a.shape)] = a
    return out


def merge_results(results, groups, specs, *, ragged: bool = False) -> dict:
    """One batch's worth of arrays from the Results of ``groups``: signals,
    warm-up and snapshots [B, T, ...] in grid order (snapshots padded to
    the largest N with NaN, like a padded batch's slots), the final states
    padded to the largest slot count and list capacity (mask False, index
    sentinel = slot count, NaN positions, zeros elsewhere), stopped systems
    renumbered. Every group must hold the same number of records, unless
    ``ragged`` (durations by rate): the shorter groups' records and frames
    are then padded at the end with NaN (-1 for integers)."""
    B = len(specs)
    n_max = max(int(sp["N"]) for sp in specs)
    order = np.empty(B, dtype=np.int64)
    pos = 0
    for g in groups:
        order[g] = np.arange(pos, pos + len(g))
        pos += len(g)

    def stack(dicts, fill_for=None, may_differ=False):
        """Concatenate over the groups, padded on every axis after the
        first; without ``fill_for`` (records) axis 1 counts records and
        must agree, unless ``may_differ``."""
        if not dicts[0]:
            return {}
        out = {}
        for key in dicts[0]:
            arrs = [np.asarray(d[key]) for d in dicts]
            shape = tuple(max(a.shape[i] for a in arrs) for i in range(arrs[0].ndim))
            if fill_for is None and not may_differ and len({a.shape[1] for a in arrs}) > 1:
                raise ValueError(f"the groups of a sweep hold different record counts for "
                                 f"{key}: {[a.shape for a in arrs]}")
            padded = []
            for a, g in zip(arrs, groups):
                if key == "nbr_idx":
                    # Each group's "no neighbour" sentinel is its own slot count.
                    a = np.where(a >= a.shape[1], shape[1], a)
                fill = fill_for(key, a) if fill_for else (
                    -1 if np.issubdtype(a.dtype, np.integer) else np.nan)
                padded.append(_pad_to(a, (len(g),) + shape[1:], fill))
            out[key] = np.concatenate(padded, axis=0)[order]
        return out

    def state_fill(key, a):
        if key == "nbr_idx":
            return n_max
        if key == "mask" or a.dtype == bool:
            return False
        return np.nan if key in _NAN_FILL else 0
    snaps = [r.snapshots or {} for r in results]
    merged = dict(
        signals=stack([r.signals for r in results], may_differ=ragged),
        warmup=stack([r.warmup for r in results]),
        snapshots=stack(snaps, may_differ=ragged) if all(snaps) else {},
        final_state=stack([r.final_state for r in results], state_fill),
        stopped={})
    for g, r in zip(groups, results):
        for b, info in r.stopped.items():
            info = dict(info)
            if "donor" in info:
                info["donor"] = int(g[int(info["donor"])])
            merged["stopped"][int(g[int(b)])] = info
    return merged


def make_block_statistics(system, statistics, n_block: int, *, policy: Policy = Forward()):
    """``(run, records_multiple)``: ``run(params, state, n_burn, n_meas) ->
    (state, per, health)`` for the batch of ``system``: each member re-shears ``n_burn`` records
    (discarded), then records ``n_meas`` and reduces them to ``per =
    {statistic: [B, n_meas // n_block]}`` (one value per block of
    ``n_block`` records; :func:`jaxgran.analysis.sigstats.block_statistics` with the
    member's own record interval ``dt * record_every``). ``health``:
    ``nbr_error``, ``disp_ratio`` and ``overlap`` (largest overlap / d) of
    the measured records, for the driver's checks. ``n_burn`` and ``n_meas``
    are static (multiples of ``records_multiple``); the rest is traced, so
    with ``policy=advance.Differentiable()`` ``jax.grad`` of a function of
    ``per`` flows into the parameter leaves.
    """
    record_every = system.config.record_every
    names = tuple(statistics)
    run = make_window(system, lambda p, sig: block_statistics(sig, p.dt * record_every,
                                                              n_block, names),
                      policy=policy, sharding=batch_sharding(system.size))
    return jax.jit(run, static_argnums=(2, 3)), records_multiple(system.config)
