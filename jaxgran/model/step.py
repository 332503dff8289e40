"""One time step, as named stages: contact lists, contact law, forces,
integration, observables.

``make_step(config, builder)`` returns :class:`Stages`, the pure functions
of ``(params, state)`` a step is made of (``jaxgran.model.advance`` strings
them into trajectories):

1. contact lists (``contact_lists``, at each rebuild): the pairs of the
   neighbour list and the disks within reach of each wall, with what stays
   fixed between rebuilds (partner, contact distance, k_n, c_n, k_t):
   ``PairList [n, m]``, ``WallList [n_wall, c]``;
2. geometry (``pair_geometry``, ``wall_contact_geometry``; unit vectors
   and relative velocities in ``pair_forces``, ``wall_forces``) from the
   ``Kinematics`` of the disks;
3. the contact law (``contact_law``), one for pairs and walls, and the
   capillary bond for pairs;
4. reduction to per-disk forces (row sums for pairs, each pair being in
   both rows; scatter for the listed walls);
5. integration (``integrate``) and observables (``observables``).

The state's fields and their shapes: ``jaxgran.model.state.State``.

Positions and the cover position (x and height) are advanced with
compensated (Kahan) summation: ``pos`` is the rounded position used by the
forces, ``pos_lo`` the running rounding error. In float32 a slow disk (0.2
mm/s moves 8.5e-8 cm per step, about one float32 ulp at x ~ 0.5 cm) would
otherwise stall or move at the wrong speed; with the compensation its
displacement is exact to float32 rounding of the *total*, not of each step.
The cover height needs it as much: at 0.2 mm/s its vertical speed is of
order 3e-3 cm/s, a step of 1e-8 cm against an ulp of 3e-8 cm at 0.43 cm, and
without the compensation the height stood still between 211 of 353
consecutive records of paper-720-spring (it moved in jumps).

Velocity Verlet with velocity-dependent forces: the tangential increments
use the half-step velocities (``xi_t += v_{n+1/2} dt`` is then exactly the
tangential displacement over the step, as in LAMMPS). The normal dashpot uses
the predicted full-step velocity ``v_n + dt a_n`` (``2 v_{n+1/2} - v_n``):
with the half-step velocity (LAMMPS) the damping lags by dt/2, a first-order
error that shifts the damping ratio by ``c dt / 4`` -- for the paper's
heavily damped pair contacts (e ~ 0.01) the restitution coefficient is then
off by ~50% at 50 steps per contact; with the prediction the error is second
order (tests/test_contact_laws.py). ``Config.half_step_dashpot`` selects
LAMMPS's choice instead, for the comparisons with it.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxgran.model import cell
from jaxgran.model import contact
from jaxgran.model.drive import cover_accel, cover_vx_mid, extra_load, spring_force
from jaxgran.model.neighbors import WALL_LIST_OVERFLOW, max_displacement, remap
from jaxgran.model.params import Config, Params
from jaxgran.model.state import State


OBS_MEAN = ("cover_force_x", "cover_force_y")
OBS_INST = ("time", "cover_height", "cover_x", "cover_vy", "kinetic_energy",
            "potential_energy", "n_contacts", "n_bonds", "max_overlap")
# With Config.compliant_drive, also: the drive spring's force on the cover,
# the cover's horizontal velocity and the spring's stretch, at the record's
# end (the spring's force is smooth where the disks' is not).
DRIVE_INST = ("drive_force", "cover_vx", "drive_stretch")


def obs_names(cfg: Config) -> tuple:
    """``(mean, inst)``: the observables of a step for ``cfg``, those
    averaged over a record and those sampled at its end."""
    return OBS_MEAN, OBS_INST + (DRIVE_INST if cfg.compliant_drive else ())


def _dist(r2):
    """|r| from r^2, finite with a zero gradient at r2 = 0 (an empty slot
    points a disk at itself): sqrt(max(r2, tiny))."""
    return jnp.sqrt(jnp.maximum(r2, jnp.finfo(r2.dtype).tiny))


def _max_all(x):
    """Largest entry of a 2-d array, row maxima first. XLA's CPU backend
    rewrites a whole-array reduction into a reduce-window that took 14.7 us
    a step for the [720, 8] overlaps (profiler trace); the barrier keeps
    the row maxima (a vectorised minor-axis reduction) from being merged
    back into it, so only 720 values go through the reduce-window."""
    return jnp.max(jax.lax.optimization_barrier(jnp.max(x, axis=-1)), axis=-1)


def _materialise(key, tree):
    """``tree``, computed into buffers of its own: XLA does not fuse across a
    conditional. (``optimization_barrier`` would say it, but XLA's CPU
    compiler removes barriers before fusion.) ``key``: the step count,
    never the integer minimum in a run, which the compiler cannot know.
    The fusions it undoes are XLA:CPU's; on an accelerator a conditional
    of one system reads its predicate back every step, so there ``tree``
    is returned as it is (decided when the step is traced)."""
    if jax.default_backend() != "cpu":
        return tree
    never = jnp.iinfo(key.dtype).min
    return jax.lax.cond(key != never, lambda t: t, lambda t: jax.tree.map(jnp.zeros_like, t),
                        tree)


def _row_sum(x):
    """Sum over the minor axis as explicit column adds: on XLA's CPU backend
    they fuse into the producer, where ``jnp.sum(x, -1)`` over 8 slots
    became a separate reduce-window kernel (docs/performance.md 4.1)."""
    out = x[..., 0]
    for k in range(1, x.shape[-1]):
        out = out + x[..., k]
    return out


def kahan_add(x, lo, dx):
    """Compensated x + dx: returns the new rounded sum and its rounding error."""
    y = dx - lo
    t = x + y
    return t, (t - x) - y


def wrap_periodic(x, L):
    """x in [-L, 2L) -> [0, L); exact (Sterbenz) for x within one period."""
    return jnp.where(x >= L, x - L, jnp.where(x < 0, x + L, x))


class Kinematics(NamedTuple):
    """What the forces see of the disks at one evaluation, ``[n]`` each:
    positions, the velocities that drive the tangential springs (``vx,
    vy``), the ones the normal dashpot sees (``vdx, vdy``, the module
    docstring) and the spin ``w`` (None without rotation)."""
    x: Any
    y: Any
    vx: Any
    vy: Any
    vdx: Any
    vdy: Any
    w: Any


class PairList(NamedTuple):
    """The neighbour list's pairs with what stays fixed between rebuilds,
    ``[n, m]`` each (built by ``contact_lists``).

    ``j`` is the partner; an empty slot, or a slot of a padded disk, points
    the disk at itself and has ``reach = 0``, so it never touches, never
    bonds and gives no force: the kernel needs no validity masks.
    """
    j: Any          # partner index (the disk itself on an empty slot)
    reach: Any      # r_i + r_j, the centre distance of first contact; 0: empty
    k_n: Any        # normal stiffness Y r_eff
    c_n: Any        # normal damping coefficient gamma m_eff / r_eff
    k_t: Any        # tangential stiffness kt_ratio Y r_eff
    r_eff: Any      # harmonic mean radius (the capillary force K r_eff |r|)
    d_min: Any      # 2 min(r_i, r_j) (the rupture gap is bond_rupture d_min)


class WallList(NamedTuple):
    """Per wall slot, the disks within reach of it ``[n_wall, c]`` and their
    fixed coefficients (a wall is a partner of infinite radius and mass:
    r_eff = r_i, m_eff = m_i). ``i`` is the disk (n: empty, dropped by the
    scatters), ``ig`` the index the gathers use (0 on an empty entry, whose
    ``reach`` is 0)."""
    i: Any
    ig: Any
    reach: Any      # r_i + t/2 (t: the slot's thickness, 0 for plates)
    k_n: Any
    c_n: Any
    k_t: Any
    r: Any          # r_i (lever arm of the torque)


class Lists(NamedTuple):
    pairs: PairList
    walls: WallList


class Contact(NamedTuple):
    """What the contact law gives for each contact: the normal force ``fn``
    (> 0 repulsive; the force on the disk is ``-fn n``), the tangential force
    ``ft`` (on the disk, along ``s = (-n_y, n_x)``), the new tangential
    elongation ``hist``, the overlap ``xi`` and ``in_contact``."""
    fn: Any
    ft: Any
    hist: Any
    xi: Any
    in_contact: Any


def contact_law(p: Params, *, xi, nx, ny, dvx, dvy, dvx_damp, dvy_damp, spin, hist,
                k_n, c_n, k_t) -> Contact:
    """The contact law of docs/model.md 1.1-1.2, for disk-disk and disk-wall
    contacts alike (elementwise; any common shape).

    ``xi``: overlap (reach - distance; <= 0 out of contact and on empty
    slots); ``n = (nx, ny)``: unit vector from the disk to its partner;
    ``dv``: the disk's velocity relative to its partner (drives the
    tangential spring, Eq. 3), ``dv_damp``: the one the normal dashpot sees
    (the module docstring); ``spin``: the contact points' extra tangential
    speed from rotation (0 without); ``hist``: the tangential elongation
    before the step; ``k_n, c_n, k_t``: the pair's coefficients. Normal
    force: ``contact.normal_force``; tangential spring with its Coulomb cap:
    ``contact.tangential_history``.
    """
    in_contact = xi > 0
    fn = contact.normal_force(xi, dvx_damp * nx + dvy_damp * ny, k_n, c_n)
    vt = -dvx * ny + dvy * nx + spin
    hist, ft = contact.tangential_history(hist, vt, p.dt, in_contact, fn, k_t, p.mu)
    return Contact(fn=fn, ft=ft, hist=hist, xi=xi, in_contact=in_contact)


class Stages(NamedTuple):
    """The named stages of one step for a ``Config`` (:func:`make_step`),
    pure functions of ``(params, state, ...)`` (jit/vmap-able; ``state``
    unbatched, ``jax.vmap`` them for a batch). ``aux``: the forces'
    by-products, a dict of ``pe`` (normal spring energy, erg),
    ``n_contacts``, ``n_bonds`` and ``max_overlap`` (cm), scalars.

    Attributes:
      step: ``(p, s) -> (s', obs)``: ``integrate`` with the contact lists
        made at the drifted positions (no rebuild: the neighbour list is
        the state's), and every observable (``obs``: OBS_MEAN and OBS_INST,
        scalars).
      integrate: ``(p, s, lists=None, ahead=None) -> (s', aux)``: one
        velocity-Verlet step (half kick, drift, forces, half kick) with the
        cover driven in x and free in y; ``lists``: the contact lists of the
        last rebuild (None: built at the drifted positions); ``ahead``:
        ``look_ahead(p, s)`` if already computed.
      observe: ``(p, s, lists) -> obs``: the observables of a state that a
        step reached, without advancing it.
      forces: ``(p, s, vel, omega, cover_x, vel_damp=None,
        cover_vy_damp=None, lists=None) -> (s', aux)``: the contact forces
        at the current positions, with the per-contact state (tangential
        elongations, bond flags) advanced by one step; ``vel [n, 2]``,
        ``omega [n]`` drive the tangential springs, ``vel_damp``,
        ``cover_vy_damp`` (default: the same) the normal dashpot.
      rebuild: ``(p, s) -> s'``: a new neighbour list (the builder's), the
        per-contact history remapped to its slots, the path bound reset.
      contact_lists: ``(p, s) -> (s', Lists)``: stage 1, the pair and wall
        lists for the steps up to the next rebuild (from the positions of
        the last rebuild), and the wall history out of reach cleared.
      check_skin: ``(p, s) -> s'``: ``disp_ratio`` raised to ``2 d / skin``
        of the largest displacement or path since the last rebuild.
      initial_forces: ``(p, s) -> s'``: the forces and torques of a fresh
        state, no history advanced (before its first half kick).
      look_ahead: ``(p, s) -> ((vel, cover_vy, cover_vx), increment)``: the
        next step's first half kick (``cover_vx``: the cover's horizontal
        velocity over the step) and what its drift adds to the path bound
        (on-demand rebuilds decide with it).
    """
    step: Callable
    integrate: Callable
    observe: Callable
    forces: Callable
    rebuild: Callable
    contact_lists: Callable
    check_skin: Callable
    initial_forces: Callable
    look_ahead: Callable


def make_step(cfg: Config, builder=None) -> Stages:
    """The :class:`Stages` of a step for ``cfg`` (the module docstring's
    stages). ``builder``: the neighbour-list builder (``rebuild`` needs
    it). ``cfg.half_step_dashpot`` and ``cfg.cover_blade_wrap_reset``
    select the two variants of ``integrate`` that reproduce LAMMPS's
    choices (``params.Config``)."""
    nb = cfg.n_blades
    n = cfg.n
    rot = cfg.rotation
    cover_walls = cell.is_cover_wall(nb)
    n_wall = cell.n_walls(nb)
    slots = jnp.arange(n_wall)

    # -- contact lists (at each rebuild) --------------------------------------

    def pair_list(p: Params, s: State) -> PairList:
        """The pairs of ``s.nbr_idx`` with their coefficients."""
        idx = s.nbr_idx
        self_ = jnp.arange(n, dtype=idx.dtype)[:, None]
        valid = (idx < n) & s.mask[:, None]
        j = jnp.where(valid, idx, self_)
        valid = valid & s.mask[j]
        j = jnp.where(valid, j, self_)
        ri, rj = s.radius[:, None], s.radius[j]
        r_eff = contact.effective(ri, rj)
        k_n, c_n = contact.normal_coefficients(r_eff, contact.effective(s.mass[:, None], s.mass[j]),
                                               p.Y, p.gamma)
        return PairList(j=j, reach=jnp.where(valid, ri + rj, 0.0), k_n=k_n, c_n=c_n,
                        k_t=p.kt_ratio * k_n, r_eff=r_eff, d_min=2.0 * jnp.minimum(ri, rj))

    def wall_candidates(p: Params, s: State, pos, cover_x, cover_y):
        """Per wall slot, the disks within reach of that wall (centre closer
        than r + t/2 + skin): ``idx [n_wall, c]`` (n = empty), the mask
        ``near [n, n_wall]`` and whether a slot had more than c. Only these
        disks can touch the wall before the next rebuild: each disk and the
        cover move less than skin/2 in between (the path bound). ``c`` is
        ``cfg.wall_capacity`` (0: every disk in every slot)."""
        dx, dy, hw = cell.wall_geometry(pos, p.L, p.h, p.blade_thickness, cover_x, cover_y, nb)
        reach = s.radius[:, None] + hw[None, :] + cfg.skin
        near = s.mask[:, None] & (dx * dx + dy * dy < reach * reach)
        if not cfg.wall_capacity:
            return None, near, jnp.zeros((), bool)
        c = cfg.wall_capacity
        idx = jnp.stack([jnp.nonzero(near[:, k], size=c, fill_value=n)[0]
                         for k in range(n_wall)]).astype(jnp.int32)
        return idx, near, jnp.any(jnp.sum(near, axis=0) > c)

    def wall_list(p: Params, s: State, idx) -> WallList:
        """The wall candidates ``idx [n_wall, c]`` with their coefficients;
        ``idx`` None: every disk in every slot, ``[n, n_wall]``."""
        hw = cell.slot_half_widths(p.blade_thickness, s.pos.dtype)
        if idx is None:
            ig, take, hw = None, lambda a: a[:, None], hw[None, :]
            ok = take(s.mask)
        else:
            ig = jnp.where(idx < n, idx, 0)
            take, hw = lambda a: a[ig], hw[:, None]
            ok = (idx < n) & take(s.mask)
        r = take(s.radius)
        k_n, c_n = contact.normal_coefficients(r, take(s.mass), p.Y, p.gamma)
        return WallList(i=idx, ig=ig, reach=jnp.where(ok, r + hw, 0.0), k_n=k_n, c_n=c_n,
                        k_t=p.kt_ratio * k_n, r=r)

    def contact_lists(p: Params, s: State):
        """The lists for the steps up to the next rebuild, and the state with
        the wall history of every disk out of a wall's reach set to 0 (it is
        out of contact) and WALL_LIST_OVERFLOW flagged if a slot overflowed."""
        # From the positions of the last rebuild (pos_ref and the cover's
        # then): the list a rebuild made is made again at the start of each
        # advance, and a run cut into chunks stays bit-equal.
        idx, near, over = wall_candidates(p, s, s.pos_ref, s.cover_x_ref, s.cover_y_ref)
        flag = jnp.where(over, WALL_LIST_OVERFLOW, 0).astype(s.nbr_error.dtype)
        s = s.set(wall_hist=jnp.where(near, s.wall_hist, 0.0), nbr_error=s.nbr_error | flag)
        pairs = pair_list(p, s)
        # An empty slot cannot bond (reach 0); clear any flag left in one, which
        # the kernel would otherwise carry along (it has no validity mask).
        s = s.set(bond=s.bond & (pairs.reach > 0))
        return s, Lists(pairs=pairs, walls=wall_list(p, s, idx))

    # -- geometry --------------------------------------------------------------

    def pair_geometry(p: Params, kin: Kinematics, pl: PairList):
        """``(dx, dy, dist)`` from each disk to each listed partner, ``[n, m]``."""
        j = pl.j
        dx = cell.wrap_dx(kin.x[j] - kin.x[:, None], p.L)           # i -> j
        dy = kin.y[j] - kin.y[:, None]
        return dx, dy, _dist(dx * dx + dy * dy)

    def wall_contact_geometry(p: Params, kin: Kinematics, wl: WallList, cover_x, cover_y):
        """``(take, cov, dx, dy, dist)`` of the listed disks (or of every disk
        in every slot) and their walls: ``take`` gathers a per-disk field
        into the layout of the wall contacts, ``cov`` marks the cover's
        slots, ``(dx, dy)`` points from the wall to the disk."""
        dense = wl.i is None
        take = (lambda a: a[:, None]) if dense else (lambda a: a[wl.ig])
        cov = cover_walls[None, :] if dense else cover_walls[:, None]
        dx, dy = cell.slot_vectors(take(kin.x), take(kin.y), p.L, p.h, cover_x, cover_y, nb,
                                   axis=1 if dense else 0)
        return take, cov, dx, dy, _dist(dx * dx + dy * dy)

    def overlap_stats(xi, k_n, share):
        """The normal energy, contact count and largest overlap of the
        overlaps ``xi`` (``share``: 1/2 for pairs, each in two rows)."""
        in_contact = xi > 0
        return dict(pe=share * jnp.sum(contact.normal_energy(xi, k_n)),
                    n_contacts=share * jnp.sum(in_contact),
                    max_overlap=_max_all(jnp.where(in_contact, xi, 0.0)))

    def merge_stats(pairs, walls, n_bonds):
        """The pairs' and the walls' ``overlap_stats`` as one, with the bond count."""
        return dict(pe=pairs["pe"] + walls["pe"],
                    n_contacts=pairs["n_contacts"] + walls["n_contacts"], n_bonds=n_bonds,
                    max_overlap=jnp.maximum(pairs["max_overlap"], walls["max_overlap"]))

    # -- contact forces --------------------------------------------------------

    def pair_forces(p: Params, s: State, kin: Kinematics, pl: PairList):
        """Pairs: geometry of every slot of the dense list, the contact law
        and the capillary bond, then the reduction to per-disk forces (each
        pair is in both rows, so each disk sums its own side)."""
        j = pl.j
        dx, dy, dist = pair_geometry(p, kin, pl)
        nx, ny = dx / dist, dy / dist
        ri = s.radius[:, None]
        spin = (kin.w[:, None] * ri + kin.w[j] * s.radius[j]) if rot else 0.0
        c = contact_law(p, xi=pl.reach - dist, nx=nx, ny=ny,
                        dvx=kin.vx[:, None] - kin.vx[j], dvy=kin.vy[:, None] - kin.vy[j],
                        dvx_damp=kin.vdx[:, None] - kin.vdx[j],
                        dvy_damp=kin.vdy[:, None] - kin.vdy[j],
                        spin=spin, hist=s.hist, k_n=pl.k_n, c_n=pl.c_n, k_t=pl.k_t)
        bond, fcap = contact.capillary_bond(s.bond, dist, pl.reach, pl.d_min, pl.r_eff, p.K,
                                            p.bond_rupture)
        fr = fcap - c.fn                                            # along n, on i
        # Each contact's force in buffers of its own before the row sums:
        # otherwise XLA's CPU backend fuses the contact law and the bond
        # into the reduction, which then cost 8 us a step more (paper-720,
        # one core, docs/performance.md 4.3).
        fx, fy = _materialise(s.step, (fr * nx - c.ft * ny, fr * ny + c.ft * nx))
        force = jnp.stack([_row_sum(fx), _row_sum(fy)], -1)
        torque = _row_sum(ri * c.ft) if rot else None
        return force, torque, c.hist, bond, dict(overlap_stats(c.xi, pl.k_n, 0.5),
                                                 n_bonds=0.5 * jnp.sum(bond))

    def wall_forces(p: Params, s: State, kin: Kinematics, wl: WallList, cover_x, cover_y,
                    cover_vy, cover_vy_damp):
        """Walls: the disks listed for each wall slot (``[n_wall, c]``,
        gathered, the forces scattered back) or every disk in every slot
        (``[n, n_wall]``, summed over the slots), their geometry with that
        wall and the contact law (a wall moves with the cover for the
        cover's slots)."""
        dense = wl.i is None
        hist = s.wall_hist if dense else s.wall_hist[wl.ig, slots[:, None]]
        take, cov, dx, dy, dist = wall_contact_geometry(p, kin, wl, cover_x, cover_y)
        nx, ny = -dx / dist, -dy / dist                 # disk -> wall
        wvx = jnp.where(cov, s.cover_vx if cfg.compliant_drive else cover_vx_mid(p, s.step), 0.0)
        wvy, wvy_damp = jnp.where(cov, cover_vy, 0.0), jnp.where(cov, cover_vy_damp, 0.0)
        k = contact_law(p, xi=wl.reach - dist, nx=nx, ny=ny,
                        dvx=take(kin.vx) - wvx, dvy=take(kin.vy) - wvy,
                        dvx_damp=take(kin.vdx) - wvx, dvy_damp=take(kin.vdy) - wvy_damp,
                        spin=take(kin.w) * wl.r if rot else 0.0, hist=hist,
                        k_n=wl.k_n, c_n=wl.c_n, k_t=wl.k_t)
        fx = -k.fn * nx - k.ft * ny                     # on the disk
        fy = -k.fn * ny + k.ft * nx
        # As for the pairs: XLA would otherwise compute the wall law again in
        # each scatter's operand (3.5 us a step, docs/performance.md 4.3).
        fx, fy, k = _materialise(s.step, (fx, fy, k))
        if dense:
            force = jnp.stack([_row_sum(fx), _row_sum(fy)], -1)
            torque = _row_sum(wl.r * k.ft) if rot else None
            wall_hist = k.hist
        else:
            target = wl.i.reshape(-1)
            force = jnp.zeros_like(s.pos).at[target].add(
                jnp.stack([fx, fy], axis=-1).reshape(-1, 2), mode="drop")
            torque = (jnp.zeros_like(s.radius).at[target].add((wl.r * k.ft).reshape(-1),
                                                               mode="drop") if rot else None)
            wall_hist = s.wall_hist.at[target, jnp.repeat(slots, wl.i.shape[1])].set(
                k.hist.reshape(-1), mode="drop")
        on_cover = -jnp.stack([jnp.sum(jnp.where(cov, fx, 0.0)), jnp.sum(jnp.where(cov, fy, 0.0))])
        return force, torque, wall_hist, on_cover, overlap_stats(k.xi, wl.k_n, 1.0)

    def forces(p: Params, s: State, vel, omega, cover_x, vel_damp=None, cover_vy_damp=None,
               lists=None):
        """``vel``, ``omega``, ``s.cover_vy`` drive the tangential increments;
        ``vel_damp``, ``cover_vy_damp`` (default: the same) the normal dashpot.
        ``lists``: the contact lists of the last rebuild (``contact_lists``);
        None: built at these positions."""
        vel_damp = vel if vel_damp is None else vel_damp
        cover_vy_damp = s.cover_vy if cover_vy_damp is None else cover_vy_damp
        if lists is None:
            lists = Lists(pairs=pair_list(p, s),
                          walls=wall_list(p, s, wall_candidates(p, s, s.pos, cover_x, s.cover_y)[0]))
        # Materialised as contiguous [n] arrays before the gathers: otherwise
        # XLA's CPU backend fuses the kicks that produce them into every
        # gather, each then costing 15 us instead of 4 (profiler trace).
        kin = _materialise(s.step, Kinematics(
            x=s.pos[:, 0], y=s.pos[:, 1], vx=vel[:, 0], vy=vel[:, 1],
            vdx=vel_damp[:, 0], vdy=vel_damp[:, 1], w=omega if rot else None))
        fp, tp, hist, bond, auxp = pair_forces(p, s, kin, lists.pairs)
        fw, tw, wall_hist, on_cover, auxw = wall_forces(p, s, kin, lists.walls, cover_x,
                                                        s.cover_y, s.cover_vy, cover_vy_damp)
        grav = jnp.stack([s.mass * p.gravity_x, -s.mass * p.gravity], axis=-1)
        force = fp + fw + grav - p.drag * s.mass[:, None] * vel
        force = jnp.where(s.mask[:, None], force, 0.0)
        torque = jnp.where(s.mask, tp + tw, 0.0) if rot else jnp.zeros_like(s.omega)
        aux = merge_stats(auxp, auxw, auxp["n_bonds"])
        s = s.set(force=force, torque=torque, hist=hist, bond=bond, wall_hist=wall_hist,
                  cover_fx=on_cover[0], cover_fy=on_cover[1])
        return s, aux

    # -- integration and observables ------------------------------------------

    def inertia(s):
        return 0.5 * s.mass * s.radius ** 2

    def cover_x_accel(p: Params, s: State, t):
        """The compliant drive's cover: ``(F_x + F_spring) / M`` at time
        ``t`` (drive.spring_force)."""
        return (s.cover_fx + spring_force(p, s.drive_stretch, s.cover_vx, t)) / p.cover_mass

    def half_kick(p: Params, s: State):
        """The first half kick of a step: the disks' velocities (0 on padded
        slots), the cover's vertical velocity at t + dt/2 and its horizontal
        one over the step (the drive schedule's mean over it under the
        rigid drive)."""
        half = 0.5 * p.dt
        vel = jnp.where(s.mask[:, None], s.vel + half * s.force / s.mass[:, None], 0.0)
        t = s.step.astype(p.dt.dtype) * p.dt
        cvy = s.cover_vy + half * (cover_accel(p, s.cover_fy, t) - p.drag * s.cover_vy)
        if cfg.compliant_drive:
            cvx = s.cover_vx + half * cover_x_accel(p, s, t)
        else:
            cvx = cover_vx_mid(p, s.step + 1)
        return vel, cvy, cvx

    def path_increment(p: Params, s: State, vel, cvy, cvx):
        """What the coming drift adds to the path bound: dt times the largest
        speed of a disk or of the cover (the wall candidates hold while the
        cover, too, moves less than skin/2)."""
        vmax = jnp.sqrt(jnp.max(jnp.where(s.mask, jnp.sum(vel * vel, -1), 0.0)))
        vmax = jnp.maximum(vmax, jnp.sqrt(cvx * cvx + cvy * cvy))
        return p.dt * vmax

    def look_ahead(p: Params, s: State):
        """``(kick, increment)``: the next step's first half kick and what
        its drift adds to the path bound. On-demand rebuilds decide with them
        (advance.make_advance) and hand them to ``integrate``: a rebuild changes
        neither the velocities nor the forces they are made of."""
        kick = half_kick(p, s)
        return kick, path_increment(p, s, *kick)

    def integrate(p: Params, s: State, lists=None, ahead=None):
        """One velocity-Verlet step; returns the new state and the force aux.
        ``lists``: as for ``forces``; ``ahead``: ``look_ahead(p, s)`` if
        already computed. The normal dashpot sees the predicted velocity
        (``cfg.half_step_dashpot``: the half-step one); with
        ``cfg.cover_blade_wrap_reset`` a disk that the drift wraps across
        the periodic boundary loses its cover-blade spring."""
        dt = p.dt
        half = 0.5 * dt
        m = s.mass[:, None]
        (vel, cvy, cvx), increment = look_ahead(p, s) if ahead is None else ahead
        path = s.path + increment
        omega = s.omega + half * s.torque / inertia(s) if rot else s.omega
        pos, pos_lo = kahan_add(s.pos, s.pos_lo, dt * vel)
        x = wrap_periodic(pos[:, 0], p.L)
        if cfg.cover_blade_wrap_reset:
            # In LAMMPS the copies of a cover blade at x and x + L are fixes
            # of their own, each with its own history (Config).
            s = s.set(wall_hist=s.wall_hist.at[:, cell.COVER_BLADE].set(
                jnp.where(x != pos[:, 0], 0.0, s.wall_hist[:, cell.COVER_BLADE])))
        pos = pos.at[:, 0].set(x)
        pos = jnp.where(s.mask[:, None], pos, s.pos)
        pos_lo = jnp.where(s.mask[:, None], pos_lo, 0.0)
        cy, cy_lo = kahan_add(s.cover_y, s.cover_y_lo, dt * cvy)
        stp = s.step + 1
        cx, cx_lo = kahan_add(s.cover_x, s.cover_x_lo, cvx * dt)
        cx = wrap_periodic(cx, p.L)
        if cfg.compliant_drive:
            # The anchor's exact travel over the step less the cover's; the
            # cover's blades move at its half-step velocity in this step's
            # forces, as the disks' tangential springs see theirs.
            s = s.set(cover_vx=cvx,
                      drive_stretch=s.drive_stretch + (cover_vx_mid(p, stp) - cvx) * dt)
        if cfg.half_step_dashpot:
            # LAMMPS's: the force call between the half kicks sees v_{n+1/2}.
            vel_damp = jnp.where(s.mask[:, None], vel, 0.0)
            cvy_damp = cvy
        else:
            # Predicted full-step velocities v_n + dt a_n: a second-order
            # dashpot (the module docstring).
            vel_damp = jnp.where(s.mask[:, None], 2.0 * vel - s.vel, 0.0)
            cvy_damp = 2.0 * cvy - s.cover_vy
        s = s.set(pos=pos, pos_lo=pos_lo, cover_y=cy, cover_y_lo=cy_lo, cover_vy=cvy, step=stp,
                  cover_x=cx, cover_x_lo=cx_lo, path=path)
        s, aux = forces(p, s, vel, omega, cx, vel_damp, cvy_damp, lists)
        vel = vel + half * s.force / m
        vel = jnp.where(s.mask[:, None], vel, 0.0)
        if rot:
            omega = jnp.where(s.mask, omega + half * s.torque / inertia(s), 0.0)
        cvy = (cvy + half * cover_accel(p, s.cover_fy, stp.astype(dt.dtype) * dt)) / (
            1.0 + half * p.drag)
        if cfg.compliant_drive:
            # (The drive's dashpot sees the half-step velocity: first order
            # in c_drive dt, as LAMMPS's dashpots.)
            s = s.set(cover_vx=cvx + half * cover_x_accel(p, s, stp.astype(dt.dtype) * dt))
        return s.set(vel=vel, omega=omega, cover_vy=cvy,
                     ov_max=jnp.maximum(s.ov_max, aux["max_overlap"])), aux

    def observables(p: Params, s: State, aux):
        """Instantaneous observables of a state (aux: the forces' by-products,
        or ``observe``'s overlap statistics)."""
        dt = p.dt
        M = p.cover_mass
        mk = s.mask
        ke = 0.5 * jnp.sum(jnp.where(mk, s.mass * jnp.sum(s.vel * s.vel, -1), 0.0))
        if rot:
            ke = ke + 0.5 * jnp.sum(jnp.where(mk, inertia(s) * s.omega ** 2, 0.0))
        ke = ke + 0.5 * M * s.cover_vy ** 2
        t = s.step.astype(dt.dtype) * dt
        # gravity_x is not included in the potential energy (x is periodic).
        pe = aux["pe"] + p.gravity * (jnp.sum(jnp.where(mk, s.mass * s.pos[:, 1], 0.0))
                                      + M * s.cover_y) + extra_load(p, t) * s.cover_y
        out = {}
        if cfg.compliant_drive:
            # The cover's horizontal motion and the spring's energy.
            ke = ke + 0.5 * M * s.cover_vx ** 2
            pe = pe + 0.5 * p.k_drive * s.drive_stretch ** 2
            out = dict(drive_force=spring_force(p, s.drive_stretch, s.cover_vx, t),
                       cover_vx=s.cover_vx, drive_stretch=s.drive_stretch)
        return dict(cover_force_x=s.cover_fx, cover_force_y=s.cover_fy,
                    time=t, cover_height=s.cover_y,
                    cover_x=s.cover_x, cover_vy=s.cover_vy, kinetic_energy=ke,
                    potential_energy=pe, n_contacts=aux["n_contacts"].astype(dt.dtype),
                    n_bonds=aux["n_bonds"].astype(dt.dtype), max_overlap=aux["max_overlap"],
                    **out)

    def step(p: Params, s: State):
        """One step and all its observables (``obs``: see OBS_MEAN, OBS_INST)."""
        s, aux = integrate(p, s)
        return s, observables(p, s, aux)

    def observe(p: Params, s: State, lists: Lists):
        """Observables of a state that a step reached, without advancing it:
        the overlaps at its positions (the geometry without the contact
        law, docs/performance.md 4.5) and its bonds, which that
        step's forces made at these positions (the bond update is
        idempotent there). ``lists``: the contact lists of the last
        rebuild."""
        kin = Kinematics(x=s.pos[:, 0], y=s.pos[:, 1], vx=None, vy=None, vdx=None, vdy=None,
                         w=None)
        pl, wl = lists.pairs, lists.walls
        pairs = overlap_stats(pl.reach - pair_geometry(p, kin, pl)[2], pl.k_n, 0.5)
        wall_dist = wall_contact_geometry(p, kin, wl, s.cover_x, s.cover_y)[4]
        walls = overlap_stats(wl.reach - wall_dist, wl.k_n, 1.0)
        return observables(p, s, merge_stats(pairs, walls, 0.5 * jnp.sum(s.bond)))

    def rebuild(p: Params, s: State):
        box = jnp.stack([p.L, s.ybox]).astype(s.pos.dtype)
        idx, err = builder.build(s.pos, box)
        hist = remap(s.hist, s.nbr_idx, idx, n)
        bond = remap(s.bond, s.nbr_idx, idx, n)
        return s.set(nbr_idx=idx, pos_ref=s.pos, cover_x_ref=s.cover_x, cover_y_ref=s.cover_y,
                     hist=hist, bond=bond, path=jnp.zeros_like(s.path),
                     nbr_error=s.nbr_error | err.astype(s.nbr_error.dtype))

    def check_skin(p: Params, s: State):
        # The end-of-block displacement can miss a disk that went out and
        # came back within the block; the path bound cannot.
        disp = jnp.maximum(max_displacement(s.pos, s.pos_ref, p.L, s.mask), s.path)
        return s.set(disp_ratio=jnp.maximum(s.disp_ratio, 2.0 * disp / cfg.skin))

    def initial_forces(p: Params, s: State):
        """Forces at t for a fresh state, without advancing any history."""
        s2, _ = forces(p, s, s.vel, s.omega, s.cover_x)
        return s.set(force=s2.force, torque=s2.torque, cover_fx=s2.cover_fx, cover_fy=s2.cover_fy)

    return Stages(step=step, integrate=integrate, observe=observe, forces=forces,
                  rebuild=rebuild, contact_lists=contact_lists, check_skin=check_skin,
                  initial_forces=initial_forces, look_ahead=look_ahead)
