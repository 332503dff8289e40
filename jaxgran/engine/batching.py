"""How a function of one system runs over a batch of systems.

Contract: ``over_batch(f, sharding)`` takes ``f(*args) -> out`` written for
ONE system (every leaf unbatched) and returns ``g(*args) -> out`` for a
batch: every leaf of every argument and output gains a leading axis of
size ``B``, member ``b`` of the output is ``f`` of member ``b`` of the
arguments. Two ways to run it, the same numbers either way (float64, to
1e-12: tests/test_sweep.py::test_vmapped_batch_equals_mapped):

* ``"vmap"``: ``jax.vmap(f)``, one program over all members in the vector
  lanes: what an accelerator wants.
* ``"map"``: ``jax.lax.map(f)``, the members one after another, each an
  unbatched program. On XLA's CPU backend this is faster: the batched
  gathers and scatters of the pair and wall kernels cost more per member
  than the unbatched ones (paper-720, K = 0, B = 16 on 2 cores: 7.976e6
  particle-steps/s mapped against 6.205e6 vmapped, docs/performance.md
  section 3.2).

The default is ``"map"`` on CPU and ``"vmap"`` elsewhere; the environment
variable ``JAXGRAN_BATCH=map|vmap`` overrides it (read when a function is
built). ``sharding`` (from :func:`batch_sharding`, or None): the batch is
split over the devices with ``jax.shard_map`` and each device runs its own
members, as above; no member needs another's data.
"""

from __future__ import annotations

import os

import jax
import numpy as np

from jaxgran.model.params import ParameterError

MODES = ("map", "vmap")


def batch_mode() -> str:
    """``"map"`` or ``"vmap"``: $JAXGRAN_BATCH if set, else by platform."""
    raw = os.environ.get("JAXGRAN_BATCH", "").strip().lower()
    if raw:
        if raw not in MODES:
            raise ParameterError(f"JAXGRAN_BATCH must be one of {', '.join(MODES)}, got {raw!r}")
        return raw
    return "map" if jax.default_backend() == "cpu" else "vmap"


def batch_sharding(batch: int):
    """NamedSharding of the batch axis over the visible devices (None for
    one device). Uses the largest device count that divides the batch."""
    devs = jax.devices()
    k = max(c for c in range(1, len(devs) + 1) if batch % c == 0)
    if k == 1:
        return None
    from jax.sharding import Mesh, NamedSharding, PartitionSpec
    mesh = Mesh(np.array(devs[:k]), ("batch",))
    return NamedSharding(mesh, PartitionSpec("batch"))


def padding_for_processes(batch: int) -> int:
    """How many members a batch of ``batch`` needs appended so that it
    shards over every device of a multi-process job (jax.distributed: a
    process whose devices held no member could not take part). 0 in one
    process, where the batch keeps the largest device count that divides
    it."""
    if jax.process_count() == 1:
        return 0
    return -batch % jax.device_count()


def pad_batch(system, n_pad: int):
    """``system`` (a batched engine System) with ``n_pad`` copies of its last
    member appended: its parameters, state, spec, seed and cover height.
    The members are independent (``over_batch``), so the copies change no
    real member's records; the Runner (``n_real``) never writes or returns
    them."""
    import dataclasses
    if n_pad == 0:
        return system
    tail = lambda x: jax.numpy.concatenate(
        [x, jax.numpy.broadcast_to(x[-1:], (n_pad,) + x.shape[1:])])
    return dataclasses.replace(
        system, params=jax.tree_util.tree_map(tail, system.params),
        state=jax.tree_util.tree_map(tail, system.state),
        specs=list(system.specs) + [system.specs[-1]] * n_pad,
        seeds=list(system.seeds) + [system.seeds[-1]] * n_pad,
        cover_y0=(list(system.cover_y0) + [system.cover_y0[-1]] * n_pad
                  if len(system.cover_y0) else system.cover_y0))


def place(tree, sharding):
    """``tree`` laid out along ``sharding`` (unchanged for None)."""
    return tree if sharding is None else jax.device_put(tree, sharding)


def over_batch(f, sharding=None, *, mode: str | None = None):
    """``f`` of one system -> the same over a leading batch axis (module
    docstring). ``mode``: ``"map"``, ``"vmap"`` or None (:func:`batch_mode`)."""
    mode = batch_mode() if mode is None else mode
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if mode == "vmap":
        g = jax.vmap(f)
    else:
        def g(*args):
            return jax.lax.map(lambda a: f(*a), args)
    if sharding is None:
        return g
    spec = sharding.spec
    # Under plain jit the partitioner replicated the wall list's batched
    # scatters, which made a sharded B = 16 slower than one device;
    # shard_map states that each device only needs its own members.
    return jax.shard_map(g, mesh=sharding.mesh, in_specs=spec, out_specs=spec)
