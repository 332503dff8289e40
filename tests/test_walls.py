"""Wall contacts: exact forces of blades and plates, and the wall list.

The wall contacts are computed only for the disks within reach of each wall
slot (``step.make_step``'s stage ``contact_lists``: listed at every rebuild, at most
``Config.wall_capacity`` per slot, a bound from ``cell.wall_capacity``).
Checked here, in float64:

* a disk pressed on a blade's side, on a thick (capsule) blade's round tip,
  and on a cover blade across the periodic boundary gets exactly the
  Hookean force Y r xi of the wall law, along the line from the wall's
  closest point (docs/model.md 1.1, a wall has r_eff = r, m_eff = m);
* the listed wall contacts give the same forces, histories and trajectory
  as computing every wall slot of every disk (``wall_capacity = 0``), to
  rounding, on a sheared packing with contacts on all four slots;
* the bound holds for the densest band of disks a plate can hold at the
  overlap limit, and a slot holding more disks than the capacity is flagged;
* the two LAMMPS switches of the step (``Config.half_step_dashpot``,
  ``Config.cover_blade_wrap_reset``): the velocity the normal dashpot of a
  plate contact sees, and the cover-blade spring of a disk wrapped across
  the periodic boundary.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran.engine.system as S
from jaxgran.model import cell
from jaxgran.engine.runner import Runner
from jaxgran.model.health import MAX_OVERLAP
from jaxgran.model.neighbors import WALL_LIST_OVERFLOW
from jaxgran.model.advance import make_advance
from jaxgran.model.step import make_step
from jaxgran.engine import packing


def _one_disk(extra=()):
    ov = [("dtype", "float64"), ("K", 0.0), ("gravity", 0.0), ("N", 2), ("cell_list", 0)]
    return S.make_spec("small", ov + list(extra), allow_sparse=True)


def _one_disk_state(spec, pos, cover_y, cover_x=0.0, **fields):
    """``(system, stages, state)``: a disk at ``pos`` (cover at cover_x,
    cover_y; other State ``fields`` as given), the list built; the system's
    second disk rests far from it and from every wall. (``force`` is the
    assembly's, at cover_x = 0, unless given.)"""
    far = (0.5 * spec["L"] / spec["n_blades"] + 0.25 * spec["L"], 0.5 * cover_y)
    sysm = S.assemble([spec], [0], [dict(pos=np.array([pos, far]), cover_y=cover_y)],
                      batched=False)
    stages = make_step(sysm.config, sysm.builder)
    s = sysm.state.set(cover_x=jnp.asarray(cover_x, sysm.state.pos.dtype))
    s = s.set(**{k: jnp.asarray(v, getattr(s, k).dtype) for k, v in fields.items()})
    return sysm, stages, stages.rebuild(sysm.params, s)


def _static_force(spec, pos, cover_y, cover_x=0.0, **fields):
    """Force on a resting disk at ``pos`` (as ``_one_disk_state``)."""
    sysm, stages, s = _one_disk_state(spec, pos, cover_y, cover_x, **fields)
    s2, aux = stages.forces(sysm.params, s, s.vel, s.omega, s.cover_x)
    return np.asarray(s2.force[0]), s2, aux


@pytest.mark.parametrize("thickness_d", [0.0, 0.5])
def test_disk_pressed_on_a_bottom_blade_side(thickness_d):
    spec = _one_disk([("blade_thickness", thickness_d * 0.02)])
    r, L, h, nb = 0.5 * spec["d"], spec["L"], spec["h"], spec["n_blades"]
    xb = 1.5 * L / nb                                   # the second bottom blade
    delta = 1e-4
    x = xb - 0.5 * spec["blade_thickness"] - r + delta  # left of it, overlapping by delta
    f, s2, aux = _static_force(spec, (x, 0.5 * h), cover_y=10 * h)
    assert f[0] == pytest.approx(-spec["Y"] * r * delta, rel=1e-9)
    assert abs(f[1]) < 1e-9 * abs(f[0])
    assert float(aux["max_overlap"]) == pytest.approx(delta, rel=1e-9)


def test_disk_on_a_capsule_blade_tip():
    t = 0.01
    spec = _one_disk([("blade_thickness", t)])
    r, L, h, nb = 0.5 * spec["d"], spec["L"], spec["h"], spec["n_blades"]
    xb = 0.5 * L / nb
    delta = 2e-4
    ang = math.radians(30.0)                            # off the axis: the round end
    dist = r + 0.5 * t - delta
    pos = (xb + dist * math.sin(ang), h + dist * math.cos(ang))
    f, _, _ = _static_force(spec, pos, cover_y=10 * h)
    k = spec["Y"] * r * delta
    assert f == pytest.approx([k * math.sin(ang), k * math.cos(ang)], rel=1e-9)


def test_cover_blade_across_the_periodic_boundary():
    spec = _one_disk([("cover_velocity", 0.0)])   # (a moving blade adds its dashpot force)
    r, L, h = 0.5 * spec["d"], spec["L"], spec["h"]
    cover_x = L - 0.25 * r                              # blade 0 just left of x = L = 0
    delta = 1e-4
    x = (cover_x + r - delta) % L                       # right of it, across the boundary
    cover_y = 0.5
    f, _, _ = _static_force(spec, (x, cover_y - 0.5 * h), cover_y=cover_y, cover_x=cover_x)
    assert x < r                                        # the disk is at the start of the cell
    assert f[0] == pytest.approx(spec["Y"] * r * delta, rel=1e-9)
    assert abs(f[1]) < 1e-9 * abs(f[0])


@pytest.mark.parametrize("slipping", [False, True])
def test_disk_pushed_by_a_moving_cover_blade(slipping):
    """A disk at rest touching a cover blade that moves at V = cover_velocity
    toward it (and at W = cover_vy upward): the normal force is Y r delta +
    (gamma m / r) V (the blade approaches at V; docs/model.md 1.1, a wall has
    r_eff = r, m_eff = m), the tangential spring stretches by W dt in one
    step and drags the disk up with k_t W dt, or, with a spring already past
    the Coulomb cone, slips: the force is mu f_n and the spring is cut back to
    mu f_n / k_t (contact.tangential_history, LAMMPS' truncation). The cover
    feels the opposite force."""
    V, W = 1.2, 0.3                                     # cm/s
    spec = _one_disk([("cover_velocity", V), ("ramp_time", 0.0)])
    r, L, h, Y, dt = 0.5 * spec["d"], spec["L"], spec["h"], spec["Y"], spec["dt"]
    cover_x, cover_y, delta = 0.15 * L, 0.5, 1e-4
    kt = spec["kt_ratio"] * Y * r
    wall_hist = np.zeros((2, 4))
    # The cover blade is slot 3; a prestressed spring, far past the cone.
    wall_hist[0, 3] = 10 * spec["mu"] * Y * r * delta / kt if slipping else 0.0
    f, s2, aux = _static_force(spec, (cover_x + r - delta, cover_y - 0.5 * h), cover_y=cover_y,
                               cover_x=cover_x, step=10, cover_vy=W, wall_hist=wall_hist)
    m = float(s2.mass[0])
    dashpot = spec["gamma"] * m / r * V
    fn = Y * r * delta + dashpot
    assert dashpot > 0.01 * fn                          # the dashpot term is tested too
    ft = spec["mu"] * fn if slipping else kt * W * dt
    assert f == pytest.approx([fn, ft], rel=1e-9)
    assert float(s2.wall_hist[0, 3]) == pytest.approx(ft / kt, rel=1e-9)
    assert np.all(np.asarray(s2.wall_hist)[:, :3] == 0.0)
    assert [float(s2.cover_fx), float(s2.cover_fy)] == pytest.approx([-fn, -ft], rel=1e-9)
    assert float(aux["max_overlap"]) == pytest.approx(delta, rel=1e-9)


def test_wall_geometry_is_the_nearest_blade_by_brute_force():
    """cell.wall_geometry against every blade and its periodic images: slot
    1 (3) is the vector from the closest point of the nearest bottom (cover)
    blade, slots 0 and 2 from the plates, for random centres, with a cover
    blade close to the periodic boundary."""
    L, h, nb, t = 0.4, 0.04, 2, 0.005
    cover_x, cover_y = 0.39, 0.3
    rng = np.random.default_rng(0)
    pos = np.stack([rng.uniform(0, L, 400), rng.uniform(0, cover_y, 400)], -1)
    dx, dy, hw = (np.asarray(a, np.float64) for a in
                  cell.wall_geometry(jnp.asarray(pos), L, h, t, cover_x, cover_y, nb))
    assert hw.tolist() == pytest.approx([0.0, t / 2, 0.0, t / 2])
    spacing = L / nb

    def nearest(xs, lo, hi):
        cand = [(pos[:, 0] - (xk + j * L), pos[:, 1] - np.clip(pos[:, 1], lo, hi))
                for xk in xs for j in (-1, 0, 1)]
        v = np.array(cand)                                   # [blade image, 2, n]
        k = np.argmin(np.hypot(v[:, 0], v[:, 1]), axis=0)
        return v[k, 0, np.arange(len(pos))], v[k, 1, np.arange(len(pos))]
    bottom = nearest([(k + 0.5) * spacing for k in range(nb)], 0.0, h)
    cover = nearest([(cover_x + k * spacing) % L for k in range(nb)], cover_y - h, cover_y)
    tol = dict(rel=0, abs=1e-6 * L)
    assert dx[:, 1] == pytest.approx(bottom[0], **tol) and dy[:, 1] == pytest.approx(bottom[1], **tol)
    assert dx[:, 3] == pytest.approx(cover[0], **tol) and dy[:, 3] == pytest.approx(cover[1], **tol)
    assert np.all(dx[:, [0, 2]] == 0.0)
    assert dy[:, 0] == pytest.approx(pos[:, 1], **tol)
    assert dy[:, 2] == pytest.approx(pos[:, 1] - cover_y, **tol)


@pytest.fixture(scope="module")
def sheared():
    """A small float64 cell sheared for 0.03 s at 12 mm/s, and its systems."""
    sysm = packing.build_from_specs([S.make_spec("small", [("dtype", "float64"), ("K", 0.0),
                                                           ("cover_velocity", 1.2)])], [0],
                                    batched=False)
    run = Runner(sysm, verbose=False)
    for _ in range(4):
        run.chunk(run.records_multiple * 20)
    return sysm


def test_wall_list_equals_every_wall_slot(sheared):
    sysm = sheared
    p, s = sysm.params, sysm.state
    cfg = sysm.config
    assert 0 < cfg.wall_capacity < cfg.n
    dense = make_step(dataclasses.replace(cfg, wall_capacity=0), sysm.builder)
    listed = make_step(cfg, sysm.builder)
    s, lists = listed.contact_lists(p, s)
    a, aux_a = dense.forces(p, s, s.vel, s.omega, s.cover_x)
    b, aux_b = listed.forces(p, s, s.vel, s.omega, s.cover_x, lists=lists)
    # Contacts on every slot: plate, bottom blades, cover plate, cover blades.
    dx, dy, hw = cell.wall_geometry(s.pos, p.L, p.h, p.blade_thickness, s.cover_x, s.cover_y,
                                    cfg.n_blades)
    touching = np.asarray(jnp.sqrt(dx ** 2 + dy ** 2) < s.radius[:, None] + hw)
    assert touching[:, [0, 1, 3]].sum(0).min() >= 1   # (the cover plate rests on its blades)
    for k in ("force", "wall_hist", "cover_fx", "cover_fy"):
        np.testing.assert_allclose(np.asarray(getattr(b, k)), np.asarray(getattr(a, k)),
                                   rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(a.force))))
    assert int(aux_a["n_contacts"]) == int(aux_b["n_contacts"])
    # And a trajectory of 200 steps with its rebuilds.
    out = []
    for c in (dataclasses.replace(cfg, wall_capacity=0), cfg):
        adv, _ = make_advance(c, sysm.builder)
        st, sig = jax.jit(lambda p, s, adv=adv: adv(p, s, 10))(p, sysm.state)
        out.append((st, sig))
    np.testing.assert_allclose(np.asarray(out[1][0].pos), np.asarray(out[0][0].pos),
                               rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.asarray(out[1][1]["cover_force_x"]),
                               np.asarray(out[0][1]["cover_force_x"]), rtol=1e-9, atol=1e-9)
    assert int(out[1][0].nbr_error) == 0


def test_wall_capacity_bounds_the_densest_band():
    # A zigzag of disks along the plate, every centre within reach (y <
    # r + skin) and every overlap (with the plate and between disks) at the
    # limit: the densest band, which the bound must hold.
    spec = S.make_spec("paper-720", [("K", 0.0)])
    d, L, skin = spec["d"], spec["L"], spec["skin"]
    a = (1 - MAX_OVERLAP) * d
    y_lo, y_hi = 0.5 * d - MAX_OVERLAP * d, 0.5 * d + skin - 1e-9
    step_x = math.sqrt(a * a - (y_hi - y_lo) ** 2)
    n_zig = int(L / step_x)
    cap = cell.wall_capacity(L=L, h=spec["h"], d=d, thickness=0.0, skin=skin,
                             n_blades=spec["n_blades"], max_overlap=MAX_OVERLAP)
    assert n_zig < cap
    assert S.P.wall_capacity(spec) == min(spec["N"], cap)


def test_wall_list_overflow_is_flagged(sheared):
    sysm = sheared
    cfg = dataclasses.replace(sysm.config, wall_capacity=2)
    s, lists = make_step(cfg, sysm.builder).contact_lists(sysm.params, sysm.state)
    assert lists.walls.i.shape == (4, 2)
    assert int(s.nbr_error) & WALL_LIST_OVERFLOW


@pytest.mark.parametrize("half_step", [False, True])
def test_dashpot_velocity_of_a_step(half_step):
    """One step of a disk approaching the bottom plate with a force on it:
    the plate's normal force at the new position is k xi + c u, with u the
    predicted velocity v_n + dt a_n (the default) or, with
    ``half_step_dashpot``, the half-step velocity v_{n+1/2} (LAMMPS's)."""
    spec = _one_disk([("half_step_dashpot", half_step)])
    r, L, nb, Y, dt = 0.5 * spec["d"], spec["L"], spec["n_blades"], spec["Y"], spec["dt"]
    delta, v0, F0 = 1e-4, -0.5, -2.0                     # cm, cm/s, dyn
    force = np.zeros((2, 2))
    force[0, 1] = F0
    vel = np.zeros((2, 2))
    vel[0, 1] = v0
    sysm, stages, s = _one_disk_state(spec, (L / nb, r - delta), cover_y=0.5, vel=vel,
                                      force=force)
    assert sysm.config.half_step_dashpot == half_step
    s2, _ = stages.integrate(sysm.params, s)
    m = float(s.mass[0])
    v_half = v0 + 0.5 * dt * F0 / m
    u = v_half if half_step else v0 + dt * F0 / m
    y1 = float(s2.pos[0, 1])
    assert y1 == pytest.approx(r - delta + dt * v_half, rel=1e-12)
    fn = Y * r * (r - y1) + spec["gamma"] * m / r * (-u)  # a wall: r_eff = r, m_eff = m
    assert float(s2.force[0, 1]) == pytest.approx(fn, rel=1e-9)


def test_cover_blade_spring_reset_when_a_disk_wraps():
    """A disk touching a cover blade just left of x = L, its centre crossing
    x = L in the step: by default it keeps that contact's tangential spring;
    with ``cover_blade_wrap_reset`` the spring restarts from 0 (as in
    LAMMPS's in.shear, whose blade copies at x and x + L are fixes of their
    own): the step is then the default step from a zero spring, bit for
    bit. A disk that does not cross keeps it either way."""
    spec0 = _one_disk([("cover_velocity", 0.0)])
    r, L, h, dt = 0.5 * spec0["d"], spec0["L"], spec0["h"], spec0["dt"]
    kt = spec0["kt_ratio"] * spec0["Y"] * r
    eps, delta, cover_y = 1e-9, 1e-4, 0.5
    x0 = L - eps
    cover_x = x0 - r + delta                        # the blade overlaps the disk by delta
    h0 = 0.1 * spec0["mu"] * spec0["Y"] * r * delta / kt   # inside the Coulomb cone

    def step(reset, vx, spring):
        spec = _one_disk([("cover_velocity", 0.0), ("cover_blade_wrap_reset", reset)])
        vel, wall_hist = np.zeros((2, 2)), np.zeros((2, 4))
        vel[0, 0], wall_hist[0, cell.COVER_BLADE] = vx, spring
        # (No force at the start: the half kick moves it by dt vx exactly.)
        sysm, stages, s = _one_disk_state(spec, (x0, cover_y - 0.5 * h), cover_y=cover_y,
                                          cover_x=cover_x, vel=vel, wall_hist=wall_hist,
                                          force=np.zeros((2, 2)))
        return stages.integrate(sysm.params, s)[0]

    out = 2 * eps / dt                              # crosses x = L in the step
    kept, reset, fresh = step(False, out, h0), step(True, out, h0), step(False, out, 0.0)
    assert float(kept.pos[0, 0]) < r and float(kept.pos[0, 0]) > 0       # it wrapped
    assert float(kept.wall_hist[0, cell.COVER_BLADE]) == pytest.approx(h0, rel=1e-9)
    for f in ("wall_hist", "force", "pos", "cover_fx", "cover_fy"):
        np.testing.assert_array_equal(np.asarray(getattr(reset, f)), np.asarray(getattr(fresh, f)))
    assert float(reset.force[0, 1]) != float(kept.force[0, 1])   # the spring's force is gone
    # Moving away from the boundary (into the blade): no wrap, no reset.
    a, b = step(False, -out, h0), step(True, -out, h0)
    for f in ("wall_hist", "force", "pos"):
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))
    assert float(b.wall_hist[0, cell.COVER_BLADE]) == pytest.approx(h0, rel=1e-9)
