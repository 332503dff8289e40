"""The health of a run: the bounds every record is checked against and the
checks themselves (host side).

* ``MAX_OVERLAP``: the largest overlap, as a fraction of d, beyond which the
  linear contact law no longer describes disks (a jam or an explosion);
* ``MAX_DISP_RATIO``: the largest displacement between rebuilds,
  2 max|dr| / skin, for which the neighbour list is certain to hold every
  pair within the cutoff.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


MAX_OVERLAP = 0.25


MAX_DISP_RATIO = 1.0


def overlap_too_large(overlap_d):
    """Host check: an overlap (in units of d; any shape) above MAX_OVERLAP.
    NaN is not flagged here (finiteness is checked on its own)."""
    return np.asarray(overlap_d, np.float64) > MAX_OVERLAP


def skin_violated(disp_ratio):
    """Host check: a displacement between rebuilds, 2 max|dr| / skin, above
    MAX_DISP_RATIO (the list may have missed a pair)."""
    return np.asarray(disp_ratio, np.float64) > MAX_DISP_RATIO


def healthy(overlap_d, disp_ratio):
    """Both finite and within both bounds (elementwise, broadcast): no
    :func:`problems`."""
    return problems(overlap_d, disp_ratio) == ""


NON_FINITE, OVERLAP, SKIN = "non-finite", "overlap", "skin"


def problems(overlap_d, disp_ratio) -> np.ndarray:
    """The one health check of a state (runs, windows, calibration members):
    elementwise (broadcast), the first bound broken -- NON_FINITE (NaN or
    inf in either), OVERLAP (above MAX_OVERLAP) or SKIN (above
    MAX_DISP_RATIO) -- or "" where healthy. An object array of those names."""
    ov, dr = np.asarray(overlap_d, np.float64), np.asarray(disp_ratio, np.float64)
    with np.errstate(invalid="ignore"):
        out = np.where(skin_violated(dr), SKIN, "")
        out = np.where(overlap_too_large(ov), OVERLAP, out)
    return np.where(np.isfinite(ov) & np.isfinite(dr), out, NON_FINITE).astype(object)


def reset(state):
    """``state`` with its health counters zeroed (``nbr_error``,
    ``disp_ratio``, ``ov_max``), so that what they hold after an advance is
    that advance's alone; the one reset before every chunk and window."""
    return state.set(nbr_error=jnp.zeros_like(state.nbr_error),
                     disp_ratio=jnp.zeros_like(state.disp_ratio),
                     ov_max=jnp.zeros_like(state.ov_max))
