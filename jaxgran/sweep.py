"""Parameter sweeps: a grid of presets x cover velocities as one batch.

``run_sweep(presets, velocities, duration=..., out=...)`` builds every
(preset, velocity) pair as one member of a single padded batch (systems with
fewer disks than the largest are padded with masked slots), and runs it with
the chunked driver of :func:`jaxgran.api.run`: one compilation, one vmapped
``lax.scan`` per chunk, progress bar, overflow recovery, NaN / explosion
checks, HDF5 append and ``--resume``.

* Sharding: when several devices are visible (GPUs, or CPU devices forced with
  ``XLA_FLAGS=--xla_force_host_platform_device_count=2``) the batch axis is
  sharded over them (``jax.sharding.NamedSharding`` over a 1-D ``batch``
  mesh, the largest device count that divides the batch); each device
  advances its own systems, results equal the unsharded run.
* Failures: a member that fails a check is stopped and the others go on
  (``keep_going``); its records are NaN from the failing chunk on and the
  reason is stored in the file (attribute ``stopped_json``).
* Duration: every member runs the same simulated time (they advance in
  lockstep in one batch).  The cover travel ``v * duration`` therefore
  differs by the velocity ratio (600x between 0.2 and 120 mm/s); the analysis
  (:mod:`jaxgran.report`) reports each system's travel in disk diameters and
  blade spacings and flags records too short for a spectrum (fewer than one
  blade passage).  Run the slow rates as a separate, longer sweep when their
  spectra matter.

Output layout: docs/output.md (leading system axis on every dataset,
``/systems`` table with preset, velocity, N, L, h, seed).
"""

from __future__ import annotations

from . import api
from . import params as P
from . import system as S


def grid(presets, velocities_mm_s):
    """The (preset, velocity) pairs of a sweep, presets outermost."""
    for name in presets:
        P.preset(name)          # unknown names fail here, with the allowed list
    for v in velocities_mm_s:
        if not v >= 0:
            raise P.ParameterError(f"--velocities must be >= 0 mm/s, got {v}")
    return [(p, float(v)) for p in presets for v in velocities_mm_s]


def build_sweep(presets, velocities_mm_s, *, overrides=(), seed: int = 0, cache: bool = True,
                verbose: bool = True):
    """The settled, padded batch of a sweep (one packing per preset and seed)."""
    pairs = grid(presets, velocities_mm_s)
    specs = [S.make_spec(p, list(overrides) + [f"cover_velocity={v / 10.0!r}"]) for p, v in pairs]
    return S.build_batch(specs, [seed] * len(specs), cache=cache, verbose=verbose, batched=True)


def run_sweep(presets, velocities_mm_s, *, duration: float, warmup: float, out, overrides=(),
              seed: int = 0, resume: bool = False, overwrite: bool = False,
              chunk_steps: int = 2000, keep_going: bool = True, cache: bool = True,
              progress: bool = True, verbose: bool = True) -> api.Result:
    """Build and run a sweep; returns the :class:`jaxgran.api.Result`."""
    system = build_sweep(presets, velocities_mm_s, overrides=overrides, seed=seed, cache=cache,
                         verbose=verbose)
    if verbose:
        n = max(sp["N"] for sp in system.specs)
        print(f"sweep: {system.size} systems ({len(presets)} presets x {len(velocities_mm_s)} "
              f"velocities), padded to {n} disks, dt = {system.spec['dt']:.4g} s", flush=True)
    return api.run(system, duration=duration, warmup=warmup, out=out, resume=resume,
                   overwrite=overwrite, chunk_steps=chunk_steps, progress=progress,
                   verbose=verbose, keep_going=keep_going)
