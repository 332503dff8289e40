"""Protocols against exact results (jaxgran.engine.protocols).

The ringdown: a cover pressed by a load onto a row of disks that stand on
the bottom plate, nothing else touching (no gravity, K = 0), is a linear
two-degree-of-freedom system (each disk between two wall springs k = Y r
with dashpots c = gamma m / r): the recorded cover height must follow
its exact solution, and the mode fit of the record the slow mode's exact
pole. Two members at two gammas, one program.
"""
import jax
import numpy as np
import pytest

from jaxgran.analysis.ringdown import mode_fit
from jaxgran.engine import protocols as PR
from jaxgran.engine import system as S

N_ROW = 4
LOAD = 485.0                                   # dyn: overlaps of about 1 % of d


def _row_spec(gamma):
    return S.make_spec("small", [("dtype", "float64"), ("N", N_ROW), ("h", 0.001),
                                 ("n_blades", 1), ("gravity", 0.0), ("K", 0.0),
                                 ("cover_load", LOAD), ("gamma", gamma), ("cover_velocity", 0.0),
                                 ("ramp_time", 0.0)], allow_sparse=True)


def _free(spec, t, x0):
    """Cover displacement u_c(t) of the linear row (module docstring) from
    the state ``x0 = (u_c, u_d, v_c, v_d)`` about its equilibrium, and the
    slow pole."""
    r, m, M = spec["d"] / 2, spec["disk_mass"], spec["cover_mass"]
    k, c = spec["Y"] * r, spec["gamma"] * m / r
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2] = np.array([-N_ROW * k, N_ROW * k, -N_ROW * c, N_ROW * c]) / M
    A[3] = np.array([k, -2 * k, c, -2 * c]) / m
    lam, V = np.linalg.eig(A)
    coef = np.linalg.solve(V, np.asarray(x0, np.float64))
    u = (V[0][None, :] * coef[None, :] * np.exp(np.outer(t, lam))).sum(1).real
    slow = lam[np.argmin(np.abs(lam))]
    return u, slow


def _exact(spec, t, kick):
    """The ringdown: the cover kicked upwards at ``kick`` from rest."""
    return _free(spec, t, [0.0, 0.0, kick, 0.0])


def _step(spec, t, load):
    """The response to an extra load ``load`` (downwards) from t = 0: the
    equilibrium moves to u_d = -load / (N k) and u_c = 2 u_d (each disk
    between two equal springs), and the row rings about it from the old
    one at rest."""
    k = spec["Y"] * spec["d"] / 2
    ud = -load / (N_ROW * k)
    u, _ = _free(spec, t, [-2 * ud, -ud, 0.0, 0.0])
    return np.where(t >= 0, 2 * ud + u, 0.0)


@pytest.fixture(scope="module")
def row():
    base = _row_spec(121.24)
    specs = [base, _row_spec(2 * 121.24)]
    specs = [dict(sp, dt=base["dt"]) for sp in specs]
    r, k = base["d"] / 2, base["Y"] * base["d"] / 2
    xi = LOAD / (N_ROW * k)
    yd = r - xi
    xs = (np.arange(N_ROW) + 0.5) * base["L"] / N_ROW * 0.4 + 0.05     # away from both blades
    pos = np.stack([xs, np.full(N_ROW, yd)], 1)
    starts = [dict(pos=pos, cover_y=yd + r - xi) for _ in specs]
    system = S.assemble(specs, [0, 0], starts, batched=True)
    rec_dt = system.config.record_every * float(base["dt"])
    prot = PR.Ringdown(kick_cm_s=0.01, relax_s=0.0, record_s=0.012, lag_s=3 * rec_dt)
    run = PR.make_protocol(system, prot)
    sig, health = run(system.params)
    return system, prot, run, jax.tree.map(np.asarray, sig), health, yd + r - xi


def test_ringdown_follows_the_exact_linear_solution(row):
    system, prot, run, sig, health, y0 = row
    for b, sp in enumerate(system.specs):
        t = sig["time"][b] - sig["time"][b][0] + run.record_dt
        u, _ = _exact(sp, t, prot.kick_cm_s)
        amp = np.max(np.abs(u))
        err = np.max(np.abs(sig["cover_height"][b] - y0 - u))
        # Second order: 1.4e-5 at the preset dt, 3.6e-6 at dt/2 (measured);
        # a dashpot that missed the kick for half a step was off by 2.6e-4.
        assert err < 5e-5 * amp, (b, err / amp)


def test_load_step_during_the_ringdown_adds_the_exact_step_response(row):
    """A load step (the drive schedule's ``load_step`` at ``load_step_start``)
    during the ringdown: the row is linear, so the height is the kick's
    exact response plus the step's relaxation to the new equilibrium, to
    the same second-order tolerance. The schedule is sampled at the steps
    and the velocity-Verlet half kicks split a jump between the two steps
    around it, so a jump acts at the mid-point between the last step before
    it and the first at or after it: placed halfway between two steps, at
    its own time (placed on a step, it is half a step early or late with
    the last bit of t = n dt: measured 0.502 dt late, an error of 1.6e-3 of
    the amplitude)."""
    from jaxgran.model import params as P
    system, prot, run, _, _, y0 = row
    dt = float(system.specs[0]["dt"])
    t_kick = 0.0                                     # the record starts at the kick (relax_s = 0)
    t_l = (round(0.004 / dt) + 0.5) * dt
    dF = 0.2 * LOAD
    params = P.substitute(system.params, {"load_step": dF, "load_step_start": t_l})
    sig, health = run(params)
    sig = jax.tree.map(np.asarray, sig)
    for b, sp in enumerate(system.specs):
        t = sig["time"][b] - sig["time"][b][0] + run.record_dt
        assert abs(sig["time"][b][0] - run.record_dt - t_kick) < 1e-12
        u = _exact(sp, t, prot.kick_cm_s)[0] + _step(sp, t - t_l, dF)
        amp = max(np.max(np.abs(u)), 1e-30)
        err = np.max(np.abs(sig["cover_height"][b] - y0 - u))
        assert np.min(_step(sp, t - t_l, dF)) < -0.5 * amp    # the step is seen
        assert err < 5e-5 * amp, (b, err / amp)


def test_ringdown_mode_fit_is_the_slow_pole(row):
    system, prot, run, sig, health, y0 = row
    assert prot.lag_samples(run.record_dt) == 3
    fit = {k: np.asarray(v) for k, v in mode_fit(sig["cover_height"], run.record_dt,
                                                    prot.lag_samples(run.record_dt)).items()}
    for b, sp in enumerate(system.specs):
        _, slow = _exact(sp, np.zeros(1), prot.kick_cm_s)
        f_exact = abs(slow.imag) / (2 * np.pi)
        zeta_exact = -slow.real / abs(slow)
        np.testing.assert_allclose(fit["frequency_hz"][b], f_exact, rtol=2e-3)
        np.testing.assert_allclose(fit["damping_ratio"][b], zeta_exact, rtol=2e-2)
    # Twice gamma, twice the damping (stiffness-proportional: beta = c/k).
    assert 1.9 < fit["damping_ratio"][1] / fit["damping_ratio"][0] < 2.1


def test_ringdown_derivative_against_differences(row):
    """jax.jacfwd of the ringdown statistics through the protocol (the row
    of disks, float64) against central differences from the same state
    (common random numbers): the estimator ESTIMATORS names for ringdowns."""
    from jaxgran.calibration.protocol_stats import ESTIMATORS, statistics_fn
    system, prot, run, sig, health, y0 = row
    assert ESTIMATORS["ringdown"] == "jacfwd"
    f = statistics_fn(system, prot)
    g0 = float(system.specs[0]["gamma"])
    Y0 = float(system.specs[0]["Y"])
    x0 = np.array([g0, Y0])

    def stats(x):
        st, _ = f({"gamma": x[0], "Y": x[1]})
        return jax.numpy.stack([st["frequency_hz"][0], st["beta"][0]])
    J = np.asarray(jax.jacfwd(stats)(jax.numpy.asarray(x0)))
    for i in range(2):
        h = np.zeros(2)
        h[i] = 1e-4 * x0[i]
        fd = (np.asarray(stats(jax.numpy.asarray(x0 + h)))
              - np.asarray(stats(jax.numpy.asarray(x0 - h)))) / (2 * h[i])
        s0 = np.abs(np.asarray(stats(jax.numpy.asarray(x0))))
        err = np.abs(J[:, i] - fd) * x0[i] / s0          # in log-sensitivity units
        assert np.all(err < 1e-5), (i, J[:, i], fd)
    # beta ~ gamma / Y: logarithmic sensitivities close to +1 and -1.
    s = np.asarray(stats(x0))
    assert abs(J[1, 0] * x0[0] / s[1] - 1) < 0.05 and abs(J[1, 1] * x0[1] / s[1] + 1) < 0.2


def test_sheared_derivative_against_crn_differences():
    """A sheared protocol's statistics (steady shear under a load on a
    settled small-cell packing, float64, 2 ms recorded): ``jax.jacfwd``
    through the protocol against central differences from the same state
    (common random numbers) in log K, log mu and log gamma. With a step of
    1e-7 in log units no discrete event (a bond's rupture, a contact's
    first step) moves between two steps, and the two agree to rounding;
    with larger steps the differences of log K pick up such jumps, which
    the pathwise derivative does not see (docs/calibration.md 14.6): the
    reason the fit's sheared rows use differences over a finite step."""
    from jaxgran.calibration.protocol_stats import ESTIMATORS, statistics_fn
    assert ESTIMATORS["steady"] == "crn-difference"
    prot = PR.SteadyShear(4.0, load_dyn=541.5, warmup_s=0.0, record_s=0.002)
    system, _ = PR.build_members("small", prot, [0], overrides=[("dtype", "float64")])
    f = statistics_fn(system, prot)
    names = ("K", "mu", "gamma")
    x0 = np.log([float(system.specs[0][k]) for k in names])

    def stats(lx):
        st, _ = f({k: jax.numpy.exp(lx[i]) for i, k in enumerate(names)})
        return jax.numpy.log(jax.numpy.stack([st["force_x_mean"][0], st["height_mean"][0]]))
    J = np.asarray(jax.jacfwd(stats)(jax.numpy.asarray(x0)))
    h = 1e-7
    fd = np.stack([(np.asarray(stats(x0 + h * e)) - np.asarray(stats(x0 - h * e))) / (2 * h)
                   for e in np.eye(3)], 1)
    assert np.all(np.isfinite(J)) and np.abs(J[0]).max() > 1e-3      # the force moves
    assert np.abs(fd - J).max() < 1e-6, (J, fd)


def test_ringdown_phases_are_the_separate_advances(row):
    """make_window's two phases over one advance (a relaxation longer than
    the record, so the record's phase idles most of its records) give what
    the relaxation's advance at the settling drag, the kick and the record's
    advance give separately, from a cover lifted off its equilibrium (so
    that the relaxation's drag matters)."""
    from jaxgran.model import health as H
    from jaxgran.model.advance import Forward, make_advance, records_multiple
    system, _, _, _, _, _ = row
    prot = PR.Ringdown(kick_cm_s=0.01, relax_s=0.009, record_s=0.006, lag_s=1e-3)
    run = PR.make_protocol(system, prot)
    k = system.specs[0]["Y"] * system.specs[0]["d"] / 2
    lifted = system.state.set(cover_y=system.state.cover_y + 0.5 * LOAD / (N_ROW * k))
    sig = jax.tree.map(np.asarray, run(system.params, lifted)[0])
    n_burn, n_meas = PR.protocol_records(prot, run.record_dt, records_multiple(system.config))
    assert n_burn > n_meas > 0
    adv, stages = make_advance(system.config, system.builder, Forward())

    def apart(p, s, w):
        pb = prot.burn_params(p)
        s, _ = adv(pb.set(drag=w * pb.drag), H.reset(s), n_burn)
        return adv(p, prot.start(stages, p, s), n_meas)[1]
    f = jax.jit(lambda P_, S_, w: jax.lax.map(lambda a: apart(*a, w), (P_, S_)))
    ref = jax.tree.map(np.asarray, f(system.params, lifted, 1.0))
    for name in prot.signals:
        np.testing.assert_allclose(sig[name], ref[name], rtol=1e-10,
                                   atol=1e-12 * float(np.max(np.abs(ref[name]))), err_msg=name)
    undamped = np.asarray(f(system.params, lifted, 0.0)["cover_height"])
    assert np.max(np.abs(undamped - ref["cover_height"])) > 1e-3 * np.ptp(ref["cover_height"])
