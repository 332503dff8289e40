"""Sweeps of systems with different disk counts run as one batch per disk
count (sweep.size_groups) and are merged into one file and one Result.

Three systems of the small cell in float64 (150 disks at 8 mm/s, 200 disks
at 8 and 120 mm/s): grouped against one padded batch, the merged file's
layout, and a resume after the first group.
"""

import json

import numpy as np
import pytest

import jaxgran
import jaxgran.io.hdf5 as jio
from jaxgran.engine import api
from jaxgran.engine import sweep as SW
from jaxgran.engine import packing
from jaxgran.engine import system as S
from jaxgran.engine.options import sweep_options
from jaxgran.engine.runner import Runner

SPEC = S.make_spec("small")
REC_T = SPEC["record_every"] * SPEC["dt"]
KW = dict(duration=29.5 * REC_T, warmup=9.5 * REC_T, chunk_steps=10 * SPEC["record_every"],
          save=jaxgran.Save(every=10 * REC_T),
          progress=False, verbose=False)
SPECS = [S.make_spec("small", ["dtype=float64", "N=150", "cover_velocity=0.8"]),
         S.make_spec("small", ["dtype=float64", "cover_velocity=0.8"]),
         S.make_spec("small", ["dtype=float64", "cover_velocity=12.0"])]
SEEDS = [0, 0, 0]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("groups")
    grouped = SW.run_specs(SPECS, SEEDS, sweep_options(out=d / "grouped.h5", **KW))
    padded = SW.run_specs(SPECS, SEEDS, sweep_options(**KW), group=False)
    return d, grouped, padded


def test_size_groups_keep_grid_order():
    specs = [dict(N=720), dict(N=1080), dict(N=720), dict(N=1080), dict(N=200)]
    assert SW.size_groups(specs) == [[0, 2], [1, 3], [4]]


def test_grouped_equals_one_padded_batch(runs):
    """The same physics: a padded slot exerts no force, so only the order of
    the force sums differs (float64 round-off; observed 1.7e-15 relative)."""
    _, grouped, padded = runs
    for phase in ("signals", "warmup"):
        a, b = getattr(grouped, phase), getattr(padded, phase)
        assert a.keys() == b.keys()
        for k in a:
            assert a[k].shape == b[k].shape == (3, a["time"].shape[1]), k
            np.testing.assert_allclose(a[k], b[k], rtol=1e-12,
                                       atol=1e-12 * np.max(np.abs(b[k])), err_msg=f"{phase}/{k}")
    # Different disk counts really did run: the 150-disk system has fewer contacts.
    assert grouped.signals["n_contacts"][0].mean() < grouped.signals["n_contacts"][1].mean()


def test_merged_file_layout(runs):
    d, grouped, _ = runs
    path = d / "grouped.h5"
    assert jio.is_complete(path)
    assert not (d / "grouped.h5.parts").exists()
    data = jio.read(path)
    assert data["systems"]["N"].tolist() == [150, 200, 200]
    np.testing.assert_allclose(data["systems"]["velocity_mm_s"], [8.0, 8.0, 120.0])
    assert [sp["N"] for sp in data["specs"]] == [150, 200, 200]
    pos = data["snapshots"]["pos"]
    assert pos.shape[0] == 3 and pos.shape[2:] == (200, 2)
    assert np.all(np.isnan(pos[0, :, 150:])) and np.all(np.isfinite(pos[0, :, :150]))
    assert np.all(np.isfinite(pos[1:]))
    fs = data["final_state"]
    assert fs["mask"][0].sum() == 150 and fs["mask"][1:].all()
    # The index sentinel of the padded slots is the merged slot count, as
    # in a padded batch, and no real disk of system 0 points past 150.
    idx = fs["nbr_idx"][0]
    assert np.all(idx[150:] == 200)
    assert set(np.unique(idx[:150])) <= set(range(150)) | {200}
    assert json.loads(data["attrs"]["stopped_json"]) == {}
    # The file holds what the run returned.
    for k in grouped.signals:
        np.testing.assert_array_equal(data["signals"][k], grouped.signals[k], err_msg=k)


def test_resume_after_the_first_group(runs, tmp_path, monkeypatch):
    """Interrupted between the groups: --resume keeps the finished group,
    runs the other, and the merged file equals the uninterrupted one."""
    d, _, _ = runs
    path = tmp_path / "killed.h5"
    orig = api.run
    calls = {"n": 0}

    def run(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return orig(*a, **k)
    monkeypatch.setattr(api, "run", run)
    with pytest.raises(KeyboardInterrupt):
        SW.run_specs(SPECS, SEEDS, sweep_options(out=path, **KW))
    monkeypatch.undo()
    part0 = tmp_path / "killed.h5.parts" / "group0.h5"
    assert jio.is_complete(part0) and not jio.is_complete(path)
    chunks = {"n": 0}
    orig_chunk = Runner.chunk

    def chunk(self, n):
        chunks["n"] += 1
        return orig_chunk(self, n)
    monkeypatch.setattr(Runner, "chunk", chunk)
    SW.run_specs(SPECS, SEEDS, sweep_options(out=path, resume=True, **KW))
    monkeypatch.undo()
    assert chunks["n"] == 4            # group 1's 1 + 3 chunks: group 0 is not rerun
    assert not jio._lock_path(path).exists()        # the sweep's lock was given back
    da, db = jio.read(d / "grouped.h5"), jio.read(path)
    for grp in ("signals", "warmup", "snapshots", "final_state"):
        for k in da[grp]:
            np.testing.assert_array_equal(da[grp][k], db[grp][k], err_msg=f"{grp}/{k}")
    assert not (tmp_path / "killed.h5.parts").exists()
    # A complete sweep resumed again is reused as it is.
    assert SW.run_specs(SPECS, SEEDS, sweep_options(out=path, resume=True, **KW)) \
        .signals["time"].shape[1] == \
        da["signals"]["time"].shape[1]


_LIMITED_SWEEP = """
import pickle, resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), resource.RLIM_INFINITY))
from jaxgran.engine import sweep as SW
from jaxgran.engine.options import sweep_options
from jaxgran.io.hdf5 import OutputWriteError
specs, seeds, kw = pickle.load(open(sys.argv[2], "rb"))
try:
    SW.run_specs(specs, seeds, sweep_options(out=sys.argv[3], **kw))
except OutputWriteError as e:
    print(e)
    sys.exit(4)
"""


def test_full_disk_stops_the_sweep_and_resume_completes(runs, tmp_path):
    """The grouped sweep under a file-size limit below its merged file: it
    stops with the output error (what its checkpoint or parts hold, free
    space, --resume); resumed without the limit it ends equal to the
    uninterrupted sweep."""
    import pickle
    import subprocess
    import sys
    d, _, _ = runs
    ref = d / "grouped.h5"
    path = tmp_path / "full.h5"
    args = tmp_path / "args.pkl"
    args.write_bytes(pickle.dumps((SPECS, SEEDS, KW)))
    limit = int(0.9 * ref.stat().st_size)
    r = subprocess.run([sys.executable, "-c", _LIMITED_SWEEP, str(limit), str(args), str(path)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 4, (r.returncode, r.stderr[-3000:])
    line = r.stdout.strip().splitlines()[-1]
    assert line.startswith("cannot write ") and "free space" in line and "--resume" in line, line
    assert not jio.is_complete(path)
    SW.run_specs(SPECS, SEEDS, sweep_options(out=path, resume=True, **KW))
    da, db = jio.read(ref), jio.read(path)
    assert db["attrs"]["complete"]
    for grp in ("signals", "warmup", "snapshots", "final_state"):
        for k in da[grp]:
            np.testing.assert_array_equal(da[grp][k], db[grp][k], err_msg=f"{grp}/{k}")
    assert not (tmp_path / "full.h5.parts").exists()


def test_sweep_takes_the_override_forms_of_build_system():
    """A dict of overrides works in build_sweep as in build_system (it kept
    only the names before)."""
    s = SW.build_sweep(["small"], [8.0], overrides={"dtype": "float64"}, verbose=False)
    assert s.specs[0]["dtype"] == "float64"


def test_rate_durations_are_classes_that_fit_the_rate():
    fast, slow = SPECS[2], SPECS[1]
    spacing = slow["L"] / slow["n_blades"]
    D = 0.1
    # Two passages at 0.8 cm/s need 2 spacing / 0.8 s.
    need = 2 * spacing / 0.8
    got = SW.rate_durations([slow, fast], duration=D, passages=2)
    k = int(np.ceil(np.log2(need / D) - 1e-12))
    assert got[0] == D * 2 ** k and got[0] >= need > got[0] / 2
    assert 2 * spacing / 12.0 <= D and got[1] == D
    assert SW.rate_durations([slow], duration=D, passages=2, max_duration=1.5 * D) == [1.5 * D]
    with pytest.raises(S.P.ParameterError, match="passages must be a finite number > 0"):
        SW.rate_durations([slow], duration=D, passages=0)
    with pytest.raises(S.P.ParameterError, match="passages must be a finite number > 0"):
        SW.rate_durations([slow], duration=D, passages=float("inf"))


def test_durations_by_rate_run_as_their_own_batches(runs, tmp_path):
    """Two systems whose rates ask for D and 2 D: each records its own
    duration, in its own batch, merged with the shorter one NaN at the end,
    and each equals the same system of a sweep at a common duration."""
    from jaxgran.analysis import report
    _, grouped, _ = runs
    D = KW["duration"]
    specs = SPECS[1:]
    spacing = specs[0]["L"] / specs[0]["n_blades"]
    passages = 2 * D * 0.8 / spacing              # the slow system needs exactly 2 D
    durations = SW.rate_durations(specs, duration=D, passages=passages)
    assert durations == [2 * D, D]
    opts = sweep_options(out=tmp_path / "rates.h5", **KW)
    res = SW.run_specs(specs, SEEDS[1:], opts, durations=durations)
    fx = res.signals["cover_force_x"]
    n_short = grouped.signals["time"].shape[1]
    mult = Runner(packing.build_from_specs(specs[:1], [0], batched=True), verbose=False).records_multiple
    n_long = SW.plan_run(specs[0], mult, duration=2 * D, warmup=KW["warmup"],
                         chunk_steps=KW["chunk_steps"]).n_main
    assert fx.shape[1] == n_long > n_short
    assert np.all(np.isfinite(fx[0])) and np.all(np.isfinite(fx[1, :n_short]))
    assert np.all(np.isnan(fx[1, n_short:]))
    for k in ("cover_force_x", "kinetic_energy", "cover_height"):
        for b in (0, 1):
            np.testing.assert_allclose(res.signals[k][b, :n_short], grouped.signals[k][b + 1],
                                       rtol=1e-12, atol=1e-12 * np.max(np.abs(grouped.signals[k])),
                                       err_msg=k)
    rows = report.analyze_file(res.path, store=False)["systems"]
    assert [r["n_records"] for r in rows] == [fx.shape[1], n_short]
    # One system of the file is its own records and frames, without the tail.
    short = jaxgran.load(res.path)[1]
    assert len(short.signals["time"]) == n_short and np.all(np.isfinite(short.signals["time"]))
    assert np.all(np.isfinite(short.trajectory["time"]))
    assert len(short.trajectory["time"]) < len(jaxgran.load(res.path)[0].trajectory["time"])
    # A resume of the complete file: the same durations have nothing to do,
    # others are refused in one line.
    again = SW.run_specs(specs, SEEDS[1:], opts.replace(resume=True), durations=durations)
    np.testing.assert_array_equal(again.signals["cover_force_x"], fx)
    with pytest.raises(S.P.ParameterError, match="complete with recorded durations"):
        SW.run_specs(specs, SEEDS[1:], opts.replace(resume=True), durations=[4 * D, D])
