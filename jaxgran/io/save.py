"""What a run saves of its disks, and when: the save policy (after diffrax's
``SaveAt``).

    save = jg.Save(every=0.005, fields=("pos", "vel", "contacts"))
    result = jg.run(system, duration=0.05, save=save)
    result.trajectory["pos"]            # [T, N, 2] (a batch: [B, T, N, 2])
    result.trajectory["time"]           # [T] (a batch: [B, T])

A frame is taken every ``every`` seconds of the recorded phase (rounded to
whole records of the run; ``Save.interval_records`` says how many), at the
end of that record, and at the last record of the run (``final=True``, the
default, as diffrax's ``SaveAt(t1=True)``), and at no other time: the chunk
length of the run (a performance setting) changes neither when frames are
taken nor what they hold, except where a chunk is redone or stopped as a
whole (a system of a ``keep_going`` batch stopped from the start of its
failing chunk; a chunk redone at a faster rebuild cadence). The number of
records does not depend on it either (runner.plan_run). The warm-up is not
saved. Frames go to ``Result.trajectory`` and to
the output file's ``/snapshots`` group, with the same cadence
(docs/output.md).

Fields (``N`` disk slots of the system, ``W`` the neighbour-list slots per
disk at the frame, padded with -1 to the widest of the run; padded slots of
a batch hold NaN, or -1 for indices):

    pos        [N, 2]  disk centres, x in [0, L) [cm]
    vel        [N, 2]  velocities [cm/s]
    omega      [N]     angular velocities [1/s] (0 without rotation)
    force      [N, 2]  contact force on each disk: disks, walls, blades and
                       capillary bonds (the total force less gravity; the
                       settling drag is 0 while shearing) [dyn]
    contacts   [N, W]  partners j of disk i that overlap it (r_i + r_j >
                       |r_ij|, periodic in x), compacted to the front of the
                       row, -1 after; each pair appears in both rows
    bonds      [N, W]  partners bound to disk i by a capillary bridge, as
                       ``contacts`` (saved with ``contacts``)

Frames are computed on the host from the state at the frame's step, in
float64 where the state is float64.
"""

from __future__ import annotations

import dataclasses as _dc
import math

import numpy as np

from jaxgran.model.cell import wrap_dx
from jaxgran.model.params import ParameterError

FIELDS = ("pos", "vel", "omega", "force", "contacts")
DEFAULT_FIELDS = ("pos", "vel")
# The default cadence: one frame per DEFAULT_EVERY_STEPS steps, the frame
# rate that the chunked runs of earlier versions gave at their default
# chunk (10000 steps), so analyses of default runs keep their sampling.
DEFAULT_EVERY_STEPS = 10000


@_dc.dataclass(frozen=True)
class Save:
    """The save policy of a run: ``every`` seconds of the recorded phase
    (None: one frame per DEFAULT_EVERY_STEPS steps), the fields of FIELDS to
    save (``contacts`` also saves ``bonds``; ``fields=()`` saves nothing),
    and ``final``: a frame at the last record too."""
    every: float | None = None
    fields: tuple = DEFAULT_FIELDS
    final: bool = True

    def __post_init__(self):
        fields = (self.fields,) if isinstance(self.fields, str) else tuple(self.fields)
        bad = [f for f in fields if f not in FIELDS]
        if bad:
            raise ParameterError(f"save fields {', '.join(map(repr, bad))} unknown; allowed: "
                                 f"{', '.join(FIELDS)}")
        object.__setattr__(self, "fields", tuple(dict.fromkeys(fields)))
        if self.every is not None:
            e = self.every
            if isinstance(e, bool) or not isinstance(e, (int, float)) or not math.isfinite(e) \
                    or e <= 0:
                raise ParameterError(f"save every = {e!r}: must be a number of seconds > 0 "
                                     "(or None for the default cadence)")

    @property
    def enabled(self) -> bool:
        return bool(self.fields)

    def interval_records(self, spec: dict, multiple: int = 1) -> int:
        """Records between two frames: ``every`` in whole records of
        ``spec`` (at least one), rounded up to a multiple of ``multiple``
        (the chunk granularity of the run)."""
        rec_s = spec["record_every"] * spec["dt"]
        if self.every is None:
            k = math.ceil(DEFAULT_EVERY_STEPS / spec["record_every"])
        else:
            # The nearest whole record; a hair of float noise must not turn
            # 0.005 / 5e-4 into 11.
            k = max(1, round(self.every / rec_s))
        return max(multiple, -(-k // multiple) * multiple)

    def is_frame(self, done: int, total: int, every: int) -> bool:
        """Whether the record ``done`` (1-based) of ``total`` is a frame."""
        return self.enabled and (done % every == 0 or (self.final and done == total))

    def n_frames(self, done: int, total: int, every: int) -> int:
        """Frames taken once ``done`` of ``total`` records are recorded."""
        if not self.enabled:
            return 0
        return done // every + int(self.final and done == total and total % every != 0)

    @classmethod
    def parse(cls, every: str | float | None = None, fields: str | None = None) -> "Save":
        """From command-line strings: ``every`` in seconds, ``fields`` a
        comma-separated list (``none``: save nothing)."""
        if every is not None and not isinstance(every, (int, float)):
            try:
                every = float(every)
            except ValueError:
                raise ParameterError(f"--save-every {every!r}: must be a number of seconds > 0") \
                    from None
        if fields is None:
            return cls(every=every)
        names = () if fields.strip().lower() == "none" else \
            tuple(f.strip() for f in fields.split(",") if f.strip())
        return cls(every=every, fields=names)


def contact_rows(pos, radius, nbr_idx, bond, L, n_valid):
    """``(contacts, bonds)`` [N, W] of one system: the touching (and the
    bonded) partners of each disk from its neighbour list, compacted to
    the front of the row, -1 after. ``n_valid``: the slot count (the
    list's "empty" index)."""
    n, m = nbr_idx.shape
    ok = nbr_idx < n_valid
    j = np.where(ok, nbr_idx, 0)
    dx = wrap_dx(pos[j, 0] - pos[:, None, 0], L)
    dy = pos[j, 1] - pos[:, None, 1]
    touching = ok & (dx * dx + dy * dy < (radius[:, None] + radius[j]) ** 2)
    bonded = ok & bond

    def compact(keep):
        order = np.argsort(~keep, axis=1, kind="stable")
        rows = np.take_along_axis(np.where(keep, j, -1), order, axis=1)
        return rows.astype(np.int32)
    return compact(touching), compact(bonded)


def frame(system, fields, stopped=()) -> dict:
    """One frame of ``system`` (host arrays, a leading system axis for a
    batch): ``time`` and ``fields``. Padded slots, and every slot of a
    ``stopped`` system, hold NaN (-1 for indices)."""
    from jaxgran.io.host import to_host
    st = system.state
    batched = system.batched
    mask = np.asarray(to_host(st.mask))
    ax = (lambda a: a) if batched else (lambda a: a[None])
    mask = ax(mask)
    dead = np.zeros(mask.shape[0], bool)
    dead[list(stopped)] = True
    hide = ~mask | dead[:, None]
    out = {}
    t = np.asarray(to_host(st.step)) * np.array([sp["dt"] for sp in system.specs])
    out["time"] = t if batched else t[0]

    def host(x):                    # [B, ...] in float64
        return ax(np.asarray(to_host(x))).astype(np.float64)

    def real(name, a):
        a[hide] = np.nan
        out[name] = a if batched else a[0]
    if "pos" in fields:
        real("pos", host(st.pos))
    if "vel" in fields:
        real("vel", host(st.vel))
    if "omega" in fields:
        real("omega", host(st.omega))
    if "force" in fields:
        p = system.params
        m = host(st.mass)
        gx = np.atleast_1d(np.asarray(to_host(p.gravity_x), np.float64))
        gy = np.atleast_1d(np.asarray(to_host(p.gravity), np.float64))
        grav = np.stack([m * gx[:, None], -m * gy[:, None]], axis=-1)
        real("force", host(st.force) - grav)
    if "contacts" in fields:
        pos, rad = host(st.pos), host(st.radius)
        idx = ax(np.asarray(to_host(st.nbr_idx)))
        bond = ax(np.asarray(to_host(st.bond)))
        Ls = np.atleast_1d(np.asarray(to_host(system.params.L), np.float64))
        rows = [contact_rows(pos[b], rad[b], idx[b], bond[b], Ls[b], pos.shape[1])
                for b in range(pos.shape[0])]
        for k, name in enumerate(("contacts", "bonds")):
            a = np.stack([r[k] for r in rows])
            a[hide] = -1
            out[name] = a if batched else a[0]
    return out
