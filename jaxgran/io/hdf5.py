"""HDF5 output (h5py) and checkpoints. The layout is documented in docs/output.md.

File layout (single system; a batch adds a leading system axis ``B`` to
every dataset under /signals, /warmup, /snapshots and /final_state):

    /                       attrs: jaxgran_version, jax_version, created,
                            n_systems, record_every, dt, complete (bool),
                            spec_json (full parameter set of every system)
    /systems                attrs per column: preset, seed, velocity_mm_s,
                            N, L_cm, h_cm (datasets of length B)
    /signals/<name>         [T] or [B, T]: time, cover_force_x, cover_force_y,
                            cover_height, cover_x, cover_vy, kinetic_energy,
                            potential_energy, n_contacts, n_bonds, max_overlap
    /warmup/<name>          the same during the warm-up
    /snapshots/time         [S] (or [B, S]): the frames of the save policy
    /snapshots/<field>      pos, vel, force [S, N, 2], omega [S, N],
                            contacts, bonds [S, N, W] (partner indices, -1
                            empty); a batch: [B, S, ...]; padded slots hold
                            NaN (jaxgran.io.save)
    /final_state/<field>    every State field of the last step

Signals are appended chunk by chunk and flushed; the checkpoint
(``<out>.ckpt.npz``) is written after the append, atomically (temporary
file + rename), so a killed run loses at most the chunk in flight and
``--resume`` truncates the file back to the checkpoint before going on.

Faults (docs/output.md, "Faults of the output"): ``check_output`` refuses an
output path that cannot be written, is read-only or is locked, before any
simulation; the writer holds ``<out>.lock`` (fcntl.flock) for its life; every
write into the file first reserves its room on disk, so a full disk or a
file-size limit stops the run before HDF5 is touched (OutputWriteError).

Test hook, for tests/test_kill_resume.py and benchmarks/fault_injection.py
only: ``JAXGRAN_FAULT=<point>:<n>`` makes the process kill itself (SIGKILL,
no clean-up, as ``kill -9``) the n-th time it reaches <point>:
``append`` (inside an HDF5 append: half the datasets resized and written,
nothing flushed), ``checkpoint-tmp`` (the new checkpoint written to its
temporary file, not yet renamed), ``checkpoint`` (just after the rename),
``finish`` (inside the final write: final state written, ``complete`` not).
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import hashlib
import json
import os
import re
import signal
import tempfile
import zipfile
from io import BytesIO
from pathlib import Path

import h5py
import jax
import numpy as np

from jaxgran._version import __version__
from jaxgran.model import params as P
from jaxgran.model.params import ParameterError
from jaxgran.io.host import WRITING, barrier, is_main, to_host


class OutputExistsError(FileExistsError):
    """An output file exists and neither ``--overwrite`` nor ``--resume`` was given."""


class OutputPathError(ParameterError):
    """An output path that a run cannot write (bad input: one line, exit 2)."""


class OutputLockedError(OutputPathError):
    """Another writer holds the output's lock."""


class OutputWriteError(Exception):
    """A write into the output or its checkpoint failed (disk full, file-size
    limit, I/O error). The message says what the file and the checkpoint hold
    and how to go on; the command line exits with status 4."""


def checkpoint_path(out) -> Path:
    """The checkpoint beside an output file: ``OUT.ckpt.npz``."""
    out = Path(out)
    return out.with_name(out.name + ".ckpt.npz")


def _lock_path(out) -> Path:
    out = Path(out)
    return out.with_name(out.name + ".lock")


class OutputLock:
    """An exclusive flock on ``<out>.lock``, whose text is the holder's pid.

    The kernel drops a flock when its holder dies (kill -9 included), so a
    lock file left behind blocks nobody. ``release`` unlinks the file while
    still holding the lock; an acquirer that then wins the lock of an
    unlinked file notices (other inode) and retries on the new one, so two
    writers can never both believe they hold it."""

    def __init__(self, out):
        self.out = Path(out)
        self.path = _lock_path(out)
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise OutputPathError(f"{self.out}: cannot create its lock file {self.path} "
                                      f"({e.strerror}); choose another --out") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise OutputLockedError(
                    f"{self.out} is being written by another jaxgran run (pid {pid}, lock "
                    f"{self.path}); wait for it to end or stop it, or choose another --out") from None
            except OSError as e:
                os.close(fd)
                raise OutputPathError(f"{self.out}: cannot lock {self.path} ({e.strerror}; "
                                      "a file system without flock?); choose another --out") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self):
        """Remove the lock file if it is still this lock's (idempotent)."""
        if self._fd is None:
            return
        try:
            if os.fstat(self._fd).st_ino == os.stat(self.path).st_ino:
                os.unlink(self.path)
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None


def make_output_folder(path) -> Path:
    """Create the folder ``path`` for a command's results (reproduce), or
    refuse with one line."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"--out {path} is a file, not a folder; choose another --out")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputPathError(f"--out {path}: cannot create this folder ({e.strerror}); "
                              "choose another --out") from None
    return path


def is_read_only(path) -> bool:
    """True for an existing file that jaxgran must not write. The mode bits
    count too: root may write a file its owner made read-only, and should
    not."""
    path = Path(path)
    return not os.access(path, os.W_OK) or not (path.stat().st_mode & 0o222)


def check_output(path, *, overwrite=False, resume=False):
    """Refuse, with one line, an output path a run could not write: a folder,
    a folder that cannot be created or written, a read-only file, a file
    another run is writing (its lock), a result that ``overwrite`` does not
    allow replacing, a missing file to ``resume``. Called by the command line
    before any settling and by H5Writer (the Python API)."""
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"--out {path} is a folder; give a file name, e.g. {path / 'run.h5'}")
    folder, missing = path.parent, None
    while not folder.exists():
        folder, missing = folder.parent, folder
    if not folder.is_dir():
        raise OutputPathError(f"{path}: cannot create the folder {missing}: {folder} is a file, "
                              "not a folder; choose another --out")
    try:
        _probe_writable(folder)
    except OSError as e:
        what = f"cannot create the folder {missing}" if missing else "cannot write in its folder"
        raise OutputPathError(f"{path}: {what}: {folder} is not writable ({e.strerror}); "
                              "choose another --out or make the folder writable") from None
    if path.exists():
        if is_read_only(path):
            raise OutputPathError(f"{path} is read-only; make it writable (chmod u+w) or choose "
                                  "another --out")
    # (Process 0 alone: the lock is its to take, and two processes probing
    # it at once would refuse each other.)
    if missing is None and is_main():
        OutputLock(path).release()
    if resume:
        if not path.exists():
            raise FileNotFoundError(f"--resume: {path} does not exist")
        if checkpoint_path(path).exists():
            load_checkpoint(checkpoint_path(path), meta_only=True)    # unreadable: one line now
    elif path.exists() and not overwrite:
        try:
            with h5py.File(path, "r") as f:
                has = "signals" in f and len(f["signals"].keys()) > 0
        except OSError:
            raise OutputExistsError(f"{path} exists and is not an HDF5 file; pass --overwrite") from None
        if has:
            raise OutputExistsError(f"{path} already holds results; pass --overwrite to replace it "
                                    "or --resume to continue it")


_fault_counts: dict = {}


def _fault(point: str):
    """The test hook of the module docstring (JAXGRAN_FAULT)."""
    want = os.environ.get("JAXGRAN_FAULT")
    if not want:
        return
    name, _, n = want.partition(":")
    if name != point:
        return
    _fault_counts[point] = _fault_counts.get(point, 0) + 1
    if _fault_counts[point] == int(n or 1):
        os.kill(os.getpid(), signal.SIGKILL)


_NO_ROOM = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT}


def _write_failed(target, out, e) -> OutputWriteError:
    """The one-line account of a failed write: what the checkpoint (the
    state --resume continues from) holds, and how to go on."""
    reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
    # h5py's reasons span lines (HDF5's error stack): one line, cut short.
    reason = " ".join(reason.split())
    reason = reason if len(reason) <= 160 else reason[:157] + "..."
    code = e.errno if isinstance(e, OSError) else None
    if code is None:                    # h5py: the errno only in HDF5's text
        m = re.search(r"errno = (\d+)", str(e))
        code = int(m.group(1)) if m else None
    if code in _NO_ROOM:
        reason += " (the disk, a quota or a file-size limit is full)"
    ckpt = checkpoint_path(out)
    try:
        _, meta = load_checkpoint(ckpt)
        d = meta["done"]
        stand = (f"its checkpoint {ckpt} holds {d['warmup']}/{meta['n_warm']} warm-up and "
                 f"{d['signals']}/{meta['n_main']} recorded records, all in {out}: free space "
                 "and rerun the same command with --resume")
    except (FileNotFoundError, ParameterError):
        stand = (f"no chunk of {out} was checkpointed yet: free space and rerun the same command "
                 "with --overwrite")
    return OutputWriteError(f"cannot write {target}: {reason}; {stand}")


# Room reserved on disk before each write into the file, on top of twice its
# data (a partial last chunk is allocated whole): HDF5 allocates metadata in
# 2 KiB blocks, and the chunk B-trees of a group's datasets split in step;
# measured at most 6.3 KiB per dataset and write (400 appends of a small run;
# the tree of a long run is one or two levels deeper).
_RESERVE_PER_DATASET = 16 * 1024
_RESERVE_FIXED = 128 * 1024


def _spec_json(specs):
    return json.dumps([{k: v for k, v in sp.items()} for sp in specs], sort_keys=True, default=str)


def run_fingerprint(specs, seeds) -> str:
    """A short hash of a run's parameters and seeds: what a checkpoint
    records so that it is never resumed into another run's file."""
    text = _spec_json(specs) + json.dumps([int(s) for s in seeds])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def open_writer(path, specs, seeds, *, batched: bool, overwrite=False, resume=False):
    """The writer of a job's output: an :class:`H5Writer` on the main process,
    a :class:`NullWriter` on the others (io.host). Every process checks the
    output first (the same refusal everywhere), and none goes on before all
    have checked, so the main process's new file is not one the others
    refuse."""
    check_output(path, overwrite=overwrite, resume=resume)
    barrier(f"jaxgran-checked:{path}")
    if is_main():
        return H5Writer(path, specs, seeds, batched=batched, overwrite=overwrite, resume=resume)
    return NullWriter(path, batched=batched)


class NullWriter:
    """The writer of a process that does not write (not the main one of a
    multi-process job): H5Writer's methods, doing nothing."""

    def __init__(self, path, *, batched: bool):
        self.path = Path(path)
        self.batched = batched

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def append_signals(self, phase, sig):
        pass

    def append_frame(self, frame):
        pass

    def truncate(self, counts):
        pass

    def finish(self, final_state, attrs):
        pass


class H5Writer:
    """Appends signals and snapshots to an HDF5 file. Holds the file's lock
    from construction to ``close()`` (or the end of a ``with`` block)."""

    def __init__(self, path, specs, seeds, *, batched: bool, overwrite=False, resume=False):
        self.path = Path(path)
        self.batched = batched
        self.specs = specs
        self._lock = None
        check_output(self.path, overwrite=overwrite, resume=resume)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputPathError(f"{self.path}: cannot create its folder ({e.strerror})") from None
        self._lock = OutputLock(self.path)
        try:
            self._open(specs, seeds, resume)
        except BaseException:
            self.close()
            raise

    def close(self):
        """Release the output's lock (idempotent)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def _open(self, specs, seeds, resume):
        batched = self.batched
        if resume:
            with open_hdf5(self.path) as f:
                if f.attrs.get("spec_json") != _spec_json(specs):
                    # ParameterError (a ValueError): bad input, one line from the CLI.
                    raise ParameterError(f"--resume: {self.path} was written with other parameters")
                version = f.attrs.get("jaxgran_version", "unknown")
                if version != __version__:
                    # Its records would come from two versions of the code.
                    raise ParameterError(
                        f"--resume: {self.path} was written by jaxgran {version}, this is "
                        f"{__version__}; continue it with jaxgran {version}, or rerun with "
                        "--overwrite")
            return
        # Built in memory and written as one file (temporary file + rename):
        # a full disk fails in a plain write, not inside HDF5, and leaves
        # no half-made file.
        image = BytesIO()
        self._create(image, specs, seeds, batched)
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            with open(tmp, "wb") as fh:
                fh.write(image.getbuffer())
            os.replace(tmp, self.path)
        except OSError as e:
            tmp.unlink(missing_ok=True)
            raise _write_failed(self.path, self.path, e) from None

    @staticmethod
    def _create(target, specs, seeds, batched):
        with h5py.File(target, "w") as f:
            f.attrs["jaxgran_version"] = __version__
            f.attrs["jax_version"] = jax.__version__
            f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat()
            f.attrs["n_systems"] = len(specs)
            f.attrs["batched"] = batched
            f.attrs["spec_json"] = _spec_json(specs)
            f.attrs["complete"] = False
            f.attrs["record_every"] = specs[0]["record_every"]
            f.attrs["dt"] = np.array([sp["dt"] for sp in specs])
            g = f.create_group("systems")
            g["preset"] = np.array([sp.get("preset", "") for sp in specs], dtype="S")
            g["seed"] = np.array(seeds)
            g["velocity_mm_s"] = np.array([10.0 * sp["cover_velocity"] for sp in specs])
            g["N"] = np.array([sp["N"] for sp in specs])
            g["L_cm"] = np.array([sp["L"] for sp in specs])
            g["h_cm"] = np.array([sp["h"] for sp in specs])
            # Every parameter as attributes too (one value per system).
            pg = f.create_group("parameters")
            for k in specs[0]:
                vals = [sp[k] for sp in specs]
                try:
                    pg.attrs[k] = np.array(vals) if batched else vals[0]
                except TypeError:
                    pg.attrs[k] = str(vals)

    def _writing(self, n_bytes: int, n_datasets: int):
        """``h5py.File(path, "a")`` after reserving its room on disk.

        HDF5 left by a failed write (ENOSPC, EFBIG) is mostly unreadable
        ("truncated file", "addr overflow"): it updates metadata in place and
        grows the file in one flush. With the room allocated first
        (posix_fallocate), a full disk fails here, before HDF5 touches the
        file; HDF5 trims the unused room when it closes the file."""
        need = 2 * n_bytes + n_datasets * _RESERVE_PER_DATASET + _RESERVE_FIXED
        try:
            fd = os.open(self.path, os.O_RDWR)
            try:
                if hasattr(os, "posix_fallocate"):
                    os.posix_fallocate(fd, 0, os.fstat(fd).st_size + need)
            finally:
                os.close(fd)
        except OSError as e:
            raise _write_failed(self.path, self.path, e) from None
        return _Writing(self)

    def _append(self, group: str, sig: dict):
        """Append along the record axis. An integer dataset (contact rows)
        may be narrower or wider than the file's in its last axis: it is
        padded with -1, or the dataset is widened (its old rows get -1)."""
        arrays = {k: np.asarray(v) for k, v in sig.items()}
        with self._writing(sum(v.nbytes for v in arrays.values()), len(arrays)) as f:
            g = f.require_group(group)
            for i, (k, v) in enumerate(sig.items()):
                if i == len(sig) // 2:
                    _fault("append")
                v = np.asarray(v)
                # Append along the record axis: 0 for one system, 1 after the
                # system axis of a batch (signals [T] / [B, T], snapshots
                # [S, N, 2] / [B, S, N, 2]).
                ax = 1 if self.batched else 0
                ragged = np.issubdtype(v.dtype, np.integer) and v.ndim > ax + 1
                if k not in g:
                    maxshape = list(v.shape)
                    maxshape[ax] = None
                    if ragged:
                        maxshape[-1] = None
                    g.create_dataset(k, data=v, maxshape=tuple(maxshape), chunks=True,
                                     **({"fillvalue": -1} if ragged else {}))
                else:
                    ds = g[k]
                    n0 = ds.shape[ax]
                    new = list(ds.shape)
                    new[ax] = n0 + v.shape[ax]
                    if ragged:
                        new[-1] = max(ds.shape[-1], v.shape[-1])
                        v = _pad_last(v, new[-1])
                    ds.resize(tuple(new))
                    sl = [slice(None)] * ds.ndim
                    sl[ax] = slice(n0, n0 + v.shape[ax])
                    ds[tuple(sl)] = v
            f.flush()

    def append_signals(self, phase: str, sig: dict):
        """One chunk's signals to ``/warmup`` or ``/signals`` (``phase``), flushed."""
        self._append(phase, sig)

    def append_frame(self, frame: dict):
        """One frame of the save policy (jaxgran.io.save.frame) to /snapshots."""
        ax = 1 if self.batched else 0
        self._append("snapshots", {k: np.expand_dims(np.asarray(v), ax) for k, v in frame.items()})

    def truncate(self, counts: dict):
        """Cut every group back to the record counts of a checkpoint."""
        with self._writing(0, 0) as f:
            for group, n in counts.items():
                if group not in f:
                    continue
                for k, ds in f[group].items():
                    ax = 1 if self.batched else 0
                    if ds.shape[ax] > n:
                        new = list(ds.shape)
                        new[ax] = n
                        ds.resize(tuple(new))

    def finish(self, final_state: dict, attrs: dict):
        """Write ``/final_state`` and the run's attributes, and mark the file complete."""
        final_state = {k: np.asarray(v) for k, v in final_state.items()}
        with self._writing(sum(v.nbytes for v in final_state.values()), len(final_state)) as f:
            if "final_state" in f:
                del f["final_state"]
            g = f.create_group("final_state")
            for k, v in final_state.items():
                g[k] = np.asarray(v)
            _fault("finish")
            for k, v in attrs.items():
                f.attrs[k] = v
            f.attrs["complete"] = True


class _Writing:
    """The open file of H5Writer._writing; an OSError or RuntimeError inside
    becomes an OutputWriteError (an I/O error, or room that ran out all the
    same: h5py raises a failed flush as RuntimeError). Only h5py calls run
    inside."""

    def __init__(self, writer):
        self.writer = writer

    def __enter__(self):
        WRITING.acquire()
        try:
            self.f = h5py.File(self.writer.path, "a")
        except OSError as e:
            WRITING.release()
            raise _write_failed(self.writer.path, self.writer.path, e) from None
        return self.f

    def __exit__(self, typ, e, tb):
        try:
            self.f.close()
        except (OSError, RuntimeError) as e2:
            if typ is None:
                raise _write_failed(self.writer.path, self.writer.path, e2) from None
        finally:
            WRITING.release()
        if typ is not None and issubclass(typ, (OSError, RuntimeError)):
            raise _write_failed(self.writer.path, self.writer.path, e) from None
        return False


def is_complete(path) -> bool:
    """True when the file exists and its run ended (attribute ``complete``)."""
    try:
        with h5py.File(path, "r") as f:
            return bool(f.attrs.get("complete", False))
    except OSError:
        return False


def save_checkpoint(path, state, meta: dict):
    """The state (a State, or a dict of its fields' host arrays) and ``meta``
    (plan, records done, run fingerprint) to ``path``, atomically (a temporary
    file renamed). Every process gathers the state; the main one writes
    (io.host)."""
    path = Path(path)
    fields = state if isinstance(state, dict) else state.__dict__
    arrays = {f"state.{k}": to_host(v) for k, v in fields.items()}
    if not is_main():
        return
    arrays["meta_json"] = np.array(json.dumps(meta, default=str))
    tmp = path.with_name(path.name + ".tmp.npz")
    try:
        with WRITING:
            np.savez(tmp, **arrays)
            _fault("checkpoint-tmp")
            os.replace(tmp, path)
            _fault("checkpoint")
    except OSError as e:
        # The previous checkpoint is untouched (the rename did not happen).
        tmp.unlink(missing_ok=True)
        out = path.with_name(path.name[:-len(".ckpt.npz")]) if path.name.endswith(".ckpt.npz") \
            else path
        raise _write_failed(path, out, e) from None


def load_checkpoint(path, *, meta_only: bool = False):
    """``(state arrays, meta)`` of a checkpoint; ParameterError (one line)
    for a truncated or foreign file. ``meta_only``: the state's arrays are
    listed, not read (``{name: None}``; a quick check before any work)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            state = {k[6:]: None if meta_only else z[k] for k in z.files if k.startswith("state.")}
            meta = json.loads(str(z["meta_json"]))
    except FileNotFoundError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise ParameterError(
            f"{path}: the checkpoint cannot be read ({type(e).__name__}: it is truncated or not "
            "a jaxgran checkpoint); the records already in the result file are kept, but this "
            "run cannot be resumed: delete the checkpoint and rerun with --overwrite") from None
    if not state:
        raise ParameterError(f"{path}: not a jaxgran checkpoint (no state arrays)")
    return state, meta


def _probe_writable(folder):
    """Create and remove a file in ``folder`` (OSError if it cannot): a real
    file, not os.access, since root passes access() on folders where no file
    can be created (/proc, /sys)."""
    fd, probe = tempfile.mkstemp(dir=folder, prefix=".jaxgran-probe-")
    os.close(fd)
    os.unlink(probe)


def make_folder(path, what: str) -> Path:
    """``path`` as a writable folder (made with its parents), or one line
    naming ``what`` it was for."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ParameterError(f"{path}: cannot create the {what} folder ({e.strerror})") from None
    try:
        _probe_writable(path)
    except OSError as e:
        raise ParameterError(f"{path}: cannot write in the {what} folder ({e.strerror}); choose "
                             "another or make it writable") from None
    return path


def _pad_last(a, width):
    """Integer rows padded with -1 to ``width`` in the last axis."""
    if a.shape[-1] >= width:
        return a
    pad = [(0, 0)] * (a.ndim - 1) + [(0, width - a.shape[-1])]
    return np.pad(a, pad, constant_values=-1)


def stack_frames(frames: list, *, batched: bool) -> dict:
    """Frames (jaxgran.io.save.frame) as one trajectory: each field stacked on
    the record axis (0, or 1 after a batch's system axis); integer rows
    padded with -1 to the widest. ``{}`` for no frames."""
    if not frames:
        return {}
    ax = 1 if batched else 0
    out = {}
    for k in frames[0]:
        arrs = [np.asarray(f[k]) for f in frames]
        if np.issubdtype(arrs[0].dtype, np.integer) and arrs[0].ndim > ax:
            w = max(a.shape[-1] for a in arrs)
            arrs = [_pad_last(a, w) for a in arrs]
        out[k] = np.stack(arrs, axis=ax)
    return out


def read(path) -> dict:
    """Read a jaxgran HDF5 file into nested dicts of numpy arrays.

    One-line errors (open_hdf5): FileNotFoundError for a missing file,
    ParameterError for one that is not HDF5, truncated, or not jaxgran's."""
    out = {}
    with open_hdf5(path) as f:
        if "spec_json" not in f.attrs:
            raise ParameterError(f"{path} is an HDF5 file but not a jaxgran result (no spec_json "
                                 "attribute; jaxgran run/sweep files have one)")
        out["attrs"] = dict(f.attrs)
        out["specs"] = [P.fill_defaults(sp) for sp in json.loads(f.attrs["spec_json"])]
        for grp in ("signals", "warmup", "snapshots", "final_state", "systems"):
            if grp in f:
                out[grp] = {k: f[grp][k][()] for k in f[grp].keys()}
        if "parameters" in f:
            out["parameters"] = dict(f["parameters"].attrs)
    return out


def open_hdf5(path):
    """``h5py.File(path, "r")`` with one-line errors: FileNotFoundError for a
    missing file, ParameterError for one that is not HDF5 (or truncated)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        return h5py.File(path, "r")
    except OSError:
        raise ParameterError(f"{path} is not an HDF5 file (or is truncated)") from None


def record_counts(path, batched: bool) -> dict:
    """Records per group of a result file (``{group: count}``; 0 for a group
    with no datasets yet), read from the shapes alone."""
    ax = 1 if batched else 0
    out = {}
    with open_hdf5(path) as f:
        for group in ("warmup", "signals", "snapshots"):
            ds = list(f[group].values()) if group in f else []
            out[group] = min((d.shape[ax] for d in ds), default=0)
    return out
