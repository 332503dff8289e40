"""jaxgran: differentiable, batched 2D DEM of cohesive frictional disks in a
bladed shear cell (Olivi-Tran, Pozo, Fraysse), in JAX.

Public API (README.md, docs/api.md):
    build_system, build_batch, run, Save (the save policy), load,
    load_system, Result, PRESETS, build_sweep, run_sweep (sweeps),
    analyze_file (spectra, profiles), configure (process-wide settings),
    and the modules (jaxgran.plot, jaxgran.export, ...).

Importing jaxgran imports nothing else, JAX included, and changes no
setting. The names above are loaded at their first use; that first use
applies jaxgran.runtime's defaults for what must come before JAX loads
(XLA's C++ log level, when the user has not chosen one) -- see
jaxgran.runtime.
"""

import importlib as _importlib

from ._version import __version__

_NAMES = {
    "build_system": "api", "build_batch": "api", "load": "api", "load_system": "api",
    "run": "api", "window_mean_fn": "api", "Result": "api",
    "Save": "save", "configure": "runtime",
    "PRESETS": "params", "ParameterError": "params",
    "SimulationError": "driver",
    "build_sweep": "sweep", "run_sweep": "sweep",
    "analyze_file": "report",
}

__all__ = sorted(_NAMES) + ["__version__"]


def __getattr__(name):
    if name.startswith("__"):
        raise AttributeError(name)
    _importlib.import_module(".runtime", __name__).before_jax()
    if name in _NAMES:
        value = getattr(_importlib.import_module(f".{_NAMES[name]}", __name__), name)
    else:
        try:
            value = _importlib.import_module(f".{name}", __name__)    # a module: jaxgran.plot
        except ModuleNotFoundError as e:
            if e.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module 'jaxgran' has no attribute {name!r}") from None
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_NAMES))
