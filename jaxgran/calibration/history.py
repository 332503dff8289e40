"""A calibration's history file, and the error a calibration raises.

Both calibrators (``oracle`` and ``signals``) write one HDF5 layout: the
group /history holds the arrays of every iteration, the attribute
``result_json`` the result as JSON, and each may add attributes of its own
(the oracle: its target's source, observables and velocities). This module
is its one writer and reader.
"""

from __future__ import annotations

import json

import h5py
import numpy as np

from jaxgran.io.hdf5 import open_hdf5


class CalibrationError(RuntimeError):
    """A calibration went wrong (a window exploded, overflowed for good, NaN)."""


def write_history(path, history: dict, result_json: dict, **attrs):
    """``history`` (name -> array) under /history, ``result_json`` as the
    attribute ``result_json`` and ``attrs`` as further attributes, to a new
    HDF5 file at ``path`` (replaced if it exists)."""
    with h5py.File(path, "w") as f:
        g = f.create_group("history")
        for k, v in history.items():
            g[k] = np.asarray(v)
        f.attrs["result_json"] = json.dumps(result_json, default=float)
        for k, v in attrs.items():
            f.attrs[k] = v


def read_history(path) -> tuple[dict, dict, dict]:
    """``(history, result, attrs)`` of a file ``write_history`` wrote: the
    arrays of /history, the result's dict, and the other attributes."""
    with open_hdf5(path) as f:
        history = {k: f["history"][k][()] for k in f["history"]}
        result = json.loads(f.attrs["result_json"])
        attrs = {k: f.attrs[k] for k in f.attrs if k != "result_json"}
    return history, result, attrs
