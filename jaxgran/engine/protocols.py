"""Protocols: what the cell is made to do in an experiment, and what it
records.

A protocol is a frozen description (:class:`SteadyShear`,
:class:`VelocityStep`, :class:`Ringdown`); :func:`protocol_specs` makes the
specs of its members (the drive schedule of ``jaxgran.model.drive`` set
from it) and :func:`make_protocol` the jitted, batched program that runs
it from the members' settled packings and returns what it records. The
same program makes a synthetic target and evaluates a calibrator's
members, so a member runs through the target's own protocol -- its
preparation, warm-up and record window -- and never another one.

* :class:`SteadyShear`: the cover at ``velocity_mm_s`` under an extra load
  ``load_dyn`` (a normal-load series is a list of them at several loads,
  :func:`load_series`): ``warmup_s`` discarded, then ``record_s`` recorded.
* :class:`VelocityStep`: ``v1 -> v2 -> v1`` (``v2 = 0``: slide-hold-slide):
  ``warmup_s`` at v1 (discarded), then a record of ``before_s`` at v1,
  ``step_s`` at v2 and ``after_s`` at v1 again.
* :class:`Ringdown`: the packing relaxed at the member's own constants
  (``relax_s`` with the settling drag ``relax_drag`` on every disk and on
  the cover, which makes the relaxation overdamped), the velocities set to
  0 and the cover given the upward velocity ``kick_cm_s``; then
  ``record_s`` recorded with no drag and no shear. The relaxation is part of
  the protocol so that a member whose K or Y differs from the packing's
  starts from its own equilibrium (its kick, not a re-equilibration,
  excites the mode); it is contracting, so derivatives go through it.

Every protocol has ``zero_springs`` (default False): the tangential
springs of the settled packing (pair and wall, ``State.hist`` and
``wall_hist``) set to 0 before it starts, as a code whose packing file
carries no contact history starts (LAMMPS's data file). It is part of the
preparation: on the quick's packings it moves the ringdown's mode from
54.2 / 106.3 Hz (springs kept) to 60.1 / 115.1 Hz (docs/performance.md
1.2), so a target made that way must be fitted that way.

Signals: ``[B, T]`` arrays per name (``time`` included), ``T`` records of
``record_every`` steps. Health: ``nbr_error [B]``, ``disp_ratio [B]``,
``overlap [B]`` (largest overlap / d) over the whole protocol.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.engine import system as S
from jaxgran.engine.batching import batch_sharding
from jaxgran.engine.windows import make_window
from jaxgran.model import params as P
from jaxgran.model.advance import Forward, records_multiple

__all__ = ["SteadyShear", "VelocityStep", "Ringdown", "load_series", "protocol_specs", "as_dict",
           "protocol_records",
           "member_params", "build_members",
           "make_protocol", "from_dict", "KINDS"]

SHEAR_SIGNALS = ("time", "cover_force_x", "cover_force_y", "cover_height")
RINGDOWN_SIGNALS = ("time", "cover_height", "cover_force_y")


def _flag(name, value):
    if not isinstance(value, (bool, np.bool_)):
        raise P.ParameterError(f"{name} must be true or false, got {value!r}")


def _positive(name, value, strict=True):
    ok = value > 0 if strict else value >= 0
    if not (isinstance(value, (int, float)) and math.isfinite(value) and ok):
        raise P.ParameterError(f"{name} must be {'>' if strict else '>='} 0, got {value!r}")


@dataclasses.dataclass(frozen=True)
class SteadyShear:
    """Steady shear at ``velocity_mm_s`` under the extra load ``load_dyn``
    (beside the cover's weight; ``cover_load``)."""
    velocity_mm_s: float
    load_dyn: float = 0.0
    warmup_s: float = 0.05
    record_s: float = 0.1
    zero_springs: bool = False
    kind = "steady"
    signals = SHEAR_SIGNALS

    def __post_init__(self):
        _positive("velocity_mm_s", self.velocity_mm_s)
        _positive("warmup_s", self.warmup_s, strict=False)
        _positive("record_s", self.record_s)
        _flag("zero_springs", self.zero_springs)

    def overrides(self) -> list:
        return [("cover_velocity", self.velocity_mm_s / 10.0), ("cover_load", self.load_dyn)]

    def phases(self):
        """``(discarded seconds, recorded seconds)``."""
        return self.warmup_s, self.record_s


@dataclasses.dataclass(frozen=True)
class VelocityStep:
    """``v1 -> v2 -> v1`` after a warm-up at v1; the record covers
    ``before_s`` at v1, the step (``step_s`` at v2) and ``after_s``."""
    v1_mm_s: float
    v2_mm_s: float
    load_dyn: float = 0.0
    warmup_s: float = 0.05
    before_s: float = 0.02
    step_s: float = 0.05
    after_s: float = 0.05
    zero_springs: bool = False
    kind = "velocity_step"
    signals = SHEAR_SIGNALS

    def __post_init__(self):
        _positive("v1_mm_s", self.v1_mm_s)
        _positive("v2_mm_s", self.v2_mm_s, strict=False)
        for n in ("warmup_s", "before_s", "after_s"):
            _positive(n, getattr(self, n), strict=False)
        _positive("step_s", self.step_s)
        _flag("zero_springs", self.zero_springs)

    def overrides(self) -> list:
        return [("cover_velocity", self.v1_mm_s / 10.0), ("cover_load", self.load_dyn),
                ("step_velocity", self.v2_mm_s / 10.0),
                ("step_start", self.warmup_s + self.before_s), ("step_duration", self.step_s)]

    def phases(self):
        return self.warmup_s, self.before_s + self.step_s + self.after_s


@dataclasses.dataclass(frozen=True)
class Ringdown:
    """A kick of the cover at rest and its ringdown (module docstring).
    ``lag_s``: the lag of the mode fit (analysis.ringdown) in seconds,
    taken as the nearest whole number of each record's samples. A time,
    not a count: the AR(2) fit's mode depends on the lag (beta by 16 %
    between lags of 0.73 and 1.7 ms, docs/calibration.md 14), and a count
    would make it depend on the sampling, i.e. on the step of the run."""
    kick_cm_s: float = 0.01
    relax_s: float = 0.03
    relax_drag: float = 1000.0
    record_s: float = 0.1
    load_dyn: float = 0.0
    lag_s: float = 1.7e-3
    zero_springs: bool = False
    kind = "ringdown"
    signals = RINGDOWN_SIGNALS

    def __post_init__(self):
        _positive("kick_cm_s", self.kick_cm_s)
        _positive("relax_s", self.relax_s, strict=False)
        _positive("relax_drag", self.relax_drag, strict=False)
        _positive("record_s", self.record_s)
        _positive("lag_s", self.lag_s)
        _flag("zero_springs", self.zero_springs)

    def lag_samples(self, record_dt: float) -> int:
        """The mode fit's lag in samples of spacing ``record_dt`` (>= 1)."""
        return max(1, int(round(self.lag_s / record_dt)))

    def overrides(self) -> list:
        return [("cover_velocity", 0.0), ("cover_load", self.load_dyn)]

    def phases(self):
        return self.relax_s, self.record_s

    def burn_params(self, p):
        """The relaxation's parameters (``windows.make_window``'s
        preparation): ``p`` with the drag ``relax_drag``."""
        return p.set(drag=jnp.asarray(self.relax_drag, p.drag.dtype))

    def start(self, stages, p, s):
        """The record's start after the relaxation: the velocities set to 0
        and the cover kicked."""
        z = jnp.zeros_like
        # z(...) + kick keeps cover_vy a per-member value under the batch's
        # shard_map (a bare constant is not, and the advance's loop refuses it).
        s = s.set(vel=z(s.vel), omega=z(s.omega), cover_vy=z(s.cover_vy) + self.kick_cm_s)
        # The dashpots see the kick at once: the forces of the kicked state,
        # not the ones before it (else the first half kick misses half a step
        # of damping, an error of order c dt / M).
        return stages.initial_forces(p, s)


KINDS = {c.kind: c for c in (SteadyShear, VelocityStep, Ringdown)}


def from_dict(d: dict):
    """A protocol from its ``dataclasses.asdict`` plus ``kind`` (the target
    files' form, docs/output.md); one line naming what is wrong."""
    d = dict(d)
    kind = d.pop("kind", None)
    if kind not in KINDS:
        raise P.ParameterError(f"protocol kind must be one of {', '.join(KINDS)}, got {kind!r}")
    cls = KINDS[kind]
    names = {f.name for f in dataclasses.fields(cls)}
    bad = sorted(set(d) - names)
    if bad:
        raise P.ParameterError(f"{kind} protocol has no field {bad[0]!r} (fields: "
                               f"{', '.join(sorted(names))})")
    return cls(**d)


def as_dict(protocol) -> dict:
    return dict(kind=protocol.kind, **dataclasses.asdict(protocol))


def load_series(velocity_mm_s: float, loads_dyn, **kw) -> list:
    """A normal-load series: steady shear at ``velocity_mm_s`` under each
    extra load of ``loads_dyn``."""
    return [SteadyShear(velocity_mm_s, load_dyn=float(f), **kw) for f in loads_dyn]


def protocol_specs(preset: str, protocol, n_members: int, *, overrides=(), dt=None) -> list:
    """The specs of ``n_members`` members that run ``protocol`` on
    ``preset`` with ``overrides`` (the constants); ``dt``: a common step
    (None: the preset's automatic one at these constants)."""
    ov = list(P.override_items(overrides)) + protocol.overrides()
    if dt is not None:
        ov.append(("dt", float(dt)))
    spec = S.make_spec(preset, ov)
    return [dict(spec) for _ in range(n_members)]


def member_params(params, values: list):
    """``params`` (batched, ``[B]`` leaves) with member ``i``'s constants
    ``values[i]`` (``{name: value}``; names absent keep the system's)."""
    names = sorted({k for v in values for k in v})
    cols = {}
    for k in names:
        old = np.asarray(getattr(params, k))
        cols[k] = np.array([v.get(k, old[i]) for i, v in enumerate(values)])
    return P.substitute(params, cols)


def build_members(preset: str, protocol, seeds, *, values=None, overrides=(), dt=None,
                  verbose: bool = False):
    """``(system, params)``: one member per entry of ``seeds`` running
    ``protocol`` on ``preset``, its packing settled at ``overrides`` (the
    preparation's constants; cached), and ``params`` the members' own
    constants ``values[i]`` substituted (None: the preparation's). A seed
    may repeat: members at other constants on the same packing."""
    from jaxgran.engine import packing
    specs = protocol_specs(preset, protocol, len(seeds), overrides=overrides, dt=dt)
    system = packing.build_from_specs(specs, list(seeds), verbose=verbose)
    params = system.params if values is None else member_params(system.params, values)
    return system, params


def _records(seconds, record_dt, mult):
    n = int(round(seconds / record_dt))
    return -(-n // mult) * mult


def protocol_records(protocol, record_dt: float, mult: int = 1) -> tuple:
    """``(n_pre, n_rec)``: the records of ``protocol``'s preparation (the
    warm-up, the ringdown's relaxation) and of its record at the record
    interval ``record_dt`` [s], each ``round(seconds / record_dt)`` rounded
    up to a multiple of ``mult`` (``records_multiple`` of the system's
    config): the counts :func:`make_protocol` runs, so that another code
    (benchmarks/lammps/in.protocol) runs the same steps."""
    pre_s, rec_s = protocol.phases()
    return _records(pre_s, record_dt, mult), _records(rec_s, record_dt, mult)


def make_protocol(system, protocol, *, policy=Forward()):
    """``run(params, state=None) -> (signals, health)``: ``protocol`` from
    the settled states of ``system`` (batched; ``state``: other states of
    the same shapes) with the members' parameters ``params``
    (``system.params`` or values substituted into it), jitted (module
    docstring): ``windows.make_window`` with the protocol's preparation
    (Ringdown's relaxation and kick) and the protocol's signals as its
    reduction. The record counts
    are fixed here from the system's record interval."""
    cfg = system.config
    if not system.batched:
        raise ValueError("make_protocol runs a batched system")
    mult = records_multiple(cfg)
    rec_dt = cfg.record_every * float(system.spec["dt"])
    n_pre, n_rec = protocol_records(protocol, rec_dt, mult)
    names = protocol.signals
    # Sharded over the devices as the driver's chunks and the sweeps'
    # windows are: on one device the fit's members ran at 0.41 of the
    # driver's speed on the same batch (benchmarks/members_speed.py).
    window = make_window(system, lambda p, sig: {k: sig[k] for k in names}, policy=policy,
                         preparation=protocol if hasattr(protocol, "start") else None,
                         sharding=batch_sharding(system.size))
    state0 = system.state
    zero = bool(protocol.zero_springs)

    @jax.jit
    def program(params, state):
        if zero:
            state = state.set(hist=jnp.zeros_like(state.hist),
                              wall_hist=jnp.zeros_like(state.wall_hist))
        _, sig, health = window(params, state, n_pre, n_rec)
        return sig, health

    def run(params, state=None):
        return program(params, state0 if state is None else state)
    run.n_records = n_rec
    run.record_dt = rec_dt
    return run
