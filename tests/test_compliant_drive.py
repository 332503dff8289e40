"""The compliant drive (``Config.compliant_drive``, ``drive.spring_force``):
the cover pulled horizontally through a spring ``k_drive`` and a dashpot
``c_drive`` from an anchor moving with the drive schedule.

Exact results: a cover that touches nothing (every disk slot masked, no
gravity) and is pulled from rest by an anchor at constant velocity ``V`` is
a damped oscillator in the spring's stretch, ``e'' + 2 zeta w0 e' + w0^2 e
= 0`` with ``e(0) = 0``, ``e'(0) = V``:

    e(t) = V / wd exp(-zeta w0 t) sin(wd t),  v_c = V - e'

and without the dashpot the anchor's work equals the energy of cover and
spring, ``M v_c^2 / 2 + k e^2 / 2 = V M v_c`` (the anchor's work ``V int k e
dt`` is ``V`` times the cover's momentum). Velocity Verlet is second order
in ``w0 dt``; the drive's dashpot sees the half-step velocity, first order
in ``c dt / M`` (drive.py). On a real bed the drive is run against the
rigid one: a stiff spring holds the cover to the anchor's path."""
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran.engine.runner import Runner
from jaxgran.viz import stick_slip as SS

V = 1.2                       # cm/s
PERIOD_STEPS = 400            # the spring's period in time steps
RECORDS = 40                  # 800 steps: two periods


def _free_cover(zeta: float, period_steps: int = PERIOD_STEPS):
    """A small-cell system whose cover touches nothing and feels no gravity,
    pulled from rest at ``V`` through a spring of period ``period_steps``
    dt and damping ratio ``zeta``; ``(runner, M, k, c)``."""
    s = jg.build_system("small", overrides=[("dtype", "float64"), ("compliant_drive", 1),
                                            ("k_drive", 1.0), ("ramp_time", 0.0),
                                            ("cover_velocity", V)])
    M, dt = s.spec["cover_mass"], s.spec["dt"]
    w0 = 2 * np.pi / (period_steps * dt)
    k, c = M * w0 ** 2, 2 * zeta * M * w0
    p = s.params.set(k_drive=jnp.asarray(k, jnp.float64), c_drive=jnp.asarray(c, jnp.float64),
                     gravity=jnp.zeros_like(s.params.gravity))
    # (The forces at t = 0 too: the state carries the settled bed's, which
    # the first half kick reads.)
    z = jnp.zeros_like
    st = s.state.set(mask=z(s.state.mask), vel=z(s.state.vel), cover_vy=z(s.state.cover_vy),
                     force=z(s.state.force), cover_fx=z(s.state.cover_fx),
                     cover_fy=z(s.state.cover_fy))
    return Runner(dataclasses.replace(s, params=p, state=st), verbose=False), M, k, c


@pytest.fixture(scope="module")
def undamped():
    r, M, k, c = _free_cover(0.0)
    return r.chunk(RECORDS), M, k


def _exact(t, M, k, c):
    w0 = np.sqrt(k / M)
    zeta = c / (2 * M * w0)
    wd = w0 * np.sqrt(1 - zeta ** 2)
    env = np.exp(-zeta * w0 * t)
    e = V / wd * env * np.sin(wd * t)
    de = V * env * (np.cos(wd * t) - zeta * w0 / wd * np.sin(wd * t))
    return e, V - de


def test_a_free_cover_pulled_through_a_spring_is_the_exact_oscillator(undamped):
    sig, M, k = undamped
    t = np.asarray(sig["time"])
    e, vc = _exact(t, M, k, 0.0)
    amp = V / np.sqrt(k / M)
    # Second order: Verlet's frequency error (w0 dt)^2 / 24 makes a phase
    # error of 1.3e-4 after two periods (w0 dt = 2 pi / 400); measured
    # 1.29e-4 of the amplitude in e, 1.13e-4 of V in v_c.
    np.testing.assert_allclose(sig["drive_stretch"], e, rtol=0, atol=2e-4 * amp)
    np.testing.assert_allclose(sig["cover_vx"], vc, rtol=0, atol=2e-4 * V)
    # The spring's force is k e (no dashpot), and nothing else acts on the cover.
    np.testing.assert_allclose(sig["drive_force"], k * e, rtol=0, atol=2e-4 * k * amp)
    assert np.all(np.asarray(sig["cover_force_x"]) == 0.0)
    # The cover's position follows its velocity (wrapped into [0, L)).
    assert np.all((np.asarray(sig["cover_x"]) >= 0) & (np.asarray(sig["cover_x"]) < 0.4))


def test_the_error_is_second_order_in_dt(undamped):
    """Half the step over one period (the same records): the error falls by
    (1/2)^2 for the step and 1/2 for the time, 1/8 (1/4 if it were first
    order); measured 1/8.0."""
    sig, M, k = undamped
    r, M, k2, _ = _free_cover(0.0, 2 * PERIOD_STEPS)
    fine = r.chunk(RECORDS)
    errs = []
    for s, kk in ((sig, k), (fine, k2)):
        e, _ = _exact(np.asarray(s["time"]), M, kk, 0.0)
        errs.append(np.max(np.abs(np.asarray(s["drive_stretch"]) - e)) * np.sqrt(kk / M) / V)
    assert errs[0] / errs[1] > 6.0, errs


def test_the_anchors_work_is_the_energy_of_cover_and_spring(undamped):
    """``KE + PE`` (the cover's horizontal motion and the spring's energy
    included, step.observables) equals ``V M v_c`` at every record."""
    sig, M, k = undamped
    energy = np.asarray(sig["kinetic_energy"]) + np.asarray(sig["potential_energy"])
    work = V * M * np.asarray(sig["cover_vx"])
    np.testing.assert_allclose(energy, work, rtol=0, atol=1e-4 * M * V ** 2)   # 3.1e-5
    assert np.ptp(work) > 1.5 * M * V ** 2          # the cover reaches about 2 V


def test_the_drives_dashpot_damps_at_its_rate():
    r, M, k, c = _free_cover(0.1)
    sig = r.chunk(RECORDS)
    t = np.asarray(sig["time"])
    e, vc = _exact(t, M, k, c)
    amp = V / np.sqrt(k / M)
    # First order in c dt / M = 2 zeta w0 dt = 3.1e-3 (the half-step
    # dashpot); measured 1.52e-3 and 1.50e-3.
    np.testing.assert_allclose(sig["drive_stretch"], e, rtol=0, atol=3e-3 * amp)
    np.testing.assert_allclose(sig["cover_vx"], vc, rtol=0, atol=3e-3 * V)
    np.testing.assert_allclose(sig["drive_force"], k * e + c * (V - vc), rtol=0,
                               atol=3e-3 * k * amp)


def test_a_stiff_critically_damped_spring_holds_the_cover_to_the_rigid_drives_path():
    """The small cell at 12 mm/s, 40 records: a spring of period 100 dt at
    critical damping against the rigid drive. The disks' force on the
    cover stays within 3 % of the rigid drive's (measured 1.15 %, the
    cover's start-up transient included), and once the start is over the
    spring carries the disks' force: ``drive_force = -cover_force_x``
    within 3 % (measured 1.02 %: a record's mean force against the
    spring's at its end, while the force rises 2.5 % a record)."""
    rigid = Runner(jg.build_system("small", velocity_mm_s=12), verbose=False).chunk(RECORDS)
    s = jg.build_system("small", velocity_mm_s=12)
    M, dt = s.spec["cover_mass"], s.spec["dt"]
    w0 = 2 * np.pi / (100 * dt)
    s = jg.build_system("small", velocity_mm_s=12, overrides=[
        ("compliant_drive", 1), ("k_drive", M * w0 ** 2), ("c_drive", 2 * M * w0)])
    sig = Runner(s, verbose=False).chunk(RECORDS)
    a, b = np.asarray(rigid["cover_force_x"]), np.asarray(sig["cover_force_x"])
    assert np.max(np.abs(a - b)) < 0.03 * np.max(np.abs(a))
    late = slice(RECORDS // 2, None)
    fx, fs = b[late], np.asarray(sig["drive_force"])[late]
    assert np.max(np.abs(fs + fx)) < 0.03 * np.mean(np.abs(fx)), (fs, fx)
    assert np.max(np.abs(sig["drive_stretch"])) < 0.01 * s.spec["d"]


@pytest.mark.parametrize("overrides, message", [
    ([("k_drive", 1e12)], "k_drive must be <= 3.03e+09 dyn/cm for cover_mass = 0.552 g"),
    ([("k_drive", 1e6), ("c_drive", 1e6)], "c_drive must be <= 2.604e+04 g/s"),
])
def test_a_drive_the_step_cannot_resolve_is_refused(overrides, message):
    from jaxgran.engine import system as S
    from jaxgran.model.params import ParameterError
    with pytest.raises(ParameterError, match=message.replace("+", r"\+")):
        S.make_spec("small", [("compliant_drive", 1), *overrides])
    S.make_spec("small", overrides)                    # the rigid drive does not read them


def test_the_stick_slip_map_quick_judges_the_springs_force(tmp_path):
    """experiments/stick_slip_map.py --quick: two springs on the small cell,
    one sweep; jaxgran.analyze_file judges each system's drive_force, and a
    0.02 s record is too short to judge: every cell undetermined, not
    guessed."""
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "experiments" / "stick_slip_map.py"
    spec = importlib.util.spec_from_file_location("stick_slip_map", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main([str(tmp_path), "--quick"]) == 0
    out = json.loads((tmp_path / "stick_slip_map.json").read_text())
    assert [c["k_drive"] for c in out["cells"]] == [1e4, 1e6]
    assert {c["verdict"] for c in out["cells"]} == {"undetermined"}
    assert all(s["force_signal"] == "drive_force" and s["short"] for s in out["systems"])
    assert (tmp_path / "stick_slip_map.png").stat().st_size > 0
    assert out["laws"] == {"kind": None, "n_systems": 0}
    assert SS.cell_verdict(["stick-slip", "stick-slip", None]) == "stick-slip"
    assert SS.cell_verdict(["stick-slip", "noise"]) == "mixed"
    assert SS.cell_verdict([None, None, "noise"]) == "undetermined"


def _sawtooth_row(k, v_mm_s, drop, *, dt=1e-4, T=2.0, noise=0.02, seed=0):
    """A spring-slider's force record: loads at k v while it sticks, drops
    ``drop`` in one record when it slips (period drop / (k v)), small
    Gaussian noise; its row as the map writes one."""
    from jaxgran.analysis.slips import slip_statistics
    kv = k * v_mm_s / 10.0
    t = np.arange(int(T / dt)) * dt
    f = 1000.0 + (kv * t) % drop + noise * np.random.default_rng(seed).standard_normal(len(t))
    st = slip_statistics(f, dt)
    return dict(k_drive=k, velocity_mm_s=v_mm_s, K=0.0, zeta=0.0, seed=seed, kind="stick-slip",
                **{key: st[key] for key in ("slip_size_median_dyn", "slip_interval_s",
                                            "loading_rate_dyn_s")})


def test_the_spring_slider_laws_of_an_exact_sawtooth():
    """A record that loads at k v and drops by Delta F gives loading / (k v)
    = 1 and interval / (Delta F / (k v)) = 1 (to the record's step), and its
    frequency k v / Delta F goes as v^1 over two rates; a map with no slip
    kinds has no laws."""
    rows = [_sawtooth_row(1e4, v, 50.0, seed=i) for i, v in enumerate((2.0, 6.0))]
    laws = SS.spring_slider_laws(rows + [dict(rows[0], kind="noise", velocity_mm_s=30.0)])
    assert laws["kind"] == "stick-slip" and laws["n_systems"] == 2
    assert laws["loading_over_kv_median"] == pytest.approx(1.0, rel=1e-3)
    assert laws["interval_over_spring_slider_median"] == pytest.approx(1.0, rel=2e-2)
    (p,) = laws["frequency_power"]
    assert p["velocities_mm_s"] == [2.0, 6.0] and p["power"] == pytest.approx(1.0, abs=2e-2)
    assert SS.spring_slider_laws([dict(rows[0], kind="noise")]) == dict(kind=None, n_systems=0)
    inter = SS.spring_slider_laws([dict(rows[0], kind="intermittent slips")])
    assert inter["kind"] == "intermittent slips" and inter["frequency_power"] == []


def test_the_map_refuses_a_bad_grid(tmp_path):
    from jaxgran.model.params import ParameterError
    for bad, msg in ((dict(preset="nope"), "unknown preset"),
                     (dict(k_drive=[]), "k_drive needs"),
                     (dict(velocities_mm_s=[-1.0]), "velocities_mm_s needs"),
                     (dict(seeds=[0, 0]), "seeds must be distinct"),
                     (dict(surrogates=-1), "surrogates must be")):
        with pytest.raises(ParameterError, match=msg):
            SS.stick_slip_map(tmp_path, **{"preset": "small", **bad})
