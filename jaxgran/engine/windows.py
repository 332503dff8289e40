"""Windows: a batch advanced and reduced in one jitted graph.

The engine has two runners of trajectories, each with its own job:

* :class:`jaxgran.engine.runner.Runner` runs on the host's clock: chunks,
  checkpoints, frames, overflow recovery and the checks of every chunk
  (``run``, sweeps, settling, the oracle's steady states);
* :func:`make_window` is the in-graph window: every member of a batch has
  its health counters reset (:func:`jaxgran.model.health.reset`),
  re-shears ``n_burn`` records (discarded), advances ``n_meas`` records and
  reduces them, all traced, so that the reduction (block statistics,
  observables, a mean) stays in the same graph and ``jax.grad`` of it
  flows into the parameter leaves with a differentiable policy. The
  sweeps' block statistics, the oracle check's window statistics, the
  signals fit's population, ``jaxgran.window_mean_fn`` and the protocols'
  programs (``engine.protocols.make_protocol``) are made with it.

Shapes: ``params`` and ``state`` as the system holds them (a leading batch
axis ``B`` when batched); ``out`` whatever ``reduce`` returns, per member
(``[B, ...]``); ``health``: ``nbr_error [B]``, ``disp_ratio [B]`` and
``overlap [B]`` (largest overlap / d) of the measured records.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.engine.batching import over_batch
from jaxgran.model import health as H
from jaxgran.model.advance import Forward, make_advance, records_multiple


def make_window(system, reduce, *, policy=Forward(), sample=None, sharding=None,
                preparation=None):
    """``run(params, state, n_burn, n_meas) -> (state, out, health)`` for the
    members of ``system`` (module docstring); ``n_burn`` and ``n_meas`` are
    static, multiples of ``records_multiple(system.config)``.

    ``reduce(p, sig) -> out``: the member's parameters and its ``n_meas``
    records of every signal (``{name: [n_meas]}``). ``sample(s) -> {name:
    scalar}`` (optional): values of the state taken after every
    ``records_multiple`` records, given to ``reduce`` as signals of their
    own, each held over its records. ``policy``: how the records are built
    (:mod:`jaxgran.model.advance`). ``sharding``: the batch's device
    sharding (``batching.batch_sharding``), or None. ``preparation``
    (optional; a protocol's, engine.protocols.Ringdown): the burn runs at
    ``preparation.burn_params(p)`` instead of ``p``, and
    ``preparation.start(stages, p, s) -> s`` makes the state the measure
    starts from (also for ``n_burn = 0``; no ``sample``).

    The burn and the measure are one advance in the graph, so that XLA
    compiles the step once (docs/performance.md 9.6): without a
    preparation, one advance of ``n_burn + n_meas`` records whose burn
    records are dropped (they are held until the slice, so a burn longer
    than the measure keeps an advance of its own); with one, a scan of the
    two phases over one advance of ``max(n_burn, n_meas)`` records, each
    phase running only its own count of them (``n_active``) at its own
    parameters, the second after ``start``. The steps, and the lists they
    use, are those of separate advances. (The phases' form holds records
    for ``2 max(n_burn, n_meas)``, which ``jax.grad`` keeps residuals of:
    about 1.5 times the separate advances' for the default ringdown.)
    """
    adv, stages = make_advance(system.config, system.builder, policy)
    mult = records_multiple(system.config)
    if preparation is not None and sample is not None:
        raise ValueError("a window with a preparation takes no sample")
    d = jnp.asarray(np.array([sp["d"] for sp in system.specs]))

    def measure(p, s, n_meas):
        if sample is None:
            return adv(p, s, n_meas)

        def body(s, _):
            s, sig = adv(p, s, mult)
            return s, {**sig, **{k: jnp.full((mult,), v) for k, v in sample(s).items()}}
        s, sig = jax.lax.scan(body, s, None, length=n_meas // mult)
        return s, {k: v.reshape(-1) for k, v in sig.items()}

    def phases(p, s, n_burn, n_meas):
        n = max(n_burn, n_meas)
        pb = preparation.burn_params(p)

        def phase(s, i):
            q = jax.tree.map(lambda a, b: jnp.where(i == 0, a, b), pb, p)
            s = jax.lax.cond(i == 1, lambda s: preparation.start(stages, p, s), lambda s: s, s)
            return adv(q, s, n, jnp.where(i == 0, n_burn, n_meas))
        s, sig = jax.lax.scan(phase, s, jnp.arange(2))
        return s, {k: v[1, :n_meas] for k, v in sig.items()}

    def member(p, s, n_burn, n_meas):
        s = H.reset(s)
        if preparation is not None:
            s, sig = phases(p, s, n_burn, n_meas)
        elif n_burn <= n_meas:
            # (advance.py: a chunked run and an uninterrupted one agree bit
            # for bit, so the burn's records can simply be dropped.)
            s, sig = measure(p, s, n_burn + n_meas)
            sig = {k: v[n_burn:] for k, v in sig.items()}
        else:
            s, _ = adv(p, s, n_burn)
            s, sig = measure(p, s, n_meas)
        return s, reduce(p, sig), (s.nbr_error, s.disp_ratio, s.ov_max)

    def run(params, state, n_burn, n_meas):
        one = lambda p, s: member(p, s, n_burn, n_meas)
        f = over_batch(one, sharding) if system.batched else one
        s, out, (err, disp, ov) = f(params, state)
        return s, out, dict(nbr_error=err, disp_ratio=disp, overlap=ov / d)
    return run
