"""Calibration from signals alone (jaxgran.calibration.signals): the response-surface
algebra against exact linear models, a target that holds nothing but
signals gives the same result as the full run file, and the signals-only
``jaxgran calibrate --quick-signals --json``."""

import json

import h5py
import numpy as np
import pytest

from jaxgran import cli
from jaxgran.calibration import targets as measured
from jaxgran.calibration.quick import QUICK_SIGNALS
from jaxgran.calibration import signals as F
from jaxgran.engine import packing


def test_regression_recovers_an_exact_linear_model():
    rng = np.random.default_rng(0)
    th = rng.normal(size=(12, 2))
    J = np.array([[2.0, -1.0], [0.5, 3.0], [1.0, 1.0]])
    a0 = np.array([1.0, -2.0, 0.5])
    G = a0 + (th - th.mean(0)) @ J.T
    a, Jf, c, var = F.regression_jacobian(th, G)
    np.testing.assert_allclose(Jf, J, atol=1e-12)
    np.testing.assert_allclose(a, a0, atol=1e-12)
    np.testing.assert_allclose(var, 0.0, atol=1e-20)
    # noise of known variance: the residual variance estimates it
    Gn = G + 0.1 * rng.normal(size=(4000, 3))[:12]
    _, _, _, v = F.regression_jacobian(np.vstack([th] * 1), Gn)
    assert np.all(v > 0)


def test_surface_minimum_and_fisher_uncertainty_are_exact():
    J = np.array([[2.0, 0.0], [0.0, 0.5], [1.0, 1.0]])
    c = np.array([0.3, -0.2])
    truth = np.array([0.1, 0.4])
    a = -J @ (truth - c)                      # a + J (truth - c) = 0: the surface meets y at truth
    y = np.zeros(3)
    sig = np.array([0.5, 1.0, 2.0])
    est = F.surface_minimum(a, J, c, y, sig, -10, 10)
    np.testing.assert_allclose(est, truth, atol=1e-10)
    sd, corr, ident = F.uncertainty(J, sig, ("K", "gamma"))
    cov = np.linalg.inv((J / sig[:, None]).T @ (J / sig[:, None]))
    np.testing.assert_allclose(sd, np.sqrt(np.diag(cov)), rtol=1e-9)   # 1e-12 trace regulariser
    assert corr[0][1] == pytest.approx(cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1]))
    # a parameter no statistic responds to is not identifiable
    sd2, _, ident2 = F.uncertainty(np.array([[1.0, 0.0], [2.0, 0.0]]), np.full(2, 0.1), ("K", "gamma"))
    assert ident2 == {"K": True, "gamma": False} and sd2[1] > 1e3


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    """A short sweep of the small cell at two velocities, and its stripped copy."""
    from jaxgran.engine import system as Sy
    from jaxgran.engine.api import run
    d = tmp_path_factory.mktemp("signals")
    specs = [Sy.make_spec("small", [("K", 310500.0), ("cover_velocity", v / 10)]) for v in (12, 24)]
    full = d / "full.h5"
    run(packing.build_from_specs(specs, [7, 7]), duration=0.04, warmup=0.01, out=str(full),
        progress=False, verbose=False)
    stripped = d / "stripped.h5"
    measured.strip_to_signals(full, stripped)
    return full, stripped


def test_stripped_file_holds_only_signals_and_gives_the_same_fit(run_file):
    full, stripped = run_file
    with h5py.File(stripped) as f:
        assert set(f) == {"signals", "systems"}
        assert set(f["signals"]) == {"time", "cover_force_x", "cover_force_y", "cover_height",
                                     "cover_x"}
        names = []
        f.visititems(lambda n, o: names.extend(o.attrs))
        assert not f.attrs and not names
    with h5py.File(full) as f:
        assert "final_state" in f and "K" in f["parameters"].attrs
    tf, ts = measured.read_target(str(full)), measured.read_target(str(stripped))
    assert ts.preset == "small"
    kw = dict(preset="small", names=("K", "gamma"), init={"K": 6.21e5, "gamma": 60.62},
              config=F.FitConfig(iterations=2, replicas=1, measure_seconds=0.02,
                                 warmup_seconds=0.0, burn_seconds=0.0, probe_rounds=1,
                                 probe_evaluations=2, probe_burn_seconds=0.0),
              progress=False)
    rf, rs = F.fit(tf, **kw), F.fit(ts, **kw)
    assert rf.recovered == rs.recovered and rf.uncertainty == rs.uncertainty
    assert rf.interval == rs.interval and rf.identifiable == rs.identifiable
    np.testing.assert_array_equal(rf.history["loss"], rs.history["loss"])
    np.testing.assert_array_equal(rf.history["probe_response"], rs.history["probe_response"])


def test_eki_runs_and_its_profile_check_gets_its_own_population(run_file):
    """EKI's ensemble has no centre and axis points, so the profile check
    settles a surrogate-shaped population (2n+1 points) at the estimate."""
    _, stripped = run_file
    res = F.fit(measured.read_target(str(stripped)), preset="small", names=("K", "gamma"),
                init={"K": 6.21e5, "gamma": 60.62},
                config=F.FitConfig(method="eki", ensemble=4, iterations=2, replicas=1,
                                   measure_seconds=0.02, warmup_seconds=0.0, burn_seconds=0.0,
                                   probe_rounds=1, probe_evaluations=2, probe_burn_seconds=0.0),
                progress=False)
    assert res.history["probe_points"].shape == (1, 5, 2)
    assert np.all(np.isfinite(res.history["probe_response"]))
    assert all(np.isfinite(v) and v > 0 for v in res.recovered.values())
    for k in ("K", "gamma"):
        lo, hi = res.interval[k]
        assert (lo is None or lo < res.recovered[k]) and (hi is None or hi > res.recovered[k])


def test_cli_signals_target_needs_its_cell(run_file, tmp_path, capsys):
    _, stripped = run_file
    bare = tmp_path / "bare.h5"
    with h5py.File(stripped) as f, h5py.File(bare, "w") as g:
        for k in f["signals"]:
            g[f"signals/{k}"] = f[f"signals/{k}"][()]
        g["systems/velocity_mm_s"] = f["systems/velocity_mm_s"][()]
    rc = cli.main(["calibrate", "--target", str(bare), "--json"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "give --preset" in err[0]
    rc = cli.main(["calibrate", "--target", str(bare), "--preset", "small", "--set", "K=1"])
    assert rc == 2 and "K is being calibrated" in capsys.readouterr().err


def test_cli_quick_is_signals_only(capsys, tmp_path):
    """``--quick-signals`` end to end, two of its four iterations
    (``--steps 2``): each is a full evaluation of the ensemble, and the
    first already moves K."""
    out = tmp_path / "hist.h5"
    rc = cli.main(["calibrate", "--quick-signals", "--steps", "2", "--json", "--quiet",
                   "--out", str(out)])
    assert rc == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("recovered", "uncertainty", "iterations", "wall_s", "true", "identifiable"):
        assert key in info, key
    assert set(info["uncertainty"]) == {"K", "gamma"}
    assert info["iterations"] == 2 < QUICK_SIGNALS["iterations"]
    # Started 2x off: K, the identifiable one, moves towards the truth.
    K0, Kt, Ke = info["initial"]["K"], info["true"]["K"], info["estimate"]["K"]
    assert abs(np.log(Ke / Kt)) < abs(np.log(K0 / Kt))
    with h5py.File(out) as f:
        assert len(f["history/loss"]) == info["iterations"]
        assert json.loads(f.attrs["result_json"])["estimate"] == info["estimate"]


def test_jacobian_significance_is_a_chi_square_z():
    """About 0 +- 1 for columns of pure noise; large for a real response."""
    rng = np.random.default_rng(0)
    zs = np.array([F.jacobian_significance(rng.normal(size=(40, 2)), rng.normal(size=(40, 18)))
                   for _ in range(300)])
    assert np.all(np.abs(zs.mean(0)) < 0.4) and np.all(np.abs(zs.std(0) - 1) < 0.25)
    th = rng.normal(size=(40, 2)) * 0.15
    G = np.stack([2 * th[:, 0], 0.5 * th[:, 0], np.zeros(40)], 1) + 0.1 * rng.normal(size=(40, 3))
    z = F.jacobian_significance(th, G)
    assert z[0] > 50 and abs(z[1]) < 3


def test_profile_check_confirms_a_true_interval_and_opens_a_flat_side():
    """A linear statistic confirms the Fisher interval at its edges; a
    parameter whose statistic is flat above its estimate (gamma above
    critical damping) gets an open upper side and is not identifiable,
    though the local slope below the estimate gave it a narrow interval."""
    rng = np.random.default_rng(3)
    sigma = np.array([0.1, 0.1])
    est, lo, hi = np.zeros(2), np.full(2, -3.0), np.full(2, 3.0)

    def model(th):
        return np.array([th[0], -min(th[1], 0.0)])   # theta_1 acts only below 0

    def evaluate(points):
        noise = 0.01 * rng.standard_normal((12, 2))   # shared by all points (paired)
        return np.stack([model(p) + noise + 0.005 * rng.standard_normal((12, 2))
                         for p in points])
    J = np.array([[1.0, 0.0], [0.0, -1.0]])           # the slope just below the estimate
    # theta_0 claims 1.5x its Fisher sd (0.1): its edges at 0.3 reach
    # Delta chi^2 = 9 and hold at once. An edge at exactly the Fisher 2 sd
    # (Delta chi^2 = 4) is widened one step: the test counts one sd of noise.
    sd = np.array([0.15, 0.1])
    t, held, log = F.probe_profile(evaluate, est, J, sigma, sd, lo, hi, rounds=3)
    assert held[0].all() and held[1, 1] and not held[1, 0]
    assert t[0] == pytest.approx([0.3, 0.3]) and len(log["response"]) == 3
    assert t[1, 1] == pytest.approx(np.sqrt(0.2 * 0.5))
    # rounds at the same t pool their pairs: theta_0's held sides, probed
    # again at 0.3, are measured on 24 pairs in round 2 instead of 12
    assert log["rows"].shape == (3, 5, 12, 2)
    assert log["response_se"][1][0, 0] < 0.85 * log["response_se"][0][0, 0]
    assert log["response"][-1][1, 0] == pytest.approx(0.0, abs=0.05)   # flat: no response
    assert log["response"][-1][1, 1] == pytest.approx(1.0, abs=0.05)   # linear below
    assert log["t"][-1][1, 0] == pytest.approx(2 * F.IDENTIFIABLE_SD)
    fin = dict(recovered={"a": 1.0, "b": 1.0}, uncertainty={"a": 0.15, "b": 0.1},
               interval={"a": [np.exp(-0.3), np.exp(0.3)], "b": [np.exp(-0.2), np.exp(0.2)]},
               identifiable={"a": True, "b": True})
    out = F.apply_profile(fin, ("a", "b"), t, held)
    assert out["identifiable"] == {"a": True, "b": False}
    assert out["interval"]["a"] == pytest.approx([np.exp(-0.3), np.exp(0.3)])
    assert out["uncertainty"]["a"] == pytest.approx(0.15)
    assert out["interval"]["b"][1] is None and out["interval"]["b"][0] <= np.exp(-0.2)
    assert F.inside(out["interval"]["b"], 50.0) and not F.inside(out["interval"]["a"], 2.0)


def test_profile_direction_is_the_conditional_optimum():
    """On a correlated linear model the path keeps the others at their best
    values for each theta_i, and Delta chi^2 along it is t^2 / C_ii."""
    J = np.array([[1.0, 0.9], [0.9, 1.0], [0.3, 0.1]])
    sigma = np.array([0.5, 1.0, 2.0])
    C = np.linalg.inv((J / sigma[:, None]).T @ (J / sigma[:, None]))
    for i in range(2):
        v = F.profile_direction(J, sigma, i)
        t = 0.7
        o = 1 - i
        # best theta_o at theta_i = t: least squares of (J theta) / sigma = 0
        A, b = J[:, o] / sigma, -(J[:, i] * t) / sigma
        best = np.dot(A, b) / np.dot(A, A)
        assert v[o] * t == pytest.approx(best, rel=1e-9)
        chi2 = np.sum(((J @ (t * v)) / sigma) ** 2)
        assert chi2 == pytest.approx(t * t / C[i, i], rel=1e-9)
    # an edge point that would move the other parameter by more than
    # max_move is off the path: its side cannot hold
    def evaluate(points):
        return np.stack([np.tile(J_now[0] @ p, (6, 1)) + 1e-3 * np.arange(6)[:, None]
                         for p in points])
    J_now = [J]
    _, held, log = F.probe_profile(evaluate, np.zeros(2), J, sigma, [0.3, 0.3],
                                   np.full(2, -5.0), np.full(2, 5.0), rounds=1, max_move=0.01)
    assert log["moved"][0].all() and not held.any()
    J = 40 * J                                         # sd(log) about 0.12
    J_now[0] = J
    _, held, log = F.probe_profile(evaluate, np.zeros(2), J, sigma, [0.3, 0.3],
                                   np.full(2, -5.0), np.full(2, 5.0), rounds=1)
    # probed at t_max = 0.5 > 2 sd: Delta = 0.25 / C_ii >= 4 on the path
    assert not log["moved"][0].any() and held.all()


def test_edge_response_is_one_for_the_prediction_and_a_z_score_for_noise():
    """a = 1 (to its error) where the statistics move as predicted, and
    a / se_a is a standard normal where they do not move at all."""
    rng = np.random.default_rng(0)
    sigma, P_ = np.ones(6), np.array([3.0, -2.0, 0.5, 0.0, 0.0, 0.0])
    s_row = 0.4                                     # sd of one member's statistic
    floor = lambda m: np.full(6, s_row * np.sqrt(2.0 / m))
    z, ones = [], []
    for _ in range(2000):
        a0, se0, pred = F.edge_response(rng.normal(0, s_row, (9, 6)),
                                        rng.normal(0, s_row, (9, 6)), P_, sigma, se_floor=floor)
        z.append(a0 / se0)
        a1, se1, _ = F.edge_response(P_ + rng.normal(0, s_row, (9, 6)),
                                     rng.normal(0, s_row, (9, 6)), P_, sigma, se_floor=floor)
        ones.append((a1 - 1) / se1)
    assert pred == pytest.approx(np.sum(P_ ** 2))
    assert abs(np.mean(z)) < 0.08 and abs(np.std(z) - 1) < 0.1
    assert abs(np.mean(ones)) < 0.08 and abs(np.std(ones) - 1) < 0.1
    # the rule: (a - se)^2 Delta_pred >= 4 with a - se > 0
    assert F.edge_holds(1.0, 0.0, 4.0) and not F.edge_holds(1.0, 0.01, 4.0)
    assert F.edge_holds(0.6, 0.1, 16.0) and not F.edge_holds(-2.0, 0.1, 16.0)
    assert not F.edge_holds(np.nan, 0.1, 16.0)
