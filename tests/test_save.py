"""The save policy (jaxgran.Save), trajectories, run without mutation, and
the exports of saved frames: VTK read back with meshio, an animation read
back with Pillow, the standard figures (issue 14).

One single-system "small" run (float32, 8 mm/s) with frames every 10
records, chunks of 10 records (the shape of tests/test_api.py) and, once,
of 5 records.
"""

import xml.etree.ElementTree as ET

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jaxgran  # noqa: E402
import jaxgran.cli as cli  # noqa: E402
from jaxgran.viz import plot  # noqa: E402
from jaxgran.io import save as SV
from jaxgran.engine import system as S
from jaxgran.io.export import to_vtk  # noqa: E402
from jaxgran.model.params import ParameterError  # noqa: E402
from cli_helpers import cli_status, one_line, unwritable_folder, writable_again  # noqa: E402

SPEC = S.make_spec("small", [("cover_velocity", 0.8)])
REC = SPEC["record_every"]
REC_T = REC * SPEC["dt"]
SAVE = jaxgran.Save(every=10 * REC_T, fields=SV.FIELDS)
RUN = dict(duration=29.5 * REC_T, warmup=9.5 * REC_T, save=SAVE, progress=False, verbose=False)


def fresh():
    return jaxgran.build_system("small", velocity_mm_s=8)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same run in chunks of 10 and of 5 records (the first to a file),
    and the system it started from with a copy of its state."""
    path = tmp_path_factory.mktemp("save") / "run.h5"
    system = fresh()
    before = {k: np.array(v) for k, v in system.state.__dict__.items()}
    a = jaxgran.run(system, out=path, chunk_steps=10 * REC, **RUN)
    b = jaxgran.run(fresh(), chunk_steps=5 * REC, **RUN)
    return dict(path=path, a=a, b=b, system=system, before=before)


def test_chunk_length_changes_no_frame(runs):
    a, b = runs["a"], runs["b"]
    assert set(a.trajectory) == set(b.trajectory) == {"time", *SV.FIELDS, "bonds"}
    for k in a.trajectory:
        assert np.array_equal(a.trajectory[k], b.trajectory[k], equal_nan=True), k
    for k in a.signals:
        assert np.array_equal(a.signals[k], b.signals[k]), k
    # Frames at records 10, 20, 30 of the recorded phase, at those records' times.
    np.testing.assert_array_equal(a.trajectory["time"], a.signals["time"][9::10])
    assert a.trajectory["pos"].shape == (3, SPEC["N"], 2)
    assert a.trajectory["omega"].shape == (3, SPEC["N"])
    np.testing.assert_array_equal(a.trajectory["pos"][-1], a.final_state["pos"])


def test_chunk_length_changes_no_record_count(runs, monkeypatch):
    """Chunks of 7 records, which divide neither phase (10 warm-up and 30
    recorded records): the phases are not rounded up to whole chunks (they
    were to 14 and 35), each tail runs in the one compiled chunk program,
    and every record and frame equals the run in chunks of 10."""
    from jaxgran.engine import runner as driver
    lengths, system, fn = set(), fresh(), driver.Runner._fn
    monkeypatch.setattr(driver.Runner, "_fn", lambda self, n: lengths.add(n) or fn(self, n))
    c = jaxgran.run(system, chunk_steps=7 * REC, **RUN)
    assert lengths == {7}
    a = runs["a"]
    assert len(c.signals["time"]) == 30 and int(c.final_state["step"]) == 40 * REC
    for k in a.signals:
        assert np.array_equal(a.signals[k], c.signals[k]), k
    for k in a.trajectory:
        assert np.array_equal(a.trajectory[k], c.trajectory[k], equal_nan=True), k


def test_chunk_length_changes_no_record_of_a_vmapped_batch(monkeypatch):
    """The same for a batch of two, vmapped (and sharded over the devices),
    at a fixed cadence of one rebuild per two records (records_multiple 2,
    the other advance of advance.make_advance): chunks of 6 and of 10 records
    give the same records and frames."""
    monkeypatch.setenv("JAXGRAN_BATCH", "vmap")

    def batch():
        return jaxgran.build_batch(["small", "small"], [8.0, 16.0],
                                   overrides={"rebuild_every": 2 * REC})
    first = batch()
    assert not first.config.rebuild_on_demand and first.config.rebuild_every == 2 * REC
    a = jaxgran.run(first, chunk_steps=10 * REC, **RUN)
    b = jaxgran.run(batch(), chunk_steps=6 * REC, **RUN)
    assert a.signals["time"].shape == (2, 30)
    for k in a.signals:
        assert np.array_equal(a.signals[k], b.signals[k]), k
    for k in a.trajectory:
        assert np.array_equal(a.trajectory[k], b.trajectory[k], equal_nan=True), k


def test_the_file_holds_the_same_frames(runs):
    data = jaxgran.load(runs["path"])
    for k, v in runs["a"].trajectory.items():
        assert np.array_equal(data.trajectory[k], v, equal_nan=True), k


def test_run_leaves_its_argument_unchanged_and_returns_the_new_system(runs):
    system, before, a = runs["system"], runs["before"], runs["a"]
    for k, v in before.items():
        assert np.array_equal(np.asarray(getattr(system.state, k)), v, equal_nan=True), k
    assert int(a.system.state.step) == int(a.final_state["step"]) == 40 * REC
    # The returned system runs on from where the run ended.
    c = jaxgran.run(a.system, duration=9.5 * REC_T, chunk_steps=10 * REC, progress=False,
                    verbose=False, save=jaxgran.Save(fields=()))
    assert c.signals["time"][0] == pytest.approx(a.signals["time"][-1] + REC_T, rel=1e-12)
    assert c.trajectory == {}


def test_contacts_are_the_overlapping_pairs(runs):
    """Each frame's contact rows against all pairs by brute force, periodic
    in x; each pair in both rows, the bonds too."""
    tr = runs["a"].trajectory
    rad = np.asarray(runs["a"].final_state["radius"], np.float64)
    L = SPEC["L"]
    n = SPEC["N"]
    for k in range(len(tr["time"])):
        pos = tr["pos"][k]
        dx = pos[None, :, 0] - pos[:, None, 0]
        dx -= L * np.round(dx / L)
        dy = pos[None, :, 1] - pos[:, None, 1]
        touch = (dx * dx + dy * dy < (rad[:, None] + rad[None, :]) ** 2) & ~np.eye(n, dtype=bool)
        rows = tr["contacts"][k]
        got = np.zeros((n, n), bool)
        i, c = np.nonzero(rows >= 0)
        got[i, rows[i, c]] = True
        assert np.array_equal(got, touch), k
        assert touch.sum() > n                          # a packed bed: it tests something
        brow = tr["bonds"][k]
        bonded = np.zeros((n, n), bool)
        i, c = np.nonzero(brow >= 0)
        bonded[i, brow[i, c]] = True
        assert np.array_equal(bonded, bonded.T) and bonded.any()


def test_force_is_the_contact_force(runs):
    """Summed over the disks, the saved force balances what holds the bed:
    every wall and the cover; at rest-like shear the bed's weight is
    carried, so sum F_y is about the bed weight plus the cover load,
    positive."""
    tr = runs["a"].trajectory
    weight = SPEC["N"] * SPEC["disk_mass"] * SPEC["gravity"]
    fy = np.nansum(tr["force"][..., 1], axis=-1)
    # Contacts push the bed up by its weight (the bed barely accelerates).
    np.testing.assert_allclose(fy, weight, rtol=0.05)


def test_export_reads_back_with_meshio(runs, tmp_path):
    import meshio
    pvd = to_vtk(runs["path"], tmp_path / "vtk")
    files = ET.parse(pvd).getroot().find("Collection").findall("DataSet")
    tr = runs["a"].trajectory
    assert [float(f.get("timestep")) for f in files] == list(tr["time"])
    for k, f in enumerate(files):
        m = meshio.read(pvd.parent / f.get("file"))
        assert m.points.shape == (SPEC["N"], 3)
        np.testing.assert_allclose(m.points[:, :2], tr["pos"][k], rtol=1e-6)
        assert {"radius", "velocity", "force", "omega", "n_contacts", "n_bonds"} <= set(m.point_data)
        np.testing.assert_allclose(m.point_data["velocity"][:, :2], tr["vel"][k], rtol=1e-6)
        np.testing.assert_array_equal(m.point_data["n_contacts"], (tr["contacts"][k] >= 0).sum(1))


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_animation_has_one_frame_per_saved_frame(runs, tmp_path, suffix):
    """Both formats, read back: the GIF by Pillow, the MP4 by the ffmpeg
    that imageio-ffmpeg ships (the test extra installs it)."""
    out = tmp_path / f"cell{suffix}"
    rc = cli.main(["animate", str(runs["path"]), "--out", str(out), "--quiet"])
    assert rc == 0
    if suffix == ".gif":
        from PIL import Image
        frames = Image.open(out).n_frames
    else:
        import imageio_ffmpeg
        frames = imageio_ffmpeg.count_frames_and_secs(str(out))[0]
    assert frames == len(runs["a"].trajectory["time"]) == 3


def test_show_writes_the_standard_figures(runs, tmp_path):
    rc = cli.main(["show", str(runs["path"]), "--out", str(tmp_path)])
    assert rc == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "s0_cell.png", "s0_profiles.png", "s0_signal.png", "s0_spectrum.png"]
    plot.disk_path(runs["a"], 3)


@pytest.mark.parametrize("kw, needle", [
    (dict(fields=("pos", "bogus")), "save fields 'bogus' unknown; allowed: pos, vel"),
    (dict(every=0.0), "must be a number of seconds > 0"),
    (dict(every=float("nan")), "must be a number of seconds > 0"),
    (dict(every="1e-3"), "must be a number of seconds > 0"),
])
def test_bad_save_policy(kw, needle):
    with pytest.raises(ParameterError, match=needle):
        jaxgran.Save(**kw)


@pytest.mark.parametrize("extra, needle", [
    (["--save-every", "-1"], "must be a number of seconds > 0"),
    (["--save-every", "soon"], "--save-every 'soon'"),
    (["--save", "pos,speed"], "save fields 'speed' unknown"),
])
def test_bad_save_options_one_line(tmp_path, capsys, extra, needle):
    rc = cli.main(["run", "--preset", "small", "--out", str(tmp_path / "x.h5"), *extra])
    assert rc == 2
    assert needle in one_line(capsys.readouterr().err)
    assert not (tmp_path / "x.h5").exists()


def test_frames_need_a_saved_field(runs, tmp_path, capsys):
    r = jaxgran.run(runs["a"].system, duration=9.5 * REC_T, chunk_steps=10 * REC, progress=False,
                    verbose=False, save=jaxgran.Save(fields=()), out=tmp_path / "none.h5")
    with pytest.raises(ParameterError, match="no saved frames"):
        plot.cell(r)
    rc = cli.main(["export", str(tmp_path / "none.h5"), "--vtk", str(tmp_path / "v")])
    assert rc == 2 and "no saved frames" in one_line(capsys.readouterr().err)


def test_interval_in_records():
    sp = dict(record_every=20, dt=1e-6)
    assert jaxgran.Save(every=2e-4).interval_records(sp) == 10
    assert jaxgran.Save(every=1e-9).interval_records(sp) == 1
    assert jaxgran.Save(every=2e-4).interval_records(sp, multiple=4) == 12
    assert jaxgran.Save().interval_records(sp) == SV.DEFAULT_EVERY_STEPS // 20
    s = jaxgran.Save(every=3e-4)
    assert [s.is_frame(k, 40, 15) for k in (15, 30, 39, 40)] == [True, True, False, True]
    assert s.n_frames(40, 40, 15) == 3 and s.n_frames(30, 40, 15) == 2


def test_a_loaded_file_runs_on_as_if_never_stopped(runs):
    """load_system gives the file's final state in a system; 10 more
    records from it equal records 31-40 of one run of 40 (same chunks)."""
    more = dict(chunk_steps=10 * REC, progress=False, verbose=False, save=jaxgran.Save(fields=()))
    system = jaxgran.load_system(runs["path"])
    for k, v in runs["a"].final_state.items():
        assert np.array_equal(np.asarray(getattr(system.state, k)), v, equal_nan=True), k
    c = jaxgran.run(system, duration=9.5 * REC_T, **more)
    long = jaxgran.run(fresh(), duration=39.5 * REC_T, warmup=RUN["warmup"], **more)
    for k in c.signals:
        assert np.array_equal(c.signals[k], long.signals[k][30:]), k


def test_analyze_and_show_a_run_saved_without_velocities(runs, tmp_path, capsys):
    path = tmp_path / "pos.h5"
    jaxgran.run(runs["a"].system, duration=9.5 * REC_T, chunk_steps=10 * REC, progress=False,
                verbose=False, save=jaxgran.Save(every=10 * REC_T, fields=("pos",)), out=path)
    assert cli.main(["analyze", str(path), "--no-store"]) == 0
    assert cli.main(["show", str(path), "--out", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "s0_cell.png").exists()
    assert not (tmp_path / "figs" / "s0_profiles.png").exists()


@pytest.mark.parametrize("where", ["under a file", "unwritable folder"])
@pytest.mark.parametrize("command", ["show", "animate", "export"])
def test_reading_commands_refuse_an_output_they_cannot_write(runs, tmp_path, capsys, command,
                                                              where):
    """show, animate and export into a folder that cannot be made or written:
    one line naming it, exit 2, nothing written."""
    if where == "under a file":
        (tmp_path / "notes").write_text("x")
        base = tmp_path / "notes" / "sub"
    else:
        base = tmp_path / "ro"
        base.mkdir()
        if unwritable_folder(base) is None:
            writable_again(base)
            pytest.skip("cannot make a folder unwritable here")
    flag, out = {"show": ("--out", base / "figs"), "animate": ("--out", base / "cell.gif"),
                 "export": ("--vtk", base / "vtk")}[command]
    if where == "unwritable folder" and command != "animate":
        out = base                                          # the folder itself
    try:
        rc = cli_status([command, str(runs["path"]), flag, str(out), *(
            ["--quiet"] if command != "show" else [])])
        line = one_line(capsys.readouterr().err)
        assert rc == 2 and line.startswith("jaxgran: error: ") and str(base) in line, line
        assert "cannot" in line
    finally:
        if where == "unwritable folder":
            assert list(base.iterdir()) == []
            writable_again(base)


def test_system_out_of_range_is_one_line():
    from jaxgran.io.result import Result
    r = Result(signals={"time": np.zeros((2, 3))}, warmup={}, steady={}, path=None,
               specs=[{}, {}])
    with pytest.raises(ParameterError, match="system 5 out of range: this result holds 2"):
        r.one(5)


def test_frames_closer_than_a_chunk_checkpoint_once_per_chunk_and_resume_exactly(
        runs, tmp_path, monkeypatch):
    """Frames every 5 records cut chunks of 10 in two; the checkpoint is
    written once per 10 records. Killed inside the third recorded piece, the
    run resumes from the checkpoint and ends with the frames and signals of
    the uninterrupted run (the fixture's run in chunks of 10 and 5)."""
    import jaxgran.io.hdf5 as jio
    from jaxgran.engine.runner import Runner
    save = jaxgran.Save(every=5 * REC_T, fields=SV.FIELDS)
    kw = dict(RUN, save=save, chunk_steps=10 * REC)
    ref = jaxgran.run(fresh(), **kw)
    saves, chunks = [], {"n": 0}
    orig_save, orig_chunk = jio.save_checkpoint, Runner.chunk

    def counted_save(path, state, meta):
        saves.append(dict(meta["done"]))
        return orig_save(path, state, meta)

    def chunk(self, n):
        chunks["n"] += 1
        if chunks["n"] == 5:        # warm-up 1, then recorded pieces 1-3: killed in the 4th
            raise KeyboardInterrupt
        return orig_chunk(self, n)
    monkeypatch.setattr(jio, "save_checkpoint", counted_save)
    monkeypatch.setattr(Runner, "chunk", chunk)
    path = tmp_path / "killed.h5"
    with pytest.raises(KeyboardInterrupt):
        jaxgran.run(fresh(), out=path, **kw)
    monkeypatch.undo()
    # Warm-up end, then after 10 recorded records (two pieces of 5); not after the first 5.
    assert saves == [{"warmup": 10, "signals": 0}, {"warmup": 10, "signals": 10}]
    res = jaxgran.run(fresh(), out=path, resume=True, **kw)
    for k in ref.trajectory:
        assert np.array_equal(res.trajectory[k], ref.trajectory[k], equal_nan=True), k
    for k in ref.signals:
        assert np.array_equal(res.signals[k], ref.signals[k]), k
    assert len(ref.trajectory["time"]) == 6
