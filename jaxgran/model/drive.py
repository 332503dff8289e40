"""The drive schedule: the cover's imposed horizontal velocity and the extra
vertical load on it, against time.

The schedule is made of ``Params`` leaves (vmapped, differentiable), so a
protocol -- steady shear, a velocity step, slide-hold-slide, a load step, a
normal-load series -- is data, not code:

.. math::

    v(t) &= v_1 R(t) + (v_2 - v_1)\\,[R(t - t_s) - R(t - t_s - t_d)] \\\\
    x(t) &= v_1 P(t) + (v_2 - v_1)\\,[P(t - t_s) - P(t - t_s - t_d)] \\\\
    F(t) &= F_0 + \\Delta F\\, H(t - t_l)

with ``v1 = cover_velocity``, ``v2 = step_velocity``, ``t_s =
step_start``, ``t_d = step_duration`` (0: a steady drive), ``F_0 =
cover_load``, ``Delta F = load_step``, ``t_l = load_step_start``; ``R(t) =
clip(t / t_r, 0, 1)`` is the ramp of ``t_r = ramp_time`` (``t_r = 0``: the
Heaviside step ``H``) and ``P(t) = int_0^t R``: 0 before 0, ``t^2 / (2
t_r)`` during the ramp, ``t - t_r / 2`` after. Each change of velocity takes
the start-up ramp's time, so that a step at 120 mm/s squeezes no disk
harder than the start does.

The extra load is the vertical force on the cover beside its weight: the
cover's equation is ``M dv_y/dt = F_y - M g - F(t)`` (``cover_accel``).

Horizontally the drive is rigid (the presets: the cover moves as ``x(t)``)
or, with ``Config.compliant_drive``, a spring of stiffness ``k =
k_drive`` and a dashpot ``c = c_drive`` from an anchor that moves as
``x(t)`` to the cover, a free body in x (the loading system of a
spring-slider, e.g. Nasuno, Kudrolli and Gollub, PRL 79, 949, 1997):

.. math::

    M \\ddot x_c = F_x + k\\,e + c\\,(v(t) - \\dot x_c), \\qquad
    \\dot e = v(t) - \\dot x_c

with ``F_x`` the disks' force on the cover and ``e`` the spring's stretch
(``spring_force``); its energy is ``k e^2 / 2``.

Every function takes times as arrays of the run's dtype; after the last
change the mean velocity over a step is ``v1`` exactly (no cancellation of
large times), as it is after the start-up ramp.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxgran.model.params import Params


def _ramp_path(tr, t):
    """``P(t)``: the path of a unit velocity switched on at ``t = 0`` over
    the ramp time ``tr`` (0 for ``t <= 0``)."""
    ramp = tr > 0
    trs = jnp.where(ramp, tr, 1.0)
    after = t - jnp.where(ramp, 0.5 * tr, 0.0)
    return jnp.where(t <= 0, 0.0, jnp.where(ramp & (t < tr), 0.5 * t * t / trs, after))


def _ramp(tr, t):
    """``R(t)``: ``clip(t / tr, 0, 1)``, or the Heaviside step ``t >= 0``
    for ``tr = 0``."""
    ramp = tr > 0
    return jnp.where(ramp, jnp.clip(t / jnp.where(ramp, tr, 1.0), 0.0, 1.0),
                     (t >= 0).astype(t.dtype))


def _mean_ramp(tr, t0, t1):
    """The mean of ``R`` over ``[t0, t1]``: exactly 0 before the switch and
    exactly 1 after its ramp."""
    before = t1 <= 0
    after = t0 >= tr
    mid = (_ramp_path(tr, t1) - _ramp_path(tr, t0)) / jnp.where(before | after, 1.0, t1 - t0)
    return jnp.where(before, 0.0, jnp.where(after, 1.0, mid))


def _with_step(p: Params, steady, f):
    """``steady + (v2 - v1) [f(t_s) - f(t_s + t_d)]``: a quantity linear in
    the schedule, its velocity step's part added where there is one
    (``t_d > 0``); without one it is ``steady`` itself, bit for bit (the
    two terms are computed apart, and XLA may round an added zero's
    neighbours differently)."""
    step = (p.step_velocity - p.cover_velocity) * (f(p.step_start)
                                                   - f(p.step_start + p.step_duration))
    return jnp.where(p.step_duration > 0, steady + step, steady)


def velocity(p: Params, t):
    """``v(t)`` for ``t >= 0``, the imposed horizontal cover velocity
    [cm/s] (module docstring). ``ramp_time = 0``: ``v1`` from ``t = 0``
    on."""
    tr = p.ramp_time
    return _with_step(p, p.cover_velocity * _ramp(tr, t), lambda a: _ramp(tr, t - a))


def displacement(p: Params, t):
    """``x(t)``, the cover's unwrapped horizontal travel since ``t = 0``
    [cm]."""
    tr = p.ramp_time
    return _with_step(p, p.cover_velocity * _ramp_path(tr, t), lambda a: _ramp_path(tr, t - a))


def cover_motion(p: Params, step):
    """Imposed horizontal cover motion at ``t = step * dt``: ``(x mod L,
    v_x)``, the closed form. The state carries the position itself (the
    compensated sum of :func:`cover_vx_mid` increments, step.integrate),
    which tests compare with this."""
    t = step.astype(p.dt.dtype) * p.dt
    return jnp.mod(displacement(p, t), p.L), velocity(p, t)


def cover_vx_mid(p: Params, step):
    """Mean cover velocity over the step that ends at ``step``: its exact
    displacement over the step divided by dt. Outside the ramps it is the
    segment's velocity exactly; ``ramp_time = 0``: ``v1`` at every step from
    the first (step 0 included, as the initial forces see it)."""
    dt = p.dt
    t1 = step.astype(dt.dtype) * dt
    t0 = t1 - dt
    tr = p.ramp_time
    during = (tr > 0) & (t0 < tr)
    incr = (_ramp_path(tr, t1) - _ramp_path(tr, jnp.maximum(t0, 0.0))) / dt
    base = jnp.where(during, incr, 1.0)
    return _with_step(p, p.cover_velocity * base, lambda a: _mean_ramp(tr, t0 - a, t1 - a))


def spring_force(p: Params, stretch, cover_vx, t):
    """The compliant drive's force on the cover [dyn]: ``k e + c (v(t) -
    v_c)``, ``k = k_drive``, ``c = c_drive``, ``e = stretch`` (the anchor's
    travel less the cover's), ``v_c = cover_vx`` (module docstring)."""
    return p.k_drive * stretch + p.c_drive * (velocity(p, t) - cover_vx)


def extra_load(p: Params, t):
    """``F(t)``, the extra downward force on the cover at time ``t`` [dyn]."""
    return jnp.where(t >= p.load_step_start, p.cover_load + p.load_step, p.cover_load)


def cover_accel(p: Params, cover_fy, t):
    """The cover's vertical acceleration from the grains' force on it at
    time ``t``: ``(F_y - M g - F(t)) / M``; its weight ``M g`` and the extra
    load are separate parameters, so that inertia and load can be varied
    apart (docs/model.md 1.5)."""
    return (cover_fy - extra_load(p, t)) / p.cover_mass - p.gravity
