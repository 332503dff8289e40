"""Parameters: the physical parameter pytree, static configuration, presets,
validation and the pre-run diagnostics.

Units are CGS throughout (cm, g, s; forces in dyn). The paper quotes lengths in
mm and velocities in mm/s; the command line converts (``--velocity`` is mm/s).

Two kinds of parameter:

* :class:`Params` -- every *physical* quantity, one scalar leaf each. A batch
  of systems stacks these leaves on a leading axis, so they can be vmapped
  over and differentiated (``jax.grad`` w.r.t. ``K`` and ``gamma``).
* :class:`Config` -- shapes and switches (number of disk slots, number of
  blades, rotation on/off, rebuild and record cadence, dtype). Changing one
  recompiles; it is never differentiated.

See ``docs/model.md`` for how each paper constant is read.
"""

from __future__ import annotations

import dataclasses as _dc
import math
import numbers
import os
from typing import Any

import jax.numpy as jnp
from jaxgran.model._jaxmd import dataclasses

from jaxgran.model.cell import n_walls, wall_capacity as _wall_bound
from jaxgran.model.health import MAX_OVERLAP

__all__ = [
    "Params", "Config", "PRESETS", "ParameterError", "preset", "apply_overrides",
    "validate", "diagnostics", "format_diagnostics", "PARAM_DOC",
]


class ParameterError(ValueError):
    """Bad user input. The message names the parameter and the allowed range."""


def check_positive(values: dict, what: str) -> None:
    """Refuse a value that is not > 0 and finite (the calibrators fit in
    log space), in one line that starts with ``what`` (e.g. "--init:")."""
    for k, v in values.items():
        if not (v > 0 and math.isfinite(v)):
            raise ParameterError(f"{what} {k} must be > 0 and finite (fitted in log space), "
                                 f"got {v:g}")


def check_velocity(v_mm_s, option: str = "--velocity"):
    """A cover velocity asked for in mm/s: >= 0 (the one check of every
    front end's velocities)."""
    if not v_mm_s >= 0:
        raise ParameterError(f"{option} must be >= 0 mm/s, got {v_mm_s}")


def check_seed(seed, option: str = "seed"):
    """A packing seed: an integer >= 0 (numpy's SeedSequence takes no
    other). The one check of every front end's seeds (``option`` names
    the argument in the message)."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ParameterError(f"{option} must be >= 0 (an integer packing seed), got {seed!r}")


@dataclasses.dataclass
class Params:
    """Physical parameters of one system (CGS). Every field is a scalar leaf.

    Attributes:
      L: cell length, periodic in x [cm].
      h: blade height, bottom plate and cover alike [cm].
      blade_thickness: blade thickness; a blade is a capsule (segment of this
        width with round ends); 0 gives a line segment [cm].
      d: nominal disk diameter [cm].
      disk_mass: mass of a disk of diameter d; a disk of diameter d_i has
        mass disk_mass (d_i/d)^2 [g].
      cover_mass: mass of the cover; its weight is cover_mass * gravity [g].
      cover_load: an extra downward force on the cover, beside its weight
        (a normal load that is not its mass; negative pulls it up) [dyn].
        The cover's vertical motion is M dv/dt = F_y - M g - cover_load, so
        the bed carries M g + cover_load at rest: with it, inertia (M) and
        load (M g + cover_load) are set apart.
      gravity: [cm/s^2].
      Y: "Young modulus" of Eq. (1): normal stiffness k_n = Y r_eff
        [g cm^-1 s^-2, i.e. dyn/cm per cm of r_eff].
      K: capillary spring constant of Eq. (4), f_cap = K r_eff max(|r|, d_ij)
        [g cm^-1 s^-2].
      gamma: dissipation coefficient of Eq. (1): damping force
        (gamma / r_eff) m_eff xi_dot [cm/s].
      mu: Coulomb friction coefficient [-].
      kt_ratio: tangential spring stiffness k_t / k_n [-].
      bond_rupture: capillary bond breaks when the gap reaches this fraction
        of the smaller diameter [-] (paper: 0.1).
      cover_velocity: imposed horizontal cover velocity [cm/s].
      dt: time step [s].
      drag: extra viscous drag on every disk, used only to settle packings
        [1/s]; 0 during shear.
      gravity_x: horizontal body acceleration of the disks (an inclined
        plane; 0 in the paper) [cm/s^2].
      ramp_time: start-up ramp of the cover velocity (linear from 0 to
        cover_velocity over this time, then exactly cover_velocity) [s];
        the velocity step's two changes take the same time.
      step_velocity: the cover velocity during the velocity step [cm/s]
        (0: slide-hold-slide).
      step_start: when the velocity step begins [s].
      step_duration: how long the velocity step lasts [s] (0: no step, a
        steady drive).
      load_step: a change of the extra load at ``load_step_start``, held to
        the end [dyn] (0: none; ``cover_load`` before, ``cover_load +
        load_step`` after).
      load_step_start: when the load step acts [s].
      k_drive: stiffness of the spring that pulls the cover horizontally
        from a point moving with the drive schedule [dyn/cm]; read only
        with ``Config.compliant_drive`` (the rigid drive imposes the
        cover's motion itself; ``jaxgran.model.drive.spring_force``).
      c_drive: the dashpot beside that spring [g/s] (0: none).

    The drive schedule (``jaxgran.model.drive``) is made of the last seven:
    horizontal velocity against time (start-up ramp, one velocity step and
    its return) and the extra load against time (one step); every value of
    it is a leaf, so that a batch can vary it and ``jax.grad`` reach it.
    """

    L: Any
    h: Any
    blade_thickness: Any
    d: Any
    disk_mass: Any
    cover_mass: Any
    cover_load: Any
    gravity: Any
    Y: Any
    K: Any
    gamma: Any
    mu: Any
    kt_ratio: Any
    bond_rupture: Any
    cover_velocity: Any
    dt: Any
    drag: Any
    gravity_x: Any
    ramp_time: Any
    step_velocity: Any
    step_start: Any
    step_duration: Any
    load_step: Any
    load_step_start: Any
    k_drive: Any
    c_drive: Any


PARAM_DOC = {
    "L": ("cm", "cell length (periodic in x)", (0.0, None)),
    "h": ("cm", "blade height", (0.0, None)),
    "blade_thickness": ("cm", "blade thickness (0 = line segment)", (0.0, None)),
    "d": ("cm", "disk diameter", (0.0, None)),
    "disk_mass": ("g", "mass of one disk", (0.0, None)),
    "cover_mass": ("g", "cover mass (weight = cover_mass*gravity)", (0.0, None)),
    "cover_load": ("dyn", "extra downward force on the cover (negative: upward)", (None, None)),
    "gravity": ("cm/s^2", "gravitational acceleration", (0.0, None)),
    "Y": ("g/(cm s^2)", "normal stiffness modulus, k_n = Y r_eff", (0.0, None)),
    "K": ("g/(cm s^2)", "capillary spring constant", (0.0, None)),
    "gamma": ("cm/s", "normal dissipation coefficient", (0.0, None)),
    "mu": ("-", "Coulomb friction coefficient", (0.0, None)),
    "kt_ratio": ("-", "tangential/normal stiffness k_t/k_n", (0.0, None)),
    "bond_rupture": ("-", "bond rupture gap / smaller diameter", (0.0, 1.0)),
    "cover_velocity": ("cm/s", "imposed cover velocity", (0.0, None)),
    "dt": ("s", "time step", (0.0, None)),
    "drag": ("1/s", "settling drag (0 while shearing)", (0.0, None)),
    "gravity_x": ("cm/s^2", "horizontal body acceleration (0 in the paper)", (None, None)),
    "ramp_time": ("s", "start-up ramp of the cover velocity", (0.0, None)),
    "step_velocity": ("cm/s", "cover velocity during the velocity step", (0.0, None)),
    "step_start": ("s", "start of the velocity step", (0.0, None)),
    "step_duration": ("s", "length of the velocity step (0 = steady drive)", (0.0, None)),
    "load_step": ("dyn", "change of the extra cover load at load_step_start", (None, None)),
    "load_step_start": ("s", "time of the load step", (0.0, None)),
    "k_drive": ("dyn/cm", "drive spring stiffness (compliant_drive)", (0.0, None)),
    "c_drive": ("g/s", "drive spring's dashpot (compliant_drive)", (0.0, None)),
}
# Parameters added after files and packings were written with the others:
# their value where a stored spec lacks them (``fill_defaults``); at these
# values they are left out of the packing cache's key (packing._settle_key).
PARAM_DEFAULTS = {"cover_load": 0.0, "step_velocity": 0.0, "step_start": 0.0,
                  "step_duration": 0.0, "load_step": 0.0, "load_step_start": 0.0,
                  "k_drive": 0.0, "c_drive": 0.0}
# The drive schedule's parameters (jaxgran.model.drive): a steady drive at
# their defaults.
SCHEDULE = ("step_velocity", "step_start", "step_duration", "load_step", "load_step_start")
# Strictly positive parameters (others may be zero).
_POSITIVE = {"L", "d", "disk_mass", "cover_mass", "Y", "dt", "bond_rupture"}


@dataclasses.dataclass
class Config:
    """Static configuration: shapes and switches (changing one recompiles).

    Attributes:
      n: number of disk slots (the padded N of a batch; real disks are masked).
      n_blades: blades on the bottom plate and on the cover (each).
      rotation: False -- Eq. (3) literally: tangential velocity from the centres
        only, no torques (paper presets). True -- contact-point velocity with
        rotational degrees of freedom (I = m r^2 / 2).
      rebuild_every: neighbour-list rebuild cadence in steps (fixed, so that a
        vmapped batch does not rebuild every step).
      record_every: steps per recorded sample (signals are window means of
        the forces, instantaneous for the rest).
      skin: neighbour-list skin [cm]; the list holds pairs within
        max(d_max + skin, d_max (1 + bond_rupture)) (``list_cutoff``). Must
        exceed twice the largest displacement between rebuilds (checked at
        every rebuild).
      dtype: "float32" or "float64".
      capacity: neighbour slots per disk (0 = decided at allocation).
      cell_list: use jax-md's cell list to build the neighbour list (else
        brute force O(N^2) on each rebuild).
      wall_capacity: disks per wall slot that the wall contacts are computed
        for (the disks within reach of that wall, listed at each rebuild;
        ``cell.wall_capacity``, a bound); 0 = every disk, every slot.
      rebuild_on_demand: rebuild the list before a step after which the path
        bound would reach ``neighbors.REBUILD_AT`` of skin/2 (LAMMPS' ``neigh_modify
        every 1 check yes``) instead of every ``rebuild_every`` steps. Chosen
        by ``system.assemble`` for automatic cadences where batches are
        mapped (CPU): under ``vmap`` the members' loops would run in
        lockstep, every member computing every member's rebuilds.
      half_step_dashpot: False (the presets) -- the normal dashpot sees the
        predicted full-step velocity ``v_n + dt a_n = 2 v_{n+1/2} - v_n``
        of the disks and of the cover, a second-order scheme (step.py's
        docstring). True -- it sees the half-step velocity ``v_{n+1/2}``,
        as LAMMPS does: with ``fix nve/sphere`` the force call of ``pair
        granular`` (and of ``fix wall/gran``) comes between the two half
        kicks and uses the velocities there, so its damping lags by dt/2 (a
        first-order error: the damping ratio shifts by ``c dt / 4``, the
        restitution of the heavily damped presets by tens of percent at 50
        steps per contact). It exists to run jaxgran as LAMMPS runs, for
        the cross-code comparisons (experiments/lammps_matched.py, variant
        half_step). The stability checks (``scheme_spectral_radius``)
        assume the predicted velocity, which is the stricter bound.
      cover_blade_wrap_reset: False (the presets) -- a disk keeps its
        cover-blade contact's tangential spring (wall slot
        ``cell.COVER_BLADE``) when it crosses the periodic boundary: one
        history per disk and wall slot. True -- the spring is set to 0 at
        the step whose drift wraps the disk across x = 0 or x = L, as in
        the LAMMPS deck ``in.shear``: each cover blade is a block region
        of its own, with copies at x and x + L, each a ``fix
        wall/gran/region`` with its own history, so a disk touching the
        blade that sits on the boundary passes, when LAMMPS wraps it, to
        the other copy, which has no history for it (measured there: seed
        10, 12 mm/s, a contact moved from one copy to the other between
        steps 420 and 440 and its x force jumped from -58 to +28 dyn). It
        exists for the cross-code comparisons (experiments/lammps_matched.py,
        variant wrap_reset); it is not physics.
      compliant_drive: False (the presets) -- the cover's horizontal motion
        is imposed (the drive schedule's, rigid). True -- the cover is a
        free body in x, pulled by a spring of stiffness ``k_drive`` (and a
        dashpot ``c_drive``) from a point that moves with the drive
        schedule: the loading system of a spring-slider
        (``jaxgran.model.drive.spring_force``).
    """

    n: int = dataclasses.static_field()
    n_blades: int = dataclasses.static_field()
    rotation: bool = dataclasses.static_field()
    rebuild_every: int = dataclasses.static_field()
    record_every: int = dataclasses.static_field()
    skin: float = dataclasses.static_field()
    dtype: str = dataclasses.static_field()
    capacity: int = dataclasses.static_field()
    cell_list: bool = dataclasses.static_field()
    wall_capacity: int = dataclasses.static_field(default=0)
    rebuild_on_demand: bool = dataclasses.static_field(default=False)
    half_step_dashpot: bool = dataclasses.static_field(default=False)
    cover_blade_wrap_reset: bool = dataclasses.static_field(default=False)
    compliant_drive: bool = dataclasses.static_field(default=False)


CONFIG_DOC = {
    "n_blades": ("-", "blades per plate", (1, None)),
    "rotation": ("bool", "rotational degrees of freedom (0/1)", None),
    "rebuild_every": ("steps", "neighbour-list rebuild cadence (0 = automatic: rebuild_cadence)",
                      (0, None)),
    "record_every": ("steps", "steps per recorded sample", (1, None)),
    "skin": ("cm", "neighbour-list skin", (0.0, None)),
    "dtype": ("", "float32 or float64", None),
    "capacity": ("-", "neighbour slots per disk (0 = auto)", (0, None)),
    "cell_list": ("bool", "cell-list neighbour build (0/1)", None),
    "half_step_dashpot": ("bool", "normal dashpot on the half-step velocity, as LAMMPS (0/1)",
                          None),
    "cover_blade_wrap_reset": ("bool", "a disk wrapped across x = 0 loses its cover-blade "
                               "spring, as LAMMPS's in.shear (0/1)", None),
    "compliant_drive": ("bool", "the cover pulled through a spring k_drive (0/1; 0: rigid)",
                        None),
}
# Switches added after files and packings were written without them: their
# value where a stored spec lacks them (``fill_defaults``), today's
# behaviour; at these values they are left out of the packing cache's key
# (packing._settle_key), as PARAM_DEFAULTS.
CONFIG_DEFAULTS = {"half_step_dashpot": False, "cover_blade_wrap_reset": False,
                   "compliant_drive": False}
_SWITCHES = ("rotation", "cell_list", "half_step_dashpot", "cover_blade_wrap_reset",
             "compliant_drive")

# ---------------------------------------------------------------------------
# Presets
# ---------------------------------------------------------------------------
# Section III of the paper, read as in docs/model.md: diameter 0.2 mm,
# mass 2.76e-3 g (as stated), cover 0.552 g = 200 disk masses.
_PAPER_COMMON = dict(
    blade_thickness=0.0, d=0.02, disk_mass=2.76e-3, cover_mass=0.552, cover_load=0.0,
    gravity=981.0, mu=0.5, kt_ratio=2.0 / 7.0, bond_rupture=0.1,
    cover_velocity=0.02, drag=0.0, gravity_x=0.0,
    # An impulsive start at 120 mm/s squeezes disks against the cover blades
    # by > 25% of d (the whole pile must be set in motion within one contact
    # time); a 10 ms ramp keeps start-up overlaps at the load's level.
    ramp_time=0.01,
)
# Literal constants: k_n = Y r_eff = 10.1 dyn/cm -- overlaps of hundreds of
# diameters under the load (degenerate; kept for the record).
_LITERAL = dict(Y=2020.0, K=41.4, gamma=0.7)
# Rescaled: Y and K multiplied by S (keeps K/Y, i.e. the cohesive overlap
# K d / Y = 2% of d), gamma by sqrt(S) (keeps the damping ratio, hence the
# restitution coefficient). S makes the overlap under the load about 1% of d.
RESCALE = 3.0e4
_RESCALED = dict(Y=2020.0 * RESCALE, K=41.4 * RESCALE, gamma=0.7 * math.sqrt(RESCALE))

_STIFF = dict(Y=_RESCALED["Y"] * 10.0, gamma=_RESCALED["gamma"] * math.sqrt(10.0))
# Reading C3: K is what the paper calls it and what its printed unit g/s^2
# is, a spring constant in dyn/cm, and the force is "the spring constant
# multiplied by the distance": f_cap = K |r_ij| (about K d = 0.83 dyn in
# contact, 0.31 disk weights). The code's form K_code r_eff max(|r_ij|, d)
# gives it for the paper's monodisperse disks with K_code = K / r_eff, r_eff
# = d / 4. docs/model.md, reading C3.
def _spring_K(d: float) -> float:
    return _LITERAL["K"] / (d / 4.0)


_SPRING = dict(K=_spring_K(0.02))
# Readings of issue 13, each on C3 (docs/model.md 2.1):
# * elastic pair contacts: the printed gamma and Y with the lengths of r_eff
#   in mm instead of cm make gamma / r_eff 10x smaller and omega_0 sqrt(10)x
#   larger, so the damping ratio 10^1.5 x smaller: 0.818 -> 0.0259, pair
#   restitution 0.011 -> 0.92 (gamma / 10^1.5 on the rescaled contacts);
_ELASTIC = dict(gamma=_RESCALED["gamma"] / 10.0 ** 1.5)
# * rolling: rotational degrees of freedom on (Eq. (3) without rotation is
#   the presets' reading T2);
_ROLLING = dict(rotation=True)
# * geometry G2: d = 0.4 mm (the stated mass is that of a disk of RADIUS 0.2
#   mm at the stated areal density, NOTES.md item 1), K as in C3 for that d,
#   the skin 0.2 d.
_G2 = dict(d=0.04, K=_spring_K(0.04), skin=0.2 * 0.04)

_BOX1 = dict(N=720, L=0.8, h=0.1)
_BOX2 = dict(N=1080, L=1.2, h=0.15)
# Blades: 4 per plate in both boxes (spacing 2h: box 2 is box 1 scaled by 1.5
# in L and h, at the same number of disks per unit length).
_CONF = dict(n_blades=4, rotation=False, rebuild_every=0, record_every=20,
             skin=0.2 * 0.02, dtype="float32", capacity=0, cell_list=True,
             half_step_dashpot=False, cover_blade_wrap_reset=False)

PRESETS: dict[str, dict] = {
    "paper-720": {**_PAPER_COMMON, **_RESCALED, **_BOX1, **_CONF},
    "paper-1080": {**_PAPER_COMMON, **_RESCALED, **_BOX2, **_CONF},
    # Weak-cohesion reading: rescaled contacts, the paper's literal K, so the
    # capillary force / disk weight keeps the paper's value 1.5e-3 (instead of
    # keeping K/Y, which makes it 46).  See docs/model.md, reading C2.
    "paper-720-weak": {**_PAPER_COMMON, **_RESCALED, **_BOX1, **_CONF, "K": _LITERAL["K"]},
    "paper-1080-weak": {**_PAPER_COMMON, **_RESCALED, **_BOX2, **_CONF, "K": _LITERAL["K"]},
    # Strong-cohesion reading on harder disks: C1's capillary force (K kept,
    # 46 disk weights) with Y x 10 and gamma x sqrt(10) (restitution kept);
    # K/Y drops to 0.2 % of d.  C1 itself stops on overlaps > 25 % of d at the
    # fast rates (docs/reproduction.md, experiments/stiffness_check.py).
    "paper-720-stiff": {**_PAPER_COMMON, **_RESCALED, **_BOX1, **_CONF, **_STIFF},
    "paper-1080-stiff": {**_PAPER_COMMON, **_RESCALED, **_BOX2, **_CONF, **_STIFF},
    # The default (reading C3): rescaled contacts, K a spring constant.
    "paper-720-spring": {**_PAPER_COMMON, **_RESCALED, **_BOX1, **_CONF, **_SPRING},
    "paper-1080-spring": {**_PAPER_COMMON, **_RESCALED, **_BOX2, **_CONF, **_SPRING},
    "paper-720-elastic": {**_PAPER_COMMON, **_RESCALED, **_BOX1, **_CONF, **_SPRING, **_ELASTIC},
    "paper-1080-elastic": {**_PAPER_COMMON, **_RESCALED, **_BOX2, **_CONF, **_SPRING, **_ELASTIC},
    "paper-720-rolling": {**_PAPER_COMMON, **_RESCALED, **_BOX1, **_CONF, **_SPRING, **_ROLLING},
    "paper-1080-rolling": {**_PAPER_COMMON, **_RESCALED, **_BOX2, **_CONF, **_SPRING, **_ROLLING},
    "paper-720-g2": {**_PAPER_COMMON, **_RESCALED, **_BOX1, **_CONF, **_G2},
    "paper-1080-g2": {**_PAPER_COMMON, **_RESCALED, **_BOX2, **_CONF, **_G2},
    "paper-720-literal": {**_PAPER_COMMON, **_LITERAL, **_BOX1, **_CONF},
    "paper-1080-literal": {**_PAPER_COMMON, **_LITERAL, **_BOX2, **_CONF},
    # A small cell for tests and quick looks: same material as paper-720.
    "small": {**_PAPER_COMMON, **_RESCALED, **_CONF, "N": 200, "L": 0.4,
              "h": 0.04, "n_blades": 2, "ramp_time": 0.0},
}
# The default preset, and both boxes, under the default reading (C3,
# docs/model.md): they run every rate of the paper, 0.2 to 120 mm/s, in both
# boxes (experiments/default_range.py); C1 (paper-720, paper-1080) does not.
DEFAULT_PRESET = "paper-720-spring"
DEFAULT_PRESETS = ("paper-720-spring", "paper-1080-spring")
PRESET_DOC = {
    "paper-720-spring": "box 1 (N=720, L=8 mm, h=1 mm), rescaled stiffness, K a spring "
                        "constant in dyn/cm (capillary force / weight 0.31; reading C3, the default)",
    "paper-1080-spring": "box 2 (N=1080, L=12 mm, h=1.5 mm), as paper-720-spring (reading C3, "
                         "the default)",
    "paper-720": "box 1, rescaled stiffness, K/Y kept (capillary force / weight 46; reading C1: "
                 "stops on overlaps from 8 mm/s)",
    "paper-1080": "box 2, rescaled stiffness, K/Y kept (capillary force / weight 46; reading C1: "
                  "stops on overlaps from 4 mm/s)",
    "paper-720-weak": "paper-720 with the literal K = 41.4 (capillary force / weight 1.5e-3)",
    "paper-1080-weak": "paper-1080 with the literal K = 41.4 (capillary force / weight 1.5e-3)",
    "paper-720-stiff": "paper-720 with Y x 10, gamma x sqrt(10), same K (capillary force 46 weights)",
    "paper-1080-stiff": "paper-1080 with Y x 10, gamma x sqrt(10), same K (capillary force 46 weights)",
    "paper-720-elastic": "paper-720-spring with gamma / 10^1.5 (pair restitution 0.92: lengths of "
                         "r_eff in mm)",
    "paper-1080-elastic": "paper-1080-spring with gamma / 10^1.5 (pair restitution 0.92)",
    "paper-720-rolling": "paper-720-spring with rotation on",
    "paper-1080-rolling": "paper-1080-spring with rotation on",
    "paper-720-g2": "paper-720-spring with d = 0.4 mm (geometry G2: the stated mass is a disk of "
                    "radius 0.2 mm), K for that d",
    "paper-1080-g2": "paper-1080-spring with d = 0.4 mm (geometry G2)",
    "paper-720-literal": "box 1 with the paper's literal Y, K, gamma (degenerate)",
    "paper-1080-literal": "box 2 with the paper's literal Y, K, gamma (degenerate)",
    "small": "200 disks, L=4 mm, h=0.4 mm, 2 blades; paper-720 material, no start-up ramp",
}

STEPS_PER_CONTACT = 50


def preset(name: str) -> dict:
    """A copy of a preset as a flat dict (N, Params fields, Config fields).

    ``dt`` is filled in from the contact duration (STEPS_PER_CONTACT steps per
    shortest contact) unless the preset or an override sets it.
    """
    if name not in PRESETS:
        raise ParameterError(
            f"unknown preset {name!r}; allowed: {', '.join(sorted(PRESETS))}")
    return dict(PRESETS[name])


def _parse_value(name: str, text: str):
    if name == "dtype":
        if text not in ("float32", "float64"):
            raise ParameterError(f"dtype must be float32 or float64, got {text!r}")
        return text
    if name in _SWITCHES:
        t = text.strip().lower()
        if t in ("1", "true", "yes", "on"):
            return True
        if t in ("0", "false", "no", "off"):
            return False
        raise ParameterError(f"{name} must be 0/1 or true/false, got {text!r}")
    if name in ("N", "n_blades", "rebuild_every", "record_every", "capacity"):
        try:
            v = float(text)
        except ValueError:
            raise ParameterError(f"{name} must be an integer, got {text!r}") from None
        if v != int(v):
            raise ParameterError(f"{name} must be an integer, got {text!r}")
        return int(v)
    try:
        return float(text)
    except ValueError:
        raise ParameterError(f"{name} must be a number, got {text!r}") from None


def known_names() -> list[str]:
    """Every name ``--set`` accepts: N, the physical parameters and the configuration."""
    return ["N"] + list(PARAM_DOC) + list(CONFIG_DOC)


def override_items(overrides) -> list:
    """The overrides as a list of ``NAME=VALUE`` strings and ``(name, value)``
    pairs, from any form the API takes: None, a dict ``{name: value}``, one
    ``NAME=VALUE`` string, or a sequence of strings and pairs. Every entry
    point normalises through here so a form accepted by one is accepted by
    all (``list(a_dict)`` would keep only the names)."""
    if overrides is None:
        return []
    if isinstance(overrides, dict):
        return list(overrides.items())
    if isinstance(overrides, str):
        return [overrides]
    try:
        return list(overrides)
    except TypeError:
        raise ParameterError(f"overrides must be a dict, NAME=VALUE strings or (name, value) "
                             f"pairs, got {type(overrides).__name__}") from None


def apply_overrides(spec: dict, overrides) -> dict:
    """Apply overrides (any form of :func:`override_items`) to a flat preset dict."""
    spec = dict(spec)
    for item in override_items(overrides):
        if isinstance(item, str):
            if "=" not in item or item.startswith("="):
                raise ParameterError(
                    f"malformed --set {item!r}: expected NAME=VALUE, e.g. K=1e5")
            name, text = item.split("=", 1)
            name = name.strip()
            if name not in known_names():
                raise ParameterError(
                    f"unknown parameter {name!r}; allowed: {', '.join(known_names())}")
            spec[name] = _parse_value(name, text.strip())
        else:
            try:
                name, value = item
            except (TypeError, ValueError):
                raise ParameterError(f"malformed override {item!r}: expected 'NAME=VALUE' or "
                                     "(name, value), e.g. ('K', 1e5)") from None
            if name not in known_names():
                raise ParameterError(
                    f"unknown parameter {name!r}; allowed: {', '.join(known_names())}")
            spec[name] = value
    return spec


# ---------------------------------------------------------------------------
# Contact time scales (closed forms of the linear spring-dashpot)
# ---------------------------------------------------------------------------

def spring_dashpot(k: float, c_rate: float, m_eff: float) -> dict:
    """Closed forms for m x'' + m c x' + k x = 0 during a contact.

    Returns omega0, damping ratio zeta, contact duration t_c (time for the
    overlap to return to zero) and the normal restitution coefficient e.
    For zeta >= 1 the contact never ends by rebound (e = 0, t_c = inf).
    """
    w0 = math.sqrt(k / m_eff)
    zeta = c_rate / (2.0 * w0)
    if zeta >= 1.0:
        return dict(omega0=w0, zeta=zeta, t_contact=math.inf, restitution=0.0)
    wd = w0 * math.sqrt(1.0 - zeta * zeta)
    return dict(omega0=w0, zeta=zeta, t_contact=math.pi / wd,
                restitution=math.exp(-zeta * w0 * math.pi / wd))


def contact_scales(spec: dict) -> dict:
    """Pair and wall contact scales of equal disks of diameter d."""
    r = spec["d"] / 2.0
    m = spec["disk_mass"]
    pair = spring_dashpot(spec["Y"] * r / 2.0, spec["gamma"] / (r / 2.0), m / 2.0)
    wall = spring_dashpot(spec["Y"] * r, spec["gamma"] / r, m)
    return dict(pair=pair, wall=wall)


# Largest eigenvalue, in units of one contact's k/m and c/m, of the
# stiffness and damping matrices of a network of equal disks with at most
# MAX_CONTACTS contacts per disk.  Block Gershgorin: the diagonal block of a
# disk, sum_j n_j n_j^T, has norm <= z and each of its z off-diagonal blocks
# norm 1, so every eigenvalue is <= 2 z (walls only add to the diagonal and
# count among the z contacts). 2 z = 12 bounds every packing; the close-packed
# triangular lattice reaches 6 (tests/test_contact_laws.py computes it).
# auto_dt stays below the bound (stable for any packing); validate refuses a
# dt above the lattice's limit (certain to explode in a dense packing).
MAX_CONTACTS = 6
COLLECTIVE_FACTOR = 2.0 * MAX_CONTACTS
LATTICE_FACTOR = 6.0


def scheme_spectral_radius(a: float, x: float) -> float:
    """Spectral radius of one step of the integrator (step.integrate) on the
    mode x'' = -w^2 x - c u, with ``a = (w dt)^2`` and ``x = c dt``.

    The step is velocity Verlet whose dashpot ``u`` is the predicted velocity
    2 v_{n+1/2} - v_n (step.py): stable for ``c dt < 1`` at a = 0 (the
    half-step velocity of LAMMPS would allow 2), ``a < 4`` at x = 0.
    """
    import numpy as _np
    M = _np.zeros((3, 3))
    for i, (X, V, A) in enumerate(_np.eye(3)):
        vh = V + 0.5 * A
        X1 = X + vh
        A1 = -a * X1 - x * (2.0 * vh - V)
        M[:, i] = (X1, vh + 0.5 * A1, A1)
    return float(max(abs(_np.linalg.eigvals(M))))


def stability_limit(spec: dict, factor: float = COLLECTIVE_FACTOR) -> float:
    """Largest stable dt for a disk network whose worst mode has ``factor``
    times one contact's stiffness and damping per disk mass.

    One contact between equal disks has ``k = Y r_eff`` (r_eff = r/2) and
    damping coefficient ``c = gamma m_eff / r_eff = gamma m / r``, so per
    disk mass ``k/m = Y r / (2 m)`` and ``c/m = gamma / r`` (a wall contact,
    r_eff = r, m_eff = m, has twice the stiffness and the same c/m). The
    limit is found by bisection on :func:`scheme_spectral_radius`.

    Why collective: the single-contact limit passes gamma = 300 on the small
    cell at the preset dt, yet a packed disk has up to six overdamped contacts
    and that packing exploded while settling (issue 11).
    """
    r = spec["d"] / 2.0
    m = spec["disk_mass"]
    w2 = factor * spec["Y"] * r / m          # wall stiffness (2x the pair's)
    c = factor * spec["gamma"] / r

    def stable(dt):
        return scheme_spectral_radius(w2 * dt * dt, c * dt) <= 1.0 + 1e-12
    hi = 2.0 / math.sqrt(w2) if w2 > 0 else 1.0
    if c > 0:
        hi = min(hi, 1.0 / c)
    lo = 0.0
    while stable(hi):                        # the bounds above are not strict
        lo, hi = hi, 2.0 * hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


# auto_dt stays this far below the collective limit.
STABILITY_SAFETY = 0.8


def auto_dt(spec: dict) -> float:
    """STEPS_PER_CONTACT steps per shortest contact, or less where the
    collective stability limit (:func:`stability_limit`) requires it."""
    sc = contact_scales(spec)
    # Undamped period bounds the step when a contact is overdamped.
    t = min(min(s["t_contact"], math.pi / s["omega0"]) for s in sc.values())
    return min(t / STEPS_PER_CONTACT, STABILITY_SAFETY * stability_limit(spec))


def finalize(spec: dict, *, allow_sparse: bool = False) -> dict:
    """Fill derived defaults (dt) and validate.

    ``allow_sparse`` skips the check that N fills the cell (for unit tests
    with a handful of disks).
    """
    spec = fill_defaults(dict(spec))
    if spec.get("dt") is None:
        _check_ranges(spec, skip=("dt",))
        spec["dt"] = auto_dt(spec)
    validate(spec, allow_sparse=allow_sparse)
    return spec


def interaction_range(spec: dict) -> float:
    """Largest centre distance at which two disks interact (bond rupture)."""
    return spec["d"] * (1.0 + spec["bond_rupture"])


def list_cutoff(spec: dict) -> float:
    """Neighbour-list cutoff: max(d + skin, d (1 + bond_rupture)) (d: largest diameter).

    Enough for both kinds of partner, given that no disk moves more than
    skin/2 between rebuilds (checked at every rebuild):

    * contact: a pair farther than d + skin at a rebuild cannot close the
      gap before the next one (relative displacement <= skin);
    * bond: a bond forms only at contact and breaks at d (1 + bond_rupture),
      so a bonded pair is always within that distance at a rebuild, hence
      listed, and stays listed until the next rebuild.

    (Earlier versions used d (1 + bond_rupture) + skin: a larger list, 1.3 d
    instead of 1.2 d for the presets, with no pair more.)
    """
    # The 1e-4 margin on the bond term is above float32 rounding of the
    # fractional coordinates the list is built in (1e-6 was not: a bonded
    # pair 5e-7 d inside its rupture gap could be left out of the list).
    return max(spec["d"] + spec["skin"], interaction_range(spec) * (1.0 + 1e-4))


def pile_height(spec: dict, packing_fraction: float = 0.82) -> float:
    """Expected height of the settled pile [cm] (disk area / fraction / L)."""
    area = spec["N"] * math.pi * (spec["d"] / 2.0) ** 2
    return area / (packing_fraction * spec["L"])


def _check_ranges(spec: dict, skip=()) -> None:
    for name, (unit, _, rng) in PARAM_DOC.items():
        if name in skip:
            continue
        v = spec.get(name)
        if v is None:
            raise ParameterError(f"parameter {name} is missing")
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ParameterError(f"{name} must be a number, got {v!r}") from None
        if not math.isfinite(v):
            raise ParameterError(f"{name} must be finite, got {v}")
        lo, hi = rng
        if lo is None:
            continue
        if name in _POSITIVE and v <= lo:
            raise ParameterError(f"{name} must be > {lo} {unit}, got {v}")
        if v < lo:
            raise ParameterError(f"{name} must be >= {lo} {unit}, got {v}")
        if hi is not None and v >= hi:
            raise ParameterError(f"{name} must be < {hi} {unit}, got {v}")


def fill_defaults(spec: dict) -> dict:
    """``spec`` with the entries of PARAM_DEFAULTS and CONFIG_DEFAULTS that
    it lacks (a spec stored before they existed) set to their defaults, in
    place."""
    for k, v in {**PARAM_DEFAULTS, **CONFIG_DEFAULTS}.items():
        spec.setdefault(k, v)
    return spec


def cover_weight(spec: dict) -> float:
    """What the bed carries of the cover at rest: its weight plus the extra
    load, ``cover_mass * gravity + cover_load`` [dyn]."""
    return spec["cover_mass"] * spec["gravity"] + spec.get("cover_load", 0.0)


# The compliant drive's spring and dashpot on the cover's mass, resolved by
# the step: at least DRIVE_STEPS_PER_PERIOD steps per period of the spring
# (Verlet's frequency error (w dt)^2 / 24 = 0.4 % there), and a dashpot whose
# explicit, half-step form stays within DRIVE_DASHPOT_DT of c dt / M.
DRIVE_STEPS_PER_PERIOD = 20
DRIVE_DASHPOT_DT = 0.2


def _check_drive_spring(spec: dict) -> None:
    M, dt = spec["cover_mass"], spec["dt"]
    k_max = M * (2.0 * math.pi / (DRIVE_STEPS_PER_PERIOD * dt)) ** 2
    if spec["k_drive"] > k_max:
        raise ParameterError(
            f"k_drive must be <= {k_max:.4g} dyn/cm for cover_mass = {M:.4g} g and dt = "
            f"{dt:.4g} s, got {spec['k_drive']:.4g}: the drive spring's period 2 pi sqrt(M / "
            f"k) must span at least {DRIVE_STEPS_PER_PERIOD} steps")
    c_max = DRIVE_DASHPOT_DT * M / dt
    if spec["c_drive"] > c_max:
        raise ParameterError(
            f"c_drive must be <= {c_max:.4g} g/s for cover_mass = {M:.4g} g and dt = {dt:.4g} "
            f"s, got {spec['c_drive']:.4g}: the explicit dashpot needs c dt / M <= "
            f"{DRIVE_DASHPOT_DT}")


def validate(spec: dict, *, allow_sparse: bool = False) -> None:
    """Raise ParameterError naming the parameter and the allowed range."""
    fill_defaults(spec)
    _check_ranges(spec)
    if cover_weight(spec) < 0:
        raise ParameterError(
            f"cover_load must be >= -cover_mass*gravity = {-spec['cover_mass'] * spec['gravity']:.6g}"
            f" dyn (the cover would lift off the bed), got {spec['cover_load']}")
    if cover_weight(spec) + spec["load_step"] < 0:
        raise ParameterError(
            f"load_step must be >= -(cover_mass*gravity + cover_load) = {-cover_weight(spec):.6g}"
            f" dyn (the cover would lift off the bed), got {spec['load_step']}")
    n = spec.get("N")
    if not isinstance(n, int) or n < 2:
        raise ParameterError(f"N must be an integer >= 2, got {n!r}")
    for name in ("n_blades", "record_every"):
        if not isinstance(spec[name], int) or spec[name] < 1:
            raise ParameterError(f"{name} must be an integer >= 1, got {spec[name]!r}")
    if not isinstance(spec["rebuild_every"], int) or spec["rebuild_every"] < 0:
        raise ParameterError("rebuild_every must be an integer >= 1, or 0 (automatic), got "
                             f"{spec['rebuild_every']!r}")
    if spec["skin"] <= 0:
        raise ParameterError(f"skin must be > 0 cm, got {spec['skin']}")
    if spec["dtype"] not in ("float32", "float64"):
        raise ParameterError(f"dtype must be float32 or float64, got {spec['dtype']!r}")
    for name in CONFIG_DEFAULTS:
        if spec[name] not in (0, 1):
            raise ParameterError(f"{name} must be 0/1 or true/false, got {spec[name]!r}")
    d, L, h = spec["d"], spec["L"], spec["h"]
    rc = list_cutoff(spec)
    if L < 3.0 * rc:
        raise ParameterError(
            f"L must be >= {3 * rc:.4g} cm (three neighbour cutoffs), got {L}")
    spacing = L / spec["n_blades"]
    if spacing < 2.0 * d + spec["blade_thickness"]:
        raise ParameterError(
            f"n_blades must be <= {int(L / (2 * d + spec['blade_thickness']))} "
            f"for L={L} cm (blade spacing >= 2 d), got {spec['n_blades']}")
    hmin = 2.0 * h + 2.0 * d
    ph = pile_height(spec)
    if ph < hmin and not allow_sparse:
        nmin = int(math.ceil(spec["N"] * hmin / ph))
        raise ParameterError(
            f"N={spec['N']} does not fill the cell: the pile must be taller than "
            f"both blade rows (2 h + 2 d = {hmin:.4g} cm); N must be >= {nmin} "
            f"for L={L} cm, h={h} cm")
    # Explicit stability of the stiffest collective mode (stability_limit).
    limit = stability_limit(spec, LATTICE_FACTOR)
    if spec["dt"] > limit:
        raise ParameterError(
            f"dt must be < {limit:.4g} s for Y = {spec['Y']:.4g}, gamma = {spec['gamma']:.4g}, "
            f"got {spec['dt']}: a close-packed disk has {MAX_CONTACTS} damped contacts, and the "
            "explicit step would explode on their collective mode (leave dt unset to get a "
            "stable one)")
    if spec["compliant_drive"]:
        _check_drive_spring(spec)
    step = blade_step(spec)
    if step > MAX_OVERLAP:
        v_max = MAX_OVERLAP * d / spec["dt"]
        name = "cover_velocity" if spec["cover_velocity"] >= top_velocity(spec) else "step_velocity"
        raise ParameterError(
            f"{name} must be <= {v_max:.4g} cm/s (--velocity <= {10 * v_max:.4g} mm/s) "
            f"for dt = {spec['dt']:.4g} s and d = {d:.4g} cm, got {spec[name]:.4g} "
            f"cm/s: a blade would move {step:.3g} d in one time step, past the overlap of "
            f"{MAX_OVERLAP} d at which a run stops (a smaller dt allows a faster cover)")
    need, have = memory_estimate(spec), machine_memory()
    if have is not None and need > have:
        per_disk = need / spec["N"]
        raise ParameterError(
            f"N={spec['N']} needs at least {need / 2**30:.4g} GiB for the state and neighbour "
            f"list of its run (estimated {per_disk:.0f} bytes per disk), more than this "
            f"machine's memory ({have / 2**30:.4g} GiB); N must be <= {int(have // per_disk)}")
    rb = rebuild_cadence([spec])
    if rb % spec["record_every"] and spec["record_every"] % rb:
        raise ParameterError(
            "record_every must divide rebuild_every or be a multiple of it; got "
            f"record_every={spec['record_every']}, rebuild_every={rb}"
            + (" (automatic)" if not spec["rebuild_every"] else ""))


def blade_step(spec: dict) -> float:
    """How far a blade moves in one time step at the cover's velocity, in
    units of d: the overlap it can make with a disk at rest in one step
    (validate refuses more than the run's overlap bound, MAX_OVERLAP);
    the fastest velocity of the drive schedule (:func:`top_velocity`)."""
    return top_velocity(spec) * spec["dt"] / spec["d"]


def top_velocity(spec: dict) -> float:
    """The fastest horizontal cover velocity of the drive schedule [cm/s]:
    ``cover_velocity``, or ``step_velocity`` when a velocity step is on."""
    v = spec["cover_velocity"]
    if spec.get("step_duration", 0.0) > 0:
        v = max(v, spec.get("step_velocity", 0.0))
    return v


def memory_estimate(spec: dict) -> int:
    """A lower bound on the memory a run of ``spec`` holds [bytes]: its
    state and neighbour list (step.State) twice, as a compiled chunk's input
    and its result (the runner does not donate the input). Per disk: 18 + m
    floats (positions, velocities, forces, ..., the wall and m contact
    histories), m int32 neighbour indices and m + 1 flags, with m the
    neighbour capacity: ``capacity``, else MAX_CONTACTS (the contacts of a
    close-packed disk; the list allocates more)."""
    m = int(spec.get("capacity") or 0) or MAX_CONTACTS
    f = 8 if spec.get("dtype") == "float64" else 4
    per_disk = (14 + n_walls(int(spec["n_blades"])) + m) * f + 4 * m + m + 1
    return 2 * per_disk * int(spec["N"])


def machine_memory() -> int | None:
    """This machine's physical memory [bytes], or None where the system
    does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def diagnostics(spec: dict) -> dict:
    """The numbers a DEM user checks before trusting a run (equal disks)."""
    sc = contact_scales(spec)
    d, r, m, g = spec["d"], spec["d"] / 2.0, spec["disk_mass"], spec["gravity"]
    kn_pair = spec["Y"] * r / 2.0
    # Load on the lowest contact of one column of width d: the cover's weight
    # shared by L/d columns plus the weight of the column's disks (a vertical
    # force chain; oblique contacts carry less).
    n_col = spec["L"] / d
    load = cover_weight(spec) / n_col + spec["N"] / n_col * m * g
    t_c = min(s["t_contact"] for s in sc.values())
    f_cap = spec["K"] * (r / 2.0) * d
    # A disk hit by a cover blade at the cover speed (undamped upper bound).
    impact = top_velocity(spec) * math.sqrt(m / (spec["Y"] * r)) / d
    return dict(
        dt=spec["dt"],
        t_contact_pair=sc["pair"]["t_contact"],
        t_contact_wall=sc["wall"]["t_contact"],
        steps_per_contact=t_c / spec["dt"],
        restitution_pair=sc["pair"]["restitution"],
        restitution_wall=sc["wall"]["restitution"],
        damping_ratio_pair=sc["pair"]["zeta"],
        kn_pair=kn_pair,
        kt_pair=spec["kt_ratio"] * kn_pair,
        overlap_weight=m * g / kn_pair / d,
        overlap_load=load / kn_pair / d,
        overlap_impact=impact,
        load_per_column=load,
        bond_force=f_cap,
        bond_to_weight=f_cap / (m * g),
        cohesive_overlap=f_cap / kn_pair / d,
        cover_weight_over_disk=cover_weight(spec) / (m * g),
    )


def format_diagnostics(spec: dict) -> tuple[str, list[str]]:
    """Human-readable diagnostics and a list of warnings."""
    q = diagnostics(spec)
    lines = [
        f"  time step                  dt = {q['dt']:.4g} s",
        f"  contact duration      pair {q['t_contact_pair']:.4g} s, wall {q['t_contact_wall']:.4g} s",
        f"  steps per contact          {q['steps_per_contact']:.1f} (>= 30 wanted)",
        f"  restitution (from gamma)   pair {q['restitution_pair']:.3f}, wall {q['restitution_wall']:.3f}"
        f" (damping ratio {q['damping_ratio_pair']:.3f})",
        f"  stiffness                  k_n = {q['kn_pair']:.4g} dyn/cm, k_t = {q['kt_pair']:.4g} dyn/cm",
        f"  overlap, one disk weight   {100 * q['overlap_weight']:.3g} % of d",
        f"  overlap under the load     {100 * q['overlap_load']:.3g} % of d "
        f"(column load {q['load_per_column']:.3g} dyn; warn above 2 %)",
        f"  overlap, blade impact at v {100 * q['overlap_impact']:.3g} % of d "
        f"(v sqrt(m/k_wall); warn above 2 %)",
        f"  capillary force / weight   {q['bond_to_weight']:.3g} "
        f"(f_cap = {q['bond_force']:.3g} dyn; cohesive overlap {100 * q['cohesive_overlap']:.3g} % of d)",
    ]
    warns = []
    if q["steps_per_contact"] < 30:
        warns.append(f"only {q['steps_per_contact']:.1f} steps per contact (< 30): lower dt")
    if q["overlap_load"] > 0.02:
        warns.append(
            f"overlap under the load is {100 * q['overlap_load']:.3g} % of d (> 2 %): "
            "contacts too soft for this load; results are not those of hard disks")
    if q["overlap_impact"] > 0.02:
        warns.append(
            f"a blade hitting a disk at the cover speed overlaps it by {100 * q['overlap_impact']:.3g} % "
            "of d (> 2 %): contacts too soft for this velocity; jammed disks can overlap far more")
    return "\n".join(lines), warns


def split(spec: dict) -> tuple[Params, Config]:
    """Flat spec -> (Params with Python floats, Config)."""
    dtype = spec["dtype"]
    spec = fill_defaults(dict(spec))
    p = Params(**{k: float(spec[k]) for k in PARAM_DOC})
    c = Config(n=int(spec["N"]), n_blades=int(spec["n_blades"]),
               rotation=bool(spec["rotation"]), rebuild_every=rebuild_cadence([spec]),
               record_every=int(spec["record_every"]), skin=float(spec["skin"]),
               dtype=dtype, capacity=int(spec["capacity"]), cell_list=bool(spec["cell_list"]),
               wall_capacity=wall_capacity(spec),
               half_step_dashpot=bool(spec["half_step_dashpot"]),
               cover_blade_wrap_reset=bool(spec["cover_blade_wrap_reset"]),
               compliant_drive=bool(spec["compliant_drive"]))
    return p, c


# The automatic cadences, slowest first, and the margin on the speed scale.
# At most record_every (20) of the presets: a slower cadence would make the
# run lengths multiples of two records (advance.records_multiple).
AUTO_CADENCES = (20, 10)
AUTO_SAFETY = 2.0


def automatic_cadence(specs: list) -> bool:
    """No spec sets ``rebuild_every`` (0: automatic): the rebuild policy is
    jaxgran's to choose (on demand or ``rebuild_cadence``)."""
    return all(int(sp["rebuild_every"]) == 0 for sp in specs)


def rebuild_cadence(specs: list) -> int:
    r"""Steps between neighbour-list rebuilds for a batch of specs.

    A spec's ``rebuild_every`` if set (> 0; the batch shares it). With 0
    (automatic, the presets' default) the list is rebuilt on demand where
    batches are mapped (``Config.rebuild_on_demand``, CPU) and this cadence
    serves only under vmap: the slowest cadence of
    AUTO_CADENCES, common to the batch, at which every disk of every
    system could move at twice a speed scale and still stay within half the
    skin between rebuilds,

    .. math::  2\,v\,n_{rb}\,\Delta t \le \mathrm{skin}/2, \qquad
               v = \max(v_{cover}, \sqrt{g d}),

    or the fastest (10 steps) if none does (sqrt(g d): the speed of a disk
    falling its own diameter, the scale of rattlers and avalanches; measured
    on paper-720, 8 mm/s, 40 steps: largest path 0.52 skin/2; 120 mm/s, 20
    steps: 1.15, hence the factor 2). Cadences slower than record_every are
    not chosen (they would constrain the run lengths). It is a choice, not a guarantee: the
    driver checks the path bound at every rebuild as before, and an
    automatic cadence that fails it is halved and the chunk redone
    (runner.Runner.chunk).
    """
    fixed = {int(sp["rebuild_every"]) for sp in specs if int(sp["rebuild_every"]) > 0}
    if fixed:
        return min(fixed)
    best = AUTO_CADENCES[-1]
    for rb in AUTO_CADENCES:
        if any(rb > sp["record_every"] for sp in specs):
            continue
        if all(AUTO_SAFETY * max(top_velocity(sp), math.sqrt(sp["gravity"] * sp["d"]))
               * rb * sp["dt"] <= 0.5 * sp["skin"] for sp in specs):
            best = rb
            break
    return best


def wall_capacity(spec: dict) -> int:
    """``Config.wall_capacity`` of a spec: the bound of ``cell.wall_capacity``
    at the run's overlap limit, at most N."""
    return min(int(spec["N"]), _wall_bound(L=spec["L"], h=spec["h"], d=spec["d"],
                                     thickness=spec["blade_thickness"], skin=spec["skin"],
                                     n_blades=int(spec["n_blades"]), max_overlap=MAX_OVERLAP))


def params_array(p: Params, dtype) -> Params:
    """``p`` with every leaf an array of ``dtype``."""
    return Params(**{f.name: jnp.asarray(getattr(p, f.name), dtype) for f in _dc.fields(p)})


def substitute(p: Params, values: dict) -> Params:
    """``p`` with the scalars ``values[name]`` in every member of a batch
    (each leaf keeps its shape and dtype); traced values stay traced, so
    ``jax.grad`` goes through them."""
    return p.set(**{k: jnp.asarray(v, getattr(p, k).dtype) * jnp.ones_like(getattr(p, k))
                    for k, v in values.items()})
