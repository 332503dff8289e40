"""Shared helpers of the figure scripts (not a figure itself).

Every figure script has ``make(sweep_h5, out_dir, analysis=None) -> [paths]``
and a command line ``python experiments/<script>.py SWEEP.h5 OUT_DIR``; it
writes a PNG and an HDF5 file with exactly the arrays it plots (units in the
dataset attributes).
"""

from __future__ import annotations

import math
from pathlib import Path

import h5py
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxgran as jg  # noqa: E402
from jaxgran.report import analyze_file  # noqa: E402

READING = {"paper-720": "C1 (K/Y kept)", "paper-1080": "C1 (K/Y kept)",
           "paper-720-weak": "C2 (weak cohesion)", "paper-1080-weak": "C2 (weak cohesion)",
           "paper-720-stiff": "C1s (Bond 46, 10x stiffer)",
           "paper-1080-stiff": "C1s (Bond 46, 10x stiffer)",
           "small": "small test cell"}


def label(s: dict) -> str:
    return f"{s['preset']} {READING.get(s['preset'], '')}".strip()


class Sweep:
    """A sweep file with its analysis; systems picked by preset and velocity."""

    def __init__(self, path, analysis=None):
        self.path = Path(path)
        self.result = jg.load(path)
        # The analysis with its profiles and spectra (jaxgran reproduce passes
        # its own, so the figures do not redo it).
        if analysis is None or "profiles" not in analysis:
            analysis = analyze_file(path, store=False, profiles=True)
        self.analysis = analysis
        self.systems = analysis["systems"]
        self.profiles = analysis["profiles"]       # per system, or None
        self.spectra = analysis["spectra"]         # per system: (freqs, power, background)

    def presets(self):
        seen = []
        for s in self.systems:
            if s["preset"] not in seen:
                seen.append(s["preset"])
        return seen

    def velocities(self, preset):
        return sorted(s["velocity_mm_s"] for s in self.systems if s["preset"] == preset)

    def find(self, preset, velocity):
        """The system of a preset nearest to a velocity (None if no such preset)."""
        cands = [s for s in self.systems if s["preset"] == preset]
        if not cands:
            return None
        return min(cands, key=lambda s: abs(math.log((s["velocity_mm_s"] + 1e-3)
                                                     / (velocity + 1e-3))))

    def signal(self, b, name="cover_force_x"):
        x = np.atleast_2d(self.result.signals[name])[b]
        n = self.systems[b]["n_records"]
        return np.atleast_2d(self.result.signals["time"])[b][:n], x[:n]

    def snapshot(self, b, k=-1):
        """Positions and velocities of the k-th snapshot with data, real disks only."""
        pos = self.result.snapshots["pos"]
        vel = self.result.snapshots["vel"]
        if pos.ndim == 3:
            pos, vel = pos[None], vel[None]
        ok = np.isfinite(pos[b, :, :, 1]).any(axis=1)
        idx = np.flatnonzero(ok)
        if not len(idx):
            return None
        i = idx[k]
        N = self.result.specs[b]["N"]
        t = np.atleast_2d(self.result.snapshots["time"])[b][i]
        return t, pos[b, i, :N], vel[b, i, :N]


BOX1 = ["paper-720", "paper-720-weak", "paper-720-stiff", "small"]


def box1_presets(sw):
    """The box-1 presets of a sweep (both readings), else its first preset."""
    return [p for p in BOX1 if p in sw.presets()] or sw.presets()[:1]


def finish(fig, out_dir, name, data, units, attrs=None, dpi=130):
    """Save the figure as OUT/name.png and its data as OUT/name.h5."""
    fig.tight_layout()
    out = Path(out_dir)
    png = out / f"{name}.png"
    fig.savefig(png, dpi=dpi)
    plt.close(fig)
    return [png, save_data(out / f"{name}.h5", data, units, attrs)]


def save_data(path, arrays: dict, units: dict, attrs=None):
    """The data of a figure: one dataset per array, its unit as an attribute."""
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            ds = f.create_dataset(k, data=np.asarray(v))
            ds.attrs["unit"] = units.get(k.split("/")[-1], "")
        for k, v in (attrs or {}).items():
            f.attrs[k] = v
    return Path(path)


def stopped_note(s):
    return "stopped: " + s["stopped"].split(" in system")[0] if s.get("stopped") else ""


def main(make):
    import sys
    if len(sys.argv) != 3:
        raise SystemExit(f"usage: python {sys.argv[0]} SWEEP.h5 OUT_DIR")
    out = Path(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    for p in make(sys.argv[1], out):
        print(f"wrote {p}")
