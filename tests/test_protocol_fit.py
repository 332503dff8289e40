"""The protocol fit's solver and interval on exact models, and the
calibrate command's checks of a protocol target (calibration.protocol_fit,
cli.calibrate; docs/calibration.md 14).

The solver is tested where the answer is known: on a linear model it
reaches the least-squares point, and on the power-law model of the
protocol statistics (s = exp(A log theta), docs/calibration.md 12) with
Gaussian noise its linearised interval covers the truth as often as it
says, over many truths drawn over the box -- the coverage claim the fit's
``interval_68`` / ``interval_95`` make.
"""
import json

import numpy as np
import pytest

from jaxgran.calibration import protocol_targets as T
from jaxgran.calibration.protocol_fit import levenberg_marquardt
from jaxgran.engine import protocols as PR
from tests.cli_helpers import cli_status, one_line

# The load series' and the ringdown's log-sensitivities to (K, gamma, mu)
# as measured (docs/calibration.md 12): a well-posed, non-orthogonal model.
A = np.array([[0.01, 1.00, -0.37],
              [0.61, 0.01, 0.51],
              [0.52, 0.08, 0.60],
              [0.46, 0.05, 0.59]])


def _solve(evaluate, x0, lo=-5.0, hi=5.0, iterations=50):
    lo, hi = np.full(len(x0), lo), np.full(len(x0), hi)
    return levenberg_marquardt(evaluate, x0, lo, hi, iterations=iterations, max_step=0.5,
                               tol=1e-10)


def test_lm_reaches_the_least_squares_point_of_a_linear_model():
    rng = np.random.default_rng(0)
    y = rng.normal(size=4)

    def evaluate(x):
        return A @ x - y, A
    x, (r, J) = _solve(evaluate, np.array([3.0, -3.0, 3.0]))
    np.testing.assert_allclose(x, np.linalg.lstsq(A, y, rcond=None)[0], atol=1e-9)


def test_lm_keeps_to_the_box_and_only_takes_lowering_steps():
    seen = []

    def evaluate(x):
        r = A @ x - np.array([9.0, 0.0, 0.0, 0.0])      # least squares far outside the box
        seen.append(float(r @ r))
        return r, A
    kept = []
    x, (r, _) = levenberg_marquardt(evaluate, np.zeros(3), np.full(3, -1.0), np.full(3, 1.0),
                                    iterations=40, max_step=0.5, tol=1e-10,
                                    on_accept=lambda i, x, out, lam: kept.append(out[0] @ out[0]))
    assert np.all(np.abs(x) <= 1.0 + 1e-12) and np.isclose(np.max(np.abs(x)), 1.0)
    assert all(b < a for a, b in zip(kept, kept[1:]))
    assert r @ r == min(seen)


def test_lm_rejects_points_that_cannot_be_run():
    """A trial point whose members fail (evaluate returns None) is rejected
    like a step that does not lower |r|: the solver shrinks its step and
    reaches the least-squares point from the side that runs."""
    y = A @ np.array([1.0, 0.0, 0.0])          # the least-squares point is past the limit
    failed = []

    def evaluate(x):
        if x[0] > 0.6:                       # e.g. a settling that overlaps
            failed.append(x.copy())
            return None
        return A @ x - y, A
    x, _ = _solve(evaluate, np.zeros(3))
    assert failed and 0.5 < x[0] <= 0.6
    with pytest.raises(Exception, match="starting point cannot be run"):
        _solve(evaluate, np.array([0.9, 0.0, 0.0]))


def _capped_lm(tol):
    """LM on r = x - 1 in one parameter, from 0 with steps capped at 0.5,
    where every point above 0.3 fails (its members cannot run): ``(x,
    tried)``, the end point and every point evaluated, in order."""
    tried = []

    def evaluate(x):
        tried.append(float(x[0]))
        if x[0] > 0.3:
            return None
        return np.array([x[0] - 1.0]), np.ones((1, 1))
    x, _ = levenberg_marquardt(evaluate, np.zeros(1), np.full(1, -2.0), np.full(1, 2.0),
                               iterations=20, max_step=0.5, tol=tol)
    return x, tried


def test_lm_does_not_run_a_rejected_point_again():
    """In one parameter (gamma from a ringdown, docs/calibration.md 14.11) a
    step capped at max_step stays the same point while the damping grows;
    once rejected (here: its members fail) it is not evaluated again (a
    program run each in a fit), and the iteration still reaches the
    least-squares point from the side that runs."""
    x, tried = _capped_lm(1e-6)
    assert 0.29 < x[0] <= 0.3 and len(tried) == len(set(tried)), tried


def test_lm_does_not_run_a_point_within_tol_of_a_rejected_one():
    """The capped step of the test above, rejected, moves by less than the
    fit's resolution ``tol`` while the damping grows (0.5 -> 0.494 here):
    that retry would only redraw the members' noise at the same point, so
    it is rejected without a run, and the iteration still ends at the edge
    of the side that runs."""
    tol = 1e-2
    x, tried = _capped_lm(tol)
    assert 0.3 - tol < x[0] <= 0.3, x
    # after the rejected 0.5, the next point run is 0.196 (0.494 was not)
    assert tried[:2] == [0.0, 0.5] and tried[2] < 0.5 - tol, tried
    # with the resolution finer than that move, 0.494 runs
    assert _capped_lm(1e-6)[1][2] > 0.5 - tol
    with pytest.raises(Exception, match="tol must be > 0"):
        _capped_lm(0.0)


def test_a_design_point_is_not_run_again_for_its_jacobian():
    """A sheared group's statistics run at a design point (jacobian=False)
    are kept: when the iteration starts there, only the three differences
    run, and the Jacobian is that of the exact log-linear model s =
    exp(A log theta) (forward differences of log s are exact for it)."""
    from jaxgran.calibration import protocol_fit as PF
    calls = []

    def stats(lx, state):
        calls.append(np.asarray(lx, np.float64).copy())
        s = np.exp(A @ np.asarray(lx, np.float64))
        return s[:, None] * np.array([1.0, 1.1, 0.9]), {"overlap": np.full(3, 0.1)}
    g = object.__new__(PF._Group)
    g.estimator, g.n, g.prepare, g._runs = "crn-difference", 3, "fixed", {}
    g.jac_at = g.jac = None
    g._stats, g.state = stats, lambda lx: None
    x, kw = np.array([0.1, -0.2, 0.3]), dict(rejacobian=0.2, crn_step=0.1, upper=np.full(3, 5.0))
    m0, _, J0, points0, _ = g.evaluate(x, jacobian=False, **kw)
    assert len(calls) == 1 and J0 is None and len(points0) == 1
    m, se, J, points, ov = g.evaluate(x, **kw)
    assert len(calls) == 4 and len(points) == 3 and np.array_equal(m, m0)
    np.testing.assert_allclose(J, A * m[:, None], rtol=1e-9)
    assert np.all(ov == 0.1)
    g.evaluate(x, **kw)                       # a point run with its Jacobian is run again
    assert len(calls) == 5


def test_interval_coverage_on_the_power_law_model():
    """200 truths drawn over the box, each observed with 3 % Gaussian noise
    on s = exp(A log theta): the (J^T J)^{-1} interval at the fit contains the
    truth in 68 % and 95 % of them, within 3 binomial sd."""
    rng = np.random.default_rng(1)
    sigma = 0.03
    n = 200
    inside = np.zeros((2, 3))
    for _ in range(n):
        x_true = rng.uniform(np.log(0.3), np.log(3.0), 3)
        y = np.exp(A @ x_true) * (1 + sigma * rng.normal(size=4))

        def evaluate(x):
            s = np.exp(A @ x)
            w = sigma * np.exp(A @ x_true)           # the noise model of the target
            return (s - y) / w, s[:, None] * A / w[:, None]
        x0 = x_true + np.log(2.0) * rng.choice([-1.0, 1.0], 3)
        x, (r, J) = _solve(evaluate, x0)
        sd = np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
        inside[0] += np.abs(x - x_true) <= sd
        inside[1] += np.abs(x - x_true) <= 1.96 * sd
    for row, p in zip(inside / n, (0.6827, 0.95)):
        bound = 3 * np.sqrt(p * (1 - p) / n)
        assert np.all(np.abs(row - p) < bound), (row, p, bound)


# --- the command line on a protocol target --------------------------------

@pytest.fixture(scope="module")
def target_file(tmp_path_factory):
    """A protocol target on disk (signals made up: the checks below refuse
    before anything runs)."""
    t = np.arange(64) * 8.5e-5
    rd = PR.Ringdown(record_s=0.05)
    rec = [dict(time=t, cover_height=0.22 + 1e-5 * np.exp(-9 * t) * np.cos(447 * t + k),
                cover_force_y=540.0 + np.sin(447 * t)) for k in range(2)]
    path = tmp_path_factory.mktemp("pt") / "target.h5"
    T.write_protocol_target(path, T.ProtocolTarget([T.Experiment(rd, rec, "ringdown")]))
    return str(path)


@pytest.mark.parametrize("extra,needle", [
    (["--packings", "1"], "--packings must be >= 2"),
    (["--window", "0,1"], "--window does not apply to a protocol target"),
    (["--method", "eki"], "--method does not apply to a protocol target"),
    (["--params", "K,foo"], "--params: 'foo' is not one of"),
    (["--params", "K,K"], "--params must be distinct"),
    (["--preset", "small", "--init", "mu=-1"], "--init: mu must be > 0"),
    (["--steps", "0"], "--steps must be >= 1"),
    (["--design", "-1"], "--design must be >= 0"),
    (["--preset", "small", "--screen", "0"], "--screen must be a threshold > 0"),
    (["--preset", "small", "--screen", "0.1"], "the screen needs ringdowns that differ only"),
    (["--preset", "small", "--screen-swaps", "1"], "--screen-swaps applies with --screen"),
    (["--preset", "small", "--screen", "0.1", "--screen-swaps", "-1"],
     "--screen-swaps must be >= 0"),
    (["--preset", "small", "--stats", "ringdown"], "--stats 'ringdown' names no statistic"),
    (["--preset", "small", "--stats", "shear=beta"], "--stats 'shear=beta': the kind must be one"),
    (["--preset", "small", "--stats", "ringdown=force_x_mean"],
     "--stats ringdown: statistic 'force_x_mean' is not one of: frequency_hz"),
    (["--preset", "small", "--stats", "ringdown=beta", "--stats", "ringdown=frequency_hz"],
     "--stats: ringdown given twice"),
    (["--preset", "small", "--experiments", "shear"],
     "experiment 'shear' is not in the target; its experiments are: ringdown"),
    (["--preset", "small", "--experiments", "ringdown,ringdown"],
     "experiment 'ringdown' selected twice"),
    (["--preset", "small", "--experiments", ","], "--experiments needs at least one value"),
    ([], "does not name its cell: give --preset"),
    (["--preset", "small", "--set", "K=1e6"], "--set K=... : K is being calibrated"),
])
def test_protocol_target_bad_input_one_line_exit_2(target_file, extra, needle, capsys, no_build):
    rc = cli_status(["calibrate", "--target", target_file, *extra])
    out, err = capsys.readouterr()
    assert rc == 2, (rc, out, err)
    line = one_line(err)
    assert line.startswith("jaxgran: error: ") and needle in line, line


def test_a_record_without_a_statistic_is_refused_before_anything_runs(tmp_path, capsys,
                                                                     no_build):
    """A target record whose statistic is not finite (here a flat ringdown,
    which has no mode; LAMMPS gave one whose bed sank mid-record,
    docs/calibration.md 14.12) is one line naming the experiment, the
    statistic and the record, exit 2, before any member is settled: the fit
    would otherwise run its members and end on a NaN residual."""
    t = np.arange(64) * 8.5e-5
    rec = [dict(time=t, cover_height=0.22 + 1e-5 * np.exp(-9 * t) * np.cos(447 * t),
                cover_force_y=540.0 + np.sin(447 * t)),
           dict(time=t, cover_height=0.22 + 0 * t, cover_force_y=540.0 + 0 * t)]
    path = tmp_path / "flat.h5"
    T.write_protocol_target(path, T.ProtocolTarget(
        [T.Experiment(PR.Ringdown(record_s=0.05), rec, "ringdown")], preset="small"))
    rc = cli_status(["calibrate", "--target", str(path), "--params", "gamma"])
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and "experiment ringdown (ringdown): its beta is not finite in record(s) [1] " \
        "of 2" in line, line
    # --stats replaces the kind's default statistic: the refusal names the one asked for.
    rc = cli_status(["calibrate", "--target", str(path), "--params", "gamma",
                     "--stats", "ringdown=frequency_hz"])
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and "its frequency_hz is not finite in record(s) [1] of 2" in line, line


@pytest.mark.parametrize("flag", ["--packings", "--design", "--screen", "--screen-swaps",
                                  "--stats", "--experiments"])
def test_protocol_flags_are_refused_for_other_targets(flag, capsys, no_build):
    rc = cli_status(["calibrate", "--quick-signals", flag, "4"])
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and f"{flag} applies to protocol targets and --quick only" in line


def test_design_points_fill_the_box():
    """protocol_fit.design_points: inside the box, one point in each of the
    n slices of every coordinate (a Latin hypercube), the same points for
    the same seed and others for another."""
    from jaxgran.calibration.protocol_fit import design_points
    lo, hi = np.log([0.3, 0.3, 0.3]), np.log([3.0, 2.0, 2.0])
    n = 10
    p = design_points(lo, hi, n, seed=3)
    assert p.shape == (n, 3) and np.all(p >= lo) and np.all(p <= hi)
    slices = np.floor((p - lo) / (hi - lo) * n)
    assert all(sorted(slices[:, j]) == list(range(n)) for j in range(3))
    assert np.array_equal(p, design_points(lo, hi, n, seed=3))
    assert not np.allclose(p, design_points(lo, hi, n, seed=4))
    assert design_points(lo, hi, 0).shape == (0, 3)


@pytest.mark.parametrize("extra,needle", [
    (["--velocities", "4"], "--velocities does not apply to --quick"),
    (["--set", "K=1e6"], "--preset and --set do not apply to --quick"),
    (["--true", "K=0"], "--true: K must be > 0"),
    (["--params", "K,foo"], "--params: 'foo' is not one of"),
    (["--packings", "1"], "--packings must be >= 2"),
    (["--screen", "0.1"], "--screen does not apply to --quick"),
    (["--experiments", "ringdown"], "--experiments does not apply to --quick"),
])
def test_quick_protocol_bad_input_one_line_exit_2(extra, needle, capsys, no_build):
    rc = cli_status(["calibrate", "--quick", *extra])
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and line.startswith("jaxgran: error: ") and needle in line, line


def test_cli_quick_is_a_protocol_fit_with_both_posteriors(capsys, tmp_path):
    """``jaxgran calibrate --quick``: the ringdown and load series of
    quick.PROTOCOL_SERIES at the known truth, fitted from (2 K*, gamma*/2)
    with the members prepared at each candidate. gamma, which the ringdown
    pins, moves most of the way to the truth; K is not asserted: with the
    target's own preparation these short records hardly move with it
    (docs/calibration.md 14.3), so where its estimate ends is noise. Each
    statistic names its estimator, and both posteriors' quantiles are
    ordered. One iteration of the quick's four (``--steps 1``): the first
    makes most of gamma's way (its log error 0.693 -> 0.193 at f787b8a, in
    a run of two iterations that took 281.67 s of a fresh-clone suite, the
    second about 110 s of it; docs/performance.md 9)."""
    out = tmp_path / "fit.json"
    rc = cli_status(["calibrate", "--quick", "--steps", "1", "--json", "--quiet", "--out",
                     str(out)])
    assert rc == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    names = ("K", "gamma")
    assert set(info["estimate"]) == set(names) and info["prepare"] == "candidate"
    assert set(info["identifiable"]) == set(names)
    t, e = info["true"]["gamma"], info["estimate"]["gamma"]
    assert abs(np.log(e / t)) < abs(np.log(info["init"]["gamma"] / t)) / 2, (e, t)
    assert info["bootstrap"]["replicates"] == 200 and set(info["posterior"]) == {
        "bootstrap", "laplace", "emulator"}
    for k in names:
        lo, hi = info["box"][k]
        assert lo <= info["estimate"][k] <= hi and info["sd_log"][k] > 0
        # The bootstrap's sd; for a parameter not pinned down, the wider of
        # it and the linearised one (protocol_fit.pinned, docs/output.md).
        boot, lin = info["bootstrap"]["sd_log"][k], info["linearised_sd_log"][k]
        assert info["sd_log"][k] == (boot if info["identifiable"][k] else max(boot, lin))
        assert info["linearised_sd_log"][k] > 0
        for post in info["posterior"].values():
            q = post["quantiles"][k]
            assert q["q02.5"] < q["q16"] < q["q50"] < q["q84"] < q["q97.5"], (k, q)
    assert info["estimators"]["ringdown:beta"] == "jacfwd"
    assert {v for r, v in info["estimators"].items() if r.startswith("shear")} == {"crn-difference"}
    assert info["posterior"]["emulator"]["r_hat"]["K"] < 1.1
    saved = json.loads(out.read_text())
    assert len(saved["history"]) - 1 <= 1
    assert saved["evaluations"] and saved["estimate"] == info["estimate"]


def test_members_at_the_targets_constants_step_and_packings_reproduce_its_statistics(tmp_path):
    """The calibrator's members run the target's own experiment: at the
    target's constants, step and packings, ``member_statistics`` (what
    every evaluation of the fit runs) gives the target's statistics read
    back from its file, row by row. Not bit for bit: the simulation is in
    float32 and the members run in other batches (the loads as a member
    leaf, three times the packings), whose rounding differs; over these
    short records that stays below 1e-3 of each statistic, where the
    packings' own spread is 0.5-8 % (docs/calibration.md 14.10), so a
    different preparation, protocol or record would show. Packing by
    packing: the target's two packings differ by far more than that."""
    from jaxgran.calibration.protocol_fit import DEFAULT_STATS, member_statistics, \
        target_statistics
    from jaxgran.calibration.quick import (PROTOCOL_SERIES, QUICK_PROTOCOLS,
                                           make_protocol_target, protocol_series)
    from jaxgran.model import params as P
    base = P.preset("small")
    # Constants as the fit uses them (exp of the log rounded to 12 digits).
    truth = {k: float(np.exp(np.round(np.log(base[k] * f), 12)))
             for k, f in PROTOCOL_SERIES["truth_factors"].items()}
    # --quick's protocols and packing count: the programs (shapes) of the
    # test above, compiled once for both.
    q = QUICK_PROTOCOLS
    series = protocol_series(base, scale=q["scale"], shear_scale=q["shear_scale"],
                             loads_mg=q["loads_mg"])
    seeds = list(range(100, 100 + q["target_packings"]))
    target = make_protocol_target(tmp_path / "t.h5", truth, series, seeds)
    # the target's statistics per record (packing), read back from its file
    want = []
    for e in target.experiments:
        per_record = [target_statistics(T.Experiment(e.protocol, [r]), DEFAULT_STATS[
            e.protocol.kind])[0] for r in e.records]
        want += [[m[k] for m in per_record] for k in DEFAULT_STATS[e.protocol.kind]]
    want = np.asarray(want)
    rows, per, _ = member_statistics(target, truth, seeds=seeds)
    assert rows == [f"{label}:{k}" for label, p in series for k in DEFAULT_STATS[p.kind]]
    np.testing.assert_allclose(per, want, rtol=1e-3)
    # while the two packings differ by far more than that
    assert np.max(np.abs(want[:, 1] / want[:, 0] - 1)) > 1e-2
    # The superposition screen's heights (protocol_fit._member_heights) are
    # the same members' ringdowns: the target's records at its truth, with
    # the program kept from a call on other packings (``runs``) running
    # from these packings' states.
    from jaxgran.calibration.protocol_fit import _member_heights
    ring = target.experiments[0]
    names = tuple(truth)
    kw = dict(names=names, preset="small", overrides=(), dt=None, prepare="candidate",
              runs={})
    x = np.log([truth[k] for k in names])
    other = _member_heights(ring.protocol, [s + len(seeds) for s in seeds], x, **kw)
    h = _member_heights(ring.protocol, seeds, x, **kw)
    assert len(kw["runs"]) == 1
    h_t = np.stack([np.asarray(r["cover_height"], np.float64) for r in ring.records])
    assert h.shape == h_t.shape
    np.testing.assert_allclose(h - h_t[:, :1], h_t - h_t[:, :1],
                               atol=1e-3 * np.abs(h_t - h_t[:, :1]).max())
    assert np.abs(other - h).max() > 1e-2 * np.abs(h_t - h_t[:, :1]).max()
