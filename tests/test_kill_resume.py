"""kill -9 of a real ``jaxgran run`` process, inside HDF5 appends and
checkpoint writes and at a wall-clock time, then resumed: the file equals the
uninterrupted run's exactly (issue 15).

The kill points inside writes come from the test hook of jaxgran/io/hdf5.py
(``JAXGRAN_FAULT``); the driving code is benchmarks/fault_injection.py (its
--quick chain), whose long version draws many random kills.
"""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

import jaxgran.io.hdf5 as jio

_spec = importlib.util.spec_from_file_location(
    "fault_injection", Path(__file__).resolve().parents[1] / "benchmarks" / "fault_injection.py")
FI = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(FI)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    ref, _ = FI.reference(tmp_path_factory.mktemp("ref"))
    assert ref["@complete"]
    n_sig, n_warm = ref["signals/time"].shape[-1], ref["warmup/time"].shape[-1]
    # The plan QUICK_CHAIN is written for: 2 warm-up and 3 recorded chunks of 20.
    assert (n_warm, n_sig, ref["snapshots/time"].shape[-1]) == (40, 60, 3)
    return ref


def test_kills_inside_writes_then_resume_equal_uninterrupted(reference, tmp_path):
    log = FI.chain(tmp_path)
    # Every process with a fault point died of SIGKILL at it (the hook
    # fired), the last one completed.
    killed = [e for e in log if e["rc"] == -9]
    assert [e["fault"] for e in killed] == FI.QUICK_CHAIN[:-1], log
    assert log[-1]["rc"] == 0, log
    # The kill before the first checkpoint: --resume says so in one line
    # (exit 2) and names --overwrite.
    assert log[1]["flag"] == "--resume" and log[1]["rc"] == 2, log
    assert "no checkpoint" in log[1]["last"] and "--overwrite" in log[1]["last"], log
    assert FI.differences(reference, tmp_path / "chain.h5") == []
    assert not jio.checkpoint_path(tmp_path / "chain.h5").exists()


def test_kill_at_a_wall_clock_time_then_resume(reference, tmp_path):
    """SIGKILL from outside once the first checkpoint exists (between or
    inside writes: wherever the run is)."""
    import time
    out = tmp_path / "timed.h5"
    ckpt = jio.checkpoint_path(out)
    p = subprocess.Popen(FI._argv(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         env=FI._env(), cwd=tmp_path)
    t0 = time.time()
    while not ckpt.exists() and p.poll() is None and time.time() - t0 < FI.TIMEOUT:
        time.sleep(0.01)
    p.kill()
    p.communicate(timeout=FI.TIMEOUT)
    assert p.returncode == -9, "the run ended before it could be killed"
    steps = FI.go_on(out)
    assert steps[-1][1] == 0, steps
    assert FI.differences(reference, out) == []


def test_fault_hook_is_inert_without_the_variable(monkeypatch):
    monkeypatch.delenv("JAXGRAN_FAULT", raising=False)
    jio._fault("append")                       # returns: no variable set
    monkeypatch.setenv("JAXGRAN_FAULT", "checkpoint:2")
    jio._fault("append")                       # another point: returns
    assert "append" not in jio._fault_counts


def test_fault_injection_bad_kills_is_one_line(tmp_path):
    """benchmarks/fault_injection.py --kills -1: one line, exit 2, before any run."""
    r = subprocess.run([sys.executable, str(Path(FI.__file__)), "--kills", "-1",
                        "--json", str(tmp_path / "x.json")], capture_output=True, text=True,
                       timeout=FI.TIMEOUT, env=FI._env())
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "fault_injection.py: error: --kills must be >= 0, got -1"], r.stderr
    assert not (tmp_path / "x.json").exists()
