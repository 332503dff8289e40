"""Statistics of the cover signals: what an experiment records, reduced to
the numbers a calibration compares.

One function, :func:`block_statistics`, serves both sides of a comparison:
the simulator calls it inside the jitted graph of the trajectory (jnp,
vmapped over systems), the target readers call it on the recorded arrays.
So a target and a simulation are reduced by the same code.

Contract: signals ``[..., T]`` sampled every ``dt_record`` seconds (``[...]``
or a scalar), cut into ``T // n_block`` consecutive blocks of ``n_block``
records. Every statistic is computed per block and returned per block,
``[..., n_blocks]``; the statistic of a record is the mean over its blocks,
and the spread of the block values gives its noise (:func:`summarize`).

Statistics (``STATISTICS``), for ``x`` the horizontal force on the cover,
``y`` the vertical force, ``h`` the cover height:

* ``force_x_mean`` <x> [dyn], ``height_mean`` <h> [cm], ``force_y_mean`` <y>;
* ``force_x_std``, ``force_y_std``, ``height_std``: the standard deviation
  within a block;
* ``band_<s>_<lo>_<hi>``: ln of the band power of signal ``s`` (x or y)
  between ``lo`` and ``hi`` Hz, ``ln sum_{lo <= f_k < hi} P_k df`` with the
  one-sided Hann-windowed periodogram ``P`` of the linearly detrended block
  (``analysis.psd``'s convention) [ln dyn^2];
* ``peak_hz``: the soft (softmax-weighted, ``analysis.soft_peak_frequency``)
  peak frequency of ``x`` in the block [Hz]: the characteristic frequency,
  differentiable and computed in the graph.

Band powers are spectral *densities* integrated over fixed bands in Hz, so
they do not depend on the block length or the sampling interval as long as
the band lies between the block's resolution and the Nyquist frequency.
"""

from __future__ import annotations

import re

import jax.numpy as jnp
import numpy as np

from jaxgran.analysis.spectra import psd, soft_peak_of

__all__ = ["STATISTICS", "SIGNALS", "block_statistics", "blocking_se", "summarize", "check_names"]

SIGNALS = ("cover_force_x", "cover_force_y", "cover_height")

STATISTICS = {
    "force_x_mean": ("dyn", "mean horizontal force on the cover"),
    "force_y_mean": ("dyn", "mean vertical force on the cover (the cover weight when steady)"),
    "height_mean": ("cm", "mean cover height (dilation)"),
    "force_x_std": ("dyn", "standard deviation of the horizontal force within a block"),
    "force_y_std": ("dyn", "standard deviation of the vertical force within a block"),
    "height_std": ("cm", "standard deviation of the cover height within a block"),
    "band_x_LO_HI": ("ln dyn^2", "ln band power of the horizontal force, LO to HI Hz"),
    "band_y_LO_HI": ("ln dyn^2", "ln band power of the vertical force, LO to HI Hz"),
    "peak_hz": ("Hz", "soft peak frequency of the horizontal force"),
}
_BAND = re.compile(r"^band_([xy])_(\d+(?:\.\d+)?)_(\d+(?:\.\d+)?)$")


def check_names(names) -> None:
    """Raise ValueError naming the first unknown statistic."""
    fixed = [k for k in STATISTICS if "LO_HI" not in k]
    for n in names:
        if n in fixed:
            continue
        m = _BAND.match(n)
        if not m or not float(m.group(2)) < float(m.group(3)):
            raise ValueError(f"unknown statistic {n!r}; allowed: {', '.join(fixed)}, "
                             "band_x_LO_HI, band_y_LO_HI (LO < HI in Hz, e.g. band_y_1000_3000)")


def _periodogram(a, dt):
    """:func:`analysis.psd` of blocks ``a [..., nb, n]`` sampled every ``dt
    [...]``: ``(freqs [..., 1, F], power [..., nb, F], df [..., 1, 1])``."""
    dt = jnp.asarray(dt, a.dtype)[..., None, None]
    freqs, power = psd(a, dt)
    return freqs, power, 1.0 / (a.shape[-1] * dt)


def block_statistics(signals: dict, dt_record, n_block: int, names, *,
                     peak_temperature: float = 0.5):
    """``{name: [..., n_blocks]}``: every statistic of ``names`` per block.

    ``signals``: ``cover_force_x``, ``cover_force_y``, ``cover_height``, each
    ``[..., T]`` with ``T >= n_block`` (the records past the last whole block
    are dropped). Pure jnp: jit-, vmap- and grad-able.
    """
    check_names(names)
    if n_block < 4:
        raise ValueError(f"n_block must be >= 4 records, got {n_block}")
    T = signals["cover_force_x"].shape[-1]
    nb = T // n_block
    if nb < 1:
        raise ValueError(f"a record of {T} samples holds no block of {n_block}")
    blk = {k: jnp.asarray(signals[k])[..., :nb * n_block].reshape(
        signals[k].shape[:-1] + (nb, n_block)) for k in SIGNALS}
    x, y, h = blk["cover_force_x"], blk["cover_force_y"], blk["cover_height"]
    out = {}
    spectra = {}

    def spectrum(s):
        if s not in spectra:
            spectra[s] = _periodogram({"x": x, "y": y}[s], dt_record)
        return spectra[s]
    for n in names:
        if n == "force_x_mean":
            out[n] = x.mean(-1)
        elif n == "force_y_mean":
            out[n] = y.mean(-1)
        elif n == "height_mean":
            out[n] = h.mean(-1)
        elif n == "force_x_std":
            out[n] = jnp.std(x, -1)
        elif n == "force_y_std":
            out[n] = jnp.std(y, -1)
        elif n == "height_std":
            out[n] = jnp.std(h, -1)
        elif n == "peak_hz":
            f, p, df = spectrum("x")
            # The lowest non-zero ordinate is left out (fmin = 1.5 df).
            out[n] = soft_peak_of(f, p, n_block, temperature=peak_temperature,
                                  fmin=1.5 * df)
        else:
            s, lo, hi = _BAND.match(n).groups()
            f, p, df = spectrum(s)
            band = (f >= float(lo)) & (f < float(hi))
            out[n] = jnp.log(jnp.sum(jnp.where(band, p, 0.0), -1) * df[..., 0] + 1e-300)
    return out


def blocking_se(values) -> np.ndarray:
    """Standard error of the mean of correlated block values ``[..., nb]``
    by the blocking method (Flyvbjerg & Petersen, J. Chem. Phys. 91 (1989)
    461): average neighbouring blocks pairwise, level after level, and take
    the largest ``std / sqrt(n)`` over the levels that keep at least 4
    blocks, so correlations up to a quarter of the record are counted."""
    v = np.asarray(values, np.float64)
    best = np.full(v.shape[:-1], np.nan)
    while v.shape[-1] >= 4:
        n = v.shape[-1]
        best = np.fmax(best, v.std(-1, ddof=1) / np.sqrt(n))
        m = n // 2
        v = 0.5 * (v[..., 0:2 * m:2] + v[..., 1:2 * m:2])
    if np.all(np.isnan(best)) and v.shape[-1] > 1:
        best = v.std(-1, ddof=1) / np.sqrt(v.shape[-1])
    return best


def summarize(per_block: dict) -> tuple[dict, dict]:
    """Block values ``[..., nb]`` -> (mean over blocks, its standard error
    by :func:`blocking_se`; NaN for one block)."""
    mean = {k: np.asarray(v, np.float64).mean(-1) for k, v in per_block.items()}
    se = {k: blocking_se(v) for k, v in per_block.items()}
    return mean, se


def effective_friction(cover_force_x, cover_force_y, axis=-1):
    """mu_eff = <-F_x> / |<F_y>| over ``axis``: the force resisting the
    cover's motion over the normal load, positive when the grains resist.
    The one definition of it (``run``'s summary, ``jaxgran analyze``, the
    benchmarks): cover_force_x is the grains' force on the cover, negative
    when it resists the +x motion (docs/output.md). In float64 numpy
    whatever jax's precision, since a float32/float64 comparison rests on it."""
    fx = np.asarray(cover_force_x, np.float64)
    fy = np.asarray(cover_force_y, np.float64)
    return -fx.mean(axis) / np.maximum(np.abs(fy.mean(axis)), 1e-30)
