"""Python API for scripts and notebooks.

    import jaxgran as jg
    system = jg.build_system("paper-720", velocity_mm_s=8, seed=0)
    result = jg.run(system, duration=0.05, warmup=0.02, out="run.h5")
    result.signals["cover_force_x"]          # numpy, [T]
    jg.load("run.h5").signals["time"]

``run`` prints the diagnostics, runs the warm-up (recorded under /warmup),
judges steadiness, then records ``duration`` seconds under /signals, in
chunks, with checkpoints (``resume=True`` continues a killed run and gives
exactly the signals of an uninterrupted one).
"""

from __future__ import annotations

import contextlib
import dataclasses as _dc
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.io import hdf5 as jio
from jaxgran.model import params as P
from jaxgran.engine import system as S
from jaxgran.io.save import Save
from jaxgran.engine.runner import Runner, plan_run, restore_state
from jaxgran.engine.batching import pad_batch, padding_for_processes
from jaxgran.analysis.steady import steady_report
from jaxgran.io.host import barrier, is_main
from jaxgran.io.result import Result, load, valid_prefix
from jaxgran.analysis.sigstats import effective_friction
from jaxgran.engine import packing
from jaxgran.engine.windows import make_window
from jaxgran.engine.options import (RUN_CHUNK_STEPS, RunOptions, check_run_options,
                                    keyword_defaults, options_or_keywords)
from jaxgran.model.advance import Differentiable, Forward


def build_system(preset: str = P.DEFAULT_PRESET, *, velocity_mm_s: float | None = None,
                 seed: int = 0, overrides=None, cache: bool = True, verbose: bool = False):
    """A settled system from a preset; ``overrides``: a dict ``{name: value}``,
    NAME=VALUE strings or (name, value) pairs (params.override_items).

    A float64 system (``overrides={"dtype": "float64"}``) turns on
    ``jax_enable_x64`` for the whole process, as JAX has no per-array
    switch: float32 systems built after it still compute in float32, but
    new jnp arrays of Python floats default to float64."""
    ov = P.override_items(overrides)
    if velocity_mm_s is not None:
        ov.append(("cover_velocity", float(velocity_mm_s) / 10.0))
    spec = S.make_spec(preset, ov)
    return packing.build_from_specs([spec], [seed], cache=cache, verbose=verbose, batched=False)


def build_batch(presets, velocities_mm_s, *, seeds=None, overrides=None, cache=True,
                verbose=False):
    """A padded batch of the pairs ``(presets[i], velocities_mm_s[i])``, one
    system each, with packing seed ``seeds[i]`` (default 0): the lists are
    pairs, of equal lengths (``jaxgran.engine.sweep.build_sweep`` takes every
    preset x velocity). ``overrides`` apply to every system, in the forms
    ``build_system`` takes."""
    presets, velocities_mm_s = list(presets), list(velocities_mm_s)
    if len(presets) != len(velocities_mm_s):
        raise P.ParameterError(
            f"build_batch pairs presets[i] with velocities_mm_s[i], got {len(presets)} presets "
            f"and {len(velocities_mm_s)} velocities; give equal lengths, or use "
            "jaxgran.engine.sweep.build_sweep for every preset x velocity")
    seeds = [0] * len(presets) if seeds is None else list(seeds)
    if len(seeds) != len(presets):
        raise P.ParameterError(f"build_batch: {len(seeds)} seeds for {len(presets)} systems; "
                               "give one seed per (preset, velocity) pair, or none (all 0)")
    if not presets:
        raise P.ParameterError("build_batch needs at least one (preset, velocity) pair")
    ov = P.override_items(overrides)
    specs = [S.make_spec(pr, ov + [("cover_velocity", float(v) / 10.0)])
             for pr, v in zip(presets, velocities_mm_s)]
    return packing.build_from_specs(specs, seeds, cache=cache, verbose=verbose)


def print_diagnostics(specs, file=None):
    """Per system of ``specs``, a header line (preset, velocity) and the block of
    ``params.format_diagnostics`` with its warnings, to ``file`` (stdout)."""
    # sys.stdout looked up at call time (a default bound at import would
    # ignore redirect_stdout / captured output).
    file = sys.stdout if file is None else file
    for b, sp in enumerate(specs):
        txt, warns = P.format_diagnostics(sp)
        head = f"diagnostics [{sp.get('preset', '?')}, v = {10 * sp['cover_velocity']:g} mm/s"
        head += f", system {b}]" if len(specs) > 1 else "]"
        print(head, file=file)
        print(txt, file=file)
        for w in warns:
            print(f"  WARNING: {w}", file=file)
    file.flush()


def complete_result(out, n_main: int, *, verbose: bool = True) -> Result:
    """The Result of a complete file that ``--resume`` has nothing to add
    to, once it holds the ``n_main`` records asked for (run and sweep)."""
    done = load(out)
    n_have = np.asarray(done.signals["time"]).shape[-1]
    if n_have != n_main:
        raise P.ParameterError(f"--resume: {out} is complete with {n_have} records, but "
                               f"--duration asks for {n_main}")
    if verbose:
        print(f"nothing to resume: {out} is complete", flush=True)
    return done


def run(system, *, options: RunOptions | None = None, duration: float | None = None,
        warmup: float = 0.0, save: Save | None = None, out=None, resume: bool = False,
        overwrite: bool = False, chunk_steps: int = RUN_CHUNK_STEPS, progress: bool = True,
        verbose: bool = True, remat: bool = False, keep_going: bool = False,
        warmup_is_default: bool = False) -> Result:
    """Warm up, then record ``duration`` seconds of simulated time.

    The settings come as keywords or as one ``options``
    (:class:`jaxgran.engine.options.RunOptions`, whose fields they are), not
    both.

    ``save`` (``jaxgran.Save``, default ``Save()``): which disk fields to
    save and how often; the frames are ``Result.trajectory`` and the file's
    /snapshots. ``chunk_steps`` is a performance setting: the chunks are cut
    at the frames, so it changes neither when frames are taken nor what
    they hold, and a record is the same whatever the chunk, except where a
    chunk is redone or stopped as a whole (a ``keep_going`` stop, a faster
    rebuild cadence after a skin violation). The warm-up and the duration
    are rounded up to whole records, not chunks (``runner.plan_run``).

    ``system`` is not changed: the run advances a copy, returned as
    ``Result.system``.

    ``keep_going`` (batches): a system that fails a check (NaN, overlap above
    25% of d, skin bound, cover out of the cell) is stopped and the others go
    on; its records from the failing chunk on are NaN, and the reason is in
    ``Result.stopped`` and the file's ``stopped_json`` attribute.  Without
    it the first failure stops the run (SimulationError).

    ``warmup_is_default`` (for front ends such as ``jaxgran run``): the
    warm-up is the front end's default, not the user's choice; the summary
    says so when it is too short to judge steadiness.
    """
    options = options_or_keywords(options, dict(
        duration=duration, warmup=warmup, save=save, out=out, resume=resume,
        overwrite=overwrite, chunk_steps=chunk_steps, progress=progress, verbose=verbose,
        remat=remat, keep_going=keep_going, warmup_is_default=warmup_is_default),
        _RUN_DEFAULTS, who="run")
    # The writer holds the output's lock (io.OutputLock): released however
    # the run ends, so a failed run in a notebook does not block the next.
    with contextlib.ExitStack() as stack:
        return _run(system, stack, options)


_RUN_DEFAULTS = keyword_defaults(run)


def _run(system, stack, o: RunOptions):
    specs = system.specs
    check_run_options(o, specs=specs)
    o = o.for_this_process()
    duration, warmup, out, resume, verbose = o.duration, o.warmup, o.out, o.resume, o.verbose
    save = Save() if o.save is None else o.save
    # The run advances a copy: the caller's system stays as it was (its
    # arrays are immutable; the copy's attributes are rebound as it runs).
    system = _dc.replace(system)
    if verbose:
        print_diagnostics(specs)
        ramp = max(sp.get("ramp_time", 0.0) for sp in specs)
        if ramp > warmup:
            print(f"  WARNING: the cover's start-up ramp ({ramp:g} s) is longer than the "
                  f"warm-up ({warmup:g} s): the recorded signals begin before the cover "
                  "reaches its velocity", flush=True)
    # remat: the differentiable advance, each rebuild block checkpointed
    # (the same records as the forward one).
    policy = Differentiable(remat=True) if o.remat else Forward()
    n_real = system.size
    n_pad = padding_for_processes(n_real) if system.batched else 0
    if n_pad:
        system = pad_batch(system, n_pad)
        if verbose:
            print(f"batch of {n_real} padded with {n_pad} copies of its last member to "
                  f"{system.size} = a multiple of the job's {jax.device_count()} devices",
                  flush=True)
    runner = Runner(system, policy=policy, verbose=verbose, keep_going=o.keep_going,
                    n_real=n_real)
    if verbose and runner.n_devices > 1:
        print(f"batch of {system.size} sharded over {runner.n_devices} devices "
              f"({jax.devices()[0].platform})", flush=True)
    plan = plan_run(specs[0], runner.records_multiple, duration=duration, warmup=warmup,
                    chunk_steps=o.chunk_steps, save=save)
    writer = ckpt = None
    done = {"warmup": 0, "signals": 0}
    if out is not None:
        out = Path(out)
        ckpt = jio.checkpoint_path(out)
        writer = stack.enter_context(jio.open_writer(out, specs, system.seeds[:n_real],
                                                     batched=system.batched,
                                                     overwrite=o.overwrite, resume=resume))
        if resume and not ckpt.exists():
            if jio.is_complete(out):
                return complete_result(out, plan.n_main, verbose=verbose)
            raise FileNotFoundError(
                f"--resume: no checkpoint {ckpt}: the run stopped before its first chunk was "
                "checkpointed, so there is nothing to continue; rerun the same command with "
                "--overwrite")
        if resume:
            done = runner.resume(plan, save, writer, ckpt)
            if verbose:
                print(f"resuming {out}: warm-up {done['warmup']}/{plan.n_warm}, "
                      f"signals {done['signals']}/{plan.n_main} records", flush=True)
    collected = runner.record(plan, save, done=done, writer=writer, checkpoint=ckpt,
                              progress=o.progress)

    def cat(parts):
        if not parts:
            return {}
        ax = 1 if system.batched else 0
        return {k: np.concatenate([p[k] for p in parts], axis=ax) for k in parts[0]}
    sig = cat(collected["signals"])
    warm = cat(collected["warmup"])
    traj = jio.stack_frames(collected["frames"], batched=system.batched)

    def from_file():
        # Only this sitting's chunks are in memory: the rest is in the file.
        data = jio.read(out)
        return (data.get("signals", sig), data.get("warmup", warm),
                data.get("snapshots", traj))
    if resume and is_main():
        sig, warm, traj = from_file()
    steady = steady_report(warm)
    final = runner.real_state()
    stopped = runner.real_stopped()
    if writer is not None:
        writer.finish(final, {"steady_json": json.dumps(steady),
                              "stopped_json": json.dumps(runner.stopped_json())})
        if is_main():
            ckpt.unlink(missing_ok=True)
        # The other processes read the file only once it is written.
        barrier(f"jaxgran-written:{out}")
        if resume and not is_main():
            sig, warm, traj = from_file()
            steady = steady_report(warm)
    if n_pad:
        cut = lambda x: x[:n_real]
        system = _dc.replace(system, params=jax.tree_util.tree_map(cut, system.params),
                             state=jax.tree_util.tree_map(cut, system.state), specs=specs,
                             seeds=system.seeds[:n_real], cover_y0=system.cover_y0[:n_real])
    if verbose:
        summary(sig, steady, specs, batched=system.batched, stopped=stopped,
                warmup=warmup, warmup_is_default=o.warmup_is_default)
    return Result(signals=sig, warmup=warm, steady=steady, path=str(out) if out else None,
                  specs=specs, final_state=final, trajectory=traj, stopped=stopped,
                  system=system)


def summary(sig, steady, specs, *, batched=False, file=None, stopped=None, warmup=None,
            warmup_is_default=False):
    """The closing lines of a run. ``warmup`` (s) and ``warmup_is_default``
    (the front end's default, not a value the user gave) word the advice
    when the warm-up is too short to judge."""
    file = sys.stdout if file is None else file
    fx = np.atleast_2d(sig["cover_force_x"])
    fy = np.atleast_2d(sig["cover_force_y"])
    hy = np.atleast_2d(sig["cover_height"])
    nb = np.atleast_2d(sig["n_bonds"])
    nc = np.atleast_2d(sig["n_contacts"])
    t = np.atleast_2d(sig["time"])
    print("summary", file=file)
    for b, sp in enumerate(specs):
        d = sp["d"]
        # A system's own records: a stopped one, or a shorter one of a sweep
        # with durations by rate, ends in NaN.
        k = max(valid_prefix(fx[b]), 1)
        x, y, h = fx[b, :k], fy[b, :k], hy[b, :k]
        print(f"  [{sp.get('preset', '?')}, v = {10 * sp['cover_velocity']:g} mm/s] "
              f"t = {t[b, 0]:.4g}..{t[b, k - 1]:.4g} s ({k} records): "
              f"<F_x> = {x.mean():.4g} +- {x.std():.3g} dyn, <F_y> = {y.mean():.4g} dyn, "
              f"mu_eff = {effective_friction(x, y):.3f}, "
              f"cover at {h.mean() / d:.3f} d, contacts {nc[b, :k].mean():.0f}, "
              f"bonds {nb[b, :k].mean():.0f}",
              file=file)
        if stopped and b in stopped:
            print(f"    STOPPED at t = {stopped[b]['time']:.6g} s: {stopped[b]['reason']}", file=file)
    if "steady" in steady:
        print(f"  warm-up steady: {steady['steady']}"
              + (f" ({steady.get('reason')})" if steady.get("reason") else
                 f" (|d<F_x>| = {np.round(steady['force_change'], 4).tolist()} dyn vs 3 s.e. "
                 f"{np.round(3 * np.array(steady['force_stderr']), 4).tolist()})"), file=file)
        if not all(steady.get("judged_each", [True])):
            n_eff = np.round(steady.get("effective_samples", []), 1).tolist()
            print(f"    not judged where a warm-up window holds < 5 effective samples "
                  f"(effective samples {n_eff}): {_warmup_advice(warmup, warmup_is_default)}",
                  file=file)
    file.flush()


def _warmup_advice(warmup, is_default):
    # Advice to "lengthen --warmup" reads as if the user had chosen the
    # value; with the default the user has chosen nothing yet.
    w = "" if warmup is None else f" ({warmup:g} s)"
    how = "--warmup SECONDS (jaxgran run/sweep) or warmup=SECONDS (jaxgran.run)"
    if is_default:
        return f"the default warm-up{w} is short for judging steadiness; set a longer one with {how}"
    return f"the warm-up{w} is too short to judge steadiness; lengthen it with {how}"


def load_system(path):
    """The system as a complete run or sweep file left it, to run on: built
    from the file's parameters and packing seeds (the packings come from the
    cache, or are settled again), with the file's /final_state put in."""
    data = jio.read(path)
    if "final_state" not in data:
        raise P.ParameterError(f"{path} has no final state (the run did not complete): "
                               "continue it with --resume instead")
    if len({sp["N"] for sp in data["specs"]}) > 1:
        # A grouped sweep's merged final state pads each group to the largest
        # N with parked-slot values that no single batch of all of them has.
        raise P.ParameterError(f"{path}: a sweep of several disk counts; load_system takes a run "
                               "or a sweep of one disk count (run the groups as separate sweeps)")
    seeds = [int(s) for s in np.atleast_1d(data["systems"]["seed"])]
    batched = bool(data["attrs"].get("batched", len(data["specs"]) > 1))
    system = packing.build_from_specs(data["specs"], seeds, batched=batched)
    restore_state(system, data["final_state"])
    return system


def window_mean_fn(system, n_records: int, *, signal: str = "cover_force_x",
                   remat: bool = True):
    """A differentiable scalar of the trajectory: ``f(values) -> mean signal``.

    ``values`` is a dict ``{name: scalar}`` (e.g. K and gamma) substituted
    into the system's parameters; the function advances the system's current
    state by ``n_records`` records and returns the mean of ``signal`` over
    them (over the batch too, for a batched system). With ``remat=True``
    every rebuild block is wrapped in ``jax.checkpoint``, so the memory of the
    backward pass grows with the number of blocks, not of steps.

        f = window_mean_fn(system, 10)
        g = jax.grad(f)({"K": system.params.K, "gamma": system.params.gamma})
    """
    window = make_window(system, lambda p, sig: sig[signal],
                         policy=Differentiable(remat=remat))
    state0 = system.state
    p0 = system.params

    def f(values):
        _, values_of_signal, _ = window(P.substitute(p0, values), state0, 0, n_records)
        return jnp.mean(values_of_signal)
    return f
