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
