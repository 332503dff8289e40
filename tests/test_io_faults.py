"""Faults of the output file (issue 15): a second writer (the lock), output
paths that cannot be written, a full disk.

No case compiles a new shape: the command-line cases either refuse before
building anything or run the "small" preset with the shapes of
tests/test_cli.py's SIGTERM case; the writer cases drive io.H5Writer
directly. A full disk is a file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored so
that writes fail with EFBIG) set in a child process.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxgran
import jaxgran.io.hdf5 as jio
import jaxgran.engine.system as S
from jaxgran.engine.runner import Runner, SimulationError
from jaxgran.model.step import OBS_INST, OBS_MEAN
from cli_helpers import cli_status, one_line, unwritable_folder, writable_again

SPEC = S.make_spec("small", [])
SIGNALS = sorted(set(OBS_MEAN) | set(OBS_INST))





def _writer(path, **kw):
    return jio.H5Writer(path, [SPEC], [0], batched=False, **kw)


# ---------------------------------------------------------------------------
# The lock
# ---------------------------------------------------------------------------

def test_second_writer_in_the_same_process_is_refused(tmp_path):
    path = tmp_path / "run.h5"
    w1 = _writer(path)
    with pytest.raises(jio.OutputLockedError) as e:
        _writer(path, overwrite=True)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and f"pid {os.getpid()}" in msg
    with pytest.raises(jio.OutputLockedError):
        _writer(path, resume=True)
    w1.close()
    assert not (tmp_path / "run.h5.lock").exists()
    with _writer(path, overwrite=True):
        pass


def test_lock_of_another_process_and_its_stale_file(tmp_path, capsys, no_build):
    """A live holder in another process: run and sweep refuse before
    building, exit 2, one line naming the file and the holder's pid. Killed
    with SIGKILL, the holder leaves its lock file, which blocks nobody."""
    path = tmp_path / "run.h5"
    _writer(path).close()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, jaxgran.io.hdf5 as jio; lk = jio.OutputLock(sys.argv[1]); "
         "print('held', flush=True); sys.stdin.read()", str(path)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        for argv in (["run", "--preset", "small", "--overwrite"],
                     ["run", "--preset", "small", "--resume"],
                     ["sweep", "--presets", "small", "--velocities", "8", "--duration", "0.01",
                      "--overwrite"]):
            rc = cli_status(argv + ["--out", str(path)])
            line = one_line(capsys.readouterr().err)
            assert rc == 2, line
            assert str(path) in line and f"pid {holder.pid}" in line and "another jaxgran run" in line
    finally:
        holder.kill()
        holder.wait()
    lock = tmp_path / "run.h5.lock"
    assert lock.read_text().strip() == str(holder.pid)      # stale: no live flock
    jio.check_output(path, overwrite=True)
    with _writer(path, overwrite=True):
        assert lock.read_text().strip() == str(os.getpid())


def test_run_releases_the_lock_when_it_fails_or_ends(tmp_path, monkeypatch):
    system = jaxgran.build_system("small", verbose=False)
    path = tmp_path / "run.h5"
    run = dict(out=path, duration=1e-4, warmup=0.0, progress=False, verbose=False)

    def boom(self, n):
        raise SimulationError("injected")
    monkeypatch.setattr(Runner, "chunk", boom)
    with pytest.raises(SimulationError):
        jaxgran.run(system, **run)
    _writer(path, overwrite=True).close()        # not locked any more

    def fake(self, n):                          # records without simulating
        return {k: np.zeros(n, np.float32) for k in SIGNALS}
    monkeypatch.setattr(Runner, "chunk", fake)
    jaxgran.run(system, overwrite=True, **run)
    assert jio.is_complete(path)
    assert not (tmp_path / "run.h5.lock").exists()
    _writer(path, overwrite=True).close()


# ---------------------------------------------------------------------------
# Output paths
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("case,needle", [
    ("under a file", "is a file, not a folder"),
    ("a folder", "is a folder"),
    ("unwritable folder", "is not writable"),
    ("missing folder in an unwritable one", "cannot create the folder"),
    ("missing folder in /proc", "cannot create the folder"),      # not writable, root or not
    ("read-only file --overwrite", "is read-only"),
    ("read-only file --resume", "is read-only"),
    ("sweep: read-only file", "is read-only"),
])
def test_output_paths_that_cannot_be_written(case, needle, tmp_path, capsys, no_build):
    """Refused before any settling: exit 2, one line naming the path and the
    problem; nothing on disk changes."""
    flags = ["--overwrite"]
    locked = None
    if case == "under a file":
        (tmp_path / "notes").write_text("x")
        out = tmp_path / "notes" / "sub" / "run.h5"
    elif case == "a folder":
        out = tmp_path
    elif case.endswith("/proc"):
        if not os.path.isdir("/proc/self"):
            pytest.skip("no /proc")
        out = Path("/proc/jaxgran-test/run.h5")
    elif case.endswith("unwritable one") or case == "unwritable folder":
        locked = tmp_path / "ro"
        locked.mkdir()
        if unwritable_folder(locked) is None:
            writable_again(locked)
            pytest.skip("cannot make a folder unwritable here")
        out = locked / ("run.h5" if case == "unwritable folder" else "new/run.h5")
    else:
        out = tmp_path / "run.h5"
        _writer(out).close()
        out.chmod(0o444)
        if case.endswith("--resume"):
            flags = ["--resume"]
    before = sorted(p.name for p in tmp_path.iterdir())
    try:
        if case.startswith("sweep"):
            argv = ["sweep", "--presets", "small", "--velocities", "8", "--duration", "0.01"]
        else:
            argv = ["run", "--preset", "small"]
        rc = cli_status(argv + flags + ["--out", str(out)])
        line = one_line(capsys.readouterr().err)
        assert rc == 2, line
        assert line.startswith("jaxgran: error: ") and str(out) in line and needle in line, line
        if locked is not None:
            assert list(locked.iterdir()) == []
    finally:
        if locked is not None:
            writable_again(locked)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_api_refuses_a_read_only_file(tmp_path):
    out = tmp_path / "run.h5"
    _writer(out).close()
    out.chmod(0o444)
    before = out.read_bytes()
    with pytest.raises(jio.OutputPathError, match="is read-only"):
        _writer(out, overwrite=True)
    assert out.read_bytes() == before


# ---------------------------------------------------------------------------
# A full disk
# ---------------------------------------------------------------------------

# The child ignores SIGXFSZ (so that writes fail with EFBIG instead of
# killing it) and limits its own file size, then runs the command line (a
# preexec_fn would fork the multithreaded test process).
_LIMITED = ("import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), resource.RLIM_INFINITY)); "
            "import jaxgran.cli; sys.exit(jaxgran.cli.main(sys.argv[2:]))")


# A writer that appends chunks (signals, snapshot, checkpoint, as api.run
# does) under a file-size limit until a write fails; it prints how far it got.
_APPENDER = textwrap.dedent("""
    import json, resource, signal, sys, types
    import numpy as np
    import jaxgran.io.hdf5 as jio
    import jaxgran.engine.system as S
    spec = S.make_spec("small", [])
    path, limit, names = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
    w = jio.H5Writer(path, [spec], [0], batched=False)
    # A state that grows by 64 KB a chunk (as when neighbour slots grow):
    # under some limits the checkpoint fails before the file.
    state = types.SimpleNamespace(pos=np.zeros((200, 2)))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    done, n = 0, 60
    try:
        for i in range(n):
            w.append_signals("signals", {k: np.full(20, i, np.float32) for k in names})
            w.append_frame(dict(time=np.float64(i), pos=np.full((200, 2), i, np.float64),
                                vel=np.full((200, 2), -i, np.float64)))
            state.hist = np.zeros((200, 40 * (i + 1)))
            jio.save_checkpoint(jio.checkpoint_path(path), state, dict(
                done=dict(warmup=0, signals=20 * (i + 1)), n_warm=0, n_main=20 * n, chunk=20))
            done = i + 1
        failed = ""
    except jio.OutputWriteError as e:
        failed = str(e)
    w.close()
    print(json.dumps(dict(done=done, failed=failed)))
""")


def test_writer_keeps_the_file_readable_when_the_disk_fills(tmp_path):
    """The limit falls at every stage of an append (first datasets, B-tree
    splits, snapshots, the checkpoint): the write fails with one line saying
    what the checkpoint holds, the file stays readable, and cut back to the
    checkpoint (as --resume does) it holds exactly the checkpointed chunks.
    (Without the reservation, HDF5 2.0 left "truncated file" or "addr
    overflow" files at most of these limits.)"""
    stages = set()
    for limit in [30_011, 200_003, 330_001, 352_003, 377_777, 390_001, 402_007, 420_011,
                  520_001, 800_011]:
        path = tmp_path / f"l{limit}.h5"
        r = subprocess.run([sys.executable, "-c", _APPENDER, str(path), str(limit),
                            json.dumps(SIGNALS)], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-3000:]
        assert r.stderr.strip() == "", r.stderr[-3000:]          # no HDF5 error stack
        res = json.loads(r.stdout.strip().splitlines()[-1])
        msg = res["failed"]
        assert msg and "\n" not in msg and "full" in msg, res
        ckpt = jio.checkpoint_path(path)
        if res["done"] == 0:
            assert "rerun the same command with --overwrite" in msg and not ckpt.exists()
            n = 0
        else:
            _, meta = jio.load_checkpoint(ckpt)
            n = meta["done"]["signals"] // 20
            assert n == res["done"]
            assert f"holds 0/0 warm-up and {20 * n}/1200 recorded records" in msg
            assert "--resume" in msg
        assert not (tmp_path / f"l{limit}.h5.ckpt.tmp.npz").exists()
        stages.add(("checkpoint" if "ckpt.npz" in msg.split(";")[0] else "file", n > 0))
        data = jio.read(path)                      # opens: metadata intact
        w = _writer(path, resume=True)
        w.truncate(dict(signals=20 * n, snapshots=n))
        w.close()
        data = jio.read(path)
        if n:
            for k in SIGNALS:
                assert np.array_equal(data["signals"][k], np.repeat(np.arange(n), 20)), k
            assert np.array_equal(data["snapshots"]["pos"][:, 0, 0], np.arange(n))
            assert np.array_equal(data["snapshots"]["vel"][:, 0, 0], -np.arange(n))
        else:
            assert all(v.shape[0] <= 20 for v in data.get("signals", {}).values())
    assert stages == {("file", False), ("file", True), ("checkpoint", True)}, stages


def test_creation_on_a_full_disk_leaves_no_file(tmp_path):
    """The new file is built in memory and written in one go: a limit below
    its size fails in a plain write, with one line and no half-made file."""
    path = tmp_path / "run.h5"
    code = ("import json, resource, signal, sys; import jaxgran.io.hdf5 as jio, jaxgran.engine.system as S; "
            "signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (5003, resource.RLIM_INFINITY)); "
            "jio.H5Writer(sys.argv[1], [S.make_spec('small', [])], [0], batched=False)")
    r = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("jaxgran.io.hdf5.OutputWriteError: cannot write ") and "full" in last, r.stderr
    assert "--overwrite" in last and "HDF5" not in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_full_disk_stops_the_run_and_resume_completes(tmp_path):
    """A run under a file-size limit stops with exit 4 and one line (what its
    checkpoint holds, free space, --resume); rerun without the limit with
    --resume, it ends with the signals and snapshots of an uninterrupted run."""
    every = 400 * S.make_spec("small", [("K", 0.0)])["dt"]        # a frame every chunk
    args = ["run", "--preset", "small", "--set", "K=0", "--duration", "0.1", "--warmup", "0",
            "--chunk-steps", "400", "--save-every", repr(every), "--quiet"]
    argv = [sys.executable, "-m", "jaxgran.cli"] + args
    ref, out = tmp_path / "ref.h5", tmp_path / "run.h5"
    r = subprocess.run(argv + ["--out", str(ref)], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    # Below the finished file's size, above its first append's reservation.
    limit = int(0.75 * os.path.getsize(ref))
    assert limit > 350_000
    r = subprocess.run([sys.executable, "-c", _LIMITED, str(limit)] + args + ["--out", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 4, (r.returncode, r.stderr[-3000:])
    line = one_line(r.stderr)
    assert line.startswith("jaxgran: run stopped: cannot write ") and str(out) in line, line
    assert "full" in line and "free space" in line and "--resume" in line
    st, meta = jio.load_checkpoint(jio.checkpoint_path(out))
    assert 0 < meta["done"]["signals"] < meta["n_main"]
    assert f"{meta['done']['signals']}/{meta['n_main']} recorded records" in line
    with h5py.File(out, "r") as f:
        assert not f.attrs["complete"]
        assert f["signals/time"].shape[0] >= meta["done"]["signals"]
    r = subprocess.run(argv + ["--out", str(out), "--resume"], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    a, b = jio.read(ref), jio.read(out)
    assert b["attrs"]["complete"] and not jio.checkpoint_path(out).exists()
    assert set(a["signals"]) == set(b["signals"]) == set(SIGNALS)
    for k in SIGNALS:
        assert np.array_equal(a["signals"][k], b["signals"][k]), k
    for k in a["snapshots"]:
        assert np.array_equal(a["snapshots"][k], b["snapshots"][k], equal_nan=True), k
    for k in a["final_state"]:
        assert np.array_equal(a["final_state"][k], b["final_state"][k]), k
