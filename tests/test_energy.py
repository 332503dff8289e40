"""Energy conservation of the elastic, frictionless, cohesionless system.

Forty disks with random velocities (~ sqrt(g d)) bounce in the small cell
under gravity, with the free cover (preset mass, 200 disks) released just
above them: gamma = 0, mu = 0, K = 0. The total energy of the obs,
kinetic_energy + potential_energy (disk and cover kinetic energy, gravity of
disks and cover, normal springs of pair and wall contacts), must then be
conserved by velocity Verlet up to its discretisation error.

Time step. The contact force is linear in the overlap and switches on and off
at xi = 0, so Verlet's energy error has two parts: (i) a bounded oscillation
of relative size ~ (omega0 dt)^2 of the energy *in* the contacts, present
while a contact lasts, and (ii) a permanent error per collision that depends
on where within a step the contact starts and ends, O(dt^3) per collision
(measured on an elastic binary collision: up to 3e-5, 4e-6, 5e-7 of the
collision energy at 50, 100, 200 steps per contact). For this system the
largest relative deviation over 1e4 steps is 3.2e-4, 2.8e-5, 3.7e-6 and
1.1e-7 at 50, 100, 200 and 400 steps per contact (at 50 the cover's impact
also moves disks by more than skin/2 between rebuilds, disp_ratio 1.16, which
the driver would reject); the 1e-6 bound therefore needs
400 steps per contact (1e4 steps = 5.3 ms: the cover lands and falls 0.66 d,
~5 contacts at any time). The deviation converges as dt -> 0, which rules out
a bookkeeping error (a missing or double-counted energy term would give an
error independent of dt; see test_energy_error_converges). At 50 steps per
contact the 1e-4 level is the integrator's, not a drift of the bookkeeping.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np

import jaxgran.engine.system as S
from jaxgran.model import params as P
from jaxgran.model.advance import make_advance
from jaxgran.engine import packing

N = 40
N_STEPS = 10_000
RECORD = 10
STEPS_PER_CONTACT = 400


CHUNK = 200                      # records per compiled advance call (2000 steps)
_CACHE = {}


def _system(dtype):
    """One assembled system and one compiled advance per dtype (dt is a leaf)."""
    if dtype in _CACHE:
        return _CACHE[dtype]
    ov = [("dtype", dtype), ("gamma", 0.0), ("mu", 0.0), ("K", 0.0), ("N", N),
          ("cover_velocity", 0.0), ("record_every", RECORD), ("rebuild_every", 10),
          ("cell_list", 0)]
    spec = S.make_spec("small", ov, allow_sparse=True)
    pos, cover_y = packing.lattice_packing(spec, 0)
    d = spec["d"]
    # the cover blades' tips start 0.02 d above the top disk (lattice: 0.2 d)
    cover_y -= 0.18 * d
    rng = np.random.default_rng(0)
    vel = rng.normal(size=pos.shape) * math.sqrt(spec["gravity"] * d)
    sysm = S.assemble([spec], [0], [dict(pos=pos, cover_y=cover_y)], batched=False)
    adv, stages = make_advance(sysm.config, sysm.builder)
    run = jax.jit(lambda p, s: adv(p, s, CHUNK))
    init = jax.jit(stages.initial_forces)
    forces = jax.jit(stages.forces)
    m, g, M = spec["disk_mass"], spec["gravity"], spec["cover_mass"]
    E0 = 0.5 * m * np.sum(vel ** 2) + g * (m * np.sum(pos[:, 1]) + M * cover_y)
    st = sysm.state.set(vel=jnp.asarray(vel, sysm.state.pos.dtype))
    # the lattice has no contacts: no elastic energy in E0
    _, aux = forces(sysm.params, st, st.vel, st.omega, jnp.asarray(0.0, st.pos.dtype))
    assert float(aux["n_contacts"]) == 0.0
    _CACHE[dtype] = (sysm, st, run, init, E0)
    return _CACHE[dtype]


def _run(dtype, steps_per_contact=STEPS_PER_CONTACT, n_steps=N_STEPS):
    sysm, st, run, init, E0 = _system(dtype)
    t_c = P.contact_scales(sysm.spec)["wall"]["t_contact"]   # = pi / omega0 (gamma = 0)
    p = sysm.params.set(dt=jnp.asarray(t_c / steps_per_contact, sysm.params.dt.dtype))
    s = init(p, st)
    assert n_steps % (CHUNK * RECORD) == 0
    parts = []
    for _ in range(n_steps // (CHUNK * RECORD)):
        s, o = run(p, s)
        parts.append({k: np.asarray(v, np.float64) for k, v in o.items()})
    obs = {k: np.concatenate([q[k] for q in parts]) for k in parts[0]}
    assert int(s.nbr_error) == 0
    assert float(s.disp_ratio) < 1.0                         # skin respected
    ke = obs["kinetic_energy"]
    E = ke + obs["potential_energy"]
    dev = np.max(np.abs(E - E0)) / E0
    d = sysm.spec["d"]
    return dict(dev=dev, end=(E[-1] - E0) / E0, E0=E0, ke_max=ke.max(),
                max_overlap=np.max(obs["max_overlap"]) / d,
                cover_drop=(float(st.cover_y) - obs["cover_height"][-1]) / d,
                mean_contacts=np.mean(obs["n_contacts"]), t=obs["time"][-1])


def _report(tag, info):
    print(f"{tag}: max |E-E0|/E0 = {info['dev']:.3e}, end {info['end']:+.3e} "
          f"(E0 = {info['E0']:.4g} erg, max KE {info['ke_max']:.3g} erg, "
          f"max overlap {info['max_overlap']:.3f} d, cover fell {info['cover_drop']:.2f} d, "
          f"mean contacts {info['mean_contacts']:.1f}, t = {info['t']:.3g} s)")


def test_energy_conserved_float64():
    info = _run("float64")
    _report("float64", info)
    # the test is not vacuous: the cover lands, the disks collide
    assert info["cover_drop"] > 0.2 and info["mean_contacts"] > 3
    assert info["ke_max"] > 0.1 * info["E0"]
    assert info["dev"] < 1e-6


def test_energy_conserved_float32():
    """float32: same system and dt; rounding of the position increments
    (dt v ~ 1e-6 cm against an ulp of ~1e-8 cm) adds a random
    walk of the elastic energy; 1e-3 is a loose bound (measured 2.5e-5)."""
    info = _run("float32")
    _report("float32", info)
    assert info["dev"] < 1e-3


def test_energy_error_converges():
    """Over the same physical time the deviation falls by ~4 when dt is halved
    (100 -> 200 steps per contact; measured 3.6: the largest deviation is set by
    one impact, so the ratio is noisy). The bound, a factor 2.5 (order > 1.3),
    separates a converging integration error from a bookkeeping error, which
    would not decrease with dt."""
    a = _run("float64", 100, 2000)
    b = _run("float64", 200, 4000)
    print(f"same time: 100 steps/contact {a['dev']:.3e}, 200 steps/contact {b['dev']:.3e}")
    assert b["dev"] < a["dev"] / 2.5


def _run_load(dtype, *, mass_factor, load_over_weight, n_chunks):
    """The system above with the cover's mass times ``mass_factor`` and an
    extra load of ``load_over_weight`` of its preset weight M g; the
    records and the energy relative to E0 with the load's term."""
    sysm, st, run, init, _ = _system(dtype)
    spec = sysm.spec
    M, g = spec["cover_mass"], spec["gravity"]
    t_c = P.contact_scales(spec)["wall"]["t_contact"]
    dt_ = sysm.params.dt.dtype
    p = sysm.params.set(dt=jnp.asarray(t_c / STEPS_PER_CONTACT, dt_),
                        cover_mass=jnp.asarray(mass_factor * M, dt_),
                        cover_load=jnp.asarray(load_over_weight * M * g, dt_))
    s = init(p, st)
    parts = []
    for _ in range(n_chunks):
        s, o = run(p, s)
        parts.append({k: np.asarray(v, np.float64) for k, v in o.items()})
    obs = {k: np.concatenate([q[k] for q in parts]) for k in parts[0]}
    m = spec["disk_mass"]
    vel = np.asarray(st.vel, np.float64)
    pos = np.asarray(st.pos, np.float64)
    y0 = float(st.cover_y)
    E0 = (0.5 * m * np.sum(vel ** 2) + g * m * np.sum(pos[:N, 1])
          + (mass_factor * M * g + load_over_weight * M * g) * y0)
    E = obs["kinetic_energy"] + obs["potential_energy"]
    return obs, y0, float(np.max(np.abs(E - E0)) / E0)


def test_cover_load_sets_inertia_and_weight_apart():
    """The extra vertical force on the cover (``cover_load``): before the
    cover meets a disk it falls freely, y = y0 - a t^2 / 2 with a = g +
    cover_load / M (velocity Verlet is exact at constant acceleration):
    4 g for four times the weight on the same mass, g / 4 for four times
    the mass with its weight kept by an upward load of -3 M g. Then it
    lands, and the energy with the load's term (M g + cover_load) y_c is
    conserved as without it."""
    for mass_factor, load, accel in ((1.0, 3.0, 4.0), (4.0, -3.0, 0.25)):
        obs, y0, dev = _run_load("float64", mass_factor=mass_factor, load_over_weight=load,
                                 n_chunks=2)
        g = 981.0
        free = np.cumsum(obs["cover_force_y"] != 0.0) == 0     # records before any touch
        assert free.sum() >= 5, free.sum()
        t = obs["time"][free]
        np.testing.assert_allclose(obs["cover_height"][free], y0 - 0.5 * accel * g * t ** 2,
                                   rtol=1e-12, atol=0)
        assert np.any(obs["cover_force_y"] > 0)                 # it lands on the bed
        assert dev < 1e-6, (mass_factor, load, dev)
