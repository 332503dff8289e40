"""Targets from measured signals: what an experiment (or another code) records.

A :class:`SignalTarget` holds, per record, its cover velocity and the
recorded signals ``time, cover_force_x, cover_force_y, cover_height`` (CGS)
and nothing else: no positions, no contacts, no states. Several records at
one velocity are repeats of the experiment (other packings): their
statistics are pooled. Two sources:

* a ``jaxgran run`` / ``sweep`` HDF5 file, of which only ``/signals`` and
  the ``/systems`` table (its ``velocity_mm_s`` column, and ``preset`` when
  present) are read -- never ``/final_state``, ``/snapshots`` or the
  parameter attributes (tests/test_fit_signals.py deletes them all);
* CSV files, one per velocity (:func:`read_csv`; format in
  docs/calibration.md): a ``# velocity_mm_s = V`` line, an optional
  ``# units = cgs`` line, a header naming the columns, one row per sample.

Shapes: ``N`` records at ``R <= N`` distinct velocities (``rates``); each
signal of record ``i`` is ``[T_i]``.
"""

from __future__ import annotations

import dataclasses as _dc
import math
from pathlib import Path

import numpy as np

from jaxgran.model.params import ParameterError
from jaxgran.analysis.sigstats import SIGNALS, block_statistics, summarize

__all__ = ["SignalTarget", "read_signal_file", "read_csv", "read_target", "strip_to_signals"]

COLUMNS = ("time",) + SIGNALS


@_dc.dataclass
class SignalTarget:
    """Recorded signals per record. ``velocities_mm_s [N]`` (sorted; equal
    values are repeats), ``signals[i][name]``: ``[T_i]`` float64."""
    velocities_mm_s: np.ndarray
    signals: list
    preset: str | None = None
    source: str = ""

    @property
    def rates(self) -> np.ndarray:
        """The distinct velocities ``[R]``, mm/s, increasing."""
        return np.unique(self.velocities_mm_s)

    @property
    def n_rates(self) -> int:
        return len(self.rates)

    @property
    def n_records(self) -> int:
        return len(self.velocities_mm_s)

    def records_at(self, r: int) -> list:
        """Indices of the records at ``rates[r]``."""
        rate = self.rates[r]
        return [i for i, v in enumerate(self.velocities_mm_s) if v == rate]

    def repeats(self) -> int:
        """The fewest records at any one velocity."""
        return min(len(self.records_at(r)) for r in range(self.n_rates))

    def record_seconds(self) -> float:
        """The shortest record's length, s."""
        return min(self.duration(i) for i in range(self.n_records))

    def dt_record(self, i: int) -> float:
        """The sample interval of record ``i``, s."""
        t = self.signals[i]["time"]
        return float((t[-1] - t[0]) / (len(t) - 1))

    def duration(self, i: int) -> float:
        """The length of record ``i``, s."""
        return self.dt_record(i) * len(self.signals[i]["time"])

    def window(self, t0: float, t1: float) -> "SignalTarget":
        """The records with ``t0 <= time <= t1`` (the target's own time axis,
        s): compare like with like when the calibrator's members are sheared
        for a shorter time than the target was."""
        if not t1 > t0:
            raise ParameterError(f"window must have t1 > t0, got {t0}, {t1}")
        sigs = []
        for i, s in enumerate(self.signals):
            keep = (s["time"] >= t0) & (s["time"] <= t1)
            if keep.sum() < 8:
                raise ParameterError(f"window {t0:g}..{t1:g} s holds {int(keep.sum())} samples "
                                     f"of the record at {self.velocities_mm_s[i]:g} mm/s "
                                     f"({s['time'][0]:g}..{s['time'][-1]:g} s)")
            sigs.append({k: v[keep] for k, v in s.items()})
        return _dc.replace(self, signals=sigs, source=f"{self.source}[{t0:g}:{t1:g}]")

    def statistics(self, names, block_seconds: float, *, skip_seconds: float = 0.0):
        """Per velocity, the statistics ``names`` (sigstats) over blocks of
        ``block_seconds``: ``(mean {name: [R]}, stderr {name: [R]}, n_blocks [R])``.

        Repeats are pooled: the mean over the records at a velocity, with
        the larger of the error from their own block errors,
        ``sqrt(sum se_i^2) / n``, and the spread between them, ``std / sqrt
        n`` (which sees the packing-to-packing variance that blocks miss);
        ``n_blocks`` is summed over them."""
        means, ses, nbs = [], [], []
        for r in range(self.n_rates):
            ms, ss, nb = [], [], 0
            for i in self.records_at(r):
                dtr = self.dt_record(i)
                s = self.signals[i]
                k0 = int(round(skip_seconds / dtr))
                nblk = int(round(block_seconds / dtr))
                T = len(s["time"]) - k0
                if nblk < 4 or T < 2 * nblk:
                    raise ParameterError(
                        f"target at {self.velocities_mm_s[i]:g} mm/s: {T} samples of {dtr:.4g} "
                        f"s after the skipped {skip_seconds:g} s; at least two blocks of "
                        f"{block_seconds:g} s of at least 4 samples are needed")
                per = block_statistics({k: s[k][k0:] for k in SIGNALS}, dtr, nblk, names)
                m, se = summarize(per)
                ms.append({k: float(m[k]) for k in names})
                ss.append({k: float(se[k]) for k in names})
                nb += T // nblk
            n = len(ms)
            mean = {k: float(np.mean([x[k] for x in ms])) for k in names}
            se = {}
            for k in names:
                own = math.sqrt(sum(x[k] ** 2 for x in ss)) / n
                spread = float(np.std([x[k] for x in ms], ddof=1)) / math.sqrt(n) if n > 1 else 0.0
                se[k] = max(own, spread)
            means.append(mean)
            ses.append(se)
            nbs.append(nb)
        stack = lambda rows: {k: np.array([x[k] for x in rows]) for k in names}
        return stack(means), stack(ses), np.array(nbs)


def _validate(vel, sig: dict, where: str) -> dict:
    if not (math.isfinite(vel) and vel > 0):
        raise ParameterError(f"{where}: velocity must be > 0 mm/s, got {vel}")
    missing = [c for c in COLUMNS if c not in sig]
    if missing:
        raise ParameterError(f"{where}: missing column {missing[0]!r}; required: "
                             f"{', '.join(COLUMNS)} (cover_x optional)")
    return check_signals(sig, COLUMNS, where)


def check_signals(sig: dict, columns, where: str, *, min_samples: int = 8) -> dict:
    """The ``columns`` of a record (all present) as float64 ``[T]``,
    checked: the same length, finite, at least ``min_samples``, evenly
    spaced increasing ``time``, and a ``cover_height`` in cm. One line
    naming ``where`` and the problem otherwise."""
    out = {}
    n = None
    for c in columns:
        a = np.asarray(sig[c], np.float64).reshape(-1)
        if n is None:
            n = a.size
        if a.size != n:
            raise ParameterError(f"{where}: column {c!r} has {a.size} samples, time has {n}")
        if not np.all(np.isfinite(a)):
            i = int(np.argmax(~np.isfinite(a)))
            raise ParameterError(f"{where}: {c} is not finite at sample {i} (NaN or inf); "
                                 "every sample must be a number")
        out[c] = a
    if n < min_samples:
        raise ParameterError(f"{where}: {n} samples; at least {min_samples} are needed")
    dtt = np.diff(out["time"])
    if np.any(dtt <= 0):
        i = int(np.argmax(dtt <= 0))
        raise ParameterError(f"{where}: time is not increasing at sample {i + 1} "
                             f"({out['time'][i]:g} -> {out['time'][i + 1]:g} s)")
    if np.max(dtt) > 1.01 * np.min(dtt):
        raise ParameterError(f"{where}: samples must be evenly spaced in time (steps from "
                             f"{np.min(dtt):.6g} to {np.max(dtt):.6g} s)")
    h = out["cover_height"]
    if np.median(h) > 100.0 or np.median(h) <= 0:
        raise ParameterError(f"{where}: cover_height median {np.median(h):g} is not a height "
                             "in cm (units must be CGS: cm, g, s, dyn)")
    return out


def parse_csv(path):
    """``(meta, header, data)`` of a target CSV file: ``meta[key] = (value,
    line)`` of every ``# key = value`` comment line, the column names of the
    first other line, and the rows as a float64 ``[T, C]`` array. Other
    ``#`` lines are comments. ``# units`` other than ``cgs`` is refused, and
    so is a row that is not numbers, a row of the wrong length and a column
    name with a unit in it (one line naming the file and line)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    meta, header, rows = {}, None, []
    with open(path, encoding="utf-8", errors="replace") as f:
        for ln, line in enumerate(f, 1):
            s = line.strip()
            if not s:
                continue
            if s.startswith("#"):
                body = s[1:].strip()
                if "=" in body:
                    key, val = (t.strip() for t in body.split("=", 1))
                    if key == "units" and val.lower() != "cgs":
                        raise ParameterError(f"{path}:{ln}: units = {val!r}; only cgs (cm, g, s, "
                                             "dyn) is accepted: convert the columns first")
                    meta[key] = (val, ln)
                continue
            cells = [c.strip() for c in s.split(",")]
            if header is None:
                header = cells
                continue
            if len(cells) != len(header):
                raise ParameterError(f"{path}:{ln}: {len(cells)} fields, the header has "
                                     f"{len(header)}")
            try:
                rows.append([float(c) for c in cells])
            except ValueError:
                raise ParameterError(f"{path}:{ln}: not a number in {s[:60]!r}") from None
    if header is None or not rows:
        raise ParameterError(f"{path}: no header line and data rows")
    for c in header:
        if "[" in c or "(" in c:
            raise ParameterError(f"{path}: column {c!r}: give plain names in CGS units")
    return meta, header, np.array(rows, np.float64)


def read_csv(path) -> tuple[float, dict]:
    """``(velocity_mm_s, {column: [T]})`` from one CSV file.

    Lines starting with ``#`` are comments, except ``# velocity_mm_s = V``
    (required) and ``# units = cgs`` (optional; any other value is refused).
    The first other line names the columns: ``time, cover_force_x,
    cover_force_y, cover_height`` (any order; ``cover_x`` and other columns
    are ignored). Parsed by :func:`parse_csv`.
    """
    meta, header, a = parse_csv(path)
    if "velocity_mm_s" not in meta:
        raise ParameterError(f"{path}: no '# velocity_mm_s = V' line (the cover velocity of "
                             "this record, mm/s)")
    val, ln = meta["velocity_mm_s"]
    try:
        vel = float(val)
    except ValueError:
        raise ParameterError(f"{path}:{ln}: velocity_mm_s must be a number, "
                             f"got {val!r}") from None
    sig = {c: a[:, i] for i, c in enumerate(header)}
    return vel, _validate(vel, sig, str(path))


def read_signal_file(path) -> SignalTarget:
    """A target from a jaxgran run or sweep HDF5 file: /signals and /systems only."""
    from jaxgran.io.hdf5 import open_hdf5
    with open_hdf5(path) as f:
        if "signals" not in f or "systems" not in f or "velocity_mm_s" not in f["systems"]:
            raise ParameterError(f"{path}: a signals target needs /signals/{{{', '.join(COLUMNS)}}} "
                                 "and /systems/velocity_mm_s (a jaxgran run or sweep file)")
        vel = np.atleast_1d(np.asarray(f["systems/velocity_mm_s"][()], np.float64))
        preset = None
        if "preset" in f["systems"]:
            names = {x.decode() if isinstance(x, bytes) else str(x)
                     for x in np.atleast_1d(f["systems/preset"][()])}
            if len(names) > 1:
                raise ParameterError(f"{path}: its systems use different presets "
                                     f"({', '.join(sorted(names))}); a target has one cell")
            preset = names.pop()
        raw = {}
        for c in COLUMNS:
            if c not in f["signals"]:
                raise ParameterError(f"{path}: missing /signals/{c}; required: "
                                     f"{', '.join(COLUMNS)}")
            raw[c] = np.atleast_2d(np.asarray(f["signals"][c][()], np.float64))
    B = len(vel)
    if any(v.shape[0] != B for v in raw.values()):
        raise ParameterError(f"{path}: /signals hold {raw['time'].shape[0]} systems, /systems {B}")
    order = np.argsort(vel, kind="stable")
    sigs = [_validate(float(vel[b]), {c: raw[c][b] for c in COLUMNS}, f"{path} system {b}")
            for b in order]
    return SignalTarget(velocities_mm_s=vel[order], signals=sigs, preset=preset, source=str(path))


def read_target(paths) -> SignalTarget:
    """One HDF5 run/sweep file, or one or more CSV files (one per velocity)."""
    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    if not paths:
        raise ParameterError("no target file given")
    if len(paths) == 1 and paths[0].suffix.lower() != ".csv":
        return read_signal_file(paths[0])
    if any(p.suffix.lower() != ".csv" for p in paths):
        raise ParameterError("several target files must all be CSV files (one per velocity)")
    rows = [read_csv(p) for p in paths]
    vel = np.array([v for v, _ in rows])
    order = np.argsort(vel, kind="stable")
    return SignalTarget(velocities_mm_s=vel[order], signals=[rows[i][1] for i in order],
                        source=",".join(str(p) for p in paths))


def strip_to_signals(src, dst) -> None:
    """Copy of a run or sweep file that holds nothing but
    /signals/{time, cover_force_x, cover_force_y, cover_height, cover_x} and
    the /systems table, with no attributes anywhere: what an experiment has."""
    import h5py
    with h5py.File(src, "r") as f, h5py.File(dst, "w") as g:
        for c in COLUMNS + ("cover_x",):
            g[f"signals/{c}"] = f[f"signals/{c}"][()]
        for k in f["systems"]:
            g[f"systems/{k}"] = f[f"systems/{k}"][()]
