"""Driver and HDF5 output: resume exactness, overwrite protection, layout,
NaN stop, overflow recovery, the cover's vertical equilibrium.

Every run uses the "small" preset in float64 with chunks of 10 records, so
the single-system advance is compiled once (the persistent XLA cache serves
the later Runners).
"""

import json
import shutil

import h5py
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran
import jaxgran.cli as cli
import jaxgran.io.hdf5 as jio
import jaxgran.engine.system as S
from jaxgran.model import neighbors as NB
from jaxgran.model import params as P
from jaxgran.model.health import MAX_DISP_RATIO
from jaxgran.engine.runner import Runner, SimulationError
from jaxgran.model.state import State
from jaxgran.model.step import OBS_INST, OBS_MEAN
from cli_helpers import one_line
from jaxgran.engine import packing
from jaxgran.engine.programs import clear_programs

V_MM_S = 8.0
SPEC = S.make_spec("small", [("dtype", "float64"), ("cover_velocity", V_MM_S / 10.0)])
REC = SPEC["record_every"]
DT = SPEC["dt"]
REC_T = REC * DT
CHUNK = 10                                   # records per chunk
N_WARM, N_MAIN = 20, 30                      # 2 + 3 chunks
SAVE = jaxgran.Save(every=CHUNK * REC_T)     # a frame every chunk
RUN = dict(duration=(N_MAIN - 0.5) * REC_T, warmup=(N_WARM - 0.5) * REC_T,
           chunk_steps=CHUNK * REC, progress=False, verbose=False, save=SAVE)
SIGNALS = set(OBS_MEAN) | set(OBS_INST)


def fresh():
    system = jaxgran.build_system("small", velocity_mm_s=V_MM_S, overrides={"dtype": "float64"})
    assert system.spec == SPEC
    return system


def _cat(parts):
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}



@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run: 2 warm-up chunks, 3 recorded chunks."""
    path = tmp_path_factory.mktemp("ref") / "ref.h5"
    res = jaxgran.run(fresh(), out=path, **RUN)
    return path, res


def _count_calls(monkeypatch, owner, name, at, action=None):
    """Wrap owner.name; on call number ``at`` run ``action(args)`` (default: raise
    KeyboardInterrupt, i.e. a kill)."""
    orig = getattr(owner, name)
    calls = {"n": 0}

    def wrapper(*args, **kw):
        calls["n"] += 1
        if calls["n"] == at:
            if action is None:
                raise KeyboardInterrupt
            action(*args)
        return orig(*args, **kw)
    monkeypatch.setattr(owner, name, wrapper)
    return calls


def _assert_same_file(a, b):
    da, db = jio.read(a), jio.read(b)
    for grp in ("signals", "warmup"):
        assert set(da[grp]) == set(db[grp]) == SIGNALS
        for k in da[grp]:
            assert np.array_equal(da[grp][k], db[grp][k]), (grp, k)
    for grp in ("snapshots", "final_state"):
        assert set(da[grp]) == set(db[grp])
        for k in da[grp]:
            assert da[grp][k].shape == db[grp][k].shape, (grp, k)
            assert np.array_equal(da[grp][k], db[grp][k], equal_nan=True), (grp, k)
    assert db["attrs"]["complete"]


# ---------------------------------------------------------------------------
# Resume
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("where,at,resume_chunk", [
    ("chunk", 3, CHUNK),       # killed in the first recorded chunk
    ("chunk", 4, CHUNK),       # killed after one recorded chunk
    ("chunk", 4, 7),           # the same, resumed in chunks of 7 records
    ("checkpoint", 4, CHUNK),  # killed after the 4th append, before its checkpoint
])
def test_resume_is_exact(reference, tmp_path, monkeypatch, where, at, resume_chunk):
    ref_path, ref_res = reference
    path = tmp_path / "killed.h5"
    if where == "chunk":
        _count_calls(monkeypatch, Runner, "chunk", at)
    else:
        _count_calls(monkeypatch, jio, "save_checkpoint", at)
    with pytest.raises(KeyboardInterrupt):
        jaxgran.run(fresh(), out=path, **RUN)
    monkeypatch.undo()
    ckpt = path.with_name(path.name + ".ckpt.npz")
    assert ckpt.exists()
    _, meta = jio.load_checkpoint(ckpt)
    done = (at - 1) * CHUNK
    assert meta["done"] == {"warmup": min(done, N_WARM), "signals": max(0, done - N_WARM)}
    with h5py.File(path, "r") as f:
        assert not f.attrs["complete"]
        if where == "checkpoint":
            # The file holds one chunk more than the checkpoint.
            assert f["signals/time"].shape == (meta["done"]["signals"] + CHUNK,)
            assert f["snapshots/time"].shape == (meta["done"]["signals"] // CHUNK + 1,)
    res = jaxgran.run(fresh(), out=path, resume=True, **{**RUN, "chunk_steps": resume_chunk * REC})
    assert not ckpt.exists()
    _assert_same_file(ref_path, path)
    for k in SIGNALS:
        assert np.array_equal(res.signals[k], ref_res.signals[k]), k
        assert np.array_equal(res.warmup[k], ref_res.warmup[k]), k
    loaded = jaxgran.load(path)
    assert np.array_equal(loaded.signals["cover_force_x"], ref_res.signals["cover_force_x"])
    assert loaded.steady == ref_res.steady


def test_resume_needs_matching_parameters(reference, tmp_path, monkeypatch, capsys):
    """--resume on a file of other parameters, or without a checkpoint: exit 2."""
    ref_path, _ = reference
    path = tmp_path / "other.h5"
    shutil.copy(ref_path, path)
    before = path.read_bytes()
    base = ["run", "--preset", "small", "--set", "dtype=float64", "--out", str(path), "--resume",
            "--quiet", "--duration", repr(RUN["duration"]), "--warmup", repr(RUN["warmup"]),
            "--chunk-steps", str(RUN["chunk_steps"])]
    rc = cli.main(base + ["--velocity", "4"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "other parameters" in one_line(err)
    # A file of another jaxgran version is not continued by this one.
    with h5py.File(path, "a") as f:
        f.attrs["jaxgran_version"] = "0.0.1"
    before_v = path.read_bytes()
    rc = cli.main(base + ["--velocity", str(V_MM_S)])
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and "written by jaxgran 0.0.1" in line
    assert path.read_bytes() == before_v
    with h5py.File(path, "a") as f:
        f.attrs["jaxgran_version"] = jaxgran.__version__
    before = path.read_bytes()
    # A complete file has nothing to resume: said on stdout, exit 0, untouched.
    rc = cli.main(base + ["--velocity", str(V_MM_S)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "nothing to resume" in out
    assert path.read_bytes() == before
    # An incomplete file without its checkpoint cannot be resumed: exit 2.
    with h5py.File(path, "a") as f:
        f.attrs["complete"] = False
    before = path.read_bytes()
    rc = cli.main(base + ["--velocity", str(V_MM_S)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "checkpoint" in one_line(err)
    assert path.read_bytes() == before


def test_checkpoint_ahead_of_the_file_is_refused(tmp_path, monkeypatch, capsys):
    """A checkpoint that counts more records than its file holds (an older
    copy of the file put back) would be resumed with a gap: exit 2, one
    line, the file untouched."""
    path = tmp_path / "older.h5"
    _count_calls(monkeypatch, Runner, "chunk", 5)          # killed in the 3rd recorded chunk
    with pytest.raises(KeyboardInterrupt):
        jaxgran.run(fresh(), out=path, **RUN)
    monkeypatch.undo()
    _, meta = jio.load_checkpoint(jio.checkpoint_path(path))
    assert meta["done"] == {"warmup": N_WARM, "signals": 2 * CHUNK}
    with h5py.File(path, "a") as f:                        # the file as after the warm-up
        for name, ds in f["signals"].items():
            ds.resize((0,))
    before = path.read_bytes()
    rc = cli.main(["run", "--preset", "small", "--set", "dtype=float64", "--velocity",
                   str(V_MM_S), "--out", str(path), "--resume", "--quiet", "--duration",
                   repr(RUN["duration"]), "--warmup", repr(RUN["warmup"]), "--chunk-steps",
                   str(RUN["chunk_steps"]), "--save-every", repr(SAVE.every)])
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and "is ahead of" in line and "--overwrite" in line
    assert path.read_bytes() == before


def test_overlap_seen_only_between_records_stops_the_run():
    """An overlap above the limit at a step between two records (the largest
    of the chunk, State.ov_max), while every recorded overlap is below it:
    the chunk fails, and the message says it was seen between records, from
    which step, and the likely cause."""
    system = fresh()
    runner = Runner(system, verbose=False)
    start = system.state
    d = SPEC["d"]
    sig = {k: np.zeros(CHUNK) for k in SIGNALS}
    sig["time"] = runner._time(start, CHUNK)
    sig["cover_height"][:] = float(start.cover_y)
    sig["max_overlap"][:] = 0.1 * d
    assert runner._failures(start, start.set(ov_max=jnp.asarray(0.1 * d)), sig) == {}
    fails = runner._failures(start, start.set(ov_max=jnp.asarray(0.3 * d)), sig)
    step, msg = fails[0]
    assert step == int(start.step)
    assert ("overlap of 0.30 d during the chunk starting at step " f"{int(start.step)} (seen between "
            "records); likely cause: contacts too soft") in msg
    assert "Data written before this chunk are kept" in msg


def test_checkpoint_of_another_run_is_refused(tmp_path, monkeypatch, capsys):
    """Two runs killed at the same point, at 8 and 16 mm/s: the checkpoint of
    the first, put beside the file of the second, has the right shapes and
    record counts, and would continue the 16 mm/s file from an 8 mm/s state.
    Refused: exit 2, one line, the file untouched."""
    paths = {v: tmp_path / f"v{v:g}.h5" for v in (V_MM_S, 2 * V_MM_S)}
    for v, path in paths.items():
        _count_calls(monkeypatch, Runner, "chunk", 5)
        with pytest.raises(KeyboardInterrupt):
            jaxgran.run(jaxgran.build_system("small", velocity_mm_s=v,
                                             overrides={"dtype": "float64"}), out=path, **RUN)
        monkeypatch.undo()
    target = paths[2 * V_MM_S]
    shutil.copy(jio.checkpoint_path(paths[V_MM_S]), jio.checkpoint_path(target))
    before = target.read_bytes()
    rc = cli.main(["run", "--preset", "small", "--set", "dtype=float64", "--velocity",
                   str(2 * V_MM_S), "--out", str(target), "--resume", "--quiet", "--duration",
                   repr(RUN["duration"]), "--warmup", repr(RUN["warmup"]), "--chunk-steps",
                   str(RUN["chunk_steps"]), "--save-every", repr(SAVE.every)])
    line = one_line(capsys.readouterr().err)
    assert rc == 2 and "another run" in line and "--overwrite" in line, line
    assert target.read_bytes() == before


# ---------------------------------------------------------------------------
# Overwrite protection
# ---------------------------------------------------------------------------

def test_existing_results_not_overwritten(reference, tmp_path, monkeypatch, capsys):
    ref_path, _ = reference
    path = tmp_path / "copy.h5"
    shutil.copy(ref_path, path)
    before = path.read_bytes()
    with pytest.raises(jio.OutputExistsError, match="--overwrite"):
        jaxgran.run(fresh(), out=path, **RUN)
    assert path.read_bytes() == before

    # The CLI refuses before building anything: exit 2, one line.
    def no_build(*a, **k):
        raise AssertionError("the CLI built a system before refusing to overwrite")
    monkeypatch.setattr(packing, "build_from_specs", no_build)
    rc = cli.main(["run", "--preset", "small", "--set", "dtype=float64", "--out", str(path)])
    line = one_line(capsys.readouterr().err)
    assert rc == 2
    assert str(path) in line and "--overwrite" in line
    assert path.read_bytes() == before
    monkeypatch.undo()

    created = jio.read(path)["attrs"]["created"]
    jaxgran.run(fresh(), out=path, overwrite=True, duration=(CHUNK - 0.5) * REC_T, warmup=0.0,
                chunk_steps=CHUNK * REC, progress=False, verbose=False, save=SAVE)
    data = jio.read(path)
    assert data["attrs"]["complete"]
    assert data["attrs"]["created"] != created
    assert data["signals"]["time"].shape == (CHUNK,)
    assert "warmup" not in data
    assert data["snapshots"]["time"].shape == (1,)


# ---------------------------------------------------------------------------
# Layout
# ---------------------------------------------------------------------------

def test_hdf5_layout(reference):
    path, res = reference
    data = jio.read(path)
    at = data["attrs"]
    assert at["jaxgran_version"] == jaxgran.__version__
    assert at["complete"] and at["n_systems"] == 1 and at["record_every"] == REC
    specs = json.loads(at["spec_json"])
    assert specs == [SPEC] == data["specs"]
    assert set(P.known_names()) <= set(specs[0])
    assert "steady_json" in at

    sig, warm = data["signals"], data["warmup"]
    assert set(sig) == set(warm) == SIGNALS
    for k in ("time", "cover_force_x", "cover_force_y", "cover_height", "cover_x"):
        assert sig[k].shape == (N_MAIN,), k
        assert warm[k].shape == (N_WARM,), k
        assert np.array_equal(sig[k], res.signals[k])
    steps = (N_WARM + 1 + np.arange(N_MAIN)) * REC
    np.testing.assert_array_equal(sig["time"], steps * DT)
    np.testing.assert_array_equal(warm["time"], (1 + np.arange(N_WARM)) * REC * DT)
    # The cover moves at exactly v: x = v t (mod L), + v dt record_every per record.
    v, L = SPEC["cover_velocity"], SPEC["L"]
    for g in (sig, warm):
        np.testing.assert_allclose(g["cover_x"], np.mod(v * g["time"], L), rtol=1e-14, atol=0)
        np.testing.assert_allclose(np.diff(g["cover_x"]), v * DT * REC, rtol=1e-9)
    assert sig["cover_x"][0] - warm["cover_x"][-1] == pytest.approx(v * DT * REC, rel=1e-9)

    fs = data["final_state"]
    assert set(fs) == set(State.__dataclass_fields__)
    assert fs["pos"].shape == (SPEC["N"], 2)
    assert int(fs["step"]) == (N_WARM + N_MAIN) * REC

    sysm = data["systems"]
    assert sysm["preset"].tolist() == [b"small"]
    assert sysm["seed"].tolist() == [0]
    assert sysm["N"].tolist() == [SPEC["N"]]
    np.testing.assert_allclose(sysm["L_cm"], [SPEC["L"]])
    np.testing.assert_allclose(sysm["h_cm"], [SPEC["h"]])
    np.testing.assert_allclose(sysm["velocity_mm_s"], [V_MM_S])
    assert data["parameters"]["K"] == SPEC["K"]

    snap = data["snapshots"]
    n_snap = N_MAIN // CHUNK
    assert snap["time"].shape == (n_snap,)
    assert snap["pos"].shape == snap["vel"].shape == (n_snap, SPEC["N"], 2)
    np.testing.assert_allclose(snap["time"], sig["time"][CHUNK - 1::CHUNK], rtol=1e-14)
    np.testing.assert_array_equal(snap["pos"][-1], fs["pos"])
    np.testing.assert_array_equal(snap["vel"][-1], fs["vel"])


def test_batched_run_layout(tmp_path):
    """A batch adds a leading system axis; padded slots are NaN in snapshots."""
    specs = [SPEC, S.make_spec("small", [("dtype", "float64"), ("cover_velocity", 0.4),
                                         ("N", 160), ("L", 0.32), ("h", 0.03)])]
    system = packing.build_from_specs(specs, [0, 0])
    path = tmp_path / "batch.h5"
    jaxgran.run(system, out=path, duration=(CHUNK - 0.5) * REC_T, chunk_steps=CHUNK * REC,
                progress=False, verbose=False, save=SAVE)
    data = jio.read(path)
    assert data["specs"] == specs
    assert data["attrs"]["n_systems"] == 2
    n = system.config.n
    for k in ("time", "cover_force_x", "cover_force_y", "cover_height", "cover_x"):
        assert data["signals"][k].shape == (2, CHUNK), k
    for b, sp in enumerate(specs):
        t = data["signals"]["time"][b]
        np.testing.assert_allclose(data["signals"]["cover_x"][b],
                                   np.mod(sp["cover_velocity"] * t, sp["L"]), rtol=1e-14)
    snap = data["snapshots"]
    assert snap["time"].shape == (2, 1)
    assert snap["pos"].shape == (2, 1, n, 2)
    assert np.all(np.isnan(snap["pos"][1, 0, 160:]))
    assert np.all(np.isfinite(snap["pos"][0])) and np.all(np.isfinite(snap["pos"][1, 0, :160]))
    assert data["final_state"]["pos"].shape == (2, n, 2)
    assert data["systems"]["N"].tolist() == [200, 160]
    np.testing.assert_allclose(data["systems"]["L_cm"], [0.4, 0.32])
    np.testing.assert_allclose(data["systems"]["velocity_mm_s"], [8.0, 4.0])
    assert data["systems"]["seed"].tolist() == [0, 0]
    np.testing.assert_allclose(data["parameters"]["L"], [0.4, 0.32])


# ---------------------------------------------------------------------------
# NaN stop
# ---------------------------------------------------------------------------

def test_nan_stops_run_before_writing(reference, tmp_path, monkeypatch):
    ref_path, _ = reference
    path = tmp_path / "nan.h5"

    def poison(runner, n_records):
        st = runner.system.state
        runner.system.state = st.set(vel=st.vel.at[7, 0].set(jnp.nan))
    # The 4th chunk is the second recorded one: it starts at step 30 * 20.
    _count_calls(monkeypatch, Runner, "chunk", 4, poison)
    with pytest.raises(SimulationError) as ei:
        jaxgran.run(fresh(), out=path, **RUN)
    msg = str(ei.value)
    step0 = (N_WARM + CHUNK) * REC
    assert "NaN" in msg
    assert f"at step {step0 + REC} " in msg
    data = jio.read(path)
    ref = jio.read(ref_path)
    assert not data["attrs"]["complete"]
    for k in SIGNALS:
        assert np.array_equal(data["warmup"][k], ref["warmup"][k]), k
        assert np.array_equal(data["signals"][k], ref["signals"][k][:CHUNK]), k
        assert np.all(np.isfinite(data["signals"][k]))
    assert data["snapshots"]["time"].shape == (1,)
    assert "final_state" not in data


def test_nan_in_initial_state(tmp_path):
    system = fresh()
    system.state = system.state.set(vel=system.state.vel.at[0, 1].set(jnp.nan))
    path = tmp_path / "nan0.h5"
    with pytest.raises(SimulationError, match=rf"at step {REC} "):
        jaxgran.run(system, out=path, **RUN)
    data = jio.read(path)
    assert "signals" not in data and "warmup" not in data


# ---------------------------------------------------------------------------
# Neighbour-list overflow
# ---------------------------------------------------------------------------

def _contacts(state):
    """{(i, j): (bond, tangential history)} of every listed pair with state."""
    idx, bond, hist = (np.asarray(x) for x in (state.nbr_idx, state.bond, state.hist))
    n = idx.shape[0]
    out = {}
    for i, j in zip(*np.nonzero(idx < n)):
        if bond[i, j] or hist[i, j] != 0:
            out[(int(i), int(idx[i, j]))] = (bool(bond[i, j]), float(hist[i, j]))
    return out


def test_assemble_with_tiny_capacity_keeps_contacts():
    """A saved packing assembled with capacity 3 loses no bond or history."""
    pk = packing.settled_packing(SPEC, 0, verbose=False)
    full = S.assemble([SPEC], [0], [pk], batched=False)
    tiny = S.assemble([SPEC], [0], [pk], batched=False, capacity=3)
    assert tiny.builder.capacity > 3
    assert tiny.config.capacity == tiny.builder.capacity == tiny.state.nbr_idx.shape[1]
    assert int(tiny.state.nbr_error) == 0
    c_full, c_tiny = _contacts(full.state), _contacts(tiny.state)
    assert sum(b for b, _ in c_full.values()) == int(np.asarray(pk["bond"]).sum()) > 0
    assert c_tiny == c_full
    np.testing.assert_allclose(np.asarray(tiny.state.force), np.asarray(full.state.force),
                               rtol=1e-12, atol=1e-12 * float(np.abs(full.state.force).max()))


def test_overflow_recovery(capsys):
    """Runner.chunk detects an overflow in the chunk, grows and redoes it.

    A loose lattice thrown at the plate compacts; with a wide skin the number
    of neighbours per disk rises from the lattice's to the dense packing's,
    so a list sized for the lattice overflows during the run. The result
    equals a run whose list (brute force, wide) never overflowed.
    """
    spec = S.make_spec("small", [("dtype", "float64"), ("skin", 0.8 * 0.02)])
    pos, cy = packing.lattice_packing(spec, 0)
    rc = P.list_cutoff(spec)
    pairs = NB.brute_force_pairs(pos, spec["L"], rc, np.ones(len(pos), bool))
    occ = int(np.bincount([i for i, _ in pairs]).max())

    def make(sp, capacity):
        s = S.assemble([sp], [0], [dict(pos=pos, cover_y=cy)], batched=False, capacity=capacity)
        s.state = s.state.set(vel=jnp.where(s.state.mask[:, None], jnp.array([0.0, -10.0]), 0.0))
        return s
    ref = make(dict(spec, cell_list=False), 40)
    small = make(spec, occ)
    assert small.builder.capacity == occ
    r_ref, r_small = Runner(ref, verbose=False), Runner(small, verbose=True)
    a = _cat([r_ref.chunk(CHUNK) for _ in range(2)])
    b = _cat([r_small.chunk(CHUNK) for _ in range(2)])
    assert "neighbour list overflow" in capsys.readouterr().err
    assert small.builder.capacity > occ
    assert ref.builder.capacity == 40
    assert a["n_contacts"][-1] > 40          # the lattice did compact
    np.testing.assert_array_equal(a["time"], b["time"])
    for k in SIGNALS - {"time"}:
        scale = max(float(np.abs(a[k]).max()), 1e-30)
        np.testing.assert_allclose(b[k], a[k], rtol=1e-9, atol=1e-9 * scale, err_msg=k)
    np.testing.assert_allclose(np.asarray(small.state.pos), np.asarray(ref.state.pos),
                               rtol=0, atol=1e-9 * spec["d"])
    assert _contacts(small.state).keys() == _contacts(ref.state).keys()
    # The grown list is complete.
    st = small.state
    listed = NB.list_pairs(st.nbr_idx, st.mask)
    brute = NB.brute_force_pairs(st.pos_ref, spec["L"], rc * (1 - 1e-9), st.mask)
    assert brute <= listed


# ---------------------------------------------------------------------------
# Vertical equilibrium of the cover
# ---------------------------------------------------------------------------

def test_cover_vertical_equilibrium():
    """At rest under its weight (v = 0), the pile carries the cover.

    The settled packing keeps a small pile-cover oscillation (settling stops
    on an instantaneous kinetic-energy test, which can catch a turning
    point), of a few tenths of a percent of the weight and a period of about
    160 records, so the window is one period long, and
    the cover's momentum balance is checked exactly: mean F_y - M g = M
    (v_end - v_start) / T.
    """
    system = jaxgran.build_system("small", velocity_mm_s=0.0, overrides={"dtype": "float64"})
    sp = system.spec
    assert sp["cover_velocity"] == 0.0 and sp["drag"] == 0.0
    vy0 = float(system.state.cover_vy)
    runner = Runner(system, verbose=False)
    n_chunks = 16
    sig = _cat([runner.chunk(CHUNK) for _ in range(n_chunks)])
    M = sp["cover_mass"]
    weight = M * sp["gravity"]
    fy = np.mean(sig["cover_force_y"])
    assert fy == pytest.approx(weight, rel=0.01)
    T = n_chunks * CHUNK * REC * sp["dt"]
    assert fy - weight == pytest.approx(M * (sig["cover_vy"][-1] - vy0) / T, abs=1e-4 * weight)
    assert np.all(sig["cover_x"] == 0.0)
    # At rest: |v_y| << sqrt(g d), the cover height fixed to 1 % of d.
    assert np.max(np.abs(sig["cover_vy"])) < 1e-2 * np.sqrt(sp["gravity"] * sp["d"])
    assert np.ptp(sig["cover_height"]) < 1e-2 * sp["d"]


def test_automatic_cadence_falls_back_on_a_skin_violation(monkeypatch, capsys):
    """An automatic rebuild cadence that the path bound rejects is halved and
    the chunk redone (the check, not the estimate, decides); a fixed cadence
    is never changed, and fails loudly instead."""
    assert P.rebuild_cadence([SPEC]) == 20               # small, 8 mm/s: the slowest
    fast = S.make_spec("small", [("dtype", "float64"), ("cover_velocity", 12.0)])
    assert P.rebuild_cadence([fast]) == 10 and P.rebuild_cadence([SPEC, fast]) == 10
    # Pretend the estimate allows 20 steps at 120 mm/s, where disks move at
    # up to ~27 cm/s: 20 steps break the skin bound (1.15 x skin/2 measured).
    monkeypatch.setattr(P, "AUTO_SAFETY", 1e-6)
    # The automatic fixed cadence is the policy where batches are vmapped (on
    # CPU, where they are mapped, the list is rebuilt on demand instead).
    monkeypatch.setenv("JAXGRAN_BATCH", "vmap")
    sysm = jaxgran.build_system("small", velocity_mm_s=120.0, overrides={"dtype": "float64"},
                                verbose=False)
    assert not sysm.config.rebuild_on_demand
    assert sysm.config.rebuild_every == 20
    run = Runner(sysm, verbose=True)
    for _ in range(6):
        run.chunk(20)
    assert sysm.config.rebuild_every == 10
    assert "cadence -> " in capsys.readouterr().err
    assert float(sysm.state.disp_ratio) <= MAX_DISP_RATIO
    fixed = jaxgran.build_system("small", velocity_mm_s=120.0,
                                 overrides={"dtype": "float64", "rebuild_every": 20})
    with pytest.raises(SimulationError, match="skin bound violated"):
        r = Runner(fixed, verbose=False)
        for _ in range(6):
            r.chunk(20)


@pytest.mark.parametrize("fault,needle", [
    ("cover_up", "cover rose out of the cell"),
    ("jam", "overlap"),
    ("narrow", "neighbour cells smaller than the cutoff"),
    ("skin", "skin bound violated"),
])
def test_safety_checks_name_the_step_and_cause_and_keep_the_data(fault, needle, reference,
                                                                  tmp_path, monkeypatch):
    """A fault injected before the second recorded chunk: the run stops with
    a message naming what happened, its step and a likely cause, and the
    records of the chunks before it are in the file, equal to the
    uninterrupted run's."""
    ref_path, _ = reference
    path = tmp_path / f"{fault}.h5"

    def inject(runner, n_records):
        st = runner.system.state
        if fault == "cover_up":                    # the cover shot upwards
            runner.system.state = st.set(cover_vy=st.cover_vy + 1.0e3)
        elif fault == "jam":                       # disk 7 driven into disk 8
            runner.system.state = st.set(pos=st.pos.at[7].set(st.pos[8] + 0.2 * SPEC["d"]))
        elif fault == "skin":                      # a path past skin/2 since the rebuild
            runner.system.state = st.set(path=st.path + SPEC["skin"])
        else:                                      # the cell height halved under the list,
            # and a rebuild due (an on-demand run rebuilds when the path bound
            # nears skin/2; a fixed cadence resets it at its rebuild)
            runner.system.state = st.set(ybox=0.5 * st.ybox, path=st.path + SPEC["skin"])
    _count_calls(monkeypatch, Runner, "chunk", 4, inject)
    with pytest.raises(SimulationError) as ei:
        jaxgran.run(fresh(), out=path, **RUN)
    msg = str(ei.value)
    step0 = (N_WARM + CHUNK) * REC
    assert needle in msg and "likely cause" in msg and "Data written before this chunk are kept" in msg
    steps = [int(x) for x in __import__("re").findall(r"step (\d+)", msg)]
    assert steps and step0 <= steps[0] <= step0 + CHUNK * REC
    data, ref = jio.read(path), jio.read(ref_path)
    assert not data["attrs"]["complete"]
    for k in SIGNALS:
        assert np.array_equal(data["signals"][k], ref["signals"][k][:CHUNK]), k


def test_runners_of_one_set_up_share_their_programs(monkeypatch):
    """A second Runner of an equal system runs the first one's compiled
    program, and so do one at another velocity (parameters are arguments,
    not constants: its records differ) and one of another packing of the
    cell (the neighbour builder's key holds no packing: its records equal
    those of its own program, compiled anew); a grown list, another record
    interval or another batch mode gets a program of its own."""
    a, b = fresh(), fresh()
    ra, rb = Runner(a, verbose=False), Runner(b, verbose=False)
    assert rb._fn(10) is ra._fn(10)
    sa, sb = ra.chunk(10), rb.chunk(10)
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k])
    fast = jaxgran.build_system("small", velocity_mm_s=4 * V_MM_S, overrides={"dtype": "float64"})
    rf = Runner(fast, verbose=False)
    assert rf._fn(10) is ra._fn(10)
    assert not np.allclose(rf.chunk(10)["cover_x"], sa["cover_x"])
    loose = lambda: packing.build_from_specs([SPEC], [0], settle_packing=False, batched=False)
    r_loose = Runner(loose(), verbose=False)
    assert r_loose._fn(10) is ra._fn(10)
    shared = r_loose.chunk(10)
    grown = fresh()
    grown.builder = grown.builder.grown()
    other_rate = packing.build_from_specs([{**SPEC, "record_every": 2 * SPEC["record_every"]}], [0],
                               batched=False)
    for sysm in (grown, other_rate):
        assert Runner(sysm, verbose=False)._fn(10) is not ra._fn(10)
    clear_programs()
    r_own = Runner(loose(), verbose=False)
    assert r_own._fn(10) is not ra._fn(10)
    own = r_own.chunk(10)
    for k in own:
        np.testing.assert_array_equal(shared[k], own[k])
    pair = packing.build_from_specs([SPEC, SPEC], [0, 0])
    monkeypatch.setenv("JAXGRAN_BATCH", "map")
    mapped = Runner(pair, verbose=False)._fn(10)
    monkeypatch.setenv("JAXGRAN_BATCH", "vmap")
    assert Runner(pair, verbose=False)._fn(10) is not mapped


def test_the_dashpot_form_does_not_change_the_settled_bed():
    """half_step_dashpot is a run's switch: a spec with it settles the same
    bed, bit for bit, as the preset's (packing._NOT_SETTLING), so that the
    two dashpot forms, and a LAMMPS run from jaxgran's packing, start from
    one bed."""
    half = dict(SPEC, half_step_dashpot=True)
    assert packing._settle_key(half, 3) == packing._settle_key(SPEC, 3)
    a = packing.settle(SPEC, 3, verbose=False)
    b = packing.settle(half, 3, verbose=False)
    assert a["cover_y"] == b["cover_y"]
    np.testing.assert_array_equal(a["pos"], b["pos"])
