"""The Python API as a notebook user meets it (issue 14): build_batch's
pairs against build_sweep's product, the forms of overrides, the sign of
mu_eff, the warm-up advice of the summary, and Result indexed by system.

Runs use the "small" preset with the shapes of tests/test_sweep.py (two
velocities, chunks of 10 records), so the compilation cache is shared.
"""

import io

import numpy as np
import pytest

import jaxgran
import jaxgran.engine.api as api
import jaxgran.cli as cli
from jaxgran.engine import packing
from jaxgran.engine import sweep as SW
from jaxgran.engine import system as S
from jaxgran.model.params import ParameterError

SPEC = S.make_spec("small")
REC_T = SPEC["record_every"] * SPEC["dt"]
RUN = dict(duration=29.5 * REC_T, warmup=9.5 * REC_T, chunk_steps=10 * SPEC["record_every"],
           save=jaxgran.Save(every=10 * REC_T))


@pytest.fixture
def no_build(monkeypatch):
    """packing.build_from_specs replaced by a recorder: the specs and seeds it was given."""
    calls = []

    def record(specs, seeds, **kw):
        calls.append(dict(specs=specs, seeds=list(seeds), **kw))
        return calls[-1]
    monkeypatch.setattr(packing, "build_from_specs", record)
    return calls


# --- build_batch: pairs of equal lengths ------------------------------------

@pytest.mark.parametrize("presets, velocities, needle", [
    (["small", "small"], [8.0], "2 presets and 1 velocities"),
    (["small"], [8.0, 120.0, 4.0], "1 presets and 3 velocities"),
])
def test_build_batch_rejects_unequal_lengths(presets, velocities, needle, no_build):
    with pytest.raises(ParameterError) as e:
        api.build_batch(presets, velocities)
    msg = str(e.value)
    assert "\n" not in msg and needle in msg and "build_sweep" in msg
    assert not no_build


def test_build_batch_rejects_seeds_of_another_length(no_build):
    with pytest.raises(ParameterError, match="3 seeds for 2 systems"):
        api.build_batch(["small", "small"], [8.0, 120.0], seeds=[0, 1, 2])
    assert not no_build


def test_build_batch_equals_build_sweep_on_the_same_grid():
    """The sweep's product written out as pairs gives the same batch."""
    presets, velocities = ["small"], [8.0, 120.0]
    pairs = SW.grid(presets, velocities)
    a = api.build_batch([p for p, _ in pairs], [v for _, v in pairs])
    b = SW.build_sweep(presets, velocities, verbose=False)
    assert a.specs == b.specs and a.seeds == b.seeds and a.batched and b.batched
    for k, va in a.state.__dict__.items():
        np.testing.assert_array_equal(np.asarray(va), np.asarray(b.state.__dict__[k]), err_msg=k)


# --- overrides: one set of forms for build_system and build_batch -----------

@pytest.mark.parametrize("form", [
    {"mu": 0.4, "K": 2e5},
    ["mu=0.4", "K=2e5"],
    [("mu", 0.4), ("K", 2e5)],
])
def test_overrides_same_forms_in_build_system_and_build_batch(form, no_build):
    api.build_system("small", velocity_mm_s=8, overrides=form)
    api.build_batch(["small"], [8], overrides=form)
    want = S.make_spec("small", ["mu=0.4", "K=2e5", "cover_velocity=0.8"])
    assert no_build[0]["specs"] == [want]
    assert no_build[1]["specs"] == [want]


def test_one_override_string_is_one_override(no_build):
    api.build_batch(["small"], [8], overrides="mu=0.4")
    assert no_build[0]["specs"][0]["mu"] == 0.4


def test_malformed_override_is_one_line(no_build):
    with pytest.raises(ParameterError) as e:
        api.build_batch(["small"], [8], overrides=[("mu", 0.4, 1)])
    assert "\n" not in str(e.value) and "malformed override" in str(e.value)


# --- mu_eff: the resisting force over the normal load ------------------------

def _signals(fx, fy, T=8):
    return dict(cover_force_x=np.full(T, fx), cover_force_y=np.full(T, fy),
               cover_height=np.full(T, 0.05), n_bonds=np.zeros(T), n_contacts=np.full(T, 300.0),
               time=np.arange(T) * REC_T)


def test_effective_friction_is_positive_when_the_grains_resist():
    # cover_force_x < 0 resists the cover's +x motion (docs/output.md)
    assert jaxgran.effective_friction([-3.0, -1.0], [4.0, 4.0]) == pytest.approx(0.5)
    np.testing.assert_allclose(jaxgran.effective_friction([[-2.0, -2.0], [1.0, 1.0]],
                                                      [[2.0, 2.0], [4.0, 4.0]], axis=1),
                               [1.0, -0.25])


def test_summary_prints_mu_eff_positive():
    out = io.StringIO()
    api.summary(_signals(-1.256 * 50.0, 50.0), {}, [SPEC], file=out)
    assert "mu_eff = 1.256," in out.getvalue()


def test_analysis_mu_eff_is_positive_and_the_summary_one(sweep_run):
    from jaxgran.analysis import report
    res = sweep_run[1]
    rows = report.analyze_file(res.path, store=False)["systems"]
    want = jaxgran.effective_friction(res.signals["cover_force_x"], res.signals["cover_force_y"])
    assert np.all(want > 0)
    np.testing.assert_allclose([r["mu_eff"] for r in rows], want, rtol=1e-12)
    out = io.StringIO()
    api.summary(res.signals, res.steady, res.specs, batched=True, file=out)
    assert [f"mu_eff = {m:.3f}," in out.getvalue() for m in want] == [True, True]


def test_slip_events_study_quick(sweep_run, tmp_path):
    """experiments/slip_events.py --quick on a sweep file: the analysis rows
    carry the slip numbers of each record, and the study reports them."""
    import importlib.util
    from pathlib import Path
    from jaxgran.analysis import report
    from jaxgran.analysis import slips
    spec = importlib.util.spec_from_file_location(
        "slip_events", Path(__file__).resolve().parents[1] / "experiments" / "slip_events.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = sweep_run[1]
    summary = mod.main([res.path, str(tmp_path), "--quick"])
    assert (tmp_path / "slips.json").exists() and (tmp_path / "slips.png").stat().st_size > 5000
    rows = report.analyze_file(res.path, store=False)["systems"]
    for b, row in enumerate(summary["systems"]):
        fx = -np.asarray(res.signals["cover_force_x"][b], np.float64)
        want = slips.slip_statistics(fx, rows[b]["record_dt_s"])
        assert row["slip_events"] == want["slip_events"] == rows[b]["slip_events"]
        assert row["rise_events"] == want["rise_events"]
        np.testing.assert_allclose(row["slip_rate_over_blade"],
                                   want["slip_rate_hz"] / rows[b]["blade_frequency_hz"])
        assert row["signal_kind"] == rows[b]["signal_kind"]
        assert rows[b]["signal_kind_raw"] == (None if rows[b]["short"] else
                                              slips.kind_of(want, periodic=rows[b]["periodic"]))


def test_rate_scan_study(sweep_run, tmp_path):
    """experiments/rate_scan.py on a sweep file: rows with each system's
    seed and calibrated verdict, the per-rate summary, figures and JSON."""
    import importlib.util
    import json
    from pathlib import Path
    spec = importlib.util.spec_from_file_location(
        "rate_scan", Path(__file__).resolve().parents[1] / "experiments" / "rate_scan.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = sweep_run[1]
    mod.main([str(tmp_path), res.path, "--surrogates", "3"])
    out = json.loads((tmp_path / "rate_scan.json").read_text())
    assert [r["seed"] for r in out["rows"]] == [0, 0]
    assert [s["velocity_mm_s"] for s in out["summary"]] == [8.0, 120.0]
    assert all(s["n"] == 1 for s in out["summary"])
    for name in ("fig_rate_scan.png", "fig_rate_spectra.png", "fig_rate_scan.h5"):
        assert (tmp_path / name).stat().st_size > 1000


# --- the warm-up advice: the default is not the user's choice ---------------

NOT_JUDGED = dict(steady=False, steady_each=[False], judged_each=[False], effective_samples=[2.0],
                  force_change=[0.1], force_stderr=[0.1], height_change=[0.0])


def test_summary_advice_with_the_default_warmup():
    out = io.StringIO()
    api.summary(_signals(-1.0, 1.0), NOT_JUDGED, [SPEC], file=out, warmup=0.01,
                warmup_is_default=True)
    text = out.getvalue()
    assert "the default warm-up (0.01 s) is short" in text and "--warmup SECONDS" in text
    assert "lengthen" not in text


def test_summary_advice_with_a_chosen_warmup():
    out = io.StringIO()
    api.summary(_signals(-1.0, 1.0), NOT_JUDGED, [SPEC], file=out, warmup=0.02)
    text = out.getvalue()
    assert "the warm-up (0.02 s) is too short" in text and "lengthen it" in text
    assert "default" not in text


@pytest.mark.parametrize("extra, is_default, warmup", [
    ([], True, cli.DEFAULT_WARMUP),
    (["--warmup", "0.02"], False, 0.02),
    (["--warmup", f"{cli.DEFAULT_WARMUP!r}"], False, cli.DEFAULT_WARMUP),
])
def test_cli_run_tells_run_whether_the_warmup_is_the_default(extra, is_default, warmup, tmp_path,
                                                               monkeypatch, no_build):
    seen = {}
    monkeypatch.setattr(jaxgran, "run", lambda system, **kw: seen.update(kw))
    assert cli.main(["run", "--preset", "small", "--out", str(tmp_path / "r.h5"), *extra]) == 0
    options = seen["options"]
    assert options.warmup_is_default is is_default and options.warmup == warmup


# --- Result indexed by system -------------------------------------------------

@pytest.fixture(scope="module")
def sweep_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("api") / "sweep.h5"
    res = SW.run_sweep(["small"], [8.0, 120.0], out=str(out), progress=False, verbose=False,
                       **RUN)
    return res, jaxgran.load(out)


@pytest.mark.parametrize("which", ["memory", "file"])
def test_result_index_is_one_system(sweep_run, which):
    res = sweep_run[0] if which == "memory" else sweep_run[1]
    assert len(res) == 2 and res.batched
    for b in range(2):
        r = res[b]
        assert not r.batched and len(r) == 1 and r.specs == [res.specs[b]]
        assert r.spec["cover_velocity"] == res.specs[b]["cover_velocity"]
        for k, v in res.signals.items():
            np.testing.assert_array_equal(r.signals[k], v[b], err_msg=k)
            assert r.signals[k].shape == v.shape[1:]
        for k, v in res.warmup.items():
            np.testing.assert_array_equal(r.warmup[k], v[b], err_msg=k)
        for k, v in res.final_state.items():
            np.testing.assert_array_equal(r.final_state[k], v[b], err_msg=k)
        if which == "file":
            for k, v in res.snapshots.items():
                np.testing.assert_array_equal(r.snapshots[k], v[b], err_msg=k)
        assert r.steady["steady"] == res.steady["steady_each"][b]
        assert r.path == res.path
    np.testing.assert_array_equal(res[-1].signals["time"], res.signals["time"][1])
    with pytest.raises(IndexError, match="system 2 out of range: this result holds 2 systems"):
        res[2]
    with pytest.raises(TypeError, match="select"):
        res["small"]


def test_result_index_keeps_a_stopped_system_reason(sweep_run):
    res = sweep_run[1]
    r = jaxgran.Result(signals=res.signals, warmup=res.warmup, steady=res.steady, path=res.path,
                   specs=res.specs, final_state=res.final_state, trajectory=res.trajectory,
                   stopped={1: dict(reason="overlap", step=3, time=0.1)})
    assert r[1].stopped == {0: dict(reason="overlap", step=3, time=0.1)}
    assert r[0].stopped == {}


def test_result_select(sweep_run):
    res = sweep_run[1]
    sel = res.select(velocity=120)
    assert sel.batched and len(sel) == 1 and sel.specs == [res.specs[1]]
    np.testing.assert_array_equal(sel.signals["cover_force_x"], res.signals["cover_force_x"][1:])
    np.testing.assert_array_equal(sel.snapshots["pos"], res.snapshots["pos"][1:])
    np.testing.assert_array_equal(sel[0].signals["time"], res[1].signals["time"])
    both = res.select(preset="small")
    assert both.specs == res.specs
    np.testing.assert_array_equal(both.signals["time"], res.signals["time"])
    assert res.select(preset="small", velocity=8.0).specs == [res.specs[0]]
    with pytest.raises(ParameterError) as e:
        res.select(preset="paper-720", velocity=8)
    msg = str(e.value)
    assert "\n" not in msg and "preset='paper-720'" in msg
    assert "presets small" in msg and "velocities 8, 120 mm/s" in msg


def test_single_system_result_indexes_as_itself(sweep_run):
    one = sweep_run[1][0]
    again = one[0]
    for k, v in one.signals.items():
        np.testing.assert_array_equal(again.signals[k], v)
    assert one.select(velocity=8).signals["time"].shape == (1,) + one.signals["time"].shape
    with pytest.raises(IndexError, match="holds 1 system "):
        one[1]



# --- the run settings as one object (issue 30) ---------------------------------

def test_run_options_defaults_are_the_front_ends():
    """RunOptions' defaults are jaxgran.run's keywords, sweep_options' are
    run_sweep's: options and keywords are two spellings of one run."""
    import dataclasses
    from jaxgran.engine import options as O
    fields = {f.name: f.default for f in dataclasses.fields(O.RunOptions)
              if f.default is not dataclasses.MISSING}
    run_kw = O.keyword_defaults(api.run)
    assert {k: run_kw[k] for k in fields} == fields
    sweep = O.sweep_options(duration=1.0, warmup=0.0)
    for k, v in O.keyword_defaults(SW.run_sweep).items():
        if k in fields and k not in ("warmup", "out"):
            assert getattr(sweep, k) == v, k


def test_options_or_keywords_not_both(no_build):
    opts = jaxgran.RunOptions(duration=0.01, out="x.h5")
    with pytest.raises(ParameterError, match=r"run: give options= or out=, not both"):
        jaxgran.run(None, options=opts, out="y.h5")
    with pytest.raises(ParameterError, match=r"run_sweep: give options= or chunk_steps=, not"):
        SW.run_sweep(["small"], [8.0], options=opts, chunk_steps=10)
    with pytest.raises(ParameterError, match="options must be a jaxgran.RunOptions"):
        jaxgran.run(None, options=dict(duration=0.01))
    # The checks are the same either way, before anything is built.
    for call in (lambda: SW.run_sweep(["small"], [8.0], warmup=0.0),
                 lambda: SW.run_sweep(["small"], [8.0], options=jaxgran.RunOptions(None))):
        with pytest.raises(ParameterError, match="duration is needed"):
            call()
    with pytest.raises(ParameterError, match="save must be a jaxgran.Save"):
        SW.run_sweep(["small"], [8.0], options=jaxgran.RunOptions(0.01, save="pos"))
    assert not no_build
    assert opts.replace(out=None).out is None and opts.out == "x.h5"
