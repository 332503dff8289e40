"""The ``jaxgran`` program: parse, run one command, turn what goes wrong
into one line and an exit status.

A command is the module ``jaxgran.cli.<command>`` with a ``command(args)
-> int``; it is imported only when it runs, so that ``jaxgran --help`` (and
a bad option) load neither JAX nor any of the package's layers. (Not named
``main``: the function ``jaxgran.cli.main`` would shadow the module.)

Exit statuses: 0 done; 2 bad input (ParameterError, an output that exists
or cannot be written, a missing file), one line, no traceback; 3 a run
stopped by a check, or a calibration that went wrong; 4 an output that
could not be written mid-run (a full disk); 128 + signal after SIGTERM or
a signal the driver stopped on; 130 after Ctrl-C.
"""

from __future__ import annotations

import importlib
import os
import re
import signal
import sys
import threading
from pathlib import Path

from jaxgran.cli.parser import build_parser

COMMANDS = ("run", "sweep", "analyze", "show", "animate", "export", "calibrate", "reproduce",
            "presets", "diagnose")


def main(argv=None):
    """The ``jaxgran`` command: returns its exit status (0 done, 2 bad input in one line, 3
    a run stopped by a check, 130 after Ctrl-C; SIGTERM exits 143)."""
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.cmd is None:
        ap.print_help()
        return 2
    if hasattr(args, "process_id") and os.environ.get(_SUPERVISED) != "1":
        from jaxgran.engine.runtime import process_settings
        try:
            settings = process_settings(coordinator=args.coordinator,
                                        num_processes=args.num_processes,
                                        process_id=args.process_id)
        except ValueError as e:             # ParameterError: bad input, one line
            print(f"jaxgran: error: {e}", file=sys.stderr)
            return 2
        if settings is not None and settings.get("num_processes", 2) > 1:
            return _supervise(sys.argv[1:] if argv is None else list(argv), settings)
    status = _command(args)
    if status != 0 and hasattr(args, "process_id"):
        from jaxgran.engine.runtime import in_job, quit_job
        if in_job():
            # JAX's exit would wait at its shutdown barrier for peers that
            # are stopping too, then abort with a stack trace.
            quit_job(status)
    return status


# Set in the environment of the process that does a job's work under the
# supervisor below.
_SUPERVISED = "JAXGRAN_SUPERVISED"
# The first line of a C++ check failure (glog/absl: "F1225 14:23:57.298880
# 24056 client.h:80] ..."): what JAX's coordination agent prints before it
# aborts the process when the job lost a peer.
_FATAL = re.compile(r"^F\d{4} \d\d:\d\d:\d\d\.\d+ +\d+ [^\]]+\] ")
_OURS = "jaxgran: process "


def _supervise(argv, settings) -> int:
    """Run this command of a multi-process job in a child process and pass
    its output through, so that the job's end on a lost process is one
    line: when JAX's coordination agent aborts the child (the job lost a
    peer: its heartbeats stopped, or the coordinator went away), its check
    failure and stack trace are replaced by jaxgran's line, and the status
    is 3; any other C++ check failure passes through as it is. The child
    runs in its own session, so that SIGINT (Ctrl-C), SIGTERM (a scheduler's
    end of job) and SIGHUP reach it once, through this process."""
    import subprocess
    env = dict(os.environ, **{_SUPERVISED: "1"})
    child = subprocess.Popen([sys.executable, "-m", "jaxgran.cli", *argv], env=env,
                             stderr=subprocess.PIPE, preexec_fn=_die_with_parent,
                             start_new_session=True)
    old = {sig: signal.signal(sig, lambda s, f: child.send_signal(s))
           for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)}
    out = getattr(sys.stderr, "buffer", None)
    fatal, said, held = None, False, b""
    try:
        # Bytes as they come: a progress bar's "\r" updates pass through at
        # once. Only the text after the last line break or "\r" is held
        # back while it may be the start of a check failure (it begins
        # with F).
        while True:
            chunk = os.read(child.stderr.fileno(), 65536)
            if not chunk:
                break
            if fatal is not None:
                fatal += chunk
                continue
            held += chunk
            cut = max(held.rfind(b"\n"), held.rfind(b"\r")) + 1
            done, rest = held[:cut], held[cut:]
            for seg in re.split(rb"(?<=[\r\n])", done):
                text = seg.decode("utf-8", "replace")
                if fatal is None and _FATAL.match(text):
                    fatal = seg
                elif fatal is not None:
                    fatal += seg
                else:
                    said |= text.lstrip().startswith(_OURS)
                    _write(out, seg)
            if fatal is None and rest and not rest.startswith(b"F"):
                _write(out, rest)
                rest = b""
            held = rest if fatal is None else b""
            if fatal is not None and rest:
                fatal += rest
        if fatal is None and held:
            _write(out, held)
        rc = child.wait()
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    text = (fatal or b"").decode("utf-8", "replace")
    from jaxgran.engine.runtime import LOST_PEER_STATUS, RESUME_HINT
    if rc < 0 and fatal is not None and _LOST.search(text):
        if not said:
            why = text.split("absl::Status: ", 1)[-1].split(". ")[0].strip().splitlines()[0]
            who = settings.get("process_id", os.environ.get("SLURM_PROCID", "?"))
            n = settings.get("num_processes", os.environ.get("SLURM_STEP_NUM_TASKS", "?"))
            print(f"\n{_OURS}{who} of {n}: the job lost a process (JAX's coordination "
                  f"service: {why[:200]}); stopping; {RESUME_HINT}", file=sys.stderr)
        return LOST_PEER_STATUS
    if fatal is not None:
        _write(out, fatal)                 # not the job's loss: as it came
    return 128 - rc if rc < 0 else rc


# What marks a check failure as the coordination agent's on a lost peer.
_LOST = re.compile(r"distributed service|coordination service|heartbeat|[Bb]arrier")


def _write(out, data: bytes):
    try:
        if out is not None:
            out.write(data)
            out.flush()
        else:
            sys.stderr.write(data.decode("utf-8", "replace"))
            sys.stderr.flush()
    except (OSError, ValueError):
        pass


def _die_with_parent():
    # Linux: the child is killed when its supervisor is (a kill of the
    # process that the scheduler or the user sees stops the work too).
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _command(args) -> int:
    # Past the parser: the package, JAX with it, is needed from here on.
    from jaxgran.engine.batching import batch_mode
    from jaxgran.engine.runner import RunInterrupted, SimulationError
    from jaxgran.engine.runtime import ensure_configured
    from jaxgran.io.hdf5 import OutputExistsError, OutputWriteError
    from jaxgran.model.params import ParameterError
    installed, old_term = False, None
    if threading.current_thread() is threading.main_thread():
        old_term, installed = signal.signal(signal.SIGTERM, _terminate_now(args)), True
    try:
        ensure_configured()  # devices and compilation cache (jaxgran.engine.runtime)
        if hasattr(args, "process_id"):
            _join_job(args)  # before anything starts JAX's backends
        batch_mode()        # a bad JAXGRAN_BATCH is refused before any work
        status = importlib.import_module(f"jaxgran.cli.{args.cmd}").command(args)
        if hasattr(args, "process_id"):
            from jaxgran.engine.runtime import leave_job
            leave_job(ok=status == 0)
        return status
    except (ParameterError, OutputExistsError, FileNotFoundError) as e:
        print(f"jaxgran: error: {e}", file=sys.stderr)
        return 2
    except SimulationError as e:
        print(f"\njaxgran: run stopped: {e}", file=sys.stderr)
        return 3
    except OutputWriteError as e:
        print(f"\njaxgran: run stopped: {e}", file=sys.stderr)
        return 4
    except RunInterrupted as e:
        print(f"\njaxgran: {e}", file=sys.stderr)
        return 128 + int(e.signum)
    except RuntimeError as e:
        lost = _lost_peer(args, e)
        if lost is not None:
            return lost
        # Only a calibration command gets here with one: its module is loaded.
        from jaxgran.calibration.history import CalibrationError
        if not isinstance(e, CalibrationError):
            raise
        print(f"\njaxgran: calibration stopped: {e}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"\njaxgran: interrupted (SIGINT){_resume_hint(args)}", file=sys.stderr)
        return 130
    except Exception as e:
        lost = _lost_peer(args, e)
        if lost is None:
            raise
        return lost
    finally:
        if hasattr(args, "process_id"):
            from jaxgran.engine.runtime import leave_job
            leave_job(ok=False)     # (after a success: already left)
        if installed:   # (None: a handler not set from Python; the default stands in)
            signal.signal(signal.SIGTERM, signal.SIG_DFL if old_term is None else old_term)


def _lost_peer(args, e) -> int | None:
    """In a multi-process job, a collective that lost its peer (Gloo's
    "connection reset", JAX's JaxRuntimeError or a ValueError) is the job's
    end, not a bug: one line, status 3. Any other error of a job: its
    traceback, status 1 (the job must not wait at JAX's shutdown barrier
    for it). None outside a job."""
    from jaxgran.engine.runtime import LOST_PEER_STATUS, in_job, lost_peer_message
    if not (hasattr(args, "process_id") and in_job()):
        return None
    msg = lost_peer_message(e)
    if msg is None:
        import traceback
        traceback.print_exc()
        return 1
    print(f"\njaxgran: {msg}", file=sys.stderr)
    return LOST_PEER_STATUS


def _join_job(args):
    """Join the multi-process job that the options, the environment or SLURM
    describe (jaxgran.engine.runtime.start_processes). Only process 0 prints
    its progress and results and writes the files; the others' errors still
    reach their stderr."""
    from jaxgran.engine.runtime import process_settings, start_processes
    index, _ = start_processes(process_settings(
        coordinator=args.coordinator, num_processes=args.num_processes,
        process_id=args.process_id))
    if index != 0:
        args.quiet = True
        sys.stdout = open(os.devnull, "w")


def _terminate_now(args):
    """The SIGTERM handler where runner.StopSignals is not in charge
    (start-up, settling, compiling, a run without an output file, the final
    write): one line, then exit 143 at once. An exception raised from a
    handler can be swallowed (Python drops one raised inside a garbage-
    collection callback), and SIGTERM's default is to end the process
    anyway; what a run has written survives this as it survives kill -9
    (docs/output.md)."""
    def handler(signum, frame):
        try:
            sys.stdout.flush()
        except Exception:
            pass
        try:
            sys.stderr.write(f"\njaxgran: SIGTERM received{_resume_hint(args)}\n")
            sys.stderr.flush()
        finally:
            os._exit(128 + signum)
    return handler


def _resume_hint(args) -> str:
    """How to go on after a signal: for run and sweep, --resume only where a
    checkpoint exists (a sweep of several batches keeps its checkpoints and
    finished batches in OUT.parts/)."""
    out = getattr(args, "out", None)
    if args.cmd == "reproduce":
        return "; rerun with --resume to continue"
    if args.cmd not in ("run", "sweep") or not out:
        return ""
    from jaxgran.io.hdf5 import checkpoint_path
    parts = Path(str(out) + ".parts")
    if checkpoint_path(out).exists() or (parts.is_dir() and any(parts.iterdir())):
        return "; rerun the same command with --resume to continue"
    again = " with --overwrite" if Path(out).exists() else ""
    return f"; nothing was checkpointed yet: rerun the same command{again}"
