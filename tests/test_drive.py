"""The drive schedule (jaxgran.model.drive): the velocity step's closed
form against the integral of its velocity, the per-step mean velocities
against the closed-form displacement, the exact return to v1, and the load
step."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.engine import system as S
from jaxgran.model import drive
from jaxgran.model import params as P


def _params(**ov):
    spec = S.make_spec("small", [("dtype", "float64")] + list(ov.items()))
    return spec, P.params_array(P.split(spec)[0], jnp.float64)


def _exact_x(t, v1, v2, ts, td, tr):
    def Pf(u):
        u = np.asarray(u, float)
        if tr == 0:
            return np.maximum(u, 0.0)
        return np.where(u <= 0, 0.0, np.where(u < tr, 0.5 * u * u / tr, u - 0.5 * tr))
    return v1 * Pf(t) + (v2 - v1) * (Pf(t - ts) - Pf(t - ts - td))


@pytest.mark.parametrize("tr", [0.0, 0.002])
@pytest.mark.parametrize("v2", [0.0, 2.4])
def test_velocity_step_closed_form(tr, v2):
    """x(t) is the analytic path of v1 -> v2 -> v1 (every change over the
    ramp), v(t) its derivative, and after the step v is v1 exactly."""
    ts, td, v1 = 0.004, 0.003, 0.4
    spec, p = _params(cover_velocity=v1, step_velocity=v2, step_start=ts, step_duration=td,
                      ramp_time=tr)
    dt = spec["dt"]
    steps = jnp.arange(0, int(0.012 / dt), 3)
    t = np.asarray(steps) * dt
    x = np.asarray(drive.displacement(p, jnp.asarray(t)))
    np.testing.assert_allclose(x, _exact_x(t, v1, v2, ts, td, tr), rtol=0, atol=1e-14)
    v = np.asarray(drive.velocity(p, jnp.asarray(t)))
    if tr > 0:
        # The velocity is continuous: its trapezoid integral is the path.
        integ = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
        np.testing.assert_allclose(integ, x, rtol=0, atol=abs(v2 - v1) * (3 * dt) ** 2 / tr + 1e-14)
    inside = (t >= ts + tr) & (t < ts + td)
    assert np.all(v[inside] == v2)
    assert np.all(v[t >= ts + td + tr] == v1)
    xm, vm = drive.cover_motion(p, steps)
    np.testing.assert_allclose(np.asarray(xm), x % spec["L"], rtol=0, atol=1e-14)


@pytest.mark.parametrize("tr", [0.0, 0.002])
def test_mean_velocities_sum_to_the_path(tr):
    """The per-step means (what the state's compensated sum adds up) give
    the closed-form displacement at every step, and are v1 exactly before
    and after the step's ramps."""
    ts, td, v1, v2 = 0.004, 0.003, 0.4, 0.0
    spec, p = _params(cover_velocity=v1, step_velocity=v2, step_start=ts, step_duration=td,
                      ramp_time=tr)
    dt = spec["dt"]
    n = int(0.012 / dt)
    steps = jnp.arange(1, n + 1)
    vm = np.asarray(jax.vmap(lambda k: drive.cover_vx_mid(p, k))(steps))
    x = np.cumsum(vm * dt)
    exact = _exact_x(np.arange(1, n + 1) * dt, v1, v2, ts, td, tr)
    np.testing.assert_allclose(x, exact, rtol=0, atol=1e-12)
    t1 = np.arange(1, n + 1) * dt
    assert np.all(vm[(t1 - dt >= tr) & (t1 <= ts)] == v1)
    assert np.all(vm[t1 - dt >= ts + td + tr] == v1)
    assert np.all(vm[(t1 - dt >= ts + tr) & (t1 <= ts + td)] == v2)


def test_no_step_is_the_steady_drive():
    """With step_duration = 0 the schedule is the steady drive, bit for bit,
    whatever step_velocity says."""
    spec, p0 = _params(cover_velocity=0.4, ramp_time=0.002)
    _, p1 = _params(cover_velocity=0.4, ramp_time=0.002, step_velocity=9.0, step_start=0.001)
    steps = jnp.arange(0, 3000, 7)
    for f in (lambda p, k: drive.cover_vx_mid(p, k), lambda p, k: drive.cover_motion(p, k)[0]):
        a = np.asarray(jax.vmap(lambda k: f(p0, k))(steps))
        b = np.asarray(jax.vmap(lambda k: f(p1, k))(steps))
        assert np.array_equal(a, b)


def test_load_step():
    """F(t) = cover_load before load_step_start, cover_load + load_step from
    it on; the cover's acceleration follows."""
    spec, p = _params(cover_load=0.2, load_step=-0.5, load_step_start=0.01)
    t = jnp.asarray([0.0, 0.00999, 0.01, 0.5])
    np.testing.assert_allclose(np.asarray(drive.extra_load(p, t)), [0.2, 0.2, -0.3, -0.3])
    a = np.asarray(drive.cover_accel(p, jnp.asarray(0.0), t))
    np.testing.assert_allclose(a, -np.array([0.2, 0.2, -0.3, -0.3]) / spec["cover_mass"]
                               - spec["gravity"])


def test_schedule_validation():
    """A step faster than the blade bound, or a load step that lifts the
    cover off, is refused with one line naming the parameter."""
    with pytest.raises(P.ParameterError, match="^step_velocity must be <="):
        S.make_spec("small", [("step_velocity", 1e6), ("step_duration", 0.01)])
    with pytest.raises(P.ParameterError, match="^load_step must be >="):
        S.make_spec("small", [("load_step", -1e6)])
    S.make_spec("small", [("step_velocity", 1e6)])      # no step: not part of the drive
