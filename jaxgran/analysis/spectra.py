"""Post-processing of jaxgran output: spectra of signals, profiles of snapshots.

Contract
--------
* Every function is pure ``jax.numpy``: it can be wrapped in ``jax.jit`` and
  mapped over a leading batch axis with ``jax.vmap`` (a sweep's
  ``/signals/<name>`` of shape [B, T], or ``/snapshots/pos`` of shape
  [B, S, n, 2]).  The spectral functions also accept leading axes directly
  (they work along the last axis).
* Arguments that fix array *shapes* must be concrete Python numbers (not
  traced): ``dt`` may be traced, but the signal length is static; in the
  profile functions ``d``, ``y_max`` and ``bin_width`` set the number of bins
  and must be concrete (close over them when you vmap).  Keyword options such
  as ``window``, ``detrend``, ``significance`` and ``fmin`` are static too.
* No Python branching on array values: the "periodic?" decision of
  :func:`characteristic_peak` is a boolean array.
* Differentiable: :func:`psd`, :func:`ar1_coefficient`,
  :func:`red_noise_background` and :func:`soft_peak_frequency` (w.r.t. the
  signal and anything it depends on, e.g. a simulation parameter).  The
  arg-max / histogram / crossing functions are piecewise constant or
  piecewise linear in their inputs and are not meant for gradients.

Units: frequencies in Hz when ``dt`` is in s; heights and widths of the
profile functions in units of the disk diameter ``d`` (y = 0 is the bottom
plate, see jaxgran/model/cell.py); velocities in the units of ``vx`` (cm/s).

Shapes (``T`` samples; ``F = T // 2 + 1`` one-sided frequencies; ``S``
snapshots; ``n`` disk slots; ``K`` bins):

=========================  =================================================
``psd``                    [..., T] -> freqs [F], power [..., F]
``ar1_coefficient``        [..., T] -> [...]
``red_noise_background``   freqs [F], power [..., F] -> [..., F]
``characteristic_peak``    [T] -> dict of scalars (vmap for a batch)
``soft_peak_frequency``    [T] -> scalar
``density_profile``        y [S, n] (or [n]) -> centres [K], density [K]
``layering_height``        centres [K], density [K] -> dict of scalars
``velocity_profile``       y, vx [S, n] -> centres [K], mean [K], std [K]
``shear_band_width``       centres [K], mean_vx [K] -> scalar
=========================  =================================================

Typical use::

    import jaxgran as jg
    from jaxgran.analysis import spectra as A
    r = jg.load("run.h5")
    dt = r.signals["time"][1] - r.signals["time"][0]     # record spacing, s
    pk = A.characteristic_peak(r.signals["cover_force_x"], dt)
    y = r.snapshots["pos"][..., 1]; vx = r.snapshots["vel"][..., 0]
    c, rho = A.density_profile(y, d, y_max)
    A.layering_height(c, rho, d)["height"]
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

__all__ = [
    "detrend", "psd", "ar1_coefficient", "red_noise_background",
    "peak_threshold", "characteristic_peak", "soft_peak_frequency",
    "density_profile", "layering_height", "velocity_profile",
    "crossing_height", "shear_band_width",
]

LAYER_SPACING = math.sqrt(3.0) / 2.0   # hexagonal layer spacing / d


# --------------------------------------------------------------------------
# spectra
# --------------------------------------------------------------------------

def detrend(signal, kind="linear"):
    """Remove a trend along the last axis.

    ``kind="linear"``: x_t - (a + b t), (a, b) the least-squares line, i.e.
    b = sum((t - tbar)(x - xbar)) / sum((t - tbar)^2), a = xbar - b tbar.
    ``kind="mean"``: x_t - xbar.  ``kind=None`` / ``"none"``: unchanged.
    """
    x = jnp.asarray(signal)
    if kind is None or kind == "none":
        return x
    xm = jnp.mean(x, axis=-1, keepdims=True)
    if kind == "mean":
        return x - xm
    if kind != "linear":
        raise ValueError(f"detrend must be 'linear', 'mean' or None, not {kind!r}")
    n = x.shape[-1]
    t = jnp.arange(n, dtype=x.dtype) - (n - 1) / 2.0
    b = jnp.sum(t * (x - xm), axis=-1, keepdims=True) / jnp.sum(t * t)
    return x - xm - b * t


def _window(name, n, dtype):
    if name is None or name in ("boxcar", "none", "rect"):
        return jnp.ones(n, dtype)
    if name == "hann":
        # periodic-free ("symmetric") Hann: w_t = sin^2(pi t / (n - 1))
        return jnp.sin(jnp.pi * jnp.arange(n, dtype=dtype) / (n - 1)) ** 2
    raise ValueError(f"window must be 'hann' or 'boxcar', not {name!r}")


def psd(signal, dt, *, window="hann", detrend="linear"):
    """One-sided power spectral density along the last axis.

    With x the detrended signal (see :func:`detrend`), w the window (Hann:
    w_t = sin^2(pi t / (T - 1)); or ``"boxcar"``), and y_t = w_t x_t - mean(w x)
    (the windowed signal with its mean removed, so that power[0] = 0):

        X_k   = sum_t y_t exp(-2 pi i k t / T),      f_k = k / (T dt),  k = 0..T//2
        P_k   = c_k dt / T |X_k|^2,   c_k = 2 except c_0 = 1 and (even T) c_{T/2} = 1

    Convention (Parseval): sum_k P_k df = var(w x) (population variance,
    ddof = 0), with df = 1 / (T dt).  The window is *not* renormalised: the
    total is the variance of the windowed-detrended signal (for Hann and a
    stationary signal about 3/8 of the variance of x).

    Returns ``(freqs [F], power [..., F])``, F = T // 2 + 1; units of power are
    signal^2 / Hz.
    """
    x = _detrend(signal, detrend)
    n = x.shape[-1]
    w = _window(window, n, x.dtype)
    y = w * x
    y = y - jnp.mean(y, axis=-1, keepdims=True)
    X = jnp.fft.rfft(y, axis=-1)
    nf = n // 2 + 1
    c = jnp.full(nf, 2.0, dtype=x.dtype).at[0].set(1.0)
    if n % 2 == 0:
        c = c.at[-1].set(1.0)
    power = c * (dt / n) * (X.real ** 2 + X.imag ** 2)
    freqs = jnp.arange(nf, dtype=x.dtype) / (n * dt)
    return freqs, power


_detrend = detrend   # psd's keyword shadows the function name


def ar1_coefficient(signal, *, detrend="linear"):
    """Lag-1 autocorrelation of the detrended signal (last axis):

        r = sum_{t=1}^{T-1} x_t x_{t-1} / sum_{t=0}^{T-1} x_t^2

    (x detrended, default linear).  For an AR(1) process x_t = r x_{t-1} + e_t
    its standard error is about sqrt((1 - r^2) / T).
    """
    x = _detrend(signal, detrend)
    return jnp.sum(x[..., 1:] * x[..., :-1], axis=-1) / jnp.sum(x * x, axis=-1)


def red_noise_background(freqs, power, dt, r=None):
    """Theoretical AR(1) (red-noise) spectrum matched to ``power``.

        S(f) = s0 (1 - r^2) / (1 - 2 r cos(2 pi f dt) + r^2)

    with s0 chosen so that the background carries the same total variance as
    the spectrum over the positive frequencies: sum_{f>0} S df = sum_{f>0} P df
    (power[0] is zero by the convention of :func:`psd`, S(0) is reported by the
    formula but excluded from the normalisation).

    ``r``: the lag-1 autocorrelation, normally :func:`ar1_coefficient` of the
    signal (``characteristic_peak`` does that).  If None it is estimated from
    the spectrum itself (Wiener-Khinchin): r = sum P cos(2 pi f dt) / sum P,
    which for a windowed spectrum is the lag-1 autocorrelation of the windowed
    signal.  ``r`` may carry leading batch axes matching ``power``.
    """
    freqs = jnp.asarray(freqs)
    power = jnp.asarray(power)
    cosf = jnp.cos(2.0 * jnp.pi * freqs * dt)
    pos = freqs > 0
    if r is None:
        r = jnp.sum(power * cosf, axis=-1) / jnp.sum(power, axis=-1)
    r = jnp.asarray(r)[..., None]
    shape = (1.0 - r ** 2) / (1.0 - 2.0 * r * cosf + r ** 2)
    s0 = (jnp.sum(jnp.where(pos, power, 0.0), axis=-1, keepdims=True)
          / jnp.sum(jnp.where(pos, shape, 0.0), axis=-1, keepdims=True))
    return s0 * shape


def peak_threshold(significance, n_tested):
    """Threshold on P / S for the largest of ``n_tested`` periodogram ordinates.

    Each ordinate of a (windowed) periodogram of Gaussian noise with spectrum
    S is S chi^2_2 / 2, i.e. P/S ~ Exp(1), so for one ordinate
    Prob(P/S > t) = exp(-t) and t_1 = -ln(1 - significance).  Testing the
    maximum of M ordinates we use the Sidak correction (exact for independent
    ordinates, conservative for the correlated ordinates of a tapered
    spectrum): per-ordinate level 1 - significance^(1/M), so

        threshold = -ln(1 - significance^(1/M)).
    """
    m = jnp.maximum(jnp.asarray(n_tested, dtype=jnp.result_type(float)), 1.0)
    return -jnp.log(-jnp.expm1(jnp.log(significance) / m))


def _tested_mask(freqs, n, fmin):
    """f > 0, f >= fmin, and not the Nyquist ordinate (chi^2_1) of an even T."""
    valid = freqs > 0
    if fmin is not None:
        valid = valid & (freqs >= fmin)
    if n % 2 == 0:
        valid = valid.at[..., -1].set(False)
    return valid


def characteristic_peak(signal, dt, *, significance=0.99, fmin=None,
                        window="hann", detrend="linear", candidate="ordinate"):
    """Is there a characteristic frequency above red noise?  (1-D signal [T].)

    1. freqs, P = psd(signal, dt) (Hann window, linear detrend by default);
    2. r = ar1_coefficient(signal); S = red_noise_background(freqs, P, dt, r);
    3. among the tested ordinates (f > 0, f >= fmin, not the Nyquist bin of an
       even T; M of them) take k* = argmax P_k (the largest spectral peak;
       ``candidate="ratio"``: k* = argmax P_k / S_k, the ordinate that stands
       highest above the background, which the same Sidak threshold tests
       exactly, since every ratio is Exp(1) under the null);
    4. ratio = P_k* / S_k*; threshold = peak_threshold(significance, M), i.e.
       -ln(1 - significance^(1/M)) (chi^2_2 with a Sidak correction);
    5. periodic = ratio > threshold.

    Returns a dict of 0-d arrays: ``periodic`` (bool), ``frequency`` (Hz, f_k*),
    ``ratio``, ``threshold``, ``r`` (the AR(1) coefficient), ``n_tested`` (M).
    jit-able (no branching on values); vmap it over a batch of signals.

    Caveats: the background's total variance includes any periodic component,
    and r is estimated from the whole signal, so a strong peak raises the
    background (conservative).  With the default candidate the peak is the
    largest ordinate, not the largest ratio: a peak above a weaker
    background can lose to low-frequency red power that is not
    significant (docs/reproduction.md 0.1 runs both).
    """
    if candidate not in ("ordinate", "ratio"):
        raise ValueError(f"candidate must be 'ordinate' or 'ratio', not {candidate!r}")
    freqs, power = psd(signal, dt, window=window, detrend=detrend)
    r = ar1_coefficient(signal, detrend=detrend)
    bg = red_noise_background(freqs, power, dt, r)
    valid = _tested_mask(freqs, jnp.shape(signal)[-1], fmin)
    score = power if candidate == "ordinate" else power / bg
    k = jnp.argmax(jnp.where(valid, score, -jnp.inf), axis=-1)
    pk = jnp.take_along_axis(power, k[..., None], axis=-1)[..., 0]
    bk = jnp.take_along_axis(bg, k[..., None], axis=-1)[..., 0]
    m = jnp.sum(valid)
    thr = peak_threshold(significance, m)
    ratio = pk / bk
    return {"periodic": ratio > thr, "frequency": freqs[k], "ratio": ratio,
            "threshold": thr, "r": r, "n_tested": m}


def soft_peak_frequency(signal, dt, *, temperature=0.5, fmin=None,
                        window="hann", detrend="linear", whiten=False):
    """Differentiable peak frequency (Hz): softmax-weighted mean frequency.

        f_soft = sum_k f_k softmax_k(ln P_k / temperature)
               = sum_k f_k P_k^(1/tau) / sum_k P_k^(1/tau)

    over the tested ordinates (f > 0, f >= fmin, not the Nyquist bin of an
    even T).  ``temperature`` tau is in natural-log units of power: the
    weights are P^(1/tau).  tau = 1 weights ordinates by P itself (the
    spectral centroid, biased toward the broad noise floor); tau -> 0 tends
    to the arg-max frequency, a staircase in the signal's frequency with
    near-zero gradient between bins and spikes where the arg-max bin changes.
    The default 0.5 (weights P^2) is the compromise measured on a Hann-windowed
    sinusoid (T = 2048, amplitude 1, noise rms ~0.1): bias < 0.1 bin and
    d f_soft / d f_true between about 0.7 and 1.3 across a bin (tau = 0.1:
    0 to 6; tau = 1: bias of ~4 bins from the noise floor).  With a weaker
    peak or a longer signal (more noise ordinates), lower tau or pass ``fmin``
    / ``whiten=True``.

    ``whiten=True`` uses ln(P / S) with S the AR(1) background (removes the
    red-noise tilt toward low frequencies).
    """
    freqs, power = psd(signal, dt, window=window, detrend=detrend)
    bg = None
    if whiten:
        bg = red_noise_background(freqs, power, dt,
                                  ar1_coefficient(signal, detrend=detrend))
    return soft_peak_of(freqs, power, jnp.shape(signal)[-1], temperature=temperature,
                        fmin=fmin, background=bg)


def soft_peak_of(freqs, power, n, *, temperature=0.5, fmin=None, background=None):
    """:func:`soft_peak_frequency` of a spectrum already computed by
    :func:`psd` from ``n`` samples (``background``: divide by it first)."""
    valid = _tested_mask(freqs, n, fmin)
    lp = jnp.log(jnp.where(valid, power, 1.0))
    if background is not None:
        lp = lp - jnp.log(jnp.where(valid, background, 1.0))
    logits = jnp.where(valid, lp / temperature, -jnp.inf)
    wts = jax.nn.softmax(logits, axis=-1)
    return jnp.sum(wts * freqs, axis=-1)


# --------------------------------------------------------------------------
# profiles from snapshots
# --------------------------------------------------------------------------

def _bins(d, y_max, bin_width):
    try:
        nb = int(math.ceil(float(y_max) / float(d) / float(bin_width) - 1e-9))
    except (TypeError, jax.errors.ConcretizationTypeError) as e:  # pragma: no cover
        raise TypeError("d, y_max and bin_width set the number of bins and must be "
                        "concrete numbers (close over them under jit/vmap)") from e
    nb = max(nb, 1)
    centres = (jnp.arange(nb) + 0.5) * bin_width
    return nb, centres


def _binned(y, d, bin_width, nb, mask):
    y = jnp.asarray(y)
    idx = jnp.floor(y / d / bin_width)
    ok = jnp.isfinite(y) & (idx >= 0) & (idx < nb)
    if mask is not None:
        ok = ok & jnp.broadcast_to(jnp.asarray(mask, bool), y.shape)
    idx = jnp.where(ok, idx, 0).astype(jnp.int32)
    return idx.ravel(), ok.ravel()


def density_profile(y, d, y_max, *, bin_width=0.1, mask=None):
    """Number density of disk centres versus height.

    ``y`` [S, n] (or [n], one snapshot): heights of disk centres, cm (y = 0 is
    the bottom plate).  Bins of width ``bin_width`` d from 0 to ``y_max``
    (K = ceil(y_max / (d bin_width)) bins; centres returned in units of d):

        density_k = (number of centres with y/d in bin k) / (bin_width * S)

    i.e. disks per unit height (in d) per snapshot; integrating over height
    (sum density * bin_width) gives the mean number of disks in [0, y_max).
    Divide by L/d for a number density per d^2.  Slots with ``mask`` False,
    non-finite y (the NaN padding of a batch) or y outside [0, y_max) are
    ignored.
    """
    y = jnp.asarray(y)
    n_snap = y.shape[0] if y.ndim > 1 else 1
    nb, centres = _bins(d, y_max, bin_width)
    idx, ok = _binned(y, d, bin_width, nb, mask)
    counts = jnp.zeros(nb, dtype=jnp.result_type(float)).at[idx].add(ok)
    return centres, counts / (bin_width * n_snap)


def _shift(x, s, fill):
    """x shifted by s (x_out[i] = x[i - s]), out-of-range entries = fill."""
    n = x.shape[-1]
    if s == 0:
        return x
    if abs(s) >= n:
        return jnp.full_like(x, fill)
    pad = jnp.full((abs(s),), fill, x.dtype)
    if s > 0:
        return jnp.concatenate([pad, x[:-s]])
    return jnp.concatenate([x[-s:], pad])


def layering_height(centres, density, d=1.0, *, spacing=LAYER_SPACING,
                    rel_prominence=0.25, smooth=0.0, bin_width=None):
    """How high periodic layering persists above the bottom plate.

    ``centres`` [K] (evenly spaced, units of d, as from :func:`density_profile`),
    ``density`` [K].  With h the bin width and s = round(spacing / h) bins
    (``spacing`` the layer spacing in d, default sqrt(3)/2 of a hexagonal
    packing), optionally after a Gaussian smoothing of standard deviation
    ``smooth`` d:

    * peak: bin i with rho_i > rho_j for i - s/2 <= j < i and rho_i >= rho_j for
      i < j <= i + s/2 (a local maximum within half a layer spacing);
    * prominence of a peak: rho_i - max(min_{i-s<=j<i} rho_j,
      min_{i<j<=i+s} rho_j) (depth of the shallower of the two valleys within
      one layer spacing; bins beyond the ends count as empty);
    * the first peak is the lowest one; a peak is *layered* if its prominence
      is >= ``rel_prominence`` x the first peak's prominence;
    * the layering height is the centre of the highest layered peak of the
      unbroken run of layered peaks from the bottom (the first non-layered peak
      ends the run).

    Returns a dict of 0-d arrays: ``height`` (units of d; 0 when there is no
    peak), ``height_cm`` (height * d), ``n_layers`` (peaks in the run),
    ``first_prominence``.  Not differentiable (arg-max based).  The bin width
    (from ``centres``, or ``bin_width`` in d) must be concrete: under
    jit/vmap pass ``bin_width=`` or close over ``centres``.
    """
    c = jnp.asarray(centres)
    rho = jnp.asarray(density, dtype=jnp.result_type(float))
    nb = rho.shape[-1]
    if bin_width is not None:
        h = float(bin_width)
    else:
        try:
            h = float(centres[1] - centres[0])
        except jax.errors.ConcretizationTypeError as e:
            raise TypeError("pass bin_width= (or concrete centres): the bin width "
                            "sets the peak window") from e
    s = max(1, int(round(spacing / h)))
    half = max(1, s // 2)
    if smooth and smooth > 0:
        sig = smooth / h
        m = int(math.ceil(4 * sig))
        kx = jnp.arange(-m, m + 1, dtype=rho.dtype)
        ker = jnp.exp(-0.5 * (kx / sig) ** 2)
        ker = ker / jnp.sum(ker)
        rho = jnp.convolve(rho, ker, mode="same")
    neg = -jnp.inf
    is_peak = jnp.ones(nb, bool)
    for j in range(1, half + 1):
        is_peak = is_peak & (rho > _shift(rho, j, neg)) & (rho >= _shift(rho, -j, neg))
    is_peak = is_peak & (rho > 0)
    lmin = jnp.full(nb, jnp.inf, rho.dtype)
    rmin = jnp.full(nb, jnp.inf, rho.dtype)
    for j in range(1, s + 1):
        lmin = jnp.minimum(lmin, _shift(rho, j, 0.0))
        rmin = jnp.minimum(rmin, _shift(rho, -j, 0.0))
    prom = rho - jnp.maximum(lmin, rmin)
    ar = jnp.arange(nb)
    first = jnp.min(jnp.where(is_peak, ar, nb))
    has = first < nb
    p0 = jnp.where(has, prom[jnp.minimum(first, nb - 1)], 0.0)
    layered = is_peak & (prom >= rel_prominence * p0) & (p0 > 0)
    bad = is_peak & ~layered
    first_bad = jnp.min(jnp.where(bad, ar, nb))
    run = layered & (ar < first_bad)
    last = jnp.max(jnp.where(run, ar, -1))
    height = jnp.where(last >= 0, c[jnp.maximum(last, 0)], 0.0)
    return {"height": height, "height_cm": height * d,
            "n_layers": jnp.sum(run), "first_prominence": p0}


def velocity_profile(y, vx, d, y_max, *, bin_width=0.5, mask=None):
    """Mean and spread of the horizontal velocity versus height.

    ``y``, ``vx`` [S, n] (or [n]); bins as in :func:`density_profile`
    (width ``bin_width`` d, centres in d).  Pooling every valid (snapshot,
    disk) sample whose centre lies in bin k (N_k of them):

        mean_k = sum vx / N_k,   std_k = sqrt(sum (vx - mean_k)^2 / N_k)

    (population std over disks and snapshots).  Empty bins give NaN.  Masked,
    non-finite (NaN padding) or out-of-range slots are ignored.
    Returns ``(centres [K], mean [K], std [K])``.
    """
    y = jnp.asarray(y)
    vx = jnp.asarray(vx)
    nb, centres = _bins(d, y_max, bin_width)
    m = jnp.isfinite(vx) if mask is None else (jnp.asarray(mask, bool) & jnp.isfinite(vx))
    idx, ok = _binned(y, d, bin_width, nb, m)
    v = jnp.where(ok, vx.ravel(), 0.0)
    dt_ = jnp.result_type(float)
    n = jnp.zeros(nb, dt_).at[idx].add(ok)
    s1 = jnp.zeros(nb, dt_).at[idx].add(v)
    mean = s1 / jnp.where(n > 0, n, 1.0)
    dev = jnp.where(ok, v - mean[idx], 0.0)
    s2 = jnp.zeros(nb, dt_).at[idx].add(dev * dev)
    std = jnp.sqrt(s2 / jnp.where(n > 0, n, 1.0))
    empty = n == 0
    return centres, jnp.where(empty, jnp.nan, mean), jnp.where(empty, jnp.nan, std)


def crossing_height(centres, profile, level):
    """Lowest height where ``profile`` rises through ``level``.

    The first pair of consecutive bins (i, i+1), both finite, with
    profile_i < level <= profile_{i+1}; linear interpolation between their
    centres: y = c_i + (level - p_i) (c_{i+1} - c_i) / (p_{i+1} - p_i).
    NaN if the profile never crosses upward (or already starts at/above the
    level with no upward crossing).
    """
    c = jnp.asarray(centres)
    p = jnp.asarray(profile)
    p0, p1 = p[:-1], p[1:]
    ok = jnp.isfinite(p0) & jnp.isfinite(p1) & (p0 < level) & (p1 >= level)
    i = jnp.argmax(ok)
    frac = (level - p0[i]) / jnp.where(ok[i], p1[i] - p0[i], 1.0)
    y = c[i] + frac * (c[i + 1] - c[i])
    return jnp.where(jnp.any(ok), y, jnp.nan)


def shear_band_width(centres, mean_vx, v_cover, *, lo=0.1, hi=0.9):
    """Width (units of ``centres``, i.e. d) of the shear band.

    With u = mean_vx / v_cover (the cover moves at v_cover; the bottom plate is
    at rest), the band runs from the height where u first rises through
    ``lo`` (10 %) to the height where it first rises through ``hi`` (90 %),
    each located by :func:`crossing_height` (linear interpolation between
    bin centres):

        width = y(u = hi) - y(u = lo)

    NaN when either level is never reached.  For a linear profile from 0 at
    y_a to v_cover at y_b the width is (hi - lo) (y_b - y_a).
    """
    u = jnp.asarray(mean_vx) / v_cover
    return crossing_height(centres, u, hi) - crossing_height(centres, u, lo)
