"""jaxgran: differentiable, batched 2D DEM of cohesive frictional disks in a
bladed shear cell (Olivi-Tran, Pozo, Fraysse), in JAX.

Public API (README.md, docs/api.md):
    build_system, build_batch, run, RunOptions (a run's settings as one
    object), Save (the save policy), load,
    load_system, Result, PRESETS, build_sweep, run_sweep (sweeps),
    analyze_file (spectra, profiles), configure (process-wide settings),
    effective_friction, and the modules jaxgran.plot and jaxgran.export;
    the layers are folders (docs/architecture.md): jaxgran.model,
    jaxgran.io, jaxgran.analysis, jaxgran.engine, jaxgran.calibration,
    jaxgran.viz, jaxgran.cli.

Importing jaxgran imports nothing else, JAX included, and changes no
setting. The names above are loaded at their first use; that first use
applies jaxgran.engine.runtime's defaults for what must come before JAX loads
(XLA's C++ log level, when the user has not chosen one) -- see
jaxgran.engine.runtime.
"""

import importlib as _importlib

from jaxgran._version import __version__

_NAMES = {
    "build_system": "engine.api", "build_batch": "engine.api", "load_system": "engine.api",
    "run": "engine.api", "window_mean_fn": "engine.api", "RunOptions": "engine.options",
    "load": "io.result", "Result": "io.result",
    "Save": "io.save", "configure": "engine.runtime",
    "PRESETS": "model.params", "ParameterError": "model.params",
    "SimulationError": "engine.runner",
    "build_sweep": "engine.sweep", "run_sweep": "engine.sweep",
    "analyze_file": "analysis.report", "effective_friction": "analysis.sigstats",
}
# Modules of the public face, by their short names: jaxgran.plot, jaxgran.export.
_MODULES = {"plot": "viz.plot", "export": "io.export"}

__all__ = sorted(_NAMES) + ["__version__"]


def __getattr__(name):
    if name.startswith("__"):
        raise AttributeError(name)
    _importlib.import_module(".engine.runtime", __name__).before_jax()
    if name in _NAMES:
        value = getattr(_importlib.import_module(f".{_NAMES[name]}", __name__), name)
    else:
        try:
            value = _importlib.import_module(f".{_MODULES.get(name, name)}", __name__)
        except ModuleNotFoundError as e:
            if e.name != f"{__name__}.{_MODULES.get(name, name)}":
                raise
            raise AttributeError(f"module 'jaxgran' has no attribute {name!r}") from None
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_NAMES))
