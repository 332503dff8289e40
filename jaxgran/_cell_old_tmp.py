"""The shear cell: periodic x, a bottom plate and a cover, each with blades.

Geometry (docs/model.md, section "Cell"):

* x is periodic with period ``L``; y points up; the bottom plate is the line
  y = 0; the cover is the line y = ``cover_y``.
* ``n_blades`` vertical blades stand on the bottom plate at
  x = (k + 1/2) L / n_blades, from y = 0 to y = h; as many hang from the
  cover at x = cover_x + k L / n_blades, from y = cover_y - h to cover_y
  (interleaved with the bottom ones at t = 0). A blade is a capsule of width
  ``blade_thickness`` (a segment with round ends; width 0 is a line segment).
* The cover moves horizontally at exactly the imposed velocity and
  vertically as a rigid body (see step.py).

Each disk has four wall slots: bottom plate, nearest bottom blade, cover
plate, nearest cover blade (see :func:`wall_geometry`). Each wall is a
contact partner of infinite mass and radius.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np


def n_walls(n_blades: int) -> int:
    """Wall contact slots per disk: bottom plate, nearest bottom blade, cover
    plate, nearest cover blade (independent of n_blades)."""
    return 4


def wrap_dx(dx, L):
    """Minimum-image x separation in a cell of period L. Numpy in, numpy
    out (host code keeps float64 whatever jax's precision); jax otherwise."""
    xp = np if isinstance(dx, (np.ndarray, np.generic)) else jnp
    return dx - L * xp.round(dx / L)


def is_cover_wall(n_blades: int):
    """Boolean [n_walls]: which wall slots belong to the cover."""
    return jnp.array([False, False, True, True])


def wall_geometry(pos, L, h, thickness, cover_x, cover_y, n_blades: int):
    """Components of the vector from each wall's closest point to each centre.

    A disk can touch only the blade nearest to it (validation keeps the blade
    spacing above 2 d + thickness, so a blade in contact is the nearest one,
    and stays so while the contact lasts); each disk therefore has four wall
    slots: 0 bottom plate, 1 nearest bottom blade, 2 cover plate, 3 nearest
    cover blade. A slot's friction history is the history of that wall: when
    the nearest blade changes the disk is at least half a spacing away from
    both, out of contact, and the history is zero.

    Args:
      pos: ``[n, 2]`` disk centres (x already wrapped into [0, L)).
      L, h, thickness, cover_x, cover_y: scalars.
    Returns:
      ``dx, dy`` ``[n, 4]`` (wall point -> centre) and ``half_width`` ``[4]``
      (0 for plates, thickness/2 for blades).
    """
    x, y = pos[:, 0], pos[:, 1]
    vec = [slot_vector(k, x, y, L, h, cover_x, cover_y, n_blades) for k in range(4)]
    dx = jnp.stack([v[0] for v in vec], axis=1)
    dy = jnp.stack([v[1] for v in vec], axis=1)
    return dx, dy, slot_half_widths(thickness, pos.dtype)


def slot_vector(k: int, x, y, L, h, cover_x, cover_y, n_blades: int):
    """``(dx, dy)``, the vector from wall slot ``k``'s closest point to the
    centres ``(x, y)`` (any common shape): one column of
    :func:`wall_geometry`, for disks listed for that slot only."""
    spacing = L / n_blades
    if k == 0:                                  # bottom plate
        return jnp.zeros_like(x), y
    if k == 1:                                  # bottom blades at (j + 1/2) spacing:
        return jnp.mod(x, spacing) - 0.5 * spacing, y - jnp.clip(y, 0.0, h)  # x's own interval
    if k == 2:                                  # cover plate
        return jnp.zeros_like(x), y - cover_y
    u = jnp.mod(x - cover_x, spacing)           # cover blades at cover_x + j spacing
    return jnp.where(u > 0.5 * spacing, u - spacing, u), y - jnp.clip(y, cover_y - h, cover_y)


def slot_half_widths(thickness, dtype):
    """``[4]``: 0 for the plates, thickness/2 for the blades."""
    return jnp.stack([0.0 * thickness, 0.5 * thickness, 0.0 * thickness,
                      0.5 * thickness]).astype(dtype)


def wall_capacity(*, L: float, h: float, d: float, thickness: float, skin: float,
                  n_blades: int, max_overlap: float) -> int:
    r"""Most disks that can be within reach of one wall slot: a bound, not an estimate.

    A disk is within reach of a wall when its centre is closer than
    ``r + t/2 + skin`` (t: the wall's thickness, 0 for plates) to it: only
    those can touch it before the next rebuild (step.py). While no overlap
    exceeds ``max_overlap d`` (the run's check), two centres are at least
    ``a = (1 - max_overlap) d`` apart and a centre is at least ``r + t/2 -
    max_overlap d`` from a wall, so disks of radius a/2 about the centres are
    disjoint and lie in the wall's band (plate) or stadium (blades) dilated
    by a/2. Their number is at most that area over pi a^2 / 4:

    .. math::  N_{plate} \le \frac{L\,(\rho_o - \rho_i)}{\pi a^2/4}, \qquad
               N_{blades} \le n_b \frac{2h(\rho_o - \rho_i) + \pi(\rho_o^2 - \rho_i^2)}
               {\pi a^2/4},

    with ``rho_o = reach + a/2`` and ``rho_i = max(nearest - a/2, 0)``
    (monodisperse disks of diameter d; x periodic). Returns the larger,
    rounded up, plus one.
    """
    a = (1.0 - max_overlap) * d
    disk = math.pi * a * a / 4.0
    plate_o = 0.5 * d + skin + 0.5 * a
    plate_i = max(0.5 * d - max_overlap * d - 0.5 * a, 0.0)
    plate = L * (plate_o - plate_i) / disk
    ro = 0.5 * d + 0.5 * thickness + skin + 0.5 * a
    ri = max(0.5 * d + 0.5 * thickness - max_overlap * d - 0.5 * a, 0.0)
    blade = n_blades * (2.0 * h * (ro - ri) + math.pi * (ro * ro - ri * ri)) / disk
    return int(math.ceil(max(plate, blade))) + 1


def blade_segments(L, h, cover_x, cover_y, n_blades: int):
    """Blade end points for drawing: ``[2 n_blades, 2, 2]`` (numpy-friendly)."""
    k = jnp.arange(n_blades)
    spacing = L / n_blades
    xb = (k + 0.5) * spacing
    xc = jnp.mod(cover_x + k * spacing, L)
    bot = jnp.stack([jnp.stack([xb, 0 * xb], -1), jnp.stack([xb, 0 * xb + h], -1)], 1)
    top = jnp.stack([jnp.stack([xc, 0 * xc + cover_y - h], -1),
                     jnp.stack([xc, 0 * xc + cover_y], -1)], 1)
    return jnp.concatenate([bot, top], 0)
