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
