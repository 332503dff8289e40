"""The issue-29 studies' command lines at their smallest size: they run,
and what they write holds what they say."""
import importlib.util
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXP = ROOT / "experiments"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, EXP / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_controls_quick(tmp_path):
    """experiments/controls.py --quick: a base and the load variant on two
    packings; the variant's file holds the load (3 M g) in its specs and
    the same seeds, the base none; the summary has both at the one rate."""
    res = _load("controls").main([str(tmp_path), "--quick"])
    with h5py.File(tmp_path / "variant_load4.h5") as f:
        specs = json.loads(f.attrs["spec_json"])
        seeds = f["systems"]["seed"][()].tolist()
    M, g = specs[0]["cover_mass"], specs[0]["gravity"]
    assert [sp["cover_load"] for sp in specs] == [3 * M * g] * 2 and seeds == [0, 1]
    with h5py.File(tmp_path / "variant_base.h5") as f:
        assert [sp.get("cover_load", 0.0) for sp in json.loads(f.attrs["spec_json"])] == [0.0] * 2
    assert [(s["variant"], s["n"]) for s in res["summary"]] == [("base", 2), ("load4", 2)]
    saved = json.loads((tmp_path / "controls.json").read_text())
    assert saved["seeds"] == [0, 1] and (tmp_path / "fig_controls.png").stat().st_size > 1000
    # The load is felt: the grains push up on the cover harder than the base.
    fy = {}
    for name in ("base", "load4"):
        with h5py.File(tmp_path / f"variant_{name}.h5") as f:
            fy[name] = np.nanmean(f["signals"]["cover_force_y"][()])
    assert fy["load4"] > 1.5 * fy["base"]


def test_equal_strain_quick(tmp_path):
    """experiments/equal_strain.py --quick: frames grouped by the cover's
    travel; every window's numbers come from frames inside it, one row per
    packing."""
    mod = _load("equal_strain")
    res = mod.main([str(tmp_path), "--quick"])
    assert {r["seed"] for r in res["rows"]} == {0, 1}
    assert all(r["n_frames"] >= 2 for r in res["rows"])
    np.testing.assert_allclose(mod.travel_of([0.005, 0.02], 1.0, 0.01), [0.00125, 0.015])
    # travel counted from the end of the ramp; windows [lo, hi), the last closed
    np.testing.assert_allclose(mod.after_ramp([0.01, 0.02], 1.0, 0.01), [0.0, 0.01])
    assert mod.in_window([0.0, 0.1, 0.2], 0.0, 0.1).tolist() == [True, False, False]
    assert mod.in_window([0.1, 0.2], 0.1, 0.2, last=True).tolist() == [True, True]
    assert (tmp_path / "fig_equal_strain.png").stat().st_size > 1000
    for s in res["summary"]:
        assert s["n"] == 2 and s["window_d"][1] <= 0.2


def _scan(preset, lam, lam_se, fs, fs_se, means):
    """A rate_scan.json as experiments/rate_scan.py writes it, cut to what
    experiments/box_size.py reads."""
    fit = dict(names=["lambda_d", "f_s_hz"], params=[lam, fs], se=[lam_se, fs_se],
               v_c_mm_s=lam * 0.2 * fs, v_c_boot=[1.0, 2.0])
    summary = [dict(preset=preset, velocity_mm_s=v, n_periodic=n, centroid_mean_hz=m,
                    centroid_se_hz=se) for v, (n, m, se) in means.items()]
    rule = dict(summary=summary, fits={preset: dict(broken=fit)})
    return dict(rules=dict(ordinate=rule))


def test_box_size_compares_laws_and_rates(tmp_path):
    """experiments/box_size.py: the differences of the two boxes' law
    parameters with their quadrature errors, and the per-rate ratios with
    the delta-method s.e., only where both boxes have a peak."""
    a = _scan("paper-720-spring", 1.1, 0.03, 70.0, 3.0,
              {8.0: (2, 40.0, 2.0), 16.0: (3, 72.0, 1.8), 30.0: (0, None, None)})
    b = _scan("paper-1080-spring", 1.0, 0.04, 74.0, 4.0,
              {8.0: (1, 36.0, None), 16.0: (2, 80.0, 4.0), 30.0: (3, 75.0, 1.0)})
    for name, scan in (("a", a), ("b", b)):
        (tmp_path / f"{name}.json").write_text(json.dumps(scan))
    res = _load("box_size").main([str(tmp_path / "out"), str(tmp_path / "a.json"),
                                  str(tmp_path / "b.json")])["rules"]["ordinate"]
    lam, fs, vc = res["params"]
    assert np.isclose(lam["diff"], 0.1) and np.isclose(lam["diff_se"], 0.05)
    assert np.isclose(lam["z"], 2.0) and np.isclose(fs["z"], -0.8)
    assert vc["name"] == "v_c_mm_s" and "z" not in vc
    assert [r["velocity_mm_s"] for r in res["rates"]] == [8.0, 16.0]
    r8, r16 = res["rates"]
    assert np.isclose(r8["ratio"], 40 / 36) and np.isnan(r8["ratio_se"])
    assert np.isclose(r16["ratio"], 0.9)
    assert np.isclose(r16["ratio_se"], 0.9 * np.hypot(1.8 / 72, 4 / 80))
    assert np.isclose(res["blade_ratio"], 1.5)  # L of box 2 over box 1
    assert (tmp_path / "out" / "box_size.json").exists()


def test_protocol_fit_refuses_bad_options(tmp_path, capsys):
    """experiments/protocol_fit.py: a statistic, duration or parameter it
    does not know is one line naming it, exit 2, before anything runs."""
    mod = _load("protocol_fit")
    for argv, word in ((["--steady-stats", "force_z"], "--steady-stats"),
                       (["--record-s", "0"], "--record-s"),
                       (["--warmup-s", "-1"], "--warmup-s"),
                       (["--params", "K,K"], "--params"),
                       (["--design", "-2"], "--design"),
                       (["--target-first", "3"], "--target-first"),
                       (["--seeds-first", "-1"], "--seeds-first")):
        assert mod.main(["--out", str(tmp_path)] + argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and word in err[0], err
    assert not any(tmp_path.iterdir())


def test_protocol_dt_refuses_bad_options(tmp_path, capsys):
    """experiments/protocol_dt.py: too few packings, or a fit whose rows it
    does not run, is one line, exit 2; nothing is written."""
    mod = _load("protocol_dt")
    bad_fit = tmp_path / "fit.json"
    bad_fit.write_text('{"starts": [{"rows": ["ringdown:beta", "shear_12mm_s:force_x_mean"]}]}')
    for argv, word in ((["--packings", "1"], "--packings"),
                       (["--fit", str(tmp_path / "none.json")], "not a protocol_fit.json"),
                       (["--fit", str(bad_fit)], "shear_12mm_s:force_x_mean")):
        assert mod.main(["--out", str(tmp_path / "x.json")] + argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and word in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.json"]


def test_protocol_packings_quick_and_its_bad_options(tmp_path, capsys):
    """experiments/protocol_packings.py --quick: the truth on two packings
    through the members' pipeline, every row finite and positive; the
    linearised error is exact on a linear model; bad seeds, set sizes or
    fit files are one line, exit 2."""
    mod = _load("protocol_packings")
    assert mod.parse_seeds("0-2,7") == [0, 1, 2, 7]
    rng = np.random.default_rng(1)
    J, w, t, d = rng.normal(size=(7, 3)), rng.uniform(1, 2, 7), rng.normal(size=7), rng.normal(size=3)
    # members whose mean sits J d (in units of w) above the target: a fit moves by -d
    np.testing.assert_allclose(mod.implied_error(J, w, t, t + w * (J @ d)), -d)
    for argv, needle in ((["--seeds", "3-1"], "--seeds"), (["--seeds", "1,1"], "distinct"),
                         (["--sets", "40"], "--sets"),
                         (["--fit", str(tmp_path / "none.json")], "not a protocol_fit.json")):
        assert mod.main(["--out", str(tmp_path / "x.json"), *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and needle in err, err
    out = tmp_path / "p.json"
    assert mod.main(["--out", str(out), "--quick"]) == 0
    res = json.loads(out.read_text())
    per = np.asarray(res["per_packing"])
    # the shear's force and height are positive; the ringdown's beta from a
    # 0.01 s record is only finite (too short for its mode, at this size)
    assert per.shape == (7, 2) and np.all(np.isfinite(per)) and np.all(per[1:] > 0)
    assert res["seeds"] == [0, 1] and res["rows"][0] == "ringdown:beta"


def test_protocol_coverage_gives_each_truth_packings_of_its_own():
    """experiments/protocol_coverage.py: every truth's target and members
    on packings no other truth's fit uses (a member packing keeps its
    identity when re-settled, docs/calibration.md 14.10); shared members on
    request. Bad counts are one line, exit 2."""
    mod = _load("protocol_coverage")
    used = []
    for i in range(10):
        t, m = mod.packing_seeds(i, 12, 12)
        assert len(t) == len(m) == 12 and not set(t) & set(m)
        used += t + m
    assert len(set(used)) == len(used)
    assert mod.packing_seeds(3, 4, 4) == ([1030, 1031, 1032, 1033], [50030, 50031, 50032, 50033])
    assert mod.packing_seeds(3, 4, 4, shared=True)[1] == [0, 1, 2, 3]
    assert mod.main(["--out", "/nonexistent/x", "--seeds", "1"]) == 2


def test_protocol_coverage_resumes_only_its_own_study(tmp_path, capsys):
    """--resume keeps the truths a protocol_coverage.json holds when they are
    this run's draws and set-up (here all of them, so no fit runs: the
    summary is recomputed from the kept rows), and refuses, one line, exit
    2, a file from another --rng or another set-up."""
    mod = _load("protocol_coverage")
    plan = mod.truth_plan(mod.S.make_spec("small"), ("gamma",), 2, rng=0, n_target=2, n_members=2)
    def row(p, z):
        return dict(p, estimate=p["truth"], z={"gamma": z}, z_linearised={"gamma": z},
                    error_rel={"gamma": 0.01 * z}, inside_68={"gamma": abs(z) <= 1},
                    inside_95={"gamma": abs(z) <= 1.96}, emulator_inside_68={"gamma": True},
                    emulator_inside_95={"gamma": True})
    argv = ["--out", str(tmp_path), "--truths", "2", "--target-seeds", "2", "--seeds", "2"]
    out = tmp_path / "protocol_coverage.json"

    def prior(rows, **kw):
        base = mod.S.make_spec("small")
        box = {"gamma": [base["gamma"] * lo for lo in mod.PROTOCOL_SERIES["box"]["gamma"]]}
        d = dict(command="first", names=["gamma"], box=box, truth_range=list(mod.TRUTH_RANGE),
                 protocols={"ringdown": mod.PR.as_dict(mod.PR.Ringdown(record_s=0.05))},
                 shared_members=False, truths=rows, wall_s=7.0)
        out.write_text(json.dumps(dict(d, **kw)))

    prior([row(plan[0], 0.5), row(plan[1], -1.5)])
    assert mod.main([*argv, "--resume"]) == 0
    res = json.loads(out.read_text())
    s = res["summary"]["gamma"]
    assert s["n"] == 2 and s["bootstrap_68"]["fraction"] == 0.5 and s["bootstrap_95"]["fraction"] == 1
    assert res["commands"][0] == "first" and res["wall_s"] >= 7.0
    capsys.readouterr()
    for rows, kw, needle in (([row(plan[1], 0.0)], {}, "truth 0"),
                             ([row(plan[0], 0.0)], {"shared_members": True}, "shared_members")):
        prior(rows, **kw)
        assert mod.main([*argv, "--resume"]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and needle in err, err


def test_protocol_estimator_quick_with_the_bootstrap_and_its_bad_options(tmp_path, capsys):
    """experiments/protocol_estimator.py --quick on the committed ensemble
    and fit (docs/calibration/protocols), with the bootstrap: every
    coverage is a share in [0, 1] with its se; the model's own laws are
    tested in tests/test_protocol_bootstrap.py. Bad inputs are one line,
    exit 2."""
    mod = _load("protocol_estimator")
    docs = ROOT / "docs" / "calibration" / "protocols"
    out = tmp_path / "e.json"
    assert mod.main(["--ensemble", str(docs / "protocol_packings.json"), "--fit",
                     str(docs / "protocol_fit_target2.json"), "--out", str(out), "--quick",
                     "--bootstrap", "20"]) == 0
    st = json.loads(out.read_text())["studies"][0]
    assert st["fits"] == 12 and st["bootstrap"]["replicates"] == 20
    for k in ("K", "gamma", "mu"):
        assert 0 <= st["bootstrap"]["sd_inside_95"][k] <= 1
        assert st["bootstrap"]["median_sd_log"][k] > 0
    capsys.readouterr()
    for argv, needle in ((["--persistent", "2"], "--persistent"),
                         (["--bootstrap", "5"], "--bootstrap"),
                         (["--members", "1"], "must be >= 2"),
                         ([], "--ensemble must be")):
        rc = mod.main(["--ensemble", str(tmp_path / "no.json"), "--fit", str(tmp_path / "no.json"),
                       "--out", str(tmp_path / "o.json"), *argv])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "\n" not in err and needle in err, err


def test_protocol_intervals_quick_on_a_committed_fit_and_its_bad_options(tmp_path, capsys):
    """experiments/protocol_intervals.py --quick: the bootstrap of a
    committed fit's start from its target's records (a JSON of them,
    docs/calibration/protocols/target2_records.json): the error and both
    sds are read back, z is their ratio. Bad inputs are one line, exit 2."""
    mod = _load("protocol_intervals")
    docs = ROOT / "docs" / "calibration" / "protocols"
    fit, rec = docs / "protocol_fit_target2_members6.json", docs / "target2_records.json"
    out = tmp_path / "i.json"
    assert mod.main(["--out", str(out), "--quick", "--fit", str(fit), str(rec)]) == 0
    st = json.loads(out.read_text())["fits"][0]["starts"][0]
    est = json.loads(fit.read_text())["starts"][0]
    for k in ("K", "gamma", "mu"):
        assert st["linearised_sd_log"][k] == est["sd_log"][k]
        assert st["bootstrap_sd_log"][k] > 0 and st["bootstrap"]["replicates"] == 20
        assert np.isclose(st["z_bootstrap"][k] * st["bootstrap_sd_log"][k], st["error_log"][k])
    capsys.readouterr()
    for argv, needle in ((["--replicates", "3"], "--replicates"),
                         (["--fit", str(tmp_path / "no.json"), str(rec)], "need a protocol_fit")):
        rc = mod.main(["--out", str(out), *(["--fit", str(fit), str(rec)] if "--fit" not in argv
                                             else []), *argv])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "\n" not in err and needle in err, err


def test_candidate_cost_reads_a_fits_time_per_point_and_refuses_bad_options(tmp_path, capsys):
    """benchmarks/candidate_cost.py: a committed fit's wall time over its
    distinct member points (its timing runs are a benchmark, not run
    here); bad options are one line, exit 2."""
    spec = importlib.util.spec_from_file_location("candidate_cost",
                                                  ROOT / "benchmarks" / "candidate_cost.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    fit = json.loads((ROOT / "docs" / "calibration" / "protocols"
                      / "protocol_fit_target2.json").read_text())
    rows = mod.per_point(fit)
    assert [r["wall_s"] for r in rows] == [s["wall_s"] for s in fit["starts"]]
    assert all(0 < r["points"] <= s["program_runs"] and r["members"] == 6
               for r, s in zip(rows, fit["starts"]))
    for argv, needle in ((["--members", "1"], "--members"),
                         (["--fit", str(tmp_path / "no.json")], "not a protocol_fit")):
        assert mod.main(["--out", str(tmp_path / "o.json"), *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and needle in err, err


def test_dashpot_shift_is_the_first_order_gamma_move_and_refuses_bad_input(tmp_path, capsys):
    """experiments/dashpot_shift.py: on statistics made with a known change
    and a known power law in gamma, the shift is exactly -change / slope;
    bad inputs are one line, exit 2, before anything runs."""
    mod = _load("dashpot_shift")
    rng = np.random.default_rng(1)
    half = np.exp(rng.normal(size=(2, 6)))
    full = half * np.exp([[0.05], [-0.02]])
    stepped = half * np.exp(0.1 * np.array([[1.5], [-0.5]]))
    s = mod.shift(full, half, stepped, 0.1)
    np.testing.assert_allclose(s["change"], [0.05, -0.02], atol=1e-12)
    np.testing.assert_allclose(s["slope"], [1.5, -0.5], atol=1e-12)
    np.testing.assert_allclose(s["gamma_shift"], [-0.05 / 1.5, -0.02 / 0.5], atol=1e-12)
    np.testing.assert_allclose(s["change_se"], 0, atol=1e-12)
    for argv, needle in ((["--at", "mu=0.4"], "--at must give gamma"),
                         (["--at", "gamma=-1"], "--at: gamma must be > 0"),
                         (["--at", "gamma=inf"], "--at: gamma must be > 0 and finite"),
                         (["--at", "gamma=90", "--seeds", "0,x"], "--seeds: cannot read"),
                         (["--at", "gamma=90", "--seeds", "3"], "--seeds"),
                         (["--at", "gamma=90", "--step", "2"], "--step"),
                         (["--at", "gamma=90", "--set", "half_step_dashpot=1"], "both ways"),
                         (["--at", "gamma=90"], "no such file")):
        rc = mod.main(["--target", str(tmp_path / "none.h5"), "--out", str(tmp_path / "o.json"),
                       *argv])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "\n" not in err and needle in err, err


def test_suite_compiles_sums_each_tests_compiles_and_refuses_an_empty_folder(tmp_path, capsys):
    """benchmarks/suite_compiles.py: the summary adds each test's compiles,
    hits and phase durations from the workers' logs, largest first; a folder
    without a log is one line, exit 2."""
    spec = importlib.util.spec_from_file_location("suite_compiles",
                                                  ROOT / "benchmarks" / "suite_compiles.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "log.1").write_text("C\ta.py::t1\tjit(f)\t2.5\tCompiling jit(f) [3]\n"
                                "C\ta.py::t1\tjit(add)\t0.25\t\nH\ta.py::t1\tjit_f\n"
                                "C\ta.py::t1\tjit(f)\t0.5\t\n"
                                "D\ta.py::t1\tsetup\t1.0\nD\ta.py::t1\tcall\t4.0\n")
    (logs / "summary.json").write_text("{}")            # not a log: left alone
    (logs / "log.2").write_text("C\tb.py::t2\tjit(g)\t1.5\t\nD\tb.py::t2\tcall\t9.0\n")
    res = mod.summarise(logs)
    # the compile line after a hit is its load
    assert res["total"] == dict(seconds=14.0, compile_s=4.25, compiles=3, hits=1, load_s=0.5)
    assert list(res["tests"]) == ["b.py::t2", "a.py::t1"]
    t1 = res["tests"]["a.py::t1"]
    assert (t1["seconds"], t1["compile_s"], t1["compiles"], t1["hits"]) == (5.0, 2.75, 2, 1)
    assert [p["program"] for p in t1["programs"]] == ["jit(f)"]
    assert res["files"]["a.py"] == dict(seconds=5.0, compile_s=2.75)
    assert mod.main(["--logs", str(tmp_path / "none"), "--out", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--logs" in err, err


def test_target_pair_is_the_log_ratio_per_packing_and_refuses_bad_input(tmp_path, capsys):
    """experiments/target_pair.py: per row, the members' log ratio to the
    target packing by packing, its mean and se over the finite pairs only
    (a ringdown without a mode is NaN there), and the target's spread; bad
    inputs are one line, exit 2, before anything runs."""
    mod = _load("target_pair")
    t = np.array([[1.0, 2.0, 4.0], [1.0, np.nan, 3.0]])
    m = np.array([[2.0, 4.0, 8.0], [np.e, 5.0, 3.0 * np.e ** 3]])
    res = mod.pair(t, m)
    np.testing.assert_allclose(res["log_ratio"][0], [np.log(2)] * 3)
    assert res["log_ratio"][1][1] is None and res["pairs"] == [3, 2]
    np.testing.assert_allclose(res["mean_log_ratio"], [np.log(2), 2.0])
    np.testing.assert_allclose(res["se_log_ratio"], [0.0, np.sqrt(2) / np.sqrt(2)], atol=1e-15)
    np.testing.assert_allclose(res["target_sd_log"][0], np.std(np.log([1, 2, 4]), ddof=1))
    np.testing.assert_allclose(res["target_sd_log"][1], np.std(np.log([1, 3]), ddof=1))
    # rows in member_statistics' order (the shear experiments of one
    # protocol together) from a target that interleaves them
    from jaxgran.calibration import protocol_targets as PT
    from jaxgran.engine import protocols as PR
    t = np.arange(20) * 1e-3

    def shear(f):
        return [dict(time=t, cover_force_x=np.full(20, f * j), cover_force_y=np.full(20, 1.0),
                     cover_height=np.full(20, 0.2)) for j in (1, 2)]
    ring = [dict(time=t, cover_force_y=np.cos(300 * t) * np.exp(-5 * t) + 1.0,
                 cover_height=0.2 + 1e-4 * np.cos(300 * t) * np.exp(-5 * t)) for _ in (1, 2)]
    exps = [PT.Experiment(PR.SteadyShear(velocity_mm_s=4.0, load_dyn=0.0, record_s=0.02), shear(3.0),
                          "s0"),
            PT.Experiment(PR.Ringdown(record_s=0.02), ring, "r"),
            PT.Experiment(PR.SteadyShear(velocity_mm_s=4.0, load_dyn=5.0, record_s=0.02), shear(7.0),
                          "s1")]
    path = tmp_path / "t.h5"
    PT.write_protocol_target(path, PT.ProtocolTarget(exps, preset="small"))
    tgt = PT.read_protocol_target(path)
    st = {"steady": ("force_x_mean",), "ringdown": ("frequency_hz",)}
    got = mod.target_rows(tgt, st, ["r:frequency_hz", "s0:force_x_mean", "s1:force_x_mean"])
    # force_x_mean is -<F_x> (protocol_stats)
    np.testing.assert_allclose(got[1:], [[-3.0, -6.0], [-7.0, -14.0]])
    with pytest.raises(ValueError, match="not the target's"):
        mod.target_rows(tgt, st, ["s0:force_x_mean", "s1:force_x_mean"])
    base = ["--target", str(tmp_path / "none.h5"), "--out", str(tmp_path / "o.json")]
    for argv, needle in ((["--target", str(path), "--seeds", "1,2", "--at", "foo=1"], "foo"),
                         (["--target", str(path), "--seeds", "1,2", "--at", "gamma=1",
                           "--set", "K"], "malformed"),
                         (["--seeds", "1,2", "--at", "gamma=1", "--out", "/nonexistent/o.json"],
                          "--out"),
                         (["--seeds", "1,2", "--at", "gamma=0"], "--at"),
                         (["--seeds", "1", "--at", "gamma=1"], "--seeds"),
                         (["--seeds", "1,1", "--at", "gamma=1"], "--seeds"),
                         (["--seeds", "1,2", "--at", "gamma=1", "--dt", "-1"], "--dt"),
                         (["--seeds", "1,x", "--at", "gamma=1"], "--seeds")):
        assert mod.main(base + argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and needle in err, (argv, err)


def test_ringdown_linearity_is_superposition_against_the_smallest_kick(tmp_path, capsys):
    """experiments/ringdown_linearity.py: exact damped oscillations whose
    amplitude is proportional to the kick have a defect of 0 (to rounding)
    and the mode fit's beta = 2 sigma / omega_d^2; a record whose kick also
    sinks the bed has its defect and is not linear, and its packing leaves
    beta's mean at that load; beta's log ratio between two analyses per
    packing; bad input is one line, exit 2."""
    mod = _load("ringdown_linearity")
    from jaxgran.engine import protocols as PR
    dt, T = 1e-4, 1000
    t = np.arange(T) * dt
    sig, wd = 8.0, 2 * np.pi * 90.0
    mode = np.exp(-sig * t) * np.sin(wd * t) / wd
    table = {}
    for k in (0.001, 0.003, 0.01):
        h = 0.2 + np.stack([k * mode, 1.3 * k * mode])
        if k == 0.01:
            # packing 1 sinks by twice the mode's amplitude over the record
            h[1] -= 2 * 1.3 * k / wd * (1 - np.exp(-t / 0.01))
        table[f"r{k:g}"] = dict(protocol=PR.Ringdown(kick_cm_s=k, lag_s=3e-3), h=h, dt=dt)
    res = mod.analyse(table, threshold=0.1)
    e = res["experiments"]
    assert e["r0.001"]["defect"] is None and e["r0.001"]["reference"] == "r0.001"
    np.testing.assert_allclose(e["r0.003"]["defect"], 0.0, atol=1e-9)
    assert e["r0.01"]["defect"][0] < 1e-9 < 0.1 < e["r0.01"]["defect"][1]
    assert e["r0.01"]["linear"] == [True, False] and e["r0.01"]["share_linear"] == 0.5
    assert res["loads"]["0"]["linear_at_every_kick"] == [True, False]
    np.testing.assert_allclose(e["r0.003"]["beta"], 2 * sig / wd ** 2, rtol=1e-6)
    assert e["r0.01"]["n_linear_packings"] == 1 and e["r0.003"]["n_all_packings"] == 2
    np.testing.assert_allclose(e["r0.003"]["beta_all_sd_log"], 0.0, atol=1e-6)
    np.testing.assert_allclose(e["r0.01"]["beta_linear_mean"], 2 * sig / wd ** 2, rtol=1e-6)
    assert abs(e["r0.003"]["set"][0]) < 0.1 and e["r0.01"]["set"][1] < -0.5
    q = T // 4
    np.testing.assert_allclose(e["r0.01"]["end_displacement_cm"][1],
                               (table["r0.01"]["h"][1, -q:] - 0.2).mean(), rtol=1e-12)
    other = mod.analyse({k: dict(v, h=0.2 + (v["h"] - 0.2) * np.exp(
        -0.5 * np.arange(T) * dt)[None]) for k, v in table.items()})
    cmp = mod.compare(res, other)
    with pytest.raises(ValueError, match="two kicks"):
        mod.analyse({"r": table["r0.01"]})
    short = dict(other, experiments={k: dict(v, beta=v["beta"][:1])
                                     for k, v in other["experiments"].items()})
    with pytest.raises(ValueError, match="same packings"):
        mod.compare(res, short)
    # packing 1 is left out at every kick of its load: it is not linear at one
    assert cmp["r0.003"]["linear_both"]["n"] == 1 and cmp["r0.003"]["all"]["n"] == 2
    # the other decays faster: sigma + 0.5 / s
    np.testing.assert_allclose(cmp["r0.003"]["linear_both"]["mean"],
                               np.log(sig / (sig + 0.5)), rtol=1e-4)
    p = tmp_path / "p.json"
    p.write_text(json.dumps([dict(kind="steady", velocity_mm_s=4.0, label="s")]))
    r = tmp_path / "r.json"
    r.write_text(json.dumps([dict(kind="ringdown", label="r")]))
    for argv, needle in ((["--protocols", str(p), "--seeds", "1,2"], "ringdowns only"),
                         (["--protocols", str(r), "--seeds", "1,2", "--switch", "foo=1"], "foo"),
                         (["--protocols", str(r), "--seeds", "1,2", "--threshold", "0"],
                          "--threshold"),
                         (["--protocols", str(tmp_path / "none.json"), "--seeds", "1,2"],
                          "not a JSON file"),
                         (["--protocols", str(r), "--seeds", "1"], "--seeds")):
        assert mod.main(argv + ["--out", str(tmp_path / "o.json")]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and needle in err, (argv, err)


def test_program_compile_quick(tmp_path):
    """benchmarks/program_compile.py --quick writes its JSON: a compile
    time, finite record sums, one timed run of the records asked for."""
    spec = importlib.util.spec_from_file_location("program_compile",
                                                  ROOT / "benchmarks" / "program_compile.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "pc.json"
    assert mod.main(["--quick", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["compile_s"] > 0 and len(res["run_s"]) == 1
    assert all(np.isfinite(v) for v in res["sums"].values())
    assert res["run_records"] > 0


def test_crn_significance_tells_a_noise_column_from_a_slope(tmp_path, capsys):
    """experiments/crn_significance.py on a synthetic fit: a shift that moves
    every row by 10 standard errors of the paired differences is a slope
    (t = 10 per row, exactly: the differences are 10 + a zero-mean pattern of
    known spread), one that moves nothing is noise (t = 0, p = 1); the
    chi-square's tail against scipy's; bad input: one line, exit 2."""
    from scipy.stats import chi2
    mod = _load("crn_significance")
    rng = np.random.default_rng(3)
    n = 12
    base = rng.normal(size=(4, n))
    pattern = np.tile(np.r_[np.ones(n // 2), -np.ones(n // 2)], (4, 1))   # mean 0
    se = pattern.std(1, ddof=1)[0] / np.sqrt(n)
    slope = base + 10 * se + pattern
    flat = base + pattern
    ev = [dict(rows=["a", "b", "c", "d"], values={"x": v}, member_stats=m.tolist())
          for v, m in ((1.0, base), (1.4, slope), (1.4, flat))]
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"evaluations": ev}))
    out = tmp_path / "sig.json"
    assert mod.main([str(fit), "0", "1,2", "--out", str(out)]) == 0
    res = json.loads(out.read_text())["shifts"]
    np.testing.assert_allclose(res[0]["t"], 10.0, rtol=1e-12)
    assert res[0]["chi2"] == pytest.approx(400.0) and res[0]["p_noise"] < 1e-70
    np.testing.assert_allclose(res[1]["t"], 0.0, atol=1e-12)
    assert res[1]["p_noise"] == pytest.approx(1.0)
    for x, k in ((9.144, 6), (3.0, 1), (7.5, 5), (2.0, 2)):
        assert mod._chi2_sf(x, k) == pytest.approx(chi2.sf(x, k), rel=1e-10)
    capsys.readouterr()
    assert mod.main([str(fit), "0", "7"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot read the evaluations" in err[0]
