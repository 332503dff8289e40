"""Sweeps over JAX's multi-process runtime (jax.distributed) from the command
line (docs/scaling.md): local processes of one CPU device each, started as a
cluster starts them (--coordinator, --num-processes, --process-id). The file
a job writes equals the one-process file bit for bit (its batch padded to the
job's devices); a killed process stops the job with one line, and --resume
completes it. Gloo carries the host gathers (io.host.to_host)."""

import os
import socket
import subprocess
import sys

import numpy as np
import pytest


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


# --- the command line over several processes (issue 33) -------------------------

# Three systems: a batch that divides neither 2 nor 4 devices, so both jobs pad.
SWEEP = ["sweep", "--presets", "small", "--velocities", "8,30,120", "--warmup", "0.001",
         "--chunk-steps", "200", "--save-every", "0.01", "--quiet"]


def _h5_arrays(path):
    import h5py
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda k, v: out.__setitem__(k, v[()]) if isinstance(v, h5py.Dataset)
                     else None)
        attrs = {k: str(v) for k, v in f.attrs.items()}
    return out, attrs


def _assert_same_file(a, b):
    """Every dataset and attribute of ``a`` equals ``b``'s, bit for bit
    (NaN where NaN): signals, frames, final state, the systems table; the
    time of creation aside."""
    (A, aa), (B, ba) = _h5_arrays(a), _h5_arrays(b)
    assert sorted(A) == sorted(B)
    aa.pop("created"), ba.pop("created")          # when each file was made
    assert aa == ba
    for k in A:
        x, y = A[k], B[k]
        if np.asarray(x).dtype.kind in "fc":
            np.testing.assert_array_equal(x, y, err_msg=k)
        else:
            assert np.array_equal(x, y), k


def _job(args, n, *, env):
    port = str(_free_port())
    return [subprocess.Popen([sys.executable, "-m", "jaxgran.cli", *args, "--coordinator",
                              f"localhost:{port}", "--num-processes", str(n), "--process-id",
                              str(i)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True) for i in range(n)]


def _finish(procs, timeout=600):
    outs = [p.communicate(timeout=timeout) for p in procs]
    return [(p.returncode,) + o for p, o in zip(procs, outs)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The one-process file of the sweep (it also settles the packings into
    the test cache, which the jobs then read)."""
    env = dict(os.environ, JAXGRAN_CPU_DEVICES="1")
    out = tmp_path_factory.mktemp("one") / "one.h5"
    r = subprocess.run([sys.executable, "-m", "jaxgran.cli", *SWEEP, "--duration", "0.03",
                        "--out", str(out)], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def test_a_job_of_four_killed_then_resumed_as_two_writes_the_one_process_file(reference,
                                                                             tmp_path):
    """`jaxgran sweep` as a job of 4 processes (one CPU device each; the
    batch of 3 padded to 4, process 0 writing), one process killed
    (SIGKILL) after the first checkpoint: each of the 3 others stops within
    a minute with one line (exit 3, no traceback) and the checkpoint is
    there; the same command with --resume as a job of 2 processes (another
    padding) completes a file equal bit for bit to the one-process file of
    the whole run, and only its process 0 prints."""
    import signal
    import time
    env = dict(os.environ, JAXGRAN_CPU_DEVICES="1")
    out = tmp_path / "job.h5"
    args = [*SWEEP, "--duration", "0.03", "--out", str(out)]
    procs = _job(args, 4, env=env)
    ckpt = out.with_name(out.name + ".ckpt.npz")
    t0 = time.monotonic()
    while not ckpt.exists() and procs[0].poll() is None and time.monotonic() - t0 < 600:
        time.sleep(0.2)
    assert procs[0].poll() is None, "the job ended before it could be killed"
    procs[2].send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    res = _finish(procs, timeout=120)
    assert time.monotonic() - t_kill < 60
    for i, (rc, so, se) in enumerate(res):
        if i == 2:
            continue
        lines = [ln for ln in se.splitlines() if ln.strip()]
        assert rc == 3, (i, rc, se[-3000:])
        assert lines[-1].startswith(f"jaxgran: process {i} of 4:"), (i, se[-2000:])
        assert "--resume" in lines[-1]
        assert not any("Traceback" in ln or "Check failure" in ln for ln in lines), se[-2000:]
    assert ckpt.exists()
    res = _finish(_job([*args, "--resume"], 2, env=env))
    assert [r[0] for r in res] == [0, 0], res[0][2][-3000:] + res[1][2][-3000:]
    # Only process 0 speaks (Gloo's own connection line aside, from C++).
    said = [[ln for ln in r[1].splitlines() if not ln.startswith("[Gloo]")] for r in res]
    assert "wrote" in res[0][1] and not any(said[1:]), said
    _assert_same_file(reference, out)
