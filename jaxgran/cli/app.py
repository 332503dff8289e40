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
        batch_mode()        # a bad JAXGRAN_BATCH is refused before any work
        return importlib.import_module(f"jaxgran.cli.{args.cmd}").command(args)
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
        # Only a calibration command gets here with one: its module is loaded.
        from jaxgran.calibration.history import CalibrationError
        if not isinstance(e, CalibrationError):
            raise
        print(f"\njaxgran: calibration stopped: {e}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"\njaxgran: interrupted (SIGINT){_resume_hint(args)}", file=sys.stderr)
        return 130
    finally:
        if installed:   # (None: a handler not set from Python; the default stands in)
            signal.signal(signal.SIGTERM, signal.SIG_DFL if old_term is None else old_term)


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
