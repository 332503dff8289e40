"""jaxgran: differentiable, batched 2D DEM of cohesive frictional disks in a
bladed shear cell (Olivi-Tran, Pozo, Fraysse), in JAX.

Public API (README.md, "Python API"):
    build_system, build_batch, run, Save (the save policy), load, Result, PRESETS,
    build_sweep, run_sweep (sweeps), analyze_file (spectra, profiles)
"""

__version__ = "0.1.0"

import os as _os
import sys as _sys

if "jax" not in _sys.modules and _os.environ.get("JAXGRAN_XLA_CACHE", "1") != "0":
    # jaxlib 0.10 logs an ERROR line for every executable loaded from the
    # persistent cache ("Target machine feature +prefer-no-gather is not
    # supported": a tuning flag, not an instruction set). Silence XLA's C++
    # error log unless the user chose a level.
    _os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import jax as _jax


def _cpu_device_count() -> int:
    """JAXGRAN_CPU_DEVICES, default: the cores this process may use."""
    raw = _os.environ.get("JAXGRAN_CPU_DEVICES", "")
    if raw:
        try:
            k = int(raw)
        except ValueError:
            k = 0
        if k < 1:
            raise ValueError(f"JAXGRAN_CPU_DEVICES must be an integer >= 1, got {raw!r}")
        return k
    try:
        return max(1, len(_os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, _os.cpu_count() or 1)


# One XLA CPU device per core: a batch is sharded over them
# (batching.batch_sharding), and each device runs on its own thread. XLA's CPU
# backend runs one device's fusions mostly on one core, so a batch of 16
# paper-720 systems ran 1.33x faster over 2 devices than on one
# (docs/performance.md). Only possible before jax's backends start; a run
# that imported jax first keeps jax's default (one CPU device).
try:
    from jax._src import xla_bridge as _xb
    if not _xb.backends_are_initialized() and "xla_force_host_platform_device_count" not in \
            _os.environ.get("XLA_FLAGS", ""):
        _jax.config.update("jax_num_cpu_devices", _cpu_device_count())
except (ImportError, AttributeError):  # a jax without these internals: keep its default
    pass



def _host_key() -> str:
    """The folder name of this host's executables: jaxlib's version, the
    machine and a hash of the CPU's feature flags. XLA compiles for the host
    CPU, and JAX's cache key holds neither the CPU nor its features, so an
    executable from a host with more instruction sets (a home folder shared
    across a cluster) could be loaded and die of SIGILL (issue 14)."""
    import hashlib
    import platform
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


def _evict_unreadable_entries():
    """An entry that cannot be read (truncated by a kill during its write,
    damaged) is deleted when read. JAX warns and recompiles, but never
    replaces it (its LRUCache.put skips a key already on disk): without this
    every later run would recompile it again."""
    from jax._src import compilation_cache as _cc
    get = _cc.get_executable_and_time
    if getattr(get, "_jaxgran", False):
        return

    def get_or_evict(cache_key, compile_options, backend, *args, **kw):
        try:
            return get(cache_key, compile_options, backend, *args, **kw)
        except Exception:
            cache = _cc._get_cache(backend)
            folder = getattr(cache, "path", None) or getattr(cache, "_path", None)
            if folder is not None:
                try:
                    _os.unlink(_os.path.join(str(folder), f"{cache_key}-cache"))
                except OSError:
                    pass
            raise                  # JAX warns and recompiles
    get_or_evict._jaxgran = True
    _cc.get_executable_and_time = get_or_evict


# Persistent XLA compilation cache: a second run of the same shapes does not
# recompile (docs/performance.md). JAXGRAN_XLA_CACHE=0 turns it off. One
# folder per host kind under JAXGRAN_XLA_CACHE_DIR (default
# ~/.cache/jaxgran/xla), named by _host_key.
if _os.environ.get("JAXGRAN_XLA_CACHE", "1") != "0":
    _dir = _os.environ.get("JAXGRAN_XLA_CACHE_DIR",
                           _os.path.join(_os.path.expanduser("~"), ".cache", "jaxgran", "xla"))
    _jax.config.update("jax_compilation_cache_dir", _os.path.join(_dir, _host_key()))
    _jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    try:
        _evict_unreadable_entries()
    except (ImportError, AttributeError):  # a jax without these internals: its own handling
        pass

from .params import PRESETS, ParameterError  # noqa: E402
from .save import Save  # noqa: E402
from .api import Result, build_batch, build_system, load, run, window_mean_fn  # noqa: E402
from .driver import SimulationError  # noqa: E402
from .sweep import build_sweep, run_sweep  # noqa: E402
from .report import analyze_file  # noqa: E402

__all__ = ["PRESETS", "ParameterError", "Result", "Save", "build_batch", "build_system", "load", "run",
           "SimulationError", "window_mean_fn", "build_sweep", "run_sweep", "analyze_file",
           "__version__"]
