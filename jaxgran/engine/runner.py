"""Chunked long-run driver: compiled chunks, checks between chunks, recovery.

``Runner(system)`` compiles ``advance`` once per chunk length (over the
batch with ``batching.over_batch`` when the system is a batch; a run's
shorter chunks use the program of its chunk length) and runs it chunk by
chunk. Between chunks it

* checks the neighbour list: on overflow (jax-md's neighbour or cell-list
  buffer) it grows the buffers, recompiles and *redoes the chunk* from its
  starting state, so no contact is ever dropped silently;
* checks the skin bound (2 max|dr| <= skin between rebuilds) and stops with
  a message if it failed: the list might have missed a pair;
* checks for NaN / explosion and stops naming the first bad step and the
  likely cause (:class:`SimulationError`), before anything of the bad chunk
  is written.

``run(...)`` (in :mod:`jaxgran.engine.api`) adds HDF5 output and checkpoints.
"""

from __future__ import annotations

import dataclasses
import signal
import sys
import threading

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.model._jaxmd import partition
from jaxgran.engine.programs import shared_program
from jaxgran.io.host import agreed_max, is_main, to_host
from jaxgran.io.progress import Progress
from jaxgran.engine.batching import batch_mode, batch_sharding, over_batch, place
from jaxgran.model.cell import cell_top
from jaxgran.model import params as P
from jaxgran.model.health import reset as reset_health
from jaxgran.model.health import (MAX_OVERLAP, OVERLAP, SKIN, overlap_too_large, problems,
                                  skin_violated)
from jaxgran.model.neighbors import MAX_REALLOCATIONS, WALL_LIST_OVERFLOW, error_code, until_it_fits
from jaxgran.model.advance import Forward, Policy, make_advance, records_multiple
from jaxgran.model.state import state_from_arrays


class SimulationError(RuntimeError):
    """A run went wrong (NaN, explosion, skin violation)."""


class RunInterrupted(Exception):
    """A run with an output file stopped cleanly on SIGTERM or SIGINT, after
    the chunk in flight was written and checkpointed. ``signum``: the
    signal; the command-line exit status is 128 + signum (143, 130)."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


class StopSignals:
    """While active, SIGTERM and a first SIGINT only set ``received`` (the
    run stops after its chunk); a second SIGINT interrupts at once. Only in
    the main thread (Python delivers signals there) and when ``enabled``;
    otherwise a no-op."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.received = None
        self._old = {}

    def _handler(self, signum, frame):
        if self.received == signal.SIGINT and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.received = signum

    def __enter__(self):
        if self.enabled and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}
        return False


def pad_slots(state, m_new: int, n: int):
    """Widen the per-contact arrays of a state to m_new neighbour slots."""
    m_old = state.nbr_idx.shape[-1]
    if m_new <= m_old:
        return state
    k = m_new - m_old
    lead = state.nbr_idx.shape[:-1]

    def pad(x, fill):
        return jnp.concatenate([x, jnp.full(lead + (k,), fill, x.dtype)], axis=-1)
    return state.set(nbr_idx=pad(state.nbr_idx, n), hist=pad(state.hist, 0),
                     bond=pad(state.bond, False))


def grow_capacity(system, code=None):
    """More neighbour (or cell-list) capacity for a System, in place, after
    an overflow with jax-md error ``code`` (None: both): the builder grows,
    the Config follows it, and the state's per-contact arrays are widened,
    so every contact and its history is kept."""
    system.builder = system.builder.grown(code)
    system.config = dataclasses.replace(system.config, capacity=system.builder.capacity)
    system.state = pad_slots(system.state, system.builder.capacity, system.config.n)


def restore_state(system, state: dict):
    """Put a stored state (host arrays of every State field: a checkpoint,
    a file's /final_state) into ``system``, in place, after growing its
    neighbour capacity to the stored one."""
    while system.builder.capacity < np.shape(state["nbr_idx"])[-1]:
        grow_capacity(system)
    # A state narrower than the builder (stored before a growth that this
    # system's build already has) is widened to it.
    system.state = pad_slots(state_from_arrays(state), system.builder.capacity, system.config.n)


@dataclasses.dataclass(frozen=True)
class Plan:
    """A run in records: the compiled chunk length ``chunk``, the warm-up
    ``n_warm`` and recorded ``n_main`` records, a frame every ``every``
    records of the recorded phase (``save.Save``)."""
    chunk: int
    n_warm: int
    n_main: int
    every: int


def _n_records(seconds, spec, multiple):
    steps = seconds / spec["dt"]
    n = int(np.ceil(steps / spec["record_every"]))
    return max(multiple, int(np.ceil(n / multiple)) * multiple) if seconds > 0 else 0


def plan_run(spec, mult: int, *, duration: float, warmup: float, chunk_steps: int,
             save=None) -> Plan:
    """The warm-up and the recorded duration in records (each rounded up to
    a whole record, or to ``mult`` records, the config's
    ``advance.records_multiple``), and one chunk length for the whole run, shortened to
    the longer phase when that is shorter. The chunk is a performance
    setting only: a shorter chunk (a phase's tail, a cut at a frame) runs
    in the program of this length (Runner.chunk), so the records do not
    depend on it."""
    from jaxgran.io.save import Save
    save = Save() if save is None else save
    chunk = max(mult, (chunk_steps // spec["record_every"]) // mult * mult)
    n_warm = _n_records(warmup, spec, mult)
    n_main = _n_records(duration, spec, mult)
    chunk = min(chunk, max(n_main, n_warm, mult))
    return Plan(chunk=chunk, n_warm=n_warm, n_main=n_main,
                every=save.interval_records(spec, mult))


class Runner:
    """Advances a System chunk by chunk with overflow recovery and checks;
    ``record`` runs a whole plan (chunks, frames, appends, checkpoints,
    clean stops), ``resume`` restores one from its checkpoint. ``policy``:
    how the advance lays its steps out (``advance.Forward``, the default,
    or ``advance.Differentiable``); the same records to rounding."""

    def __init__(self, system, *, policy: Policy = Forward(), verbose: bool = True,
                 keep_going: bool = False, shard: bool = True, n_real: int | None = None):
        self.system = system
        # The batch's first n_real members are the run's; the rest pad it to
        # a multiple of the job's devices (pad_batch): copies of the last
        # real member, advanced alongside and never written or returned.
        self.n_real = system.size if n_real is None else int(n_real)
        self.policy = policy
        # (One process of a multi-process job speaks for all.)
        self.verbose = verbose and is_main()
        # keep_going (batches only): a system that fails a check is stopped
        # (its records become NaN, its slot recomputes a copy of a healthy
        # member so the batch keeps its shape) and the others go on.
        self.keep_going = keep_going and system.batched
        self.stopped: dict[int, dict] = {}
        self._compiled = {}
        # The compiled chunk length that shorter chunks run in (set by
        # ``record`` to its plan's chunk; None: each length its own).
        self.program_records = None
        self.sharding = batch_sharding(system.size) if (shard and system.batched) else None
        self._setup()

    @property
    def records_multiple(self) -> int:
        """The multiple of records a chunk must be (``advance.records_multiple``
        of the system's present config)."""
        return records_multiple(self.system.config)

    @property
    def n_devices(self) -> int:
        return 1 if self.sharding is None else len(self.sharding.mesh.devices.ravel())

    def _setup(self):
        sysm = self.system
        self.advance_fn, _ = make_advance(sysm.config, sysm.builder, self.policy)
        self._compiled = {}
        # Everything the program is made of besides its arguments (the batch
        # mode and the backend are read when it is traced).
        self._key = (sysm.config, sysm.builder.program_key(), self.policy, sysm.batched,
                     batch_mode() if sysm.batched else None, jax.default_backend(),
                     self.sharding)

    def _place(self, tree):
        return place(tree, self.sharding)

    def _fn(self, n_records: int):
        """The program of ``n_records`` records, ``(params, state, n_active)
        -> (state, signals)``: it runs the first ``n_active`` of them."""
        if n_records not in self._compiled:
            adv, batched, sharding = self.advance_fn, self.system.batched, self.sharding

            def f(p, s, n_active):
                g = lambda p, s: adv(p, s, n_records, n_active)
                return (over_batch(g, sharding) if batched else g)(p, s)
            self._compiled[n_records] = shared_program(self._key + (n_records,),
                                                       lambda: jax.jit(f))
        return self._compiled[n_records]

    def stop_systems(self, failures: dict, state=None):
        """Stop the systems ``{b: info}``: refill their slots (params and
        ``state``, default the system's) with a copy of the first healthy
        member."""
        sysm = self.system
        state = sysm.state if state is None else state
        self.stopped.update(failures)
        alive = [b for b in range(sysm.size) if b not in self.stopped]
        if not alive:
            why = "; ".join(f"system {b}: {v['reason']}" for b, v in sorted(self.stopped.items()))
            raise SimulationError(f"every system of the batch stopped ({why})")
        donor = alive[0]
        dead = np.array(sorted(self.stopped), dtype=np.int32)
        for b in self.stopped:
            self.stopped[b]["donor"] = donor
        refill = lambda x: x.at[dead].set(jnp.broadcast_to(x[donor], (len(dead),) + x.shape[1:]))
        sysm.params = self._place(jax.tree_util.tree_map(refill, sysm.params))
        sysm.state = self._place(jax.tree_util.tree_map(refill, state))

    def restore_stopped(self, stopped: dict):
        """After a resume: the checkpointed state already holds the refilled
        slots; refill the parameters too."""
        self.stopped = {int(b): dict(v) for b, v in stopped.items()}
        if self.stopped:
            self.stop_systems({})

    def _slower_cadence_failed(self, state) -> bool:
        """A skin violation at an automatic cadence that has a faster one left."""
        sysm = self.system
        rb = sysm.config.rebuild_every
        return (P.automatic_cadence(sysm.specs) and not sysm.config.rebuild_on_demand and rb in P.AUTO_CADENCES[:-1]
                and bool(np.any(skin_violated(to_host(state.disp_ratio)))))

    def set_cadence(self, rebuild_every: int):
        """Rebuild the neighbour list every ``rebuild_every`` steps from now on
        (recompiles; an automatic cadence lowered by chunk, or restored from
        a checkpoint)."""
        sysm = self.system
        if rebuild_every != sysm.config.rebuild_every:
            sysm.config = dataclasses.replace(sysm.config, rebuild_every=int(rebuild_every))
            self._setup()

    def _grow(self, code=None):
        grow_capacity(self.system, code)
        self._setup()

    def chunk(self, n_records: int):
        """Advance by n_records records; returns host signals (dict of arrays).

        Signals have shape [n_records] (or [B, n_records] for a batch).
        """
        if n_records % self.records_multiple:
            raise ValueError(f"chunk length must be a multiple of {self.records_multiple} records")
        sysm = self.system
        # A shorter chunk runs in the program of the run's chunk length: no
        # compilation per tail or frame cut, and the same steps either way.
        length = max(n_records, self.program_records or 0)

        def attempt():
            start = self._place(reset_health(sysm.state))
            state, sig = self._fn(length)(self._place(sysm.params), start, np.int32(n_records))
            codes = np.atleast_1d(to_host(state.nbr_error))
            err = error_code(codes)
            small = int(partition.PEC.CELL_SIZE_TOO_SMALL)
            if err & small:
                bad = [b for b in range(codes.size) if int(codes[b]) & small]
                which = f" in system {bad[0]}" if sysm.batched else ""
                step0 = int(np.max(to_host(start.step)))
                raise SimulationError(
                    f"neighbour cells smaller than the cutoff (jax-md CELL_SIZE_TOO_SMALL){which} "
                    f"in the chunk starting at step {step0}; likely cause: the box became "
                    "smaller than the one the list was allocated for (a state whose box was "
                    "changed after the system was built: build the system again). Data written "
                    "before this chunk are kept.")
            axis = 1 if sysm.batched else 0
            sig = {k: np.array(to_host(v)[(slice(None),) * axis + (slice(n_records),)])
                   for k, v in sig.items()}
            sig["time"] = self._time(start, n_records)
            # NaN positions land in arbitrary cells and overflow the cell list:
            # growing cannot help, and the checks below name the first bad step.
            finite = all(bool(np.all(np.isfinite(v))) for v in sig.values())
            return (start, state, sig), err, finite

        def grow(err):
            # sysm.state is still the chunk's start: the growth widens it.
            old = sysm.builder.capacity
            self._grow(err)
            if self.verbose:
                print(f"\n  neighbour list overflow (jax-md code {err}): capacity {old} -> "
                      f"{sysm.builder.capacity}, cell capacity -> "
                      f"{sysm.builder.template.cell_list_capacity}; redoing the chunk",
                      file=sys.stderr, flush=True)

        def give_up(err):
            return SimulationError(f"neighbour list kept overflowing after {MAX_REALLOCATIONS} "
                                   "reallocations: the packing is probably exploding")
        for _ in range(16):
            (start, state, sig), err = until_it_fits(attempt, grow, give_up)
            fails = self._failures(start, state, sig)
            if fails and self._slower_cadence_failed(state):
                sysm.state = start
                old = sysm.config.rebuild_every
                self.set_cadence(P.AUTO_CADENCES[P.AUTO_CADENCES.index(old) + 1])
                if self.verbose:
                    print(f"\n  skin bound violated at the automatic rebuild cadence of {old} "
                          f"steps: cadence -> {sysm.config.rebuild_every} steps; redoing the chunk",
                          file=sys.stderr, flush=True)
                continue
            if err & WALL_LIST_OVERFLOW and not fails:
                raise SimulationError(
                    "more disks within reach of a wall than the bound Config.wall_capacity allows "
                    "(cell.wall_capacity), with no overlap above the limit: a bug; please report it")
            if err and not fails:
                raise give_up(err)
            if fails and self.keep_going:
                new = {}
                for b, (step, msg) in fails.items():
                    new[b] = dict(step=int(step), time=float(step * sysm.specs[b]["dt"]),
                                  reason=msg)
                    if self.verbose and b < self.n_real:
                        sp = sysm.specs[b]
                        print(f"\n  system {b} [{sp.get('preset', '?')}, v = "
                              f"{10 * sp['cover_velocity']:g} mm/s] stopped: "
                              f"{msg.split(' Data written')[0]} Its records from this chunk on "
                              "are NaN; the other systems go on.",
                              file=sys.stderr, flush=True)
                # The members are independent: when the healthy ones raised
                # no flag, their chunk stands, and a stopped slot ends as its
                # donor ends (the copy that a redo would have recomputed).
                # A flag of a healthy member (an overflow nobody grew for,
                # the failure's NaN having vetoed the growth) needs the redo.
                codes = np.atleast_1d(to_host(state.nbr_error))
                healthy_flag = any(int(codes[b]) for b in range(codes.size)
                                   if b not in self.stopped and b not in new)
                if healthy_flag:
                    sysm.state = start
                    self.stop_systems(new)
                    continue
                self.stop_systems(new, state)
                state = sysm.state
                break
            if fails:
                raise SimulationError(next(iter(fails.values()))[1])
            break
        else:
            raise SimulationError("a chunk could not be completed after 16 attempts "
                                  "(overflows and stopped systems)")
        for b in self.stopped:
            for k in sig:
                if k != "time":
                    sig[k][b] = np.nan
        sysm.state = state
        return sig

    def real_stopped(self) -> dict:
        """The stopped systems among the real members ``{index: info}``."""
        return {b: v for b, v in self.stopped.items() if b < self.n_real}

    def stopped_json(self) -> dict:
        """The stopped (real) systems keyed by str(index), as JSON stores them."""
        return {str(b): v for b, v in self.real_stopped().items()}

    def real(self, tree: dict) -> dict:
        """Host arrays with a leading batch axis cut to the real members."""
        if not self.system.batched or self.n_real == self.system.size:
            return tree
        return {k: v[:self.n_real] for k, v in tree.items()}

    def real_state(self) -> dict:
        """The real members' state as host arrays (every process gathers)."""
        return self.real({k: to_host(v) for k, v in self.system.state.__dict__.items()})

    def _fingerprint(self) -> str:
        from jaxgran.io import hdf5 as jio
        n = self.n_real
        return jio.run_fingerprint(self.system.specs[:n], self.system.seeds[:n])

    def repad(self):
        """Make the padding members copies of the last real one again (after
        a restore or a stop changed it)."""
        sysm, n = self.system, self.n_real
        if not sysm.batched or n == sysm.size:
            return
        fill = lambda x: x.at[n:].set(jnp.broadcast_to(x[n - 1], (sysm.size - n,) + x.shape[1:]))
        sysm.params = self._place(jax.tree_util.tree_map(fill, sysm.params))
        sysm.state = self._place(jax.tree_util.tree_map(fill, sysm.state))

    def _checkpoint_meta(self, plan: Plan, save, done: dict) -> dict:
        return dict(run=self._fingerprint(),
                    done=done, n_warm=plan.n_warm, n_main=plan.n_main, chunk=plan.chunk,
                    save_every_records=plan.every, save_fields=list(save.fields),
                    save_final=save.final, stopped=self.stopped_json(),
                    rebuild_every=self.system.config.rebuild_every)

    def resume(self, plan: Plan, save, writer, ckpt) -> dict:
        """Continue the run of ``writer``'s file from checkpoint ``ckpt``:
        the plan and save policy must be the interrupted run's; the state
        (with the neighbour capacity and rebuild cadence it had come to) and
        the stopped systems are restored, the file is cut back to the
        checkpoint. Returns the records done per phase."""
        from jaxgran.io import hdf5 as jio
        st, meta = jio.load_checkpoint(ckpt)
        sysm = self.system
        run = self._fingerprint()
        real_shape = ((self.n_real,) if sysm.batched else ()) + tuple(sysm.state.pos.shape[
            1 if sysm.batched else 0:])
        # (Checkpoints older than the fingerprint are checked by shape only.)
        if (meta.get("run", run) != run or tuple(np.shape(st.get("pos"))) != real_shape):
            raise P.ParameterError(
                f"--resume: {ckpt} is the checkpoint of another run (other parameters, seeds or "
                f"disk counts than {writer.path}): delete it and rerun with --overwrite")
        # The chunk length may differ: the records do not depend on it.
        for key in ("n_warm", "n_main"):
            if meta[key] != getattr(plan, key):
                raise P.ParameterError(
                    "--resume: duration and warmup must match the interrupted run (it planned "
                    f"{meta['n_warm']} warm-up and {meta['n_main']} recorded records, this command "
                    f"{plan.n_warm} and {plan.n_main})")
        saved = tuple(meta.get(k) for k in ("save_every_records", "save_fields", "save_final"))
        if saved[0] is None:
            raise P.ParameterError(f"--resume: {ckpt} was written before runs had a save policy; "
                                   "rerun with --overwrite")
        if saved != (plan.every, list(save.fields), save.final):
            raise P.ParameterError(
                f"--resume: the save policy must match the interrupted run's (frames every "
                f"{saved[0]} records of {saved[1]}; asked: every {plan.every} of "
                f"{list(save.fields)})")
        done = meta["done"]
        if sysm.batched and self.n_real < sysm.size:
            # The checkpoint holds the real members only (its job may have
            # had another device count): pad it as this job's batch is.
            st = {k: np.concatenate([v, np.repeat(v[-1:], sysm.size - self.n_real, axis=0)])
                  for k, v in st.items()}
        # With the capacity it may have grown to before the kill.
        restore_state(sysm, st)
        self._setup()
        self.set_cadence(meta.get("rebuild_every", sysm.config.rebuild_every))
        self.restore_stopped(meta.get("stopped", {}))
        self.repad()
        # A kill between an append and its checkpoint leaves one chunk (and
        # frame) too many: cut the file back (the main process; the others
        # do not read the file until it is written).
        want = dict(done, snapshots=save.n_frames(done["signals"], plan.n_main, plan.every))
        writer.truncate(want)
        # A file shorter than its checkpoint (an older copy put back, a file
        # from another run) would be continued with a gap.
        have = jio.record_counts(writer.path, sysm.batched) if is_main() else want
        if have != want:
            raise P.ParameterError(
                f"--resume: {ckpt} is ahead of {writer.path} (the checkpoint has {want}, the file "
                f"{have} records per group): they are not from the same run; rerun with "
                "--overwrite")
        return done

    def record(self, plan: Plan, save, *, done=None, writer=None, checkpoint=None,
               progress: bool = True) -> dict:
        """Run the plan from ``done`` (records per phase; default none): the
        warm-up, then the recorded phase with its frames, each chunk
        appended to ``writer`` and checkpointed to ``checkpoint`` when
        given. Returns this process's ``{"warmup": [signals per chunk],
        "signals": [...], "frames": [frame, ...]}``.

        With a checkpoint, SIGTERM (a scheduler's end of job) and a first
        Ctrl-C stop the run after the chunk in flight is written and
        checkpointed (RunInterrupted), so that file and checkpoint agree and
        ``resume`` continues."""
        from jaxgran.io import hdf5 as jio
        from jaxgran.io.save import frame
        sysm = self.system
        self.program_records = plan.chunk
        done = dict(done or {"warmup": 0, "signals": 0})
        out = {"warmup": [], "signals": [], "frames": []}
        rec = sysm.config.record_every
        bar = Progress((plan.n_warm + plan.n_main) * rec, "run", enabled=progress)
        bar.update((done["warmup"] + done["signals"]) * rec)
        # Checkpoints at most once per `chunk` records (frames can cut chunks
        # much shorter), and at the end of each phase and on a stop; a kill
        # loses at most that much, as before.
        since = 0
        with StopSignals(enabled=checkpoint is not None) as stop:
            for phase, n_total in (("warmup", plan.n_warm), ("signals", plan.n_main)):
                while done[phase] < n_total:
                    k = min(plan.chunk, n_total - done[phase])
                    if phase == "signals" and save.enabled:
                        # Cut the chunk at the next frame: frames do not
                        # depend on the chunk length.
                        k = min(k, plan.every - done[phase] % plan.every)
                    sig = self.real(self.chunk(k))
                    done[phase] += k
                    fr = None
                    if phase == "signals" and save.is_frame(done[phase], n_total, plan.every):
                        fr = self.real(frame(sysm, save.fields, self.stopped))
                        out["frames"].append(fr)
                    if writer is not None:
                        writer.append_signals(phase, sig)
                        if fr is not None:
                            writer.append_frame(fr)
                    out[phase].append(sig)
                    since += k
                    # Read once: a signal that lands after this line stops
                    # the run after the next chunk, which checkpoints. Every
                    # process of a job stops after the same chunk (a signal
                    # may reach one first, or only one).
                    stopping = agreed_max(stop.received or 0) or None
                    if checkpoint is not None and (since >= plan.chunk or done[phase] == n_total
                                                   or stopping is not None):
                        jio.save_checkpoint(checkpoint, self.real_state(),
                                            self._checkpoint_meta(plan, save, done))
                        since = 0
                    fx = sig["cover_force_x"]
                    fx = np.nanmean(fx) if np.any(np.isfinite(fx)) else float("nan")
                    bar.update((done["warmup"] + done["signals"]) * rec, f"<Fx> {fx:9.3g} dyn")
                    if stopping is not None:
                        bar.close()
                        name = signal.Signals(stopping).name
                        where = writer.path if writer is not None else "the output"
                        raise RunInterrupted(
                            f"{name} received: stopped after step "
                            f"{int(np.max(to_host(sysm.state.step)))}; {where} holds "
                            f"{done['warmup']}/{plan.n_warm} warm-up and "
                            f"{done['signals']}/{plan.n_main} recorded records and its checkpoint "
                            f"{checkpoint} agrees with it; continue with the same command and "
                            "--resume", stopping)
        bar.close()
        return out

    def _time(self, start, n_records):
        # Time from the integer step count, in float64 on the host: a float32
        # t = step * dt loses the resolution an FFT of a long run needs.
        sysm = self.system
        rec = sysm.config.record_every
        steps0 = to_host(start.step).astype(np.int64)
        k = rec * np.arange(1, n_records + 1, dtype=np.int64)
        dts = np.array([sp["dt"] for sp in sysm.specs], dtype=np.float64)
        if sysm.batched:
            return (steps0[:, None] + k[None, :]) * dts[:, None]
        return (int(steps0) + k) * dts[0]

    def _failures(self, start, state, sig) -> dict:
        """Checks of a finished chunk: ``{system: (step, message)}`` for every
        (not already stopped) system that went wrong, with its first bad step."""
        sysm = self.system
        rec = sysm.config.record_every
        B = sysm.size
        batched = sysm.batched
        steps0 = np.atleast_1d(to_host(start.step).astype(np.int64))
        as2 = (lambda a: a) if batched else (lambda a: np.asarray(a)[None])
        bad = np.zeros(as2(sig["time"]).shape, bool)
        for k, v in sig.items():
            bad |= ~np.isfinite(as2(v))
        dmax = max(sp["d"] for sp in sysm.specs)
        bad_ov = overlap_too_large(as2(sig["max_overlap"]) / dmax)
        top = np.asarray([cell_top(s0) for s0 in np.atleast_1d(np.asarray(sysm.cover_y0))])
        bad_top = as2(sig["cover_height"]) > top[:, None]
        ov = np.atleast_1d(to_host(state.ov_max))
        ratio = np.atleast_1d(to_host(state.disp_ratio)).reshape(B, -1).max(-1)
        # Between records: the state's own bounds (a NaN there is in the
        # signals too, and named by them).
        state_problems = problems(np.nan_to_num(ov / dmax), np.nan_to_num(ratio))
        t_of = lambda step: step * float(sysm.specs[0]["dt"])
        out = {}
        for b in range(B):
            if b in self.stopped:
                continue
            which = f" in system {b}" if batched else ""
            for what, mask, cause in (
                ("NaN/inf in the signals", bad[b],
                 "time step too large for the contact stiffness (check 'steps per contact'), "
                 "or overlapping disks in the initial state"),
                (f"overlap above {MAX_OVERLAP:.0%} of d", bad_ov[b],
                 "contacts too soft for the load or the impact speed (see 'overlap under the load')"),
                ("cover rose out of the cell", bad_top[b],
                 "an explosion (dt too large, or strongly overlapping start)"),
            ):
                if np.any(mask):
                    step = int(steps0[b] + (int(np.argmax(mask)) + 1) * rec)
                    msg = (f"{what}{which} at step {step} (t = {t_of(step):.6g} s); likely "
                           f"cause: {cause}. Data written before this chunk are kept.")
                    if b not in out or step < out[b][0]:
                        out[b] = (step, msg)
            if b in out:
                continue
            problem = state_problems[b]
            if problem == OVERLAP:
                out[b] = (int(steps0[b]), (
                    f"overlap of {ov[b] / dmax:.2f} d{which} during the chunk starting at step "
                    f"{int(steps0[b])} (seen between records); likely cause: contacts too soft for "
                    "the load or the impact speed (see the diagnostics). Data written before this "
                    "chunk are kept."))
            elif problem == SKIN:
                cure = ("a disk moved that far within one step (lower dt or raise skin: "
                        "--set dt=... / --set skin=...)" if self.system.config.rebuild_on_demand
                        else "rebuilds too rare for these speeds (lower rebuild_every or raise "
                        "skin: --set rebuild_every=... / --set skin=...)")
                out[b] = (int(steps0[b]), (
                    f"skin bound violated{which} between rebuilds in the chunk starting at step "
                    f"{int(steps0[b])}: a disk moved {ratio[b]:.2f} x skin/2 between two rebuilds, "
                    f"so the neighbour list may have missed pairs; likely cause: {cure}. Data "
                    "written before this chunk are kept."))
        return out


