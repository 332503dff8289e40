"""What a run gives back or a file holds: ``Result`` (indexed by system,
``select``), ``load`` (the Result of a run or sweep file) and
``open_result`` (a Result or a path).
"""

from __future__ import annotations

import dataclasses as _dc
import json
import math
from pathlib import Path

import numpy as np

from jaxgran.io import hdf5 as jio
from jaxgran.model import params as P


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


def open_result(source) -> Result:
    """A Result as it is, or the Result of a run/sweep file's path."""
    if isinstance(source, Result):
        return source
    if isinstance(source, (str, Path)):
        return load(source)
    raise P.ParameterError(f"expected a jaxgran.Result or the path of a run/sweep file, got "
                           f"{type(source).__name__}")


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
