"""The imposed cover motion: exactly v after the start-up ramp, continuous."""
import jax.numpy as jnp
import numpy as np

from jaxgran.model import params as P
from jaxgran.engine import system as S
from jaxgran.model.drive import cover_motion


def _params(**ov):
    spec = S.make_spec("paper-720", [("dtype", "float64")] + list(ov.items()))
    return spec, P.params_array(P.split(spec)[0], jnp.float64)


def test_ramp_then_exact_velocity():
    spec, p = _params(ramp_time=0.01, cover_velocity=12.0)
    dt, v, tr, L = spec["dt"], 12.0, 0.01, spec["L"]
    steps = jnp.arange(0, 2 * int(tr / dt), 7)
    x, vx = cover_motion(p, steps)
    t = np.asarray(steps) * dt
    x_exact = np.where(t < tr, 0.5 * v * t * t / tr, v * (t - tr / 2)) % L
    np.testing.assert_allclose(np.asarray(x), x_exact, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(vx), v * np.minimum(t / tr, 1.0), rtol=0, atol=1e-12)
    after = t >= tr
    assert np.all(np.asarray(vx)[after] == v)          # exactly v once the ramp is over
    # Position is the integral of the velocity (trapezoid between samples).
    xu = np.where(t < tr, 0.5 * v * t * t / tr, v * (t - tr / 2))
    integ = np.concatenate([[0.0], np.cumsum(0.5 * (np.asarray(vx)[1:] + np.asarray(vx)[:-1]) * np.diff(t))])
    np.testing.assert_allclose(integ, xu, rtol=0, atol=v * (7 * dt) ** 2 / tr)


def test_no_ramp_is_v_t():
    spec, p = _params(ramp_time=0.0, cover_velocity=0.8)
    steps = jnp.arange(0, 5000, 13)
    x, vx = cover_motion(p, steps)
    t = np.asarray(steps) * spec["dt"]
    np.testing.assert_allclose(np.asarray(x), (0.8 * t) % spec["L"], rtol=0, atol=1e-13)
    assert np.all(np.asarray(vx) == 0.8)


def test_compensated_drift_float32():
    """A disk moving ~1 ulp per step (0.2 mm/s class) keeps its speed in float32."""
    import jax
    from jaxgran.model.step import kahan_add, wrap_periodic
    L = jnp.float32(0.8)
    dx = jnp.float32(0.002 * 4.24e-6)        # 0.02 mm/s, ~0.15 ulp at x = 0.62
    x0 = jnp.float32(0.62)

    def body(c, _):
        x, lo = c
        x, lo = kahan_add(x, lo, dx)
        return (wrap_periodic(x, L), lo), None
    (x, lo), _ = jax.lax.scan(body, (x0, jnp.float32(0.0)), None, length=20000)
    moved = float(x) - float(x0) + float(-lo)
    np.testing.assert_allclose(moved, 20000 * float(dx), rtol=1e-3)
    # the plain float32 sum stalls completely
    (xp, _), _ = jax.lax.scan(lambda c, _: ((c[0] + dx, c[1]), None), (x0, 0.0), None, length=20000)
    assert float(xp) == float(x0)


def test_cover_position_matches_exact_motion_float64():
    """The cover position carried in the state follows cover_motion (ramp included)."""
    import jax
    import jaxgran as jg
    s = jg.build_system("small", overrides=[("dtype", "float64"), ("ramp_time", 0.002),
                                            ("cover_velocity", 12.0)])
    from jaxgran.engine.runner import Runner
    r = Runner(s, verbose=False)
    sig = r.chunk(40)
    steps = np.round(sig["time"] / s.spec["dt"]).astype(np.int64)
    x_exact, _ = cover_motion(s.params, jnp.asarray(steps))
    d = (np.asarray(sig["cover_x"]) - np.asarray(x_exact) + 0.5 * s.spec["L"]) % s.spec["L"] - 0.5 * s.spec["L"]
    assert np.max(np.abs(d)) < 1e-12


def test_cover_position_follows_a_velocity_step_float64():
    """Slide-hold-slide: the cover position carried in the state follows the
    schedule's closed form through the hold and the return (drive.py)."""
    import jaxgran as jg
    from jaxgran.engine.runner import Runner
    dt = jg.build_system("small", overrides=[("dtype", "float64")]).spec["dt"]
    s = jg.build_system("small", overrides=[("dtype", "float64"), ("ramp_time", 50 * dt),
                                            ("cover_velocity", 12.0), ("step_velocity", 0.0),
                                            ("step_start", 200 * dt), ("step_duration", 300 * dt)])
    sig = Runner(s, verbose=False).chunk(40)
    steps = np.round(sig["time"] / s.spec["dt"]).astype(np.int64)
    x_exact, v_exact = cover_motion(s.params, jnp.asarray(steps))
    d = (np.asarray(sig["cover_x"]) - np.asarray(x_exact) + 0.5 * s.spec["L"]) % s.spec["L"] - 0.5 * s.spec["L"]
    assert np.max(np.abs(d)) < 1e-12
    assert np.min(np.asarray(v_exact)) == 0.0         # the hold is in the record


def test_cover_height_is_compensated_in_float32():
    """The cover's vertical motion in float32 follows float64: a kick of
    1e-3 cm/s moves the cover by 4.2e-9 cm a step, below half an ulp of its
    height (7.5e-9 cm at 0.22 cm), so an uncompensated height stands still
    (it did, in jumps); compensated, its ringdown matches float64's."""
    import jaxgran
    traces = {}
    for dtype in ("float32", "float64"):
        system = jaxgran.build_system("small", velocity_mm_s=0.0, overrides={"dtype": dtype})
        st = system.state
        system.state = st.set(cover_vy=st.cover_vy + jnp.asarray(1e-3, st.cover_vy.dtype))
        rec = system.spec["record_every"] * system.spec["dt"]
        r = jaxgran.run(system, duration=29.5 * rec, chunk_steps=10 * system.spec["record_every"],
                        progress=False, verbose=False, save=jaxgran.Save(fields=()))
        h = np.asarray(r.signals["cover_height"], np.float64)
        traces[dtype] = h - float(st.cover_y)
    ulp = float(np.spacing(np.float32(0.22)))
    assert np.ptp(traces["float64"]) > 30 * ulp                # the cover moves many ulps
    # Three ulps: the float32 record of the height, and float32 forces.
    np.testing.assert_allclose(traces["float32"], traces["float64"], rtol=0, atol=3 * ulp)
