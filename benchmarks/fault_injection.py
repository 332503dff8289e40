"""kill -9 a real ``jaxgran run`` at many moments, resume it, and compare the
result with an uninterrupted run (issue 15).

Every resumed file must equal the uninterrupted one exactly (np.array_equal):
signals, warm-up, snapshots, final state, and the attributes a run writes at
its end. Two kinds of kill:

* a fault point of the test hook in jaxgran/io/hdf5.py (``JAXGRAN_FAULT``): inside
  an HDF5 append, between a checkpoint's temporary file and its rename, after
  the rename, inside the final write;
* SIGKILL from outside at a random wall-clock time of the run.

After a kill the run is continued the way its messages tell a user to: the
same command with ``--resume``, or, where no chunk was checkpointed yet (the
resume says so, exit 2), with ``--overwrite``.

    python3 benchmarks/fault_injection.py --quick          # the suite's chain
    python3 benchmarks/fault_injection.py --kills 40 --json kills.json

tests/test_kill_resume.py runs the --quick chain and one timed kill.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from jaxgran.engine.system import make_spec

REPO = Path(__file__).resolve().parents[1]

# The arguments of tests/test_cli.py's SIGTERM test (chunks of 20 records,
# K=0), with a warm-up: 2 warm-up chunks and 3 recorded chunks (39.5 and
# 59.5 records, rounded up to 40 and 60; one compilation, served by the
# persistent cache after the first run). A frame every chunk (400 steps),
# as the plan below reads.
_SPEC = make_spec("small", [("K", 0.0)])
_RECORD = _SPEC["record_every"] * _SPEC["dt"]
_EVERY = 400 * _SPEC["dt"]
RUN_ARGS = ["run", "--preset", "small", "--set", "K=0", "--duration", repr(59.5 * _RECORD),
            "--warmup", repr(39.5 * _RECORD), "--chunk-steps", "400", "--save-every", repr(_EVERY),
            "--quiet"]

# The fixed chain of --quick: each entry is one process, killed by the
# given fault point (None: runs to the end). A process resumed counts its
# fault points from its own start. Read with the plan of RUN_ARGS: appends
# w1 w2 s1 snap1 s2 snap2 s3 snap3, a checkpoint after w1, w2, s1+snap1,
# s2+snap2, s3+snap3.
QUICK_CHAIN = [
    "append:1",          # inside the first warm-up append: no checkpoint yet
    "append:4",          # inside the first snapshot append: /signals has a chunk the checkpoint lacks
    "checkpoint-tmp:1",  # first recorded chunk and its snapshot written, checkpoint not renamed
    "append:3",          # inside the second recorded chunk's append
    "checkpoint:2",      # every chunk checkpointed, the file not finished
    "finish:1",          # inside the final write
    None,
]

TIMEOUT = 600  # s per process (each takes seconds; a hang must not stall the suite)


def _env(fault=None):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("JAXGRAN_FAULT", None)
    if fault:
        env["JAXGRAN_FAULT"] = fault
    return env


def _argv(out, *flags):
    return [sys.executable, "-m", "jaxgran.cli", *RUN_ARGS, "--out", str(out), *flags]


def run_cli(out, *flags, fault=None, timeout=TIMEOUT):
    """One ``jaxgran run`` process; its CompletedProcess (returncode -9: killed)."""
    return subprocess.run(_argv(out, *flags), capture_output=True, text=True, timeout=timeout,
                          env=_env(fault), cwd=Path(out).parent)


def kill_after(out, delay, *flags, timeout=TIMEOUT):
    """Start a run and SIGKILL it ``delay`` s later (if still running).
    Returns (returncode, stderr)."""
    p = subprocess.Popen(_argv(out, *flags), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True, env=_env(), cwd=Path(out).parent)
    try:
        p.wait(timeout=delay)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGKILL)
    _, err = p.communicate(timeout=timeout)
    return p.returncode, err


def go_on(out, fault=None):
    """Continue a stopped run as its messages say: ``--resume``; where the
    resume answers that nothing was checkpointed (one line, exit 2),
    ``--overwrite``; where no file was made at all, the plain command.
    Returns (list of (flag, returncode, last line of stderr))."""
    steps = []
    if not Path(out).exists():
        r = run_cli(out, fault=fault)
        return [("", r.returncode, _last(r.stderr))]
    r = run_cli(out, "--resume", fault=fault)
    steps.append(("--resume", r.returncode, _last(r.stderr)))
    if r.returncode == 2 and "no checkpoint" in r.stderr and "--overwrite" in r.stderr:
        r = run_cli(out, "--overwrite", fault=fault)
        steps.append(("--overwrite", r.returncode, _last(r.stderr)))
    return steps


def _last(text):
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def read_result(path) -> dict:
    """Every dataset of the file and the attributes that a run writes at its
    end (not ``created``: the time the file was made)."""
    import h5py
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
        f.visititems(visit)
        for k in ("complete", "steady_json", "stopped_json", "spec_json", "n_systems"):
            out["@" + k] = f.attrs.get(k)
    return out


def differences(ref: dict, path) -> list[str]:
    """What differs between the reference (read_result) and the file at
    ``path``; empty when they are equal."""
    try:
        got = read_result(path)
    except OSError as e:
        return [f"unreadable: {' '.join(str(e).split())[:200]}"]
    diffs = [f"missing {k}" for k in ref if k not in got]
    diffs += [f"extra {k}" for k in got if k not in ref]
    for k in ref:
        if k in got:
            a, b = np.asarray(ref[k]), np.asarray(got[k])
            if a.shape != b.shape:
                diffs.append(f"{k}: shape {b.shape} != {a.shape}")
            elif not np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"):
                diffs.append(f"{k}: values differ")
    return diffs


def reference(workdir) -> tuple[dict, float]:
    """An uninterrupted run: (read_result, wall time in s)."""
    out = Path(workdir) / "reference.h5"
    t0 = time.perf_counter()
    r = run_cli(out, "--overwrite")
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"the uninterrupted run failed (exit {r.returncode}): {r.stderr[-2000:]}")
    return read_result(out), wall


def chain(workdir, faults=QUICK_CHAIN) -> list[dict]:
    """Run, killed at each fault point in turn (each kill continued as a user
    would), to the end. One record per process."""
    out = Path(workdir) / "chain.h5"
    for p in (out, Path(str(out) + ".ckpt.npz")):
        p.unlink(missing_ok=True)
    log = []
    r = run_cli(out, fault=faults[0])
    log.append(dict(fault=faults[0], flag="", rc=r.returncode, last=_last(r.stderr)))
    for fault in faults[1:]:
        for flag, rc, last in go_on(out, fault=fault):
            log.append(dict(fault=fault, flag=flag, rc=rc, last=last))
    return log


def random_kill(workdir, rng, wall, trial) -> tuple[dict, Path]:
    """One trial: a fault point drawn at random, or SIGKILL at a random time
    of the run; then continued (once more killed at random with probability
    1/3) to the end."""
    out = Path(workdir) / f"trial{trial}.h5"
    rec = dict(trial=trial)
    if rng.random() < 0.5:
        point = rng.choice(["append:%d" % rng.randint(1, 8), "checkpoint-tmp:%d" % rng.randint(1, 5),
                            "checkpoint:%d" % rng.randint(1, 5), "finish:1"])
        r = run_cli(out, fault=point)
        rec.update(kill=point, rc=r.returncode)
    else:
        delay = rng.uniform(0.3, wall)
        rc, _ = kill_after(out, delay)
        rec.update(kill=f"after {delay:.2f} s", rc=rc)
    rec["ckpt_at_kill"] = Path(str(out) + ".ckpt.npz").exists()
    steps = []
    if rng.random() < 1 / 3 and out.exists():
        delay = rng.uniform(0.3, wall)
        rc, _ = kill_after(out, delay, "--resume")
        steps.append((f"--resume killed after {delay:.2f} s", rc, ""))
    steps += go_on(out)
    rec["steps"] = steps
    rec["completed"] = steps[-1][1] == 0
    return rec, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="the fixed chain of fault points only")
    ap.add_argument("--kills", type=int, default=20, metavar="N",
                    help="random kills (fault points and wall-clock times), default 20")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default="fault_injection.json", help="outcomes, rewritten per trial")
    ap.add_argument("--workdir", default=None, help="default: a temporary folder")
    a = ap.parse_args(argv)
    if a.kills < 0:
        print(f"fault_injection.py: error: --kills must be >= 0, got {a.kills}", file=sys.stderr)
        return 2
    tmp = tempfile.TemporaryDirectory(prefix="jaxgran-faults-") if a.workdir is None else None
    workdir = Path(a.workdir or tmp.name)
    workdir.mkdir(parents=True, exist_ok=True)
    ref, wall = reference(workdir)
    report = dict(run_args=RUN_ARGS, uninterrupted_wall_s=round(wall, 2), chain=None, trials=[])

    def save():
        Path(a.json).write_text(json.dumps(report, indent=1, default=str))

    log = chain(workdir)
    diffs = differences(ref, workdir / "chain.h5")
    report["chain"] = dict(processes=log, equal=not diffs, differences=diffs)
    print(f"chain of {len(QUICK_CHAIN) - 1} fault points: "
          f"{'equal' if not diffs else 'DIFFERENT: ' + '; '.join(diffs)}", flush=True)
    save()
    bad = int(bool(diffs))
    if not a.quick:
        rng = random.Random(a.seed)
        for i in range(a.kills):
            rec, out = random_kill(workdir, rng, wall, i)
            d = differences(ref, out) if rec["completed"] else ["did not complete"]
            rec.update(equal=not d, differences=d)
            report["trials"].append(rec)
            save()
            bad += int(bool(d))
            print(f"[{i + 1}/{a.kills}] kill {rec['kill']} (exit {rec['rc']}, checkpoint "
                  f"{'yes' if rec['ckpt_at_kill'] else 'no'}) -> "
                  f"{'equal' if not d else 'DIFFERENT: ' + '; '.join(d)}", flush=True)
            out.unlink(missing_ok=True)
    print(f"{bad} run(s) differ from the uninterrupted one; outcomes in {a.json}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
