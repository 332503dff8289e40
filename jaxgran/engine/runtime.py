"""Process-wide settings: CPU devices, the persistent compilation cache,
XLA's C++ log level. Importing jaxgran changes none of them.

``configure(...)`` applies them; ``ensure_configured()`` applies the
defaults once, at the first system jaxgran builds (``build_system``,
``build_batch``) and when the command line starts, unless ``configure`` was
called before or ``JAXGRAN_AUTO_CONFIGURE=0``. What each does:

* ``cpu_devices``: one XLA CPU device per core (``jax_num_cpu_devices``),
  so that a batch is sharded over the cores (batching.batch_sharding); a
  batch of 16 paper-720 systems ran 1.33x faster over 2 devices than on one
  (docs/performance.md). Default: ``JAXGRAN_CPU_DEVICES``, else the cores
  this process may use. Only possible before JAX's backends start: once any
  JAX computation has run, the process keeps JAX's choice (reported as
  ``None``).
* ``cache``: the persistent compilation cache, so that a second run of the
  same shapes does not recompile (docs/performance.md, section 5), in one
  folder per host kind under ``JAXGRAN_XLA_CACHE_DIR`` (default
  ``~/.cache/jaxgran/xla``), named by :func:`host_key` (jaxlib version,
  machine, a hash of the CPU's feature flags): a home folder shared across a
  cluster never serves an executable compiled for another CPU. Default on;
  ``JAXGRAN_XLA_CACHE=0`` turns it off. An unreadable entry is deleted when
  read (JAX would recompile it at every run otherwise).
* XLA's C++ log: jaxlib 0.10 logs an ERROR line for every executable it
  loads from the cache ("Target machine feature +prefer-no-gather is not
  supported": a tuning flag, not an instruction set), and reads its level,
  ``TF_CPP_MIN_LOG_LEVEL``, only when it loads. :func:`before_jax` sets it
  to 3 at jaxgran's first use if JAX is not loaded yet and the user has
  not set it. Where JAX was loaded first with the default level, the
  automatic configuration leaves the cache off (each run compiles again,
  quietly); ``configure(cache=True)`` turns it on all the same, and
  ``TF_CPP_MIN_LOG_LEVEL=3`` in the environment before Python starts keeps
  it quiet. Importing a submodule directly (``import jaxgran.engine.api``) loads
  JAX without this first step: import ``jaxgran`` and use its attributes
  (``jaxgran.viz.plot``), or set the variable.

Precision is not process-wide by choice, but JAX makes it so: a float64
system turns on ``jax_enable_x64`` for the whole process (JAX has no
per-array switch; ``jax.enable_x64`` is a context that would have to wrap
every later call), so float32 systems built afterwards in the same process
still compute in float32 (their arrays are float32) while new arrays
default to 64-bit.
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys

_state = {"configured": None}


def before_jax():
    """What must come before JAX loads, at jaxgran's first use (the first
    attribute of the package, the command line): XLA's C++ log at errors
    off (``TF_CPP_MIN_LOG_LEVEL=3``), which jaxlib reads only when it loads,
    so that executables loaded from the compilation cache do not each log a
    harmless ERROR line (module docstring). Nothing when JAX is loaded
    already, when the user set the level, or with
    ``JAXGRAN_AUTO_CONFIGURE=0``."""
    if ("jax" in sys.modules or "TF_CPP_MIN_LOG_LEVEL" in os.environ
            or os.environ.get("JAXGRAN_AUTO_CONFIGURE", "1") == "0"):
        return
    os.environ["TF_CPP_MIN_LOG_LEVEL"] = "3"


def host_key() -> str:
    """The folder name of this host's executables: jaxlib's version, the
    machine and a hash of the CPU's feature flags. XLA compiles for the host
    CPU, and JAX's cache key holds neither the CPU nor its features, so an
    executable from a host with more instruction sets could be loaded and
    die of SIGILL."""
    flags = ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                # x86: "flags"; arm64: "Features"
                if line.split(":")[0].strip() in ("flags", "Features"):
                    flags = " ".join(sorted(line.split(":", 1)[1].split()))
                    break
    except OSError:
        pass
    flags = flags or platform.processor()
    digest = hashlib.sha256(flags.encode()).hexdigest()[:12]
    import jaxlib
    return f"jaxlib-{jaxlib.__version__}-{platform.machine()}-{digest}"


def default_cpu_devices() -> int:
    """JAXGRAN_CPU_DEVICES, default: the cores this process may use."""
    raw = os.environ.get("JAXGRAN_CPU_DEVICES", "")
    if raw:
        try:
            k = int(raw)
        except ValueError:
            k = 0
        if k < 1:
            from jaxgran.model.params import ParameterError
            raise ParameterError(f"JAXGRAN_CPU_DEVICES must be an integer >= 1, got {raw!r}")
        return k
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _backends_started() -> bool:
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # a jax without these internals
        return True


def _entry_digest(cache_key: str, data: bytes) -> str:
    """SHA-256 of a cache entry's key and bytes: an entry moved under another
    key, its stamp with it, does not match either."""
    return hashlib.sha256(cache_key.encode() + b"\0" + data).hexdigest()


def _evict_unreadable_entries():
    """Guard the persistent cache's reads (installed once, by configure):

    * an entry that cannot be read (truncated by a kill during its write,
      damaged) is deleted when read. JAX warns and recompiles, but never
      replaces it (its LRUCache.put skips a key already on disk): without
      this every later run would recompile it again;
    * a foreign entry -- readable, but not what jaxgran wrote under that key
      (copied from another cache, put under the wrong name) -- would be
      deserialized and run as if it were the program asked for: a crash or
      a wrong result. Each entry jaxgran writes gets a ``KEY-jaxgran``
      file beside it with the SHA-256 of its key and bytes; an entry that
      does not match it (or that has none) is deleted before JAX reads it,
      which costs a recompile (also when another process is still writing
      it: JAX writes entries in place).
    """
    from jax._src import compilation_cache as _cc
    get, put = _cc.get_executable_and_time, _cc.put_executable_and_time
    if getattr(get, "_jaxgran", False):
        return

    def entry_paths(backend, cache_key):
        cache = _cc._get_cache(backend)
        folder = getattr(cache, "path", None) or getattr(cache, "_path", None)
        if folder is None:
            return None, None, None
        folder = str(folder)
        return (os.path.join(folder, f"{cache_key}-cache"),
                os.path.join(folder, f"{cache_key}-jaxgran"),
                os.path.join(folder, f"{cache_key}-atime"))

    def evict(paths):
        for path in paths:
            try:
                os.unlink(path)
            except OSError:
                pass

    def get_or_evict(cache_key, compile_options, backend, *args, **kw):
        entry, stamp, atime = entry_paths(backend, cache_key)
        if entry is not None and os.path.exists(entry):
            try:
                with open(entry, "rb") as fh:
                    data = fh.read()
                with open(stamp) as fh:
                    known = fh.read().strip()
            except OSError:
                known, data = None, b""
            if known != _entry_digest(cache_key, data):
                evict((entry, stamp, atime))
                return None, None          # a miss: JAX compiles and writes it
        try:
            return get(cache_key, compile_options, backend, *args, **kw)
        except Exception:
            if entry is not None:
                evict((entry, stamp, atime))
            raise                  # JAX warns and recompiles

    def put_and_stamp(cache_key, module_name, executable, backend, *args, **kw):
        put(cache_key, module_name, executable, backend, *args, **kw)
        entry, stamp, _ = entry_paths(backend, cache_key)
        try:
            with open(entry, "rb") as fh:
                digest = _entry_digest(cache_key, fh.read())
            tmp = f"{stamp}.{os.getpid()}.tmp"
            with open(tmp, "w") as fh:
                fh.write(digest)
            os.replace(tmp, stamp)
        except (OSError, TypeError):       # not written (too small, another process)
            pass
    get_or_evict._jaxgran = True
    _cc.get_executable_and_time = get_or_evict
    _cc.put_executable_and_time = put_and_stamp


def configure(*, cpu_devices: int | None = None, cache: bool | None = None,
              cache_dir: str | None = None) -> dict:
    """Apply the process-wide settings (module docstring); arguments left
    None take their defaults. Returns what was applied: ``cpu_devices``
    (None: JAX's backends had started, its own count kept) and
    ``cache_dir`` (None: no persistent cache)."""
    before_jax()
    import jax
    done = {}
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        done["cpu_devices"] = None            # the user's XLA flag decides
    elif _backends_started():
        done["cpu_devices"] = None
    else:
        k = default_cpu_devices() if cpu_devices is None else int(cpu_devices)
        if k < 1:
            from jaxgran.model.params import ParameterError
            raise ParameterError(f"cpu_devices must be >= 1, got {k}")
        jax.config.update("jax_num_cpu_devices", k)
        done["cpu_devices"] = k
    if cache is None:
        # Off by default where every executable loaded from it would log an
        # ERROR line: JAX loaded before jaxgran, with XLA's log at its default.
        cache = os.environ.get("JAXGRAN_XLA_CACHE", "1") != "0" and \
            os.environ.get("TF_CPP_MIN_LOG_LEVEL", "0") in ("2", "3")
    done["cache_dir"] = None
    if cache:
        root = cache_dir or os.environ.get(
            "JAXGRAN_XLA_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "jaxgran",
                                                  "xla"))
        folder = os.path.join(root, host_key())
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        try:
            _evict_unreadable_entries()
        except (ImportError, AttributeError):  # a jax without these internals: its own handling
            pass
        done["cache_dir"] = folder
    _state["configured"] = done
    return done


def ensure_configured() -> dict | None:
    """The defaults of :func:`configure`, once per process (none after an
    explicit ``configure``, or with ``JAXGRAN_AUTO_CONFIGURE=0``)."""
    if _state["configured"] is None and os.environ.get("JAXGRAN_AUTO_CONFIGURE", "1") != "0":
        configure()
    return _state["configured"]


# How long a process may stay silent before JAX's coordination service calls
# it dead and stops the job (JAX's default is 100 s): a process that dies
# takes the job down within a minute, not at the next collective's timeout.
HEARTBEAT_S = 20
# How long the processes wait for each other to join at the start.
JOIN_TIMEOUT_S = 120

_ENV = {"coordinator": "JAXGRAN_COORDINATOR", "num_processes": "JAXGRAN_NUM_PROCESSES",
        "process_id": "JAXGRAN_PROCESS_ID"}


def _slurm_tasks() -> int:
    """The task count of the SLURM job step this process runs in (``srun``), 0
    outside one."""
    try:
        return int(os.environ.get("SLURM_STEP_NUM_TASKS", "0"))
    except ValueError:
        return 0


def process_settings(*, coordinator=None, num_processes=None, process_id=None) -> dict | None:
    """The multi-process job this process belongs to, from the arguments, else
    ``JAXGRAN_COORDINATOR`` / ``JAXGRAN_NUM_PROCESSES`` / ``JAXGRAN_PROCESS_ID``,
    else a SLURM job step of several tasks (``{"slurm": True}``: JAX reads
    the rest from SLURM's environment); None for a process on its own.
    ParameterError (one line) for an incomplete or malformed set. Loads no
    JAX (the command line's supervisor calls it)."""
    def ParameterError(msg):
        from jaxgran.model.params import ParameterError as E
        return E(msg)
    given = dict(coordinator=coordinator, num_processes=num_processes, process_id=process_id)
    for k, var in _ENV.items():
        if given[k] is None and os.environ.get(var, "").strip():
            given[k] = os.environ[var].strip()
    if all(v is None for v in given.values()):
        return {"slurm": True} if _slurm_tasks() > 1 else None
    missing = [f"--{k.replace('_', '-')} ({_ENV[k]})" for k, v in given.items() if v is None]
    if missing:
        raise ParameterError("a multi-process job needs --coordinator, --num-processes and "
                             f"--process-id; missing: {', '.join(missing)}")
    host, _, port = str(given["coordinator"]).rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ParameterError(f"--coordinator must be HOST:PORT (a port 1-65535), got "
                             f"{given['coordinator']!r}")
    try:
        n, i = int(given["num_processes"]), int(given["process_id"])
    except ValueError:
        raise ParameterError("--num-processes and --process-id must be integers, got "
                             f"{given['num_processes']!r} and {given['process_id']!r}") from None
    if n < 1 or not 0 <= i < n:
        raise ParameterError(f"--num-processes must be >= 1 and --process-id in 0..N-1, got "
                             f"{n} and {i}")
    return dict(coordinator=str(given["coordinator"]), num_processes=n, process_id=i)


def start_processes(settings: dict | None) -> tuple[int, int]:
    """Join the multi-process job of :func:`process_settings` (JAX's runtime,
    ``jax.distributed.initialize``; Gloo for the CPU collectives) before any
    JAX computation. Returns ``(process index, process count)``; ``(0, 1)``
    for None or a job of one process."""
    if settings is None or settings.get("num_processes") == 1:
        return 0, 1
    before_jax()
    import jax
    from jaxgran.model.params import ParameterError
    if _backends_started():
        raise ParameterError("a multi-process job must be joined before any JAX computation "
                             "in this process")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    # JAX's preemption notifier would take SIGTERM from Python's handler:
    # jaxgran's own handling (checkpoint, then stop: runner.StopSignals) is
    # what a scheduler's end of job must reach.
    jax.config.update("jax_enable_preemption_service", False)
    kw = {} if settings.get("slurm") else dict(
        coordinator_address=settings["coordinator"], num_processes=settings["num_processes"],
        process_id=settings["process_id"])
    try:
        jax.distributed.initialize(**kw, initialization_timeout=JOIN_TIMEOUT_S,
                                   heartbeat_timeout_seconds=HEARTBEAT_S)
    except Exception as e:  # JAX raises a RuntimeError (XlaRuntimeError) with a C++ status
        where = "SLURM's job step" if settings.get("slurm") else settings["coordinator"]
        raise ParameterError(f"could not join the job at {where} within {JOIN_TIMEOUT_S} s: "
                             f"{_first_line(e)}") from None
    index, count = jax.process_index(), jax.process_count()
    if count > 1:
        _watch_peers(index, count)
    return index, count


def _first_line(e) -> str:
    text = str(e).strip()
    return (text.splitlines()[0] if text else type(e).__name__)[:300]


# The peers' watch: every process writes a beat to the job's key-value store
# (JAX's coordination service) every WATCH_S and reads the others'; a peer
# whose beat has not moved for SILENT_S, or a store that no longer answers
# (process 0, which hosts it, is gone), stops this process with one line
# and exit status 3. SILENT_S is below HEARTBEAT_S, so the line comes before
# JAX's own abort (a C++ check failure and a stack trace), within a minute.
WATCH_S = 1.0
SILENT_S = 10.0
LOST_PEER_STATUS = 3
_watch: dict = {}


RESUME_HINT = ("what was written so far is kept (the output and its checkpoint agree); run "
               "the same command again with --resume")


def in_job() -> bool:
    """True in a process of a multi-process job (start_processes)."""
    return _watch.get("done") is not None


def lost_peer_message(e) -> str | None:
    """The one line for an error raised by a collective whose peer is gone
    (Gloo's read error or connection reset, the coordination service
    unavailable); None for any other error."""
    text = str(e)
    if not any(s in text for s in ("Gloo", "Connection reset", "UNAVAILABLE",
                                   "heartbeat timeout", "Connection refused")):
        return None
    import jax
    return (f"process {jax.process_index()} of {jax.process_count()}: another process of the "
            f"job is gone ({_first_line(e)}); stopping the job; {RESUME_HINT}")


def quit_job(status: int):
    """Leave a multi-process job that failed at once, with exit ``status``:
    its streams flushed, not in the middle of a file's write
    (io.host.WRITING), and without JAX's shutdown barrier (it would wait
    for the peers, which stop too, and then abort with a stack trace)."""
    import io as _io
    from jaxgran.io.host import WRITING
    WRITING.acquire(timeout=2 * SILENT_S)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, _io.UnsupportedOperation):
            pass
    os._exit(status)


def _stop_job(message: str):
    """Print ``message`` as the job's one line and leave at once (other
    threads are blocked in a collective that will never finish)."""
    try:
        sys.stderr.write(f"\njaxgran: {message}\n")
    except (OSError, ValueError):
        pass
    quit_job(LOST_PEER_STATUS)


def _watch_peers(index: int, count: int):
    import threading
    import time
    from jax._src import distributed
    client = distributed.global_state.client
    stop = threading.Event()
    prefix = "jaxgran/beat/"
    hint = RESUME_HINT

    def loop():
        beats, moved, n = {}, {}, 0
        while not stop.wait(WATCH_S):
            n += 1
            try:
                client.key_value_set(f"{prefix}{index}", str(n), allow_overwrite=True)
                seen = {k.rsplit("/", 1)[-1]: v for k, v in client.key_value_dir_get(prefix)}
            except Exception as e:
                if stop.is_set():
                    return
                _stop_job(f"process {index} of {count}: the job's coordinator (process 0) no "
                          f"longer answers ({_first_line(e)}); stopping; {hint}")
            now = time.monotonic()
            for j in range(count):
                v = seen.get(str(j))
                if j == index or v == "done":
                    continue
                if v == "failed" and not stop.is_set():
                    _stop_job(f"process {index} of {count}: process {j} stopped with an error "
                              f"(its own stderr says which); stopping the job; {hint}")
                if v != beats.get(j, "unset"):
                    beats[j], moved[j] = v, now
                elif now - moved[j] > SILENT_S and not stop.is_set():
                    _stop_job(f"process {index} of {count}: process {j} has not answered for "
                              f"{SILENT_S:g} s (killed, crashed or its host lost); stopping "
                              f"the job; {hint}")

    def done(ok: bool = True):
        # This process's work is over: its peers must not take the silence
        # of its exit for a loss (ok), or must stop too (it failed). The
        # watch ends first, so that no beat in flight lands after the word.
        if not stop.is_set():
            stop.set()
            if watcher.is_alive() and watcher is not threading.current_thread():
                watcher.join(timeout=5 * WATCH_S)
            try:
                client.key_value_set(f"{prefix}{index}", "done" if ok else "failed",
                                     allow_overwrite=True)
            except Exception:
                pass
    import atexit
    atexit.register(done)
    _watch["done"] = done
    watcher = threading.Thread(target=loop, name="jaxgran-peers", daemon=True)
    watcher.start()


def leave_job(ok: bool = True):
    """This process's work in the job is over: its peers stop watching it
    (``ok``), or stop the job with one line (it failed). Nothing outside a
    multi-process job."""
    done = _watch.get("done")
    if done is not None:
        done(ok)
