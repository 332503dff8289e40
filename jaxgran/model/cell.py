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


# The wall slots' order (wall_geometry): the index of the nearest cover blade.
COVER_BLADE = 3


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
    dx, dy = slot_vectors(pos[:, 0:1], pos[:, 1:2], L, h, cover_x, cover_y, n_blades, axis=1)
    return dx, dy, slot_half_widths(thickness, pos.dtype)


def slot_vectors(x, y, L, h, cover_x, cover_y, n_blades: int, *, axis: int = 0):
    """``(dx, dy)``, the vectors from the four wall slots' closest points to
    the centres ``(x, y)``; the slots run along ``axis`` of the result (x,
    y: of size 1 or 4 there, broadcast against the rest).

    One expression for the four slots (one fused kernel on CPU, not four):
    a slot is a vertical segment ``[lo, hi]`` at a blade's x, repeated with
    the blade spacing, or a horizontal plate (``lo = hi``, dx = 0):

        dx = mod(x - x_k + spacing/2, spacing) - spacing/2  (blades; 0: plates)
        dy = y - clip(y, lo_k, hi_k)

    with the bottom blades at x_k = (j + 1/2) spacing, [lo, hi] = [0, h],
    the cover's at x_k = cover_x + j spacing, [cover_y - h, cover_y], the
    bottom plate at y = 0 and the cover plate at cover_y.
    """
    spacing = L / n_blades
    shape = [1, 1]
    shape[axis] = 4
    zero = 0.0 * cover_y
    col = lambda *v: jnp.stack([jnp.asarray(a, jnp.result_type(cover_y)) for a in v]).reshape(shape)
    shift = col(zero, zero, zero, 0.5 * spacing - cover_x)     # x_k - spacing/2, negated
    lo = col(zero, zero, cover_y, cover_y - h)
    hi = col(zero, zero + h, cover_y, cover_y)
    blade = jnp.array([False, True, False, True]).reshape(shape)
    dx = jnp.where(blade, jnp.mod(x + shift, spacing) - 0.5 * spacing, 0.0)
    return dx, y - jnp.clip(y, lo, hi)


def slot_half_widths(thickness, dtype):
    """``[4]``: 0 for the plates, thickness/2 for the blades."""
    return jnp.stack([0.0 * thickness, 0.5 * thickness, 0.0 * thickness,
                      0.5 * thickness]).astype(dtype)


def cell_top(cover_y0):
    """Highest cover position before the run is declared exploded [cm]."""
    return 1.5 * cover_y0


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
