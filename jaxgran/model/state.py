"""The state of a system: the pytree that every stage of the step reads and
returns (``jaxgran.model.step``), and its reconstruction from stored arrays.

Shapes are for ``n`` disk slots (real disks and padding, ``Config.n``),
``m`` neighbour slots per disk (``Config.capacity``) and ``w =
cell.n_walls = 4`` wall slots per disk; a batch of systems adds a leading
axis ``[B]`` to every field. Units are CGS (``jaxgran.model.params``).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
from jaxgran.model._jaxmd import dataclasses


@dataclasses.dataclass
class State:
    """The state of one system, a pytree; ``state.set(field=value)`` returns
    a copy. Float fields have the run's dtype (``Config.dtype``).

    Disks (padded slots: ``mask`` False, zero velocity, never in contact):

      pos [n, 2] cm: centres, x wrapped into [0, L); the rounded value of a
        compensated sum whose rounding error is ``pos_lo``.
      pos_lo [n, 2] cm: the running rounding error of ``pos`` (Kahan
        summation, step.py's docstring; 0 on padded slots).
      vel [n, 2] cm/s: velocities at the end of the last step.
      omega [n] rad/s: spins (stay 0 without ``Config.rotation``).
      force [n, 2] dyn: total force at the current positions (contacts,
        bonds, gravity, drag), the next half kick's.
      torque [n] dyn cm: total torque (0 without rotation).
      radius [n] cm, mass [n] g: per disk (padded slots: d/2 and disk_mass).
      mask [n] bool: a real disk.

    Contacts (the neighbour list and the per-contact history, remapped to
    the new slots at each rebuild):

      nbr_idx [n, m] int32: partners of each disk; ``n`` marks an empty slot.
      hist [n, m] cm: tangential spring elongation of each listed pair.
      bond [n, m] bool: a capillary bond is alive.
      wall_hist [n, w] cm: tangential spring elongation of each disk's wall
        slots (bottom plate, nearest bottom blade, cover plate, nearest
        cover blade: cell.wall_geometry).
      pos_ref [n, 2] cm: positions at the last rebuild (the wall lists and
        the skin check are made from them).
      cover_x_ref, cover_y_ref [] cm: the cover's position at the last
        rebuild (with ``pos_ref``, what the wall lists are made from).
      ybox [] cm: height of the neighbour-list box (the cell above the
        cover, and the rows where padded disks are parked).

    The cover:

      cover_x [] cm: horizontal position, in [0, L) (imposed motion,
        drive.cover_motion), with its rounding error cover_x_lo [] cm.
      cover_y [] cm: height of the cover plate, with its rounding error
        cover_y_lo [] cm.
      cover_vy [] cm/s: vertical velocity.
      cover_fx, cover_fy [] dyn: force of the disks on the cover, last step.
      cover_vx [] cm/s: horizontal velocity (the drive schedule's under the
        rigid drive; with ``Config.compliant_drive`` the cover's own, at the
        end of the last step).
      drive_stretch [] cm: the drive spring's stretch, the anchor's travel
        less the cover's since the start (0 under the rigid drive).

    Bookkeeping and checks:

      step [] int32: steps since the start (time = step * dt).
      path [] cm: sum over the steps since the last rebuild of
        ``dt * max_i |v_i|`` (the cover's speed included): a bound on every
        disk's path, hence on its displacement, for the skin check and the
        on-demand rebuilds.
      disp_ratio [] -: largest ``2 |dr| / skin`` seen at a check since the
        driver reset it (> 1: the list may have missed a pair).
      ov_max [] cm: largest overlap seen at any step since the driver
        reset it.
      nbr_error [] uint8: error flags, jax-md's partition error codes or'ed
        with ``neighbors.WALL_LIST_OVERFLOW``.
    """
    pos: Any
    vel: Any
    omega: Any
    force: Any
    torque: Any
    radius: Any
    mass: Any
    mask: Any
    nbr_idx: Any
    pos_ref: Any
    hist: Any
    bond: Any
    wall_hist: Any
    cover_y: Any
    cover_vy: Any
    cover_fx: Any
    cover_fy: Any
    step: Any
    ybox: Any
    nbr_error: Any
    disp_ratio: Any
    pos_lo: Any
    cover_x: Any
    cover_x_lo: Any
    path: Any
    ov_max: Any
    cover_y_lo: Any
    cover_x_ref: Any
    cover_y_ref: Any
    cover_vx: Any
    drive_stretch: Any


def state_from_arrays(arrays: dict) -> State:
    """A State from stored arrays (a checkpoint, a file's final state, an
    oracle target); a field that files written before it existed lack is
    filled: ``cover_y_lo`` (the cover height's rounding error) with 0, the
    cover's position at the last rebuild with its present one, ``cover_vx``
    and ``drive_stretch`` (a rigid drive's) with 0."""
    a = {k: jnp.asarray(v) for k, v in arrays.items()}
    a.setdefault("cover_y_lo", jnp.zeros_like(a["cover_y"]))
    # (A cover position after the last rebuild lists the walls validly too:
    # advance.make_advance.)
    a.setdefault("cover_x_ref", a["cover_x"])
    a.setdefault("cover_y_ref", a["cover_y"])
    # (Written before the compliant drive: a rigid drive's cover, whose
    # velocity the schedule gives; the next step sets it.)
    a.setdefault("cover_vx", jnp.zeros_like(a["cover_y"]))
    a.setdefault("drive_stretch", jnp.zeros_like(a["cover_y"]))
    return State(**a)
