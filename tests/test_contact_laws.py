"""Contact laws against exact solutions (float64, CPU).

Everything runs on two tiny hand-placed systems of two disks (one without
and one with rotation), so only two step functions are compiled; the physical
parameters are pytree leaves and are changed without recompiling. The
neighbour list is built by brute force (``cell_list=0``): the cell list of a
system allocated with its disks far apart has one slot per cell and would
(correctly) flag an overflow when the two disks meet.

Exact results used:

* binary and wall collisions: the linear spring-dashpot m x'' + m c x' + k x
  = 0 with k = Y r_eff, c = gamma / r_eff (``params.spring_dashpot``);
* a disk on the plate: the tangential spring is f_t = -k_t (x - x_0) while
  it sticks (the elongation is the time integral of the tangential
  velocity), so a step load gives an undamped oscillation; on slip the
  friction force is mu m g;
* a rolling disk (I = m r^2 / 2): the spring elongation obeys
  xi'' = gx - 3 k_t xi / m, hence closed forms for v_x(t) and omega(t);
* the capillary bond of Eq. (4) as read in docs/model.md (C1).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran.engine.system as S
from jaxgran.model import cell
from jaxgran.model import contact
from jaxgran.model import params as P
from jaxgran.model.step import make_step
from jaxgran.engine import packing

N_BLOCKS = 80            # runner length: N_BLOCKS * rebuild_every steps


def _base(extra=()):
    ov = [("dtype", "float64"), ("K", 0.0), ("mu", 0.0), ("gravity", 0.0), ("N", 2),
          ("cell_list", 0), ("rebuild_every", 10)] + list(extra)
    return S.make_spec("small", ov, allow_sparse=True)


class Rig:
    """Two-disk system with a jitted fixed-length trajectory recorder."""

    def __init__(self, spec):
        self.spec = spec
        pos = np.array([[0.15, 0.2], [0.25, 0.2]])
        self.sys = S.assemble([spec], [0], [dict(pos=pos, cover_y=1.0)], batched=False)
        cfg, builder = self.sys.config, self.sys.builder
        self.stages = stages = make_step(cfg, builder)
        rb = cfg.rebuild_every
        self.r = 0.5 * spec["d"]
        self.m = spec["disk_mass"]

        def prepare(p, s):
            s = s.set(step=jnp.zeros_like(s.step), pos_ref=s.pos)
            return stages.initial_forces(p, stages.rebuild(p, s))

        def run(p, s):
            def block(s, _):
                s = stages.rebuild(p, s)

                def one(s, _):
                    s, _o = stages.step(p, s)
                    return s, dict(pos=s.pos, vel=s.vel, omega=s.omega,
                                   wall_hist=s.wall_hist[:, 0], force=s.force,
                                   torque=s.torque)
                return jax.lax.scan(one, s, None, length=rb)
            s, tr = jax.lax.scan(block, s, None, length=N_BLOCKS)
            tr = {k: v.reshape((-1,) + v.shape[2:]) for k, v in tr.items()}
            return s, tr

        self.prepare = jax.jit(prepare)
        self.run_ = jax.jit(run)
        self.forces = jax.jit(stages.forces)
        self.n_steps = N_BLOCKS * rb

    def params(self, **kw):
        return self.sys.params.set(**{k: jnp.asarray(v, jnp.float64) for k, v in kw.items()})

    def start(self, p, pos, vel=None, omega=None, wall_hist=None):
        s = self.sys.state
        s = s.set(pos=jnp.asarray(pos, jnp.float64),
                  vel=jnp.asarray(np.zeros((2, 2)) if vel is None else vel, jnp.float64),
                  omega=jnp.asarray(np.zeros(2) if omega is None else omega, jnp.float64),
                  hist=jnp.zeros_like(s.hist), bond=jnp.zeros_like(s.bond),
                  wall_hist=(jnp.zeros_like(s.wall_hist) if wall_hist is None
                             else jnp.asarray(wall_hist, jnp.float64)))
        return self.prepare(p, s)

    def run(self, p, s):
        s, tr = self.run_(p, s)
        assert int(s.nbr_error) == 0
        return s, {k: np.asarray(v) for k, v in tr.items()}


@pytest.fixture(scope="module")
def rig():
    return Rig(_base())


@pytest.fixture(scope="module")
def rig_rot():
    return Rig(_base([("rotation", 1)]))


def _trajectory(rig, p, s0):
    """Positions/velocities at t = k dt, k = 0..n_steps (initial included)."""
    _, tr = rig.run(p, s0)
    out = {}
    for key, init in (("pos", s0.pos), ("vel", s0.vel), ("omega", s0.omega),
                      ("wall_hist", s0.wall_hist[:, 0])):
        out[key] = np.concatenate([np.asarray(init)[None], tr[key]])
    out["t"] = np.arange(out["pos"].shape[0]) * float(p.dt)
    out["force"], out["torque"] = tr["force"], tr["torque"]
    return out


def _contact_window(t, xi):
    """Start and end time of the (single) contact, xi linearly interpolated."""
    inside = np.nonzero(xi > 0)[0]
    assert inside.size > 0, "no contact"
    a, b = inside[0], inside[-1]
    assert np.all(xi[a:b + 1] > 0), "contact not a single interval"
    assert 0 < a and b + 1 < len(xi), "contact not complete within the run"
    ta = t[a - 1] + (t[a] - t[a - 1]) * (-xi[a - 1]) / (xi[a] - xi[a - 1])
    tb = t[b] + (t[b + 1] - t[b]) * (-xi[b]) / (xi[b + 1] - xi[b])
    return ta, tb


# ---------------------------------------------------------------------------
# Collisions: restitution and contact duration
# ---------------------------------------------------------------------------

def _pair_collision(rig, gamma, steps_per_contact, v0=5.0):
    r, m, Y = rig.r, rig.m, rig.spec["Y"]
    exact = P.spring_dashpot(Y * r / 2.0, gamma / (r / 2.0), m / 2.0)
    dt = exact["t_contact"] / steps_per_contact
    p = rig.params(gamma=gamma, dt=dt)
    gap = 3.3 * (2 * v0) * dt                       # touch after ~3 steps
    pos = np.array([[0.2 - r - gap / 2, 0.2], [0.2 + r + gap / 2, 0.2]])
    s0 = rig.start(p, pos, vel=np.array([[v0, 0.0], [-v0, 0.0]]))
    tr = _trajectory(rig, p, s0)
    assert tr["t"][-1] > 2 * exact["t_contact"]
    dx = tr["pos"][:, 1] - tr["pos"][:, 0]
    xi = 2 * r - np.hypot(dx[:, 0], dx[:, 1])
    ta, tb = _contact_window(tr["t"], xi)
    v_rel = tr["vel"][-1, 1] - tr["vel"][-1, 0]
    e = v_rel[0] / (2 * v0)
    assert abs(v_rel[1]) < 1e-12
    # momentum conservation (pair forces are equal and opposite)
    assert np.allclose(tr["vel"][-1].sum(0), 0.0, atol=1e-12)
    return e, tb - ta, exact


def _wall_collision(rig, gamma, steps_per_contact, v0=5.0):
    r, m, Y = rig.r, rig.m, rig.spec["Y"]
    exact = P.spring_dashpot(Y * r, gamma / r, m)
    dt = exact["t_contact"] / steps_per_contact
    p = rig.params(gamma=gamma, dt=dt)
    gap = 3.3 * v0 * dt
    # disk 0 falls on the plate midway between the blades; disk 1 idles in mid-air
    pos = np.array([[0.2, r + gap], [0.05, 0.3]])
    s0 = rig.start(p, pos, vel=np.array([[0.0, -v0], [0.0, 0.0]]))
    tr = _trajectory(rig, p, s0)
    xi = r - tr["pos"][:, 0, 1]
    ta, tb = _contact_window(tr["t"], xi)
    e = tr["vel"][-1, 0, 1] / v0
    assert abs(tr["vel"][-1, 0, 0]) < 1e-12
    assert np.all(tr["vel"][:, 1] == 0.0)
    return e, tb - ta, exact


# heavily damped (preset gamma, pair e ~ 0.011) and lightly damped (gamma/10).
# The restitution of the heavy pair contact is very sensitive to the damping
# (d ln e / d ln zeta = -pi zeta / (1 - zeta^2)^1.5 = -13.5), which is what
# makes it a sharp test of the dashpot's time discretisation.
GAMMA = S.make_spec("small", [("N", 2)], allow_sparse=True)["gamma"]
COLLISIONS = [
    ("pair", 1.0, 200), ("pair", 0.1, 50),
    ("wall", 1.0, 50), ("wall", 0.1, 50),
]


@pytest.mark.parametrize("kind,gfac,spc", COLLISIONS)
def test_collision_restitution_and_duration(rig, kind, gfac, spc):
    f = _pair_collision if kind == "pair" else _wall_collision
    e, tc, exact = f(rig, GAMMA * gfac, spc)
    print(f"{kind} gamma*{gfac} {spc} steps/contact: e = {e:.6g} (exact "
          f"{exact['restitution']:.6g}, err {e / exact['restitution'] - 1:+.2e}), "
          f"t_c = {tc:.6g} s (exact {exact['t_contact']:.6g}, "
          f"err {tc / exact['t_contact'] - 1:+.2e})")
    assert e == pytest.approx(exact["restitution"], rel=1e-2)
    assert tc == pytest.approx(exact["t_contact"], rel=1e-2)


def test_pair_restitution_converges_at_second_order(rig):
    """Halving dt divides the restitution error by ~4 (a dashpot lagging by
    dt/2 -- half-step velocities -- would give a factor 2 and a ~25% error at
    100 steps per contact)."""
    exact = None
    errs = []
    for spc in (100, 200):
        e, _, exact = _pair_collision(rig, GAMMA, spc)
        errs.append(abs(e / exact["restitution"] - 1))
    print("pair restitution errors at 100, 200 steps/contact:", errs)
    assert errs[0] < 0.02
    assert errs[0] / errs[1] > 3.0


def test_preset_dt_is_accurate(rig):
    """At the preset's own dt (50 steps per shortest time scale) the restitution
    of both contact kinds is within 3% (the documented diagnostics hold)."""
    spec = rig.spec
    dt = P.auto_dt(spec)
    for f, sc in ((_pair_collision, "pair"), (_wall_collision, "wall")):
        exact = P.contact_scales(spec)[sc]
        e, tc, _ = f(rig, GAMMA, exact["t_contact"] / dt)
        assert e == pytest.approx(exact["restitution"], rel=3e-2), sc
        assert tc == pytest.approx(exact["t_contact"], rel=1e-2), sc


# ---------------------------------------------------------------------------
# Friction on the bottom plate (rotation off)
# ---------------------------------------------------------------------------

def _on_plate(rig, **kw):
    """Both disks resting on the plate (normal equilibrium), midway between blades."""
    g = 981.0
    p = rig.params(gravity=g, mu=0.5, **kw)
    r, m, Y = rig.r, rig.m, rig.spec["Y"]
    y_eq = r - m * g / (Y * r)
    pos = np.array([[0.2, y_eq], [0.0, y_eq]])
    kt = rig.spec["kt_ratio"] * Y * r
    return p, pos, kt


def test_static_friction_prestressed_holds(rig):
    """Below mu g with the spring at its equilibrium elongation the disk does not move."""
    mu, g = 0.5, 981.0
    gx = 0.9 * mu * g
    p, pos, kt = _on_plate(rig, gravity_x=gx)
    wh = np.zeros((2, cell.n_walls(rig.spec["n_blades"])))
    wh[:, 0] = rig.m * gx / kt
    s0 = rig.start(p, pos, wall_hist=wh)
    tr = _trajectory(rig, p, s0)
    # (minimum image: the disk at x = 0 may sit a rounding error left of it, at L)
    dx = cell.wrap_dx(tr["pos"][:, :, 0] - pos[None, :, 0], rig.spec["L"])
    assert np.max(np.abs(dx)) < 1e-12 * rig.spec["d"]
    assert np.max(np.abs(tr["vel"])) < 1e-9
    assert np.allclose(tr["wall_hist"], rig.m * gx / kt, rtol=1e-9)


def test_static_friction_step_load_oscillates_in_the_spring(rig):
    """A step load gx < mu g / 2 from rest: x - x0 = (m gx / k_t)(1 - cos w t),
    w = sqrt(k_t/m). There is no tangential dashpot, so the oscillation does not
    decay; the displacement stays within 2 m gx / k_t (a few 1e-4 d) and never slips."""
    mu, g = 0.5, 981.0
    gx = 0.4 * mu * g
    p, pos, kt = _on_plate(rig, gravity_x=gx)
    s0 = rig.start(p, pos)
    tr = _trajectory(rig, p, s0)
    m = rig.m
    w = math.sqrt(kt / m)
    assert tr["t"][-1] * w / (2 * math.pi) > 2.0          # > 2 periods
    amp = m * gx / kt
    exact = amp * (1.0 - np.cos(w * tr["t"]))
    for i in range(2):
        dx = tr["pos"][:, i, 0] - pos[i, 0]
        assert np.max(np.abs(dx - exact)) < 1e-2 * amp
        assert np.max(np.abs(dx)) <= 2 * amp * (1 + 1e-3)
        # the spring elongation is the displacement (sticking throughout)
        assert np.allclose(tr["wall_hist"][:, i], dx, rtol=0, atol=1e-9 * amp)
        assert np.max(np.abs(tr["vel"][:, i, 0])) <= gx / w * (1 + 1e-2)
        assert np.max(np.abs(tr["pos"][:, i, 1] - pos[i, 1])) < 1e-12


def test_sliding_friction_acceleration(rig):
    """Above mu g the disk slides with acceleration gx - mu g (kinetic friction mu m g)."""
    mu, g = 0.5, 981.0
    gx = 2.0 * mu * g
    p, pos, kt = _on_plate(rig, gravity_x=gx)
    s0 = rig.start(p, pos)
    tr = _trajectory(rig, p, s0)
    t, v = tr["t"], tr["vel"][:, 0, 0]
    cap = mu * rig.m * g / kt
    slip = np.nonzero(np.isclose(tr["wall_hist"][:, 0], cap, rtol=1e-9))[0]
    assert slip.size and slip[0] < len(t) // 4
    k0, k1 = slip[0] + 5, len(t) - 1
    assert np.allclose(tr["wall_hist"][k0:, 0], cap, rtol=1e-9)  # slipping throughout
    a = (v[k1] - v[k0]) / (t[k1] - t[k0])
    assert a == pytest.approx(gx - mu * g, rel=1e-2)
    # and exactly: force = m gx - mu m g during the slip
    assert np.allclose(tr["force"][k0:, 0, 0], rig.m * (gx - mu * g), rtol=1e-9)
    print(f"sliding acceleration {a:.8g} (exact {gx - mu * g:.8g})")


# ---------------------------------------------------------------------------
# Rotation switch: rolling with I = m r^2 / 2
# ---------------------------------------------------------------------------

def test_rolling_without_slip(rig_rot):
    """gx = 1.2 mu g: a non-rotating disk would slide; a rotating one rolls.

    With xi the spring elongation (contact-point displacement), xi' = v + omega r,
    m v' = m gx - k_t xi and I omega' = -r k_t xi give, for I = m r^2/2,
    xi'' = gx - 3 k_t xi / m: the mean acceleration is 2 gx / 3 and
        v(t) = 2 gx t / 3 + (gx / 3) sin(w t) / w,
        omega(t) = -(2 gx / 3 r) (t - sin(w t) / w),      w = sqrt(3 k_t / m).
    The peak friction 2 m gx / 3 < mu m g, so it never slips.
    """
    rig = rig_rot
    mu, g = 0.5, 981.0
    gx = 1.2 * mu * g
    p, pos, kt = _on_plate(rig, gravity_x=gx)
    s0 = rig.start(p, pos)
    tr = _trajectory(rig, p, s0)
    t, r, m = tr["t"], rig.r, rig.m
    w = math.sqrt(3 * kt / m)
    assert t[-1] * w / (2 * math.pi) > 2.0
    v_ex = 2 * gx * t / 3 + gx / 3 * np.sin(w * t) / w
    om_ex = -(2 * gx / (3 * r)) * (t - np.sin(w * t) / w)
    scale_v = 2 * gx * t[-1] / 3
    for i in range(2):
        assert np.max(np.abs(tr["vel"][:, i, 0] - v_ex)) < 1e-3 * scale_v
        assert np.max(np.abs(tr["omega"][:, i] - om_ex)) < 1e-3 * scale_v / r
        # no slip: |k_t xi| < mu m g all along
        assert np.max(np.abs(kt * tr["wall_hist"][:, i])) < mu * m * g
        # torque = r f_t with f_t the friction force on the disk
        ft = tr["force"][:, i, 0] - m * gx
        assert np.allclose(tr["torque"][:, i], r * ft, rtol=1e-12, atol=1e-15)
    # mean acceleration over whole periods
    n_per = int(t[-1] * w / (2 * math.pi))
    k1 = int(round(n_per * 2 * math.pi / w / float(p.dt)))
    a = (tr["vel"][k1, 0, 0] - tr["vel"][0, 0, 0]) / t[k1]
    assert a == pytest.approx(2 * gx / 3, rel=1e-2)
    print(f"rolling: mean acceleration {a:.6g} (2 gx/3 = {2 * gx / 3:.6g})")


def test_rolling_with_slip(rig_rot):
    """gx = 4 mu g > 3 mu g: slides and spins up, a = gx - mu g,
    omega' = -r mu m g / I = -2 mu g / r."""
    rig = rig_rot
    mu, g = 0.5, 981.0
    gx = 4.0 * mu * g
    p, pos, kt = _on_plate(rig, gravity_x=gx)
    s0 = rig.start(p, pos)
    tr = _trajectory(rig, p, s0)
    t, r = tr["t"], rig.r
    cap = mu * rig.m * g / kt
    slip = np.nonzero(np.isclose(tr["wall_hist"][:, 0], cap, rtol=1e-9))[0]
    assert slip.size and slip[0] < len(t) // 4
    k0, k1 = slip[0] + 5, len(t) - 1
    assert np.allclose(tr["wall_hist"][k0:, 0], cap, rtol=1e-9)
    dT = t[k1] - t[k0]
    a = (tr["vel"][k1, 0, 0] - tr["vel"][k0, 0, 0]) / dT
    alpha = (tr["omega"][k1, 0] - tr["omega"][k0, 0]) / dT
    assert a == pytest.approx(gx - mu * g, rel=1e-2)
    assert alpha == pytest.approx(-2 * mu * g / r, rel=1e-2)
    # the contact point keeps slipping forward: v + omega r > 0 and growing
    vc = tr["vel"][k0:, 0, 0] + tr["omega"][k0:, 0] * r
    assert np.all(np.diff(vc) > 0)


# ---------------------------------------------------------------------------
# Capillary bond
# ---------------------------------------------------------------------------

def test_capillary_bond_pulled_apart(rig):
    """Prescribed separations (forces called directly, velocities 0, gravity 0,
    mu 0): f_cap = K r_eff max(dist, d_ij) while the gap is below 0.1 d_min, 0 at
    and beyond rupture, 0 when brought back without touching, recreated by a new
    contact. Unequal disks, so r_eff, d_ij and d_min are all distinct."""
    K = 41.4 * P.RESCALE
    Y, rupt = rig.spec["Y"], rig.spec["bond_rupture"]
    p = rig.params(K=K, mu=0.0, gravity=0.0, dt=P.auto_dt(rig.spec))
    r0, r1 = 0.01, 0.007
    m0 = rig.m * (r0 / rig.r) ** 2
    m1 = rig.m * (r1 / rig.r) ** 2
    r_eff, d_ij, d_min = r0 * r1 / (r0 + r1), r0 + r1, 2 * min(r0, r1)
    gap_rupt = rupt * d_min
    s = rig.sys.state.set(radius=jnp.asarray([r0, r1]), mass=jnp.asarray([m0, m1]),
                          hist=jnp.zeros_like(rig.sys.state.hist),
                          bond=jnp.zeros_like(rig.sys.state.bond))
    zero_v, zero_w = jnp.zeros((2, 2)), jnp.zeros(2)
    x0, y0 = 0.18, 0.2
    cos, sin = math.cos(0.3), math.sin(0.3)          # an oblique pair axis
    nvec = np.array([cos, sin])
    rebuild = jax.jit(rig.stages.rebuild)

    def at_gap(s, gap):
        dist = d_ij + gap
        pos = np.array([[x0, y0], [x0 + dist * cos, y0 + dist * sin]])
        s = rebuild(p, s.set(pos=jnp.asarray(pos)))
        s, aux = rig.forces(p, s, zero_v, zero_w, jnp.asarray(0.0))
        return s, aux, np.asarray(s.force)

    def expected(gap, bonded):
        dist = d_ij + gap
        xi = -gap
        fn = Y * r_eff * xi if xi > 0 else 0.0
        fcap = K * r_eff * max(dist, d_ij) if bonded else 0.0
        return (fcap - fn) * nvec                        # force on disk 0

    def check(f, gap, bonded, aux):
        ex = expected(gap, bonded)
        scale = K * r_eff * d_ij
        assert np.allclose(f[0], ex, rtol=1e-10, atol=1e-10 * scale), (gap, f[0], ex)
        assert np.allclose(f[1], -ex, rtol=1e-10, atol=1e-10 * scale)
        assert float(aux["n_bonds"]) == (1.0 if bonded else 0.0)

    # never touched, inside the bond range: no bond
    s, aux, f = at_gap(s, 0.5 * gap_rupt)
    check(f, 0.5 * gap_rupt, False, aux)
    # from overlap through rupture
    gaps = np.concatenate([np.linspace(-0.05 * d_min, 0.0, 6),
                           np.linspace(0.0, gap_rupt, 12)[1:-1],
                           [gap_rupt * (1 - 1e-6)]])
    for gap in gaps:
        s, aux, f = at_gap(s, gap)
        check(f, gap, True, aux)
        # net force on disk 0 along n (towards disk 1): repulsive only for
        # overlaps beyond the cohesive overlap K d_ij / Y, attractive otherwise
        if -gap > 1.01 * K * d_ij / Y:
            assert (f[0] @ nvec) < 0
        elif -gap < 0.99 * K * d_ij / Y:
            assert (f[0] @ nvec) > 0
    # attraction just before rupture: K r_eff (d_ij + 0.1 d_min)
    assert np.linalg.norm(f[0]) == pytest.approx(K * r_eff * (d_ij + gap_rupt), rel=1e-6)
    for gap in (gap_rupt * (1 + 1e-6), 1.5 * gap_rupt, 2.0 * gap_rupt):
        s, aux, f = at_gap(s, gap)
        check(f, gap, False, aux)
    # back inside the bond range without touching: still broken
    for gap in (0.9 * gap_rupt, 0.3 * gap_rupt, 1e-6 * d_min):
        s, aux, f = at_gap(s, gap)
        check(f, gap, False, aux)
    # a new contact creates a new bond, which then survives separation
    for gap, bonded in ((-1e-3 * d_min, True), (0.0, True), (0.5 * gap_rupt, True),
                        (0.99 * gap_rupt, True), (1.01 * gap_rupt, False)):
        s, aux, f = at_gap(s, gap)
        check(f, gap, bonded, aux)


def test_capillary_bond_created_on_touch_exactly():
    """capillary_bond unit cases: touching at dist == d_contact creates a bond."""
    b, f = contact.capillary_bond(jnp.asarray(False), jnp.asarray(0.02), 0.02, 0.02, 0.005,
                                  10.0, 0.1)
    assert bool(b) and float(f) == pytest.approx(10.0 * 0.005 * 0.02)
    b, f = contact.capillary_bond(jnp.asarray(False), jnp.asarray(0.0201), 0.02, 0.02, 0.005,
                                  10.0, 0.1)
    assert not bool(b) and float(f) == 0.0


# ---------------------------------------------------------------------------
# Unit tests of the tangential history
# ---------------------------------------------------------------------------

def _th(xi_t, v_t, dt, inc, fn, kt, mu):
    a = [jnp.asarray(x, jnp.float64) for x in (xi_t, v_t, dt)]
    out = contact.tangential_history(a[0], a[1], a[2], jnp.asarray(inc), jnp.asarray(fn, jnp.float64),
                                     jnp.asarray(kt, jnp.float64), jnp.asarray(mu, jnp.float64))
    return [np.asarray(o) for o in out]


def test_tangential_history_stick():
    # trial 0.1 + 2 * 0.01 = 0.12; |f| = 1.2 < mu |f_n| = 2.5
    xi, ft = _th(0.1, 2.0, 0.01, True, 5.0, 10.0, 0.5)
    assert xi == pytest.approx(0.12, rel=1e-14)
    assert ft == pytest.approx(-1.2, rel=1e-14)
    xi, ft = _th(-0.1, -2.0, 0.01, True, 5.0, 10.0, 0.5)
    assert xi == pytest.approx(-0.12) and ft == pytest.approx(1.2)
    # exactly on the cone is still stick
    xi, ft = _th(0.25, 0.0, 0.01, True, 5.0, 10.0, 0.5)
    assert xi == pytest.approx(0.25) and ft == pytest.approx(-2.5)


def test_tangential_history_slip_truncates():
    # trial 0.3 + 0.1 = 0.4, |f| = 4 > 2.5: truncated to 2.5 / 10
    xi, ft = _th(0.3, 10.0, 0.01, True, 5.0, 10.0, 0.5)
    assert xi == pytest.approx(0.25, rel=1e-14)
    assert ft == pytest.approx(-2.5, rel=1e-14)
    xi, ft = _th(-0.3, -10.0, 0.01, True, 5.0, 10.0, 0.5)
    assert xi == pytest.approx(-0.25) and ft == pytest.approx(2.5)
    # the cap uses |f_n| (a slightly attractive dashpot force at the end of a contact)
    xi, ft = _th(0.3, 10.0, 0.01, True, -5.0, 10.0, 0.5)
    assert xi == pytest.approx(0.25) and ft == pytest.approx(-2.5)
    # mu = 0: no friction at all, no history
    xi, ft = _th(0.3, 10.0, 0.01, True, 5.0, 10.0, 0.0)
    assert xi == 0.0 and ft == 0.0
    # k_t = 0: no spring, no NaN
    xi, ft = _th(0.3, 10.0, 0.01, True, 5.0, 0.0, 0.5)
    assert np.isfinite(xi) and ft == 0.0


def test_tangential_history_reset_out_of_contact():
    xi, ft = _th(0.3, 10.0, 0.01, False, 0.0, 10.0, 0.5)
    assert xi == 0.0 and ft == 0.0
    # a new contact starts from zero elongation: first increment only
    xi, ft = _th(xi, 1.0, 0.01, True, 5.0, 10.0, 0.5)
    assert xi == pytest.approx(0.01) and ft == pytest.approx(-0.1)


def test_tangential_history_random_cone():
    """Elementwise on [n, m] arrays: |f_t| <= mu |f_n| always, f_t = -k_t xi_t,
    stick leaves the trial elongation untouched, slip puts it on the cone."""
    rng = np.random.default_rng(1)
    shape = (7, 5)
    xi_t = rng.normal(size=shape)
    v_t = rng.normal(size=shape) * 50
    fn = rng.normal(size=shape) * 3
    kt = rng.uniform(0.5, 5, size=shape)
    inc = rng.uniform(size=shape) < 0.8
    xi, ft = _th(xi_t, v_t, 0.01, inc, fn, kt, 0.4)
    trial = xi_t + v_t * 0.01
    cap = 0.4 * np.abs(fn)
    assert np.all(np.abs(ft) <= cap * (1 + 1e-12))
    assert np.allclose(ft, -kt * xi, rtol=1e-12, atol=1e-14)
    stick = inc & (kt * np.abs(trial) <= cap)
    slip = inc & ~stick
    assert stick.any() and slip.any() and (~inc).any()
    assert np.allclose(xi[stick], trial[stick], rtol=1e-14)
    assert np.allclose(np.abs(xi[slip]), cap[slip] / kt[slip], rtol=1e-12)
    assert np.all(np.sign(xi[slip]) == np.sign(trial[slip]))
    assert np.all(xi[~inc] == 0.0) and np.all(ft[~inc] == 0.0)


# --- collective stability of the explicit step (params.stability_limit) ---

def test_triangular_lattice_mode_is_six_contacts():
    """The largest eigenvalue of sum_contacts n n^T (normal projection, unit
    k/m) of a periodic close-packed lattice is 6: LATTICE_FACTOR."""
    n = 8
    D = np.zeros((2 * n * n, 2 * n * n))
    for i in range(n):
        for j in range(n):
            a = i * n + j
            for di, dj in ((1, 0), (0, 1), (-1, 1), (-1, 0), (0, -1), (1, -1)):
                b = ((i + di) % n) * n + (j + dj) % n
                v = np.array([di + 0.5 * dj, dj * np.sqrt(3) / 2])
                Pm = np.outer(v, v) / (v @ v)
                D[2 * a:2 * a + 2, 2 * a:2 * a + 2] += Pm
                D[2 * a:2 * a + 2, 2 * b:2 * b + 2] -= Pm
    lam = np.linalg.eigvalsh(D).max()
    assert lam == pytest.approx(P.LATTICE_FACTOR, rel=1e-12)
    assert lam <= P.COLLECTIVE_FACTOR


def test_scheme_stability_region():
    """The predicted-velocity dashpot: stable for c dt < 1 (a = 0), unstable
    above; undamped Verlet: stable for (w dt)^2 < 4."""
    assert P.scheme_spectral_radius(0.0, 0.99) <= 1.0 + 1e-12
    assert P.scheme_spectral_radius(0.0, 1.01) > 1.0
    assert P.scheme_spectral_radius(3.99, 0.0) <= 1.0 + 1e-9
    assert P.scheme_spectral_radius(4.01, 0.0) > 1.0


def test_auto_dt_and_validate_follow_gamma():
    base = S.make_spec("small")
    assert base["dt"] == pytest.approx(4.240314776518928e-06, rel=1e-12)   # presets unchanged
    for g in (180.0, 300.0, 4 * 121.2435565):
        sp = S.make_spec("small", [("gamma", g)])
        assert sp["dt"] <= P.STABILITY_SAFETY * P.stability_limit(sp) * (1 + 1e-12)
        assert sp["dt"] < base["dt"]
    with pytest.raises(P.ParameterError, match="close-packed disk has 6 damped contacts"):
        S.make_spec("small", [("gamma", 4 * 121.2435565), ("dt", 4.24e-6)])


def test_strong_damping_settles_and_shears(tmp_path, monkeypatch):
    """gamma = 1.5x the preset exploded while settling (3x dt above the
    lattice limit): it now settles and shears on the small cell."""
    from jaxgran.engine.api import run
    monkeypatch.setenv("JAXGRAN_CACHE", str(tmp_path))
    spec = S.make_spec("small", [("gamma", 181.86), ("cover_velocity", 2.4)])
    res = run(packing.build_from_specs([spec], [3], batched=False), duration=0.004, warmup=0.002,
              progress=False, verbose=False)
    assert np.all(np.isfinite(res.signals["cover_force_x"]))
