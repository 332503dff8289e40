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
    /snapshots/time         [S] (or [B, S])
    /snapshots/pos, vel     [S, N, 2] (or [B, S, N, 2]; padded slots hold NaN)
    /final_state/<field>    every State field of the last step

Signals are appended chunk by chunk and flushed; the checkpoint
(``<out>.ckpt.npz``) is written after the append, atomically (temporary
file + rename), so a killed run loses at most the chunk in flight and
``--resume`` truncates the file back to the checkpoint before going on.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import zipfile
from pathlib import Path

import h5py
import jax
import numpy as np

from . import __version__
from .params import ParameterError


class OutputExistsError(FileExistsError):
    pass


def _spec_json(specs):
    return json.dumps([{k: v for k, v in sp.items()} for sp in specs], sort_keys=True, default=str)


class H5Writer:
    """Appends signals and snapshots to an HDF5 file."""

    def __init__(self, path, specs, seeds, *, batched: bool, overwrite=False, resume=False):
        self.path = Path(path)
        self.batched = batched
        self.specs = specs
        if resume:
            if not self.path.exists():
                raise FileNotFoundError(f"--resume: {self.path} does not exist")
            with h5py.File(self.path, "r") as f:
                if f.attrs.get("spec_json") != _spec_json(specs):
                    # ParameterError (a ValueError): bad input, one line from the CLI.
                    raise ParameterError(f"--resume: {self.path} was written with other parameters")
            return
        if self.path.exists():
            with h5py.File(self.path, "r") as f:
                has = "signals" in f and len(f["signals"].keys()) > 0
            if has and not overwrite:
                raise OutputExistsError(
                    f"{self.path} already holds results; pass --overwrite to replace it "
                    "or --resume to continue it")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(self.path, "w") as f:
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

    def _append(self, group: str, sig: dict):
        with h5py.File(self.path, "a") as f:
            g = f.require_group(group)
            for k, v in sig.items():
                v = np.asarray(v)
                # Append along the record axis: 0 for one system, 1 after the
                # system axis of a batch (signals [T] / [B, T], snapshots
                # [S, N, 2] / [B, S, N, 2]).
                ax = 1 if self.batched else 0
                if k not in g:
                    maxshape = list(v.shape)
                    maxshape[ax] = None
                    g.create_dataset(k, data=v, maxshape=tuple(maxshape), chunks=True)
                else:
                    ds = g[k]
                    n0 = ds.shape[ax]
                    new = list(ds.shape)
                    new[ax] = n0 + v.shape[ax]
                    ds.resize(tuple(new))
                    sl = [slice(None)] * ds.ndim
                    sl[ax] = slice(n0, n0 + v.shape[ax])
                    ds[tuple(sl)] = v
            f.flush()

    def append_signals(self, phase: str, sig: dict):
        self._append(phase, sig)

    def append_snapshot(self, time, pos, vel):
        self._append("snapshots", dict(time=np.asarray(time)[..., None],
                                       pos=np.asarray(pos)[..., None, :, :],
                                       vel=np.asarray(vel)[..., None, :, :]))

    def truncate(self, counts: dict):
        """Cut every group back to the record counts of a checkpoint."""
        with h5py.File(self.path, "a") as f:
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
        with h5py.File(self.path, "a") as f:
            if "final_state" in f:
                del f["final_state"]
            g = f.create_group("final_state")
            for k, v in final_state.items():
                g[k] = np.asarray(v)
            for k, v in attrs.items():
                f.attrs[k] = v
            f.attrs["complete"] = True


def is_complete(path) -> bool:
    """True when the file exists and its run ended (attribute ``complete``)."""
    try:
        with h5py.File(path, "r") as f:
            return bool(f.attrs.get("complete", False))
    except OSError:
        return False


def save_checkpoint(path, state, meta: dict):
    path = Path(path)
    arrays = {f"state.{k}": np.asarray(v) for k, v in state.__dict__.items()}
    arrays["meta_json"] = np.array(json.dumps(meta, default=str))
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def load_checkpoint(path):
    """``(state arrays, meta)`` of a checkpoint; ParameterError (one line)
    for a truncated or foreign file."""
    try:
        with np.load(path, allow_pickle=False) as z:
            state = {k[6:]: z[k] for k in z.files if k.startswith("state.")}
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
        out["specs"] = json.loads(f.attrs["spec_json"])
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
