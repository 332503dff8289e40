"""Host copies of device arrays, also across processes (jax.distributed)."""

from __future__ import annotations

import jax
import numpy as np


def to_host(x) -> np.ndarray:
    """A jax array as one numpy array, also when its shards live in other
    processes (``jax.distributed``: every process gets the whole array)."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)
