"""Sweeps: one padded batch through the CLI, stopped members, sharding over
forced CPU devices, resume with a stopped member, `jaxgran analyze`, and
`jaxgran reproduce --quick`.

All sweeps use the "small" preset (float32, the CLI's default dtype) with
two velocities and chunks of 10 records, so they share one compiled shape.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxgran
import jaxgran.cli as cli
import jaxgran.io.hdf5 as jio
from jaxgran.engine import sweep as SW
from jaxgran.analysis.report import read_analysis
from jaxgran.engine.runner import Runner

SPEC = jaxgran.engine.system.make_spec("small")
REC_T = SPEC["record_every"] * SPEC["dt"]
ARGS = ["--presets", "small", "--duration", f"{29.5 * REC_T!r}", "--warmup", f"{9.5 * REC_T!r}",
        "--chunk-steps", str(10 * SPEC["record_every"]), "--save-every", f"{10 * REC_T!r}", "--quiet"]


def _sweep(out, velocities, extra=(), env=None):
    argv = ["sweep", *ARGS, "--velocities", velocities, "--out", str(out), *extra]
    if env is None:
        return cli.main(argv)
    return subprocess.run([sys.executable, "-m", "jaxgran.cli", *argv], env=env,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """A healthy sweep (8, 120 mm/s) and one whose second member blows up
    (8, 3000 mm/s: a blade impact at 3 m/s overlaps a disk by ~1 d)."""
    d = tmp_path_factory.mktemp("sweep")
    assert _sweep(d / "ok.h5", "8,120") == 0
    # How the member was stopped: with the chunk's end state (no redo) or
    # before a redo of the chunk.
    orig, STOPS[:] = Runner.stop_systems, []

    def spy(self, failures, state=None):
        if failures:
            STOPS.append("kept the chunk" if state is not None else "redid the chunk")
        return orig(self, failures, state)
    Runner.stop_systems = spy
    try:
        assert _sweep(d / "bad.h5", "8,3000") == 0
    finally:
        Runner.stop_systems = orig
    return d / "ok.h5", d / "bad.h5"


STOPS = []


def test_sweep_layout(sweeps):
    ok, _ = sweeps
    data = jio.read(ok)
    assert data["attrs"]["complete"]
    assert data["signals"]["cover_force_x"].shape == (2, 30)
    assert data["warmup"]["cover_force_x"].shape == (2, 10)
    assert data["snapshots"]["pos"].shape[:2] == (2, 3)
    sy = data["systems"]
    assert [p.decode() for p in sy["preset"]] == ["small", "small"]
    np.testing.assert_allclose(sy["velocity_mm_s"], [8.0, 120.0])
    assert sy["N"].tolist() == [200, 200]
    np.testing.assert_allclose(sy["L_cm"], [0.4, 0.4])
    np.testing.assert_allclose(sy["h_cm"], [0.04, 0.04])
    assert json.loads(data["attrs"]["stopped_json"]) == {}


def test_stopped_member_does_not_touch_the_others(sweeps):
    ok, bad = sweeps
    a, b = jaxgran.load(ok), jaxgran.load(bad)
    assert set(b.stopped) == {1}
    info = b.stopped[1]
    assert "overlap above 25% of d in system 1" in info["reason"]
    assert info["donor"] == 0 and info["step"] > 0
    # The healthy member runs on as in the healthy sweep.  Not bitwise: the
    # members share the neighbour-buffer sizes, and the blow-up grew them
    # (capacity and cell capacity), which reorders the force sums -- float32
    # round-off (observed 5e-7 relative over these 40 records).
    for k in a.signals:
        np.testing.assert_allclose(b.signals[k][0], a.signals[k][0], rtol=1e-5,
                                   atol=1e-5 * np.max(np.abs(a.signals[k][0])), err_msg=k)
    np.testing.assert_allclose(b.snapshots["pos"][0], a.snapshots["pos"][0], rtol=0, atol=1e-7)
    # The stopped member's records are NaN (time excepted), snapshots too.
    for k in b.signals:
        if k != "time":
            assert np.all(np.isnan(b.signals[k][1])), k
    assert np.all(np.isnan(b.snapshots["pos"][1]))
    # The healthy member raised no flag in the failing chunk, so the chunk
    # was kept, not computed again.
    assert STOPS == ["kept the chunk"]


def test_stop_on_failure_stops_the_sweep(tmp_path, capsys):
    rc = _sweep(tmp_path / "s.h5", "8,3000", extra=["--stop-on-failure"])
    err = capsys.readouterr().err
    assert rc == 3
    assert "run stopped: overlap above 25% of d in system 1" in err
    assert not jio.is_complete(tmp_path / "s.h5")


def test_resume_with_a_stopped_member(sweeps, tmp_path, monkeypatch):
    """Killed after the member stopped: the resumed file equals the
    uninterrupted one (the stopped slot's parameters are refilled too)."""
    _, bad = sweeps
    path = tmp_path / "killed.h5"
    orig = Runner.chunk
    calls = {"n": 0}

    def chunk(self, n):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return orig(self, n)
    monkeypatch.setattr(Runner, "chunk", chunk)
    assert _sweep(path, "8,3000") == 130
    monkeypatch.undo()
    _, meta = jio.load_checkpoint(path.with_name(path.name + ".ckpt.npz"))
    assert "1" in meta["stopped"]
    assert _sweep(path, "8,3000", extra=["--resume"]) == 0
    da, db = jio.read(bad), jio.read(path)
    for grp in ("signals", "warmup", "snapshots"):
        for k in da[grp]:
            np.testing.assert_array_equal(da[grp][k], db[grp][k], err_msg=f"{grp}/{k}")
    assert json.loads(db["attrs"]["stopped_json"]).keys() == {"1"}


def test_sharded_sweep_equals_unsharded(sweeps, tmp_path):
    """Two forced CPU devices: the batch axis is split over them and the
    results equal the one-device sweep."""
    ok, _ = sweeps
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    p = _sweep(tmp_path / "sharded.h5", "8,120", env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "batch of 2 sharded over 2 devices (cpu)" in p.stdout
    da, db = jio.read(ok), jio.read(tmp_path / "sharded.h5")
    for grp in ("signals", "warmup", "snapshots"):
        for k in da[grp]:
            np.testing.assert_allclose(db[grp][k], da[grp][k], rtol=1e-6, atol=1e-12,
                                       err_msg=f"{grp}/{k}")
    # And the state really lives on both devices.
    code = (
        "import jax, jaxgran\n"
        "from jaxgran.engine.runner import Runner\n"
        "s = jaxgran.build_sweep(['small'], [8, 120], verbose=False)\n"
        "r = Runner(s, verbose=False)\n"
        "r.chunk(r.records_multiple)\n"
        "print(len(s.state.pos.sharding.device_set), r.n_devices)\n")
    q = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=600)
    assert q.returncode == 0, q.stderr[-2000:]
    assert q.stdout.split()[-2:] == ["2", "2"]


@pytest.mark.parametrize("mode", ["vmap"])
def test_vmapped_batch_equals_mapped(mode, monkeypatch):
    """The batch as one vmapped program (JAXGRAN_BATCH=vmap, the
    accelerators' default) gives, in float64, the signals and state of the
    members run one after another (lax.map, the CPU default:
    jaxgran.engine.batching); float32 differs by round-off (1e-6 seen)."""
    out = {}
    for m in ("map", mode):
        monkeypatch.setenv("JAXGRAN_BATCH", m)
        s = SW.build_sweep(["small"], [8, 120], overrides=[("dtype", "float64")], verbose=False)
        r = Runner(s, verbose=False)
        out[m] = (r.chunk(2 * r.records_multiple), s.state)
    (sa, a), (sb, b) = out["map"], out[mode]
    for k in sa:
        np.testing.assert_allclose(sb[k], sa[k], rtol=1e-12, atol=1e-12, err_msg=k)
    np.testing.assert_allclose(b.pos, a.pos, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(b.bond, a.bond)
    monkeypatch.setenv("JAXGRAN_BATCH", "scan")
    p = subprocess.run([sys.executable, "-m", "jaxgran.cli", "sweep", *ARGS, "--velocities", "8",
                        "--out", "unused.h5"], env=dict(os.environ), capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [
        "jaxgran: error: JAXGRAN_BATCH must be one of map, vmap, got 'scan'"], p.stderr


def test_analyze_cli(sweeps, tmp_path, capsys):
    _, bad = sweeps
    path = tmp_path / "a.h5"
    path.write_bytes(Path(bad).read_bytes())
    assert cli.main(["analyze", str(path), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    s0, s1 = res["systems"]
    assert s0["velocity_mm_s"] == 8.0 and s0["stopped"] is None
    assert s0["n_records"] == 30 and s0["short"] is True and s0["periodic"] is None
    np.testing.assert_allclose(s0["cover_travel_d"], 0.8 * s0["duration_s"] / 0.02)
    # The kinematic frequencies of the small cell at 8 mm/s: L = 4 mm, 2
    # blades, d = 0.2 mm.
    np.testing.assert_allclose([s0["lap_frequency_hz"], s0["blade_frequency_hz"],
                                s0["grain_frequency_hz"]], [2.0, 4.0, 40.0], rtol=1e-12)
    assert s0["height_peak_frequency_hz"] > 0 and s0["height_peak_ratio"] > 0
    assert s1["stopped"].startswith("overlap above 25% of d") and s1["n_records"] == 0
    assert "small" in res["frequency_fits"]
    with h5py.File(path, "r") as f:
        g = f["analysis"]
        assert g["velocity_mm_s"].shape == (2,)
        assert g["density"].shape[0] == 2
        assert np.all(np.isnan(g["density"][1]))
        assert g["spectrum_background"].shape == g["spectrum_power"].shape
    # The stopped system 1 has no spectral numbers; system 0's are stored.
    stored = read_analysis(path)
    assert stored["systems"][1]["stopped"] == s1["stopped"]
    assert np.isfinite(stored["arrays"]["peak_ratio"][0])
    assert np.isnan(stored["arrays"]["peak_ratio"][1])
    assert cli.main(["analyze", str(path)]) == 0
    out = capsys.readouterr().out
    assert "STOPPED" in out and "short record" in out


@pytest.mark.parametrize("how", ["read-only", "locked"])
def test_analyze_does_not_store_into_a_file_it_must_not_write(how, sweeps, tmp_path, capsys):
    """A read-only file, or one that a running run holds the lock of: the
    analysis is printed (exit 0) with a one-line note, the file is left as
    it was."""
    ok, _ = sweeps
    path = tmp_path / "a.h5"
    path.write_bytes(Path(ok).read_bytes())
    lock = None
    if how == "read-only":
        path.chmod(0o444)
    else:
        lock = jio.OutputLock(path)
    before = path.read_bytes()
    try:
        assert cli.main(["analyze", str(path), "--json"]) == 0
    finally:
        if lock is not None:
            lock.release()
    out, err = capsys.readouterr()
    assert len(json.loads(out)["systems"]) == 2
    note = [ln for ln in err.splitlines() if ln.strip()]
    assert len(note) == 1 and "not stored" in note[0], err
    assert path.read_bytes() == before


def test_grid_order_and_checks():
    assert SW.grid(["small", "paper-720"], [1, 2]) == [
        ("small", 1.0), ("small", 2.0), ("paper-720", 1.0), ("paper-720", 2.0)]
    with pytest.raises(jaxgran.model.params.ParameterError, match="unknown preset"):
        SW.grid(["nope"], [1])


def test_reproduce_quick(tmp_path):
    """The whole chain as CI runs it: sweep, analysis, every figure."""
    from jaxgran.viz import reproduce as R
    out = tmp_path / "repro"
    assert cli.main(["reproduce", "--quick", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "reproduce.json").read_text())
    assert summary["mode"] == "quick"
    names = {Path(p).name for p in summary["files"]}
    for fig in ("fig2_stress_signal", "fig3_density_profiles", "fig4_5_velocity_profiles",
                "fig6_frequencies", "fig_snapshot"):
        assert f"{fig}.png" in names and f"{fig}.h5" in names
        assert (out / f"{fig}.png").stat().st_size > 10_000
    for pr in R.QUICK["presets"]:
        assert f"fig_spectra_{pr}.png" in names
    res = json.loads((out / "analysis.json").read_text())
    assert len(res["systems"]) == len(R.QUICK["presets"]) * len(R.QUICK["velocities"])
    with h5py.File(out / "fig6_frequencies.h5", "r") as f:
        assert f["paper-720/velocity"].attrs["unit"] == "mm/s"
        assert "fits_json" in f.attrs
    claims = json.loads((out / "claims.json").read_text())
    assert list(claims) == ["C1"]          # the quick sweep has no weak-cohesion presets
    assert claims["C1"]["claim1"]["velocity_mm_s"] == 0.2
    assert {r["velocity_mm_s"] for r in claims["C1"]["claim2"]} == {8.0, 120.0}
    # A second call reuses the complete sweep (no rerun).
    assert cli.main(["reproduce", "--quick", "--out", str(out), "--quiet"]) == 0
