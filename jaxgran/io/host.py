"""Host copies of device arrays, also across processes (jax.distributed), and
the little a file needs of the processes: who writes, and a barrier.

Under JAX's multi-process runtime every process runs the same program on its
own devices' share of a batch. The host side follows one rule: every process
gathers (:func:`to_host`, a collective: all must call it), only the main
process (index 0) writes (:func:`is_main`), and a process that reads what the
main one wrote waits for it first (:func:`barrier`). In one process all three
are trivial."""

from __future__ import annotations

import threading

import jax
import numpy as np

# Held while a file of the job is being written (io.hdf5: the output's
# appends, its final state, a checkpoint), so that a process stopping the
# job on a lost peer (engine.runtime's watch) never cuts a write in half.
WRITING = threading.RLock()


def to_host(x) -> np.ndarray:
    """A jax array as one numpy array, also when its shards live in other
    processes (``jax.distributed``: every process gets the whole array)."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def is_main() -> bool:
    """True on the process that writes the job's files (index 0)."""
    return jax.process_index() == 0


def agreed_max(value: int) -> int:
    """The largest of every process's ``value`` (a collective: all must call
    it), so that a decision one process takes alone (a signal it received)
    is taken by all at the same point; ``value`` itself in one process."""
    if jax.process_count() == 1:
        return int(value)
    from jax.experimental import multihost_utils
    return int(np.max(multihost_utils.process_allgather(np.array([int(value)], np.int64))))


def barrier(name: str):
    """Wait until every process of the job has reached the barrier ``name``
    (the same name on every process); nothing in one process."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        multihost_utils.sync_global_devices(name)
