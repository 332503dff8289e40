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
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import io as jio
from . import params as P
from . import system as S
from .save import Save
from .batching import over_batch
from .driver import Runner, plan_run, restore_state, steady_report, to_host


@_dc.dataclass
class Result:
    """What a run gives back (``run``) or a file holds (``load``).

    One system: signals are [T]. A batch or sweep: [B, T], and the result
    indexes by system: ``result[2]`` is system 2 alone (signals [T], its
    spec, its rows of final_state, snapshots and warm-up, its stop reason),
    ``len(result)`` counts the systems, and ``result.select(preset=...,
    velocity=...)`` (mm/s) keeps the matching ones, still with the leading
    system axis. ``path`` stays the file that holds them all.

    ``trajectory``: the frames of the run's save policy (``jaxgran.Save``),
    ``{"time": [T], "pos": [T, N, 2], ...}`` ([B, T, ...] for a batch).
    ``system`` (from ``run`` only): the system as the run left it, to run
    on from; the system that was passed to ``run`` is not changed.
    """
    signals: dict
    warmup: dict
    steady: dict
    path: str | None
    specs: list
    final_state: dict | None = None
    trajectory: dict | None = None
    stopped: dict = _dc.field(default_factory=dict)
    system: object = _dc.field(default=None, repr=False)

    @property
    def spec(self):
        return self.specs[0]

    @property
    def snapshots(self):
        """The saved frames (``trajectory``) under the name of the file's
        group, ``/snapshots``."""
        return self.trajectory

    @property
    def batched(self) -> bool:
        """True when the arrays carry a leading system axis (a batch of one
        has it too)."""
        if self.signals and "time" in self.signals:
            return np.ndim(self.signals["time"]) == 2
        return len(self.specs) > 1

    def __len__(self):
        return len(self.specs)

    def __getitem__(self, b):
        if isinstance(b, (bool, np.bool_)) or not isinstance(b, (int, np.integer)):
            raise TypeError(f"a Result is indexed by system number (int), got "
                            f"{type(b).__name__}; select(preset=..., velocity=...) picks by value")
        n = len(self)
        if not -n <= b < n:
            raise IndexError(f"system {b} out of range: this result holds {n} "
                             f"system{'s' if n != 1 else ''} (0..{n - 1})")
        return self._take([int(b) % n], keep_axis=False)

    def select(self, *, preset: str | None = None, velocity: float | None = None) -> "Result":
        """The systems of the given preset and/or cover velocity (mm/s, as
        in ``build_batch`` and the file's /systems table), in order, with
        the leading system axis kept (``[0]`` for the first)."""
        velocity = None if velocity is None else float(velocity)
        vels = [10.0 * sp["cover_velocity"] for sp in self.specs]
        # isclose: the spec holds v / 10 (cm/s), which need not give back
        # the mm/s the user typed bit for bit.
        keep = [b for b, sp in enumerate(self.specs)
                if (preset is None or sp.get("preset") == preset)
                and (velocity is None or math.isclose(vels[b], velocity, rel_tol=1e-9,
                                                      abs_tol=1e-12))]
        if not keep:
            asked = ", ".join(x for x in (f"preset={preset!r}" if preset is not None else "",
                                          f"velocity={velocity:g} mm/s" if velocity is not None
                                          else "") if x)
            presets = sorted({str(sp.get("preset")) for sp in self.specs})
            raise P.ParameterError(
                f"no system with {asked or 'no criteria'}; this result holds presets "
                f"{', '.join(presets)} and velocities "
                f"{', '.join(f'{v:g}' for v in sorted(set(vels)))} mm/s")
        return self._take(keep, keep_axis=True)

    def one(self, system: int = 0) -> "Result":
        """System ``system`` alone (arrays without the system axis); a
        single-system result is its own system 0."""
        if self.batched:
            if not isinstance(system, (int, np.integer)) or not -len(self) <= system < len(self):
                raise P.ParameterError(f"system {system} out of range: this result holds "
                                       f"{len(self)} systems (0..{len(self) - 1})")
            return self[system]
        if system not in (0, -1):
            raise P.ParameterError(f"system {system}: this result holds one system (use 0)")
        return self

    def frames(self) -> dict:
        """The trajectory, refused in one line when the run saved no
        positions."""
        tr = self.trajectory or {}
        if "pos" not in tr or not len(tr["pos"]):
            raise P.ParameterError("this result has no saved frames with positions: run with "
                                   "save=jaxgran.Save(every=..., fields=('pos', 'vel', ...)) "
                                   "(jaxgran run --save-every SECONDS)")
        return tr

    def _take(self, idx, *, keep_axis):
        """The systems ``idx``: every per-system array (signals, warm-up,
        snapshots, final state) cut on its leading system axis; a
        single-system result has none, so it is kept whole (or given one)."""
        batched = self.batched

        def cut(d):
            if not d:
                return d
            if not batched:
                return dict(d) if not keep_axis else {k: np.asarray(v)[None] for k, v in d.items()}
            sel = idx if keep_axis else idx[0]
            return {k: np.asarray(v)[sel] for k, v in d.items()}

        def own(d):
            """One system's records or frames without the NaN tail that a
            sweep with durations by rate gives its shorter systems (their
            times are NaN; a stopped system's stay finite)."""
            if not d or keep_axis or "time" not in d:
                return d
            k = valid_prefix(d["time"])
            return {key: np.asarray(v)[:k] for key, v in d.items()}

        stopped = {j: self.stopped[b] for j, b in enumerate(idx) if b in self.stopped}
        return Result(signals=own(cut(self.signals)), warmup=cut(self.warmup),
                      steady=_steady_take(self.steady, idx, len(self)),
                      path=self.path, specs=[self.specs[b] for b in idx],
                      final_state=None if self.final_state is None else cut(self.final_state),
                      trajectory=None if self.trajectory is None else own(cut(self.trajectory)),
                      stopped=stopped)


def valid_prefix(x) -> int:
    """Number of leading finite samples of ``x [T]``: a stopped system's
    records end in NaN, and so do the shorter systems' of a sweep with
    durations by rate."""
    ok = np.isfinite(np.asarray(x))
    return int(np.argmin(ok)) if not ok.all() else len(ok)


def _steady_take(steady, idx, n):
    """steady_report's verdict for the systems ``idx``: its per-system lists
    cut, the overall verdict recomputed from them."""
    if "steady_each" not in steady:
        return dict(steady)
    out = {}
    for k, v in steady.items():
        if isinstance(v, list) and len(v) == n:
            out[k] = [v[b] for b in idx]
        else:
            out[k] = v
    out["steady"] = bool(all(out["steady_each"]))
    return out


def effective_friction(cover_force_x, cover_force_y, axis=-1):
    """mu_eff = <-F_x> / |<F_y>| over ``axis``: the force resisting the
    cover's motion over the normal load, positive when the grains resist.
    The one definition of it (``run``'s summary, ``jaxgran analyze``, the
    benchmarks): cover_force_x is the grains' force on the cover, negative
    when it resists the +x motion (docs/output.md). In float64 numpy
    whatever jax's precision, since a float32/float64 comparison rests on it."""
    fx = np.asarray(cover_force_x, np.float64)
    fy = np.asarray(cover_force_y, np.float64)
    return -fx.mean(axis) / np.maximum(np.abs(fy.mean(axis)), 1e-30)


def build_system(preset: str = P.DEFAULT_PRESET, *, velocity_mm_s: float | None = None,
                 seed: int = 0, overrides=None, cache: bool = True, verbose: bool = False):
    """A settled system from a preset; ``overrides``: a dict ``{name: value}``,
    NAME=VALUE strings or (name, value) pairs (params.override_items)."""
    ov = P.override_items(overrides)
    if velocity_mm_s is not None:
        ov.append(("cover_velocity", float(velocity_mm_s) / 10.0))
    return S.build_system(preset, seed=seed, overrides=ov, cache=cache, verbose=verbose)


def build_batch(presets, velocities_mm_s, *, seeds=None, overrides=None, cache=True,
                verbose=False):
    """A padded batch of the pairs ``(presets[i], velocities_mm_s[i])``, one
    system each, with packing seed ``seeds[i]`` (default 0): the lists are
    pairs, of equal lengths (``jaxgran.sweep.build_sweep`` takes every
    preset x velocity). ``overrides`` apply to every system, in the forms
    ``build_system`` takes."""
    presets, velocities_mm_s = list(presets), list(velocities_mm_s)
    if len(presets) != len(velocities_mm_s):
        raise P.ParameterError(
            f"build_batch pairs presets[i] with velocities_mm_s[i], got {len(presets)} presets "
            f"and {len(velocities_mm_s)} velocities; give equal lengths, or use "
            "jaxgran.sweep.build_sweep for every preset x velocity")
    seeds = [0] * len(presets) if seeds is None else list(seeds)
    if len(seeds) != len(presets):
        raise P.ParameterError(f"build_batch: {len(seeds)} seeds for {len(presets)} systems; "
                               "give one seed per (preset, velocity) pair, or none (all 0)")
    if not presets:
        raise P.ParameterError("build_batch needs at least one (preset, velocity) pair")
    ov = P.override_items(overrides)
    specs = [S.make_spec(pr, ov + [("cover_velocity", float(v) / 10.0)])
             for pr, v in zip(presets, velocities_mm_s)]
    return S.build_batch(specs, seeds, cache=cache, verbose=verbose)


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


def _state_host(system):
    return {k: to_host(v) for k, v in system.state.__dict__.items()}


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


def check_run_options(*, duration, warmup, chunk_steps, specs=None, out=None, resume=False,
                      flags: bool = False):
    """The one check of a run's options (``run``, ``run_sweep``, and the
    command line before any settling): its times and chunking, one dt for
    every system of a batch or sweep (``specs``), and an output to resume
    (``resume`` needs ``out``); ``flags``: name them as command-line
    options."""
    name = (lambda n: "--" + n.replace("_", "-")) if flags else (lambda n: n)
    if not (duration > 0 and math.isfinite(duration)):
        raise P.ParameterError(f"{name('duration')} must be > 0 s and finite, got {duration}")
    if not warmup >= 0:
        raise P.ParameterError(f"{name('warmup')} must be >= 0 s, got {warmup}")
    if chunk_steps < 1:
        raise P.ParameterError(f"{name('chunk_steps')} must be >= 1, got {chunk_steps}")
    dts = sorted({sp["dt"] for sp in specs or ()})
    if len(dts) > 1:
        raise P.ParameterError(f"dt must be the same for every system of a batch or sweep (got "
                               f"{dts}); set it with --set dt=...")
    if resume and out is None:
        raise P.ParameterError("--resume needs --out")


def run(system, *, duration: float, warmup: float = 0.0, save: Save | None = None, out=None,
        resume: bool = False, overwrite: bool = False, chunk_steps: int = 10000,
        progress: bool = True, verbose: bool = True, remat: bool = False,
        keep_going: bool = False, warmup_is_default: bool = False) -> Result:
    """Warm up, then record ``duration`` seconds of simulated time.

    ``save`` (``jaxgran.Save``, default ``Save()``): which disk fields to
    save and how often; the frames are ``Result.trajectory`` and the file's
    /snapshots. ``chunk_steps`` is a performance setting: the chunks are cut
    at the frames, so it changes neither when frames are taken nor what
    they hold, and a record is the same whatever the chunk, except where a
    chunk is redone or stopped as a whole (a ``keep_going`` stop, a faster
    rebuild cadence after a skin violation). The warm-up and the duration
    are rounded up to whole records, not chunks (``driver.plan_run``).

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
    # The writer holds the output's lock (io.OutputLock): released however
    # the run ends, so a failed run in a notebook does not block the next.
    with contextlib.ExitStack() as stack:
        return _run(system, stack, duration=duration, warmup=warmup, save=save, out=out,
                    resume=resume, overwrite=overwrite, chunk_steps=chunk_steps,
                    progress=progress, verbose=verbose, remat=remat, keep_going=keep_going,
                    warmup_is_default=warmup_is_default)


def _run(system, stack, *, duration, warmup, save, out, resume, overwrite, chunk_steps,
         progress, verbose, remat, keep_going, warmup_is_default):
    save = Save() if save is None else save
    if not isinstance(save, Save):
        raise P.ParameterError(f"save must be a jaxgran.Save, got {type(save).__name__}")
    # The run advances a copy: the caller's system stays as it was (its
    # arrays are immutable; the copy's attributes are rebound as it runs).
    system = _dc.replace(system)
    specs = system.specs
    check_run_options(duration=duration, warmup=warmup, chunk_steps=chunk_steps, specs=specs,
                      out=out, resume=resume)
    if verbose:
        print_diagnostics(specs)
        ramp = max(sp.get("ramp_time", 0.0) for sp in specs)
        if ramp > warmup:
            print(f"  WARNING: the cover's start-up ramp ({ramp:g} s) is longer than the "
                  f"warm-up ({warmup:g} s): the recorded signals begin before the cover "
                  "reaches its velocity", flush=True)
    runner = Runner(system, remat=remat, verbose=verbose, keep_going=keep_going)
    if verbose and runner.n_devices > 1:
        print(f"batch of {system.size} sharded over {runner.n_devices} devices "
              f"({jax.devices()[0].platform})", flush=True)
    plan = plan_run(specs[0], runner.records_multiple, duration=duration, warmup=warmup,
                    chunk_steps=chunk_steps, save=save)
    writer = ckpt = None
    done = {"warmup": 0, "signals": 0}
    if out is not None:
        out = Path(out)
        ckpt = jio.checkpoint_path(out)
        writer = stack.enter_context(jio.H5Writer(out, specs, system.seeds, batched=system.batched,
                                                  overwrite=overwrite, resume=resume))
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
                              progress=progress)

    def cat(parts):
        if not parts:
            return {}
        ax = 1 if system.batched else 0
        return {k: np.concatenate([p[k] for p in parts], axis=ax) for k in parts[0]}
    sig = cat(collected["signals"])
    warm = cat(collected["warmup"])
    traj = jio.stack_frames(collected["frames"], batched=system.batched)
    if resume:
        # Only this process's chunks are in memory: the rest is in the file.
        data = jio.read(out)
        sig = data.get("signals", sig)
        warm = data.get("warmup", warm)
        traj = data.get("snapshots", traj)
    steady = steady_report(warm)
    final = _state_host(system)
    if writer is not None:
        writer.finish(final, {"steady_json": json.dumps(steady),
                              "stopped_json": json.dumps(runner.stopped_json())})
        ckpt.unlink(missing_ok=True)
    if verbose:
        summary(sig, steady, specs, batched=system.batched, stopped=runner.stopped,
                warmup=warmup, warmup_is_default=warmup_is_default)
    return Result(signals=sig, warmup=warm, steady=steady, path=str(out) if out else None,
                  specs=specs, final_state=final, trajectory=traj, stopped=dict(runner.stopped),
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


def open_result(source) -> Result:
    """A Result as it is, or the Result of a run/sweep file's path."""
    if isinstance(source, Result):
        return source
    if isinstance(source, (str, Path)):
        return load(source)
    raise P.ParameterError(f"expected a jaxgran.Result or the path of a run/sweep file, got "
                           f"{type(source).__name__}")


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
    system = S.build_batch(data["specs"], seeds, batched=batched)
    restore_state(system, data["final_state"])
    return system


def load(path) -> Result:
    """The Result of a jaxgran output file (a run or a sweep, complete or not): signals,
    warm-up, frames, the final state and the steady-state report, as ``run``
    returned it."""
    data = jio.read(path)
    steady = {}
    if "steady_json" in data["attrs"]:
        steady = json.loads(data["attrs"]["steady_json"])
    stopped = {int(b): v for b, v in json.loads(data["attrs"].get("stopped_json", "{}")).items()}
    return Result(signals=data.get("signals", {}), warmup=data.get("warmup", {}), steady=steady,
                  path=str(path), specs=data["specs"], final_state=data.get("final_state"),
                  trajectory=data.get("snapshots"), stopped=stopped)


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
    from .step import make_advance
    advance, _ = make_advance(system.config, system.builder, remat=remat, reverse_mode=True)
    state0 = system.state
    p0 = system.params
    batched = system.batched

    def f(values):
        p = P.substitute(p0, values)
        run = (lambda p, s: advance(p, s, n_records))
        if batched:
            run = over_batch(run)
        _, sig = run(p, state0)
        return jnp.mean(sig[signal])
    return f
