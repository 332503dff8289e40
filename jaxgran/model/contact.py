"""Contact laws of section II of the paper, as small pure functions.

Every function is elementwise: arguments are arrays of any common shape
(one entry per contact), so the same code serves disk-disk contacts
(shape ``[n, m]`` from the neighbour list) and disk-wall contacts
(shape ``[n, n_walls]``). A wall is a partner of infinite mass and radius:
``m_eff = m_i``, ``r_eff = r_i``.

Sign conventions (docs/model.md):
  * ``n`` is the unit vector from disk i to its partner j (paper's r_ij);
  * ``s = (-n_y, n_x)`` is the shear direction;
  * ``xi = (d_i + d_j)/2 - |r_ij|`` is the overlap (> 0 in contact);
  * ``xi_dot = (v_i - v_j) . n`` is the rate of approach (> 0 approaching);
  * scalar normal force ``f_n`` > 0 is repulsive: the force on i is
    ``-f_n n``; the tangential force on i is ``f_t s``; the capillary force on
    i is ``+f_cap n`` (attractive).
"""

from __future__ import annotations

import jax.numpy as jnp


def effective(a, b):
    """Harmonic combination a b / (a + b) (r_eff, m_eff of a pair)."""
    return a * b / (a + b)


def normal_coefficients(r_eff, m_eff, Y, gamma):
    r"""Stiffness and damping coefficient of the normal law, Eq. (1):
    ``k_n = Y r_eff`` [dyn/cm] and ``c_n = gamma m_eff / r_eff`` [g/s]
    (gamma / r_eff is a damping rate, interpretation N2 in docs/model.md).
    They depend on the pair only, so the step computes them once per
    neighbour-list rebuild. Every disk slot, padded ones included, has r > 0
    (padding uses d/2), so r_eff > 0 here."""
    return Y * r_eff, gamma * m_eff / r_eff


def normal_force(xi, xi_dot, k_n, c_n):
    r"""Normal contact force, Eq. (1) of the paper with a dissipative sign.

    .. math::  f_n = Y\,r_{eff}\,\xi + \frac{\gamma\,m_{eff}}{r_{eff}}\,\dot\xi
               = k_n \xi + c_n \dot\xi, \qquad \xi > 0

    and 0 out of contact (``k_n, c_n``: :func:`normal_coefficients`). Eq. (1)
    as printed adds ``+gamma m_eff (v_ij.r_ij)/(r_eff |r_ij|)`` along r_ij,
    which with v_ij = v_i - v_j and r_ij from i to j *accelerates* an
    approaching pair; the sign here makes the dashpot dissipate
    (docs/model.md, interpretation N1). The force is not clipped at zero:
    near the end of a damped contact it is slightly attractive, as in
    LAMMPS' gran/hooke.

    Source: Olivi-Tran, Pozo, Fraysse, Eq. (1); linear spring-dashpot
    (Cundall & Strack 1979).
    """
    return jnp.where(xi > 0, k_n * xi + c_n * xi_dot, 0.0)


def normal_energy(xi, k_n):
    """Elastic energy of the normal spring, (1/2) k_n xi^2 in contact."""
    return jnp.where(xi > 0, 0.5 * k_n * xi * xi, 0.0)


def tangential_history(xi_t, v_t, dt, in_contact, f_n, k_t, mu):
    r"""Static friction spring (Eqs. 2-3): update the elongation, return force.

    .. math::  \xi_t \leftarrow \xi_t + v_t\,\Delta t, \qquad
               f_t = -k_t\,\xi_t, \qquad |f_t| \le \mu |f_n|

    ``v_t`` is the relative tangential velocity of i with respect to j along
    ``s`` (centres only in the paper's Eq. (3); contact points when rotation
    is on). The elongation starts at 0 at first contact and is reset to 0
    when the contact is lost. When the trial force exceeds the Coulomb bound
    the spring is truncated to the bound (slip): ``xi_t = sign(xi_t) mu|f_n|
    / k_t``. Eq. (3) defines f_f as an integral of velocity, a length; k_t
    turns it into a force (interpretation T1 in docs/model.md).

    Returns ``(xi_t_new, f_t)`` with f_t the force on i along s.

    Source: paper Eqs. (2)-(3); Cundall & Strack (1979); LAMMPS
    pair gran/hooke/history (shear history with Coulomb truncation).
    """
    trial = jnp.where(in_contact, xi_t + v_t * dt, 0.0)
    cap = mu * jnp.abs(f_n)
    f_trial = -k_t * trial
    slip = jnp.abs(f_trial) > cap
    # Truncate to the cone; k_t may be 0 (no static friction spring).
    safe_kt = jnp.where(k_t > 0, k_t, 1.0)
    xi_new = jnp.where(slip, jnp.sign(trial) * cap / safe_kt, trial)
    xi_new = jnp.where(in_contact, xi_new, 0.0)
    f_t = jnp.where(slip, -jnp.sign(trial) * cap, f_trial)
    return xi_new, jnp.where(in_contact, f_t, 0.0)


def capillary_bond(bonded, dist, d_contact, d_min, r_eff, K, rupture):
    r"""Capillary bond (Eq. 4 and the paragraph after it).

    A bond is created at first contact (``dist <= d_contact``, with
    ``d_contact = (d_i + d_j)/2``) and lives until the gap
    ``dist - d_contact`` reaches ``rupture * d_min`` (paper: 10% of the
    smaller diameter); then it is broken for good, until a new contact
    creates a new one. While alive it attracts with

    .. math::  f_{cap} = K\,r_{eff}\,\max(|r_{ij}|, d_{contact})

    i.e. Eq. (4), ``K r_eff (d_i+d_j)/2``, in contact, and "the spring
    constant multiplied by the distance" once the surfaces separate
    (interpretation C1 in docs/model.md: the distance is the centre distance,
    which makes the force continuous at contact; it rises by at most
    ``rupture`` and drops to 0 at rupture).

    Returns ``(bonded_new, f_cap)`` with f_cap >= 0 the attraction on i
    along n.

    Source: paper Eq. (4); Olivi-Tran et al., Eur. Phys. J. B 25 (2002) 217.
    """
    touching = dist <= d_contact
    alive = (bonded | touching) & (dist - d_contact < rupture * d_min)
    f = K * r_eff * jnp.maximum(dist, d_contact)
    return alive, jnp.where(alive, f, 0.0)
