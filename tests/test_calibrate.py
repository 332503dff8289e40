"""Calibration: gradient of the loss against finite differences (float64),
exact reproduction of a synthetic target from its stored windows, recovery
through ``jaxgran calibrate --quick-oracle --json``, history file, bad input.

One synthetic target (the --quick-oracle one: small cell, 3 rates x 2 windows of
10 records, float64) is shared by every test of the module.
"""

import json

import jax
import numpy as np
import pytest

import jaxgran.calibration.oracle as C
import jaxgran.cli as cli
from jaxgran.calibration.quick import QUICK_OVERRIDES
import jaxgran.model.params as P

VELOCITIES = (4.0, 12.0, 24.0)


@pytest.fixture(scope="module")
def target(tmp_path_factory):
    base = P.apply_overrides(P.preset("small"), QUICK_OVERRIDES)
    true = {"K": base["K"], "gamma": base["gamma"]}
    tgt = C.make_target("small", VELOCITIES, true=true, overrides=QUICK_OVERRIDES,
                        n_windows=2, n_records=10)
    path = tmp_path_factory.mktemp("cal") / "target.h5"
    tgt.save(path)
    return dict(made=tgt, path=path, loaded=C.load_target(path), true=true)


def test_target_file_roundtrip(target):
    a, b = target["made"], target["loaded"]
    assert b.observables == a.observables == C.DEFAULT_OBSERVABLES
    for k in a.stats:
        np.testing.assert_array_equal(a.stats[k], b.stats[k])
    np.testing.assert_array_equal(a.velocities, b.velocities)
    assert b.true == a.true and b.n_records == 10 and b.n_windows == 2
    for k, v in a.states.items():
        np.testing.assert_array_equal(v, b.states[k])


def test_stored_windows_reproduce_the_target(target):
    """The windows rebuilt from the file give the target's statistics at the
    true values (same steps from the same states), and other values do not."""
    tgt = target["loaded"]
    win = C.windows_from_target(tgt)
    f = jax.jit(C.window_statistics(win, tgt.n_records, tgt.observables))
    stats, health = f(tgt.true)
    assert C.check_health(health, tgt.true) == 0
    for k in tgt.stats:
        np.testing.assert_allclose(np.asarray(stats[k]), tgt.stats[k], rtol=1e-12, atol=0)
    off, _ = f({"K": 1.1 * tgt.true["K"], "gamma": tgt.true["gamma"]})
    assert np.max(np.abs(np.asarray(off["force_y_mean"]) / tgt.stats["force_y_mean"] - 1)) > 1e-3


def test_gradient_matches_central_differences(target):
    """jax.grad (reverse mode, remat) of the loss at an operating point off
    the truth, against central differences in log space (float64). At steps
    >= 1e-4 the differences see the loss's roughness (contact and bond events
    crossing a step), so the check uses 1e-5 and 1e-6 (docs/calibration.md)."""
    tgt = target["loaded"]
    point = {"K": 1.3 * tgt.true["K"], "gamma": 0.8 * tgt.true["gamma"]}
    gc = C.gradient_check(tgt, point, rel_steps=(1e-5, 1e-6))
    g = np.asarray(gc["grad"])
    assert np.all(np.isfinite(g)) and np.all(g != 0)
    np.testing.assert_allclose(gc["grad_forward"], g, rtol=1e-10)
    for h in (1e-5, 1e-6):
        assert max(gc["rel_error"][h]) < 1e-4, (h, gc)


def test_cli_quick_json_recovers(capsys, tmp_path):
    out = tmp_path / "history.h5"
    rc = cli.main(["calibrate", "--quick-oracle", "--json", "--quiet", "--out", str(out)])
    assert rc == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("true", "initial", "recovered", "iterations"):
        assert key in info
    for k in ("K", "gamma"):
        assert info["initial"][k] != pytest.approx(info["true"][k], rel=0.4)
        # The loss is exactly 0 at the truth (the target's own windows): the
        # issue asks for 5 %; the optimiser gets far closer.
        assert info["recovered"][k] == pytest.approx(info["true"][k], rel=1e-3)
    assert 1 <= info["iterations"] <= 200 and info["converged"]
    h = C.load_history(out)
    n = info["iterations"]
    for k in ("loss", "K", "gamma", "grad_K", "grad_gamma", "accepted", "stage"):
        assert len(h[k]) == n, k
    assert h["K"][0] == info["initial"]["K"] and h["gamma"][0] == info["initial"]["gamma"]
    # Staged start: K (the larger Jacobian column) alone first, gamma fixed.
    assert h["stage"][0] == 1 and h["stage"][-1] == 2
    assert np.all(h["gamma"][h["stage"] == 1] == info["initial"]["gamma"])
    assert h["loss"][-1] < 1e-8 * h["loss"][0]
    assert h["result"]["recovered"] == info["recovered"]


def test_adam_lowers_the_loss(target):
    tgt = target["loaded"]
    init = {"K": 1.3 * tgt.true["K"], "gamma": tgt.true["gamma"]}
    res = C.calibrate(tgt, init=init, steps=6, method="adam", lr=0.05, progress=False)
    loss = res.history["loss"]
    assert len(loss) == 6 and loss[-1] < 0.5 * loss[0]
    assert abs(res.recovered["K"] / tgt.true["K"] - 1) < 0.3


def test_bad_input(target):
    tgt = target["loaded"]
    with pytest.raises(P.ParameterError, match="parameter 'Kappa' is not one of"):
        C.calibrate(tgt, params=("Kappa",), init={"Kappa": 1.0})
    with pytest.raises(P.ParameterError, match="initial gamma must be a finite number > 0"):
        C.calibrate(tgt, init={"K": 1e6, "gamma": 0.0})
    with pytest.raises(P.ParameterError, match="--init has no value for gamma"):
        C.calibrate(tgt, init={"K": 1e6})
    with pytest.raises(P.ParameterError, match="parameters must be distinct"):
        C.calibrate(tgt, params=("K", "K"), init={"K": 1e6})
    with pytest.raises(P.ParameterError, match="parameter 'L' is not one of"):
        C.gradient_check(tgt, {"L": 0.4})
    with pytest.raises(P.ParameterError, match="method must be 'gauss-newton' or 'adam'"):
        C.calibrate(tgt, init={"K": 1e6, "gamma": 100.0}, method="newton")
    import dataclasses
    with pytest.raises(C.CalibrationError, match="no window states: .* oracle check only"):
        C.calibrate(dataclasses.replace(tgt, states=None), init={"K": 1e6, "gamma": 100.0})


def test_cli_target_file_in_a_fresh_process(target):
    """--target in a new process (x64 off until the target's dtype turns it
    on): started at the truth, the loss is 0 to rounding."""
    import subprocess
    import sys
    t = target["true"]
    cmd = [sys.executable, "-m", "jaxgran.cli", "calibrate", "--target", str(target["path"]),
           "--init", f"K={t['K']!r},gamma={t['gamma']!r}", "--steps", "1", "--json", "--quiet",
           "--out", str(target["path"].with_name("fresh_history.h5"))]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout.strip().splitlines()[-1])
    assert info["iterations"] == 1 and info["loss"] < 1e-24


def test_overflow_regrows_the_window_list(target):
    """Window states with too few neighbour slots: the evaluator grows the
    list, recompiles and redoes the evaluation instead of truncating."""
    import dataclasses
    tgt = target["loaded"]
    m = 4
    states = dict(tgt.states)
    idx = states["nbr_idx"][..., :m]
    states.update(nbr_idx=idx, hist=states["hist"][..., :m], bond=states["bond"][..., :m])
    small = dataclasses.replace(tgt, states=states)
    win = C.windows_from_target(small)
    assert win.system.builder.capacity == m
    ev = C._Evaluator(win, small, ("K", "gamma"), "gauss-newton")
    r = np.asarray(ev.residuals_only(np.log([tgt.true["K"], tgt.true["gamma"]])))
    assert np.all(np.isfinite(r))
    assert win.system.builder.capacity > m
    assert win.system.state.nbr_idx.shape[-1] == win.system.builder.capacity


def test_cli_target_file_errors(tmp_path, capsys, target):
    assert cli.main(["calibrate", "--target", str(target["path"]), "--windows", "3"]) == 2
    assert "--windows does not apply" in capsys.readouterr().err
    bad = tmp_path / "notes.h5"
    bad.write_text("not hdf5")
    assert cli.main(["calibrate", "--target", str(bad)]) == 2
    assert "is not an HDF5 file" in capsys.readouterr().err
    import h5py
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    assert cli.main(["calibrate", "--target", str(other)]) == 2
    assert "a signals target needs /signals" in capsys.readouterr().err


