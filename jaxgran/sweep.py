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

In-graph statistics: :func:`make_block_statistics` advances a batch and
reduces its cover signals to block statistics (means, spreads, band powers,
the soft peak frequency: :mod:`jaxgran.sigstats`) in ONE jitted, vmapped
function of ``(params, state)``, so that a sweep's spectra come back as
device arrays, differentiable in the parameter leaves, with no signal
leaving the device. The signals calibrator (:mod:`jaxgran.fit_signals`)
runs on it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import api
from . import params as P
from . import system as S
from .sigstats import block_statistics
from .step import make_advance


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


def make_block_statistics(system, statistics, n_block: int):
    """``(run, records_multiple)``: ``run(params, state, n_burn, n_meas) ->
    (state, per, health)`` for the batch of ``system``: each member re-shears ``n_burn`` records
    (discarded), then records ``n_meas`` and reduces them to ``per =
    {statistic: [B, n_meas // n_block]}`` (one value per block of
    ``n_block`` records; :func:`jaxgran.sigstats.block_statistics` with the
    member's own record interval ``dt * record_every``). ``health``:
    ``nbr_error``, ``disp_ratio`` and ``overlap`` (largest overlap / d) of
    the measured records, for the driver's checks. ``n_burn`` and ``n_meas``
    are static (multiples of ``records_multiple``); the rest is traced, so
    ``jax.grad`` of a function of ``per`` flows into the parameter leaves.
    """
    adv, _ = make_advance(system.config, system.builder)
    record_every = system.config.record_every
    d = jnp.asarray(np.array([sp["d"] for sp in system.specs]))
    names = tuple(statistics)

    def member(p, s, n_burn, n_meas):
        s = s.set(nbr_error=jnp.zeros_like(s.nbr_error), disp_ratio=jnp.zeros_like(
            s.disp_ratio), ov_max=jnp.zeros_like(s.ov_max))
        if n_burn:
            s, _ = adv(p, s, n_burn)
        s, sig = adv(p, s, n_meas)
        return s, block_statistics(sig, p.dt * record_every, n_block, names), (
            s.nbr_error, s.disp_ratio, s.ov_max)

    def run(params, state, n_burn, n_meas):
        s, per, (err, disp, ov) = jax.vmap(lambda p, s: member(p, s, n_burn, n_meas))(
            params, state)
        return s, per, dict(nbr_error=err, disp_ratio=disp, overlap=ov / d)
    return jax.jit(run, static_argnums=(2, 3)), adv.records_multiple
