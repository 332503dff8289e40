"""A spectral peak described: its centroid, width, quality factor and
prominence against a local background, from a multitaper spectrum.

The peak test of :mod:`jaxgran.analysis.spectra` decides *whether* a record has a
characteristic peak (its largest periodogram ordinate against an AR(1)
red-noise background, Sidak-corrected). This module says *what* that peak
is, as a spectroscopist would: where its power is centred, how wide it
is, and how far it stands above the spectrum around it. The raw
periodogram is too noisy for that (each ordinate is chi^2_2, a 100 %
error), so the spectrum here is Thomson's multitaper estimate.

Contract: host code (numpy, scipy), not differentiated. ``signal [T]``
finite floats sampled every ``dt`` s; frequencies in Hz.

Definitions (the choices, named):

* **Multitaper spectrum** (Thomson, Proc. IEEE 70, 1055, 1982; Percival &
  Walden, *Spectral Analysis for Physical Applications*, 1993, ch. 7): the
  mean of the ``K = 2 NW - 1`` eigenspectra of the linearly detrended
  signal tapered by the discrete prolate spheroidal sequences of
  time-bandwidth ``NW`` (``NW = 4``: K = 7, each estimate with about 2K = 14
  degrees of freedom). Its frequency resolution is the full bandwidth
  ``2 W = 2 NW / (T dt)``: a line narrower than that is seen as that wide.
* **Local background** ``b(f)``: the median of the spectrum over two
  octaves on either side, ``[f / 4, 4 f]`` (a running median in log f,
  robust against the peak itself while it fills less than half of that
  window). The median of chi^2_2K / 2K ordinates lies at 0.953 of their
  mean (K = 7), so prominences read about 5 % high against a flat
  spectrum.
* **The peak**: the largest ``S / b`` within ``2 W`` of a given frequency
  (the peak test's, so that both describe one feature); its
  **prominence** ``S / b`` there. Around it, over four resolution widths
  either side (or down to a third of its frequency, whichever is nearer),
  the spectrum is fitted by Whittle's likelihood (each ordinate ``M
  chi^2_2K / 2K``) with ``b + A line_shape(f; fc, gamma, W)``: a
  Lorentzian of half-width gamma at fc seen through the tapers' window,
  taken as a box of half-width W. Its **FWHM** is 2 gamma, the line's own
  width with the tapers' broadening taken out; its **quality factor** ``Q
  = fc / FWHM``; its **centroid** ``sum f (S - b) / sum (S - b)`` over
  ``|f - fc| <= gamma + W``. Where the fit's centre leaves the window no
  line fits: the centroid is then taken over ``|f - f_top| <= 2 W`` and
  the width, Q and fit are NaN. ``resolved`` is False when the FWHM is within 1.5 times the
  resolution ``2 W``: the line may then be narrower than the fit can
  tell, and only ``q_lower = fc / max(FWHM, 1.5 res)`` is a bound.
"""

from __future__ import annotations

import math

import numpy as np

NW = 4.0
RESOLVED_FACTOR = 1.5


def multitaper_psd(signal, dt: float, *, nw: float = NW):
    """``(freqs [F], psd [F])``, the one-sided multitaper spectral density of
    ``signal [T]`` (module docstring), Parseval-normalised: ``sum(psd) df``
    is the mean over the tapers of ``sum_t h_t^2 x_t^2`` of the detrended
    signal (unit-energy tapers: a taper-weighted mean square, the variance
    for a stationary signal)."""
    from scipy.signal.windows import dpss
    x = np.asarray(signal, np.float64)
    T = len(x)
    if T < 8 or not np.all(np.isfinite(x)):
        raise ValueError(f"multitaper_psd: needs >= 8 finite samples, got {T}")
    t = np.arange(T) - (T - 1) / 2.0
    x = x - x.mean()
    x = x - t * np.sum(t * x) / np.sum(t * t)
    k = max(1, int(2 * nw) - 1)
    tapers = dpss(T, nw, Kmax=k)                       # [K, T], unit energy each
    spec = np.abs(np.fft.rfft(tapers * x[None, :], axis=-1)) ** 2
    psd = dt * spec.mean(0)
    psd[1:] *= 2.0
    if T % 2 == 0:
        psd[-1] /= 2.0
    freqs = np.fft.rfftfreq(T, dt)
    return freqs, psd


BACKGROUND_OCTAVES = 2.0
_BG_POINTS = 256


def local_background(freqs, psd, *, octaves: float = BACKGROUND_OCTAVES):
    """``b [F]``: the median of ``psd`` over ``[f 2^-octaves, f 2^octaves]``,
    evaluated at ``_BG_POINTS`` log-spaced frequencies and interpolated
    linearly in log f - log b (``b[0] = psd[0]``)."""
    f = np.asarray(freqs, np.float64)
    s = np.asarray(psd, np.float64)
    b = np.empty_like(s)
    b[0] = s[0]
    if len(f) < 3:
        b[1:] = s[1:]
        return b
    grid = np.geomspace(f[1], f[-1], _BG_POINTS)
    k = 2.0 ** octaves
    lo = np.searchsorted(f, grid / k, side="left")
    hi = np.searchsorted(f, grid * k, side="right")
    med = np.array([np.median(s[max(a, 1):max(c, a + 1)]) for a, c in zip(lo, hi)])
    med = np.maximum(med, np.finfo(np.float64).tiny)
    b[1:] = np.exp(np.interp(np.log(f[1:]), np.log(grid), np.log(med)))
    return b


def line_shape(f, fc, gamma, half_band):
    """A Lorentzian of half-width ``gamma`` at ``fc`` seen through the
    multitaper's spectral window, taken as a box of half-width
    ``half_band`` (W; the tapers' window is nearly flat on [-W, W]):
    ``[atan((f - fc + W) / g) - atan((f - fc - W) / g)] / (2 atan(W / g))``,
    1 at the centre. ``gamma -> 0`` is a line (the box), ``gamma >> W`` the
    Lorentzian ``1 / (1 + ((f - fc) / gamma)^2)``."""
    g = max(gamma, 1e-12 * half_band)
    x = np.asarray(f) - fc
    return (np.arctan((x + half_band) / g) - np.arctan((x - half_band) / g)) / (
        2.0 * math.atan(half_band / g))


def _fit_line(f, S, bg, f0, half_band, k_tapers):
    """Whittle fit of ``S = bg + A line_shape(f; fc, gamma, W)`` to the
    multitaper estimate ``S`` (each ordinate ``M chi^2_2K / 2K``): returns
    ``(fc, gamma, A)``."""
    from scipy.optimize import minimize
    a0 = max(float(np.max(S - bg)), 1e-300)

    def nll(q):
        fc, lg, la = q
        m = bg + np.exp(la) * line_shape(f, fc, math.exp(lg), half_band)
        return k_tapers * float(np.sum(np.log(m) + S / m))
    best = None
    for g in (0.1 * half_band, half_band, 4.0 * half_band):
        r = minimize(nll, [f0, math.log(g), math.log(a0)], method="Nelder-Mead",
                     options=dict(xatol=1e-7, fatol=1e-10, maxiter=4000))
        if best is None or r.fun < best.fun:
            best = r
    fc, lg, la = best.x
    return float(fc), float(np.exp(lg)), float(np.exp(la))


def describe_peak(signal, dt: float, frequency_hz: float, *, nw: float = NW) -> dict:
    """The peak of ``signal`` nearest ``frequency_hz`` (module docstring):
    ``centroid_hz``, ``fit_center_hz``, ``top_hz`` (its largest S / b),
    ``fwhm_hz``, ``q``, ``q_lower`` (``fc / max(FWHM, 1.5 res)``: what an
    unresolved peak's Q is at least), ``prominence`` (S / b at the top),
    ``band_hz`` (lo, hi), ``resolution_hz`` (2 W), ``resolved``, ``nw``."""
    freqs, psd = multitaper_psd(signal, dt, nw=nw)
    return spectrum_peak(freqs, psd, frequency_hz, resolution_hz=2.0 * nw / (len(signal) * dt),
                         k_tapers=max(1, int(2 * nw) - 1), nw=nw)


def spectrum_peak(freqs, psd, frequency_hz: float, *, resolution_hz: float, k_tapers: int,
                  nw: float = NW) -> dict:
    """:func:`describe_peak` of a spectrum already estimated (``k_tapers``
    eigenspectra averaged, of resolution ``resolution_hz``): the same
    numbers, so that an exact spectrum can be described as an estimate
    is."""
    res = resolution_hz
    nan = float("nan")
    out = dict(centroid_hz=nan, fit_center_hz=nan, top_hz=nan, fwhm_hz=nan, q=nan,
               q_lower=nan, prominence=nan, band_hz=(nan, nan), resolution_hz=res,
               resolved=False, nw=nw)
    if not math.isfinite(frequency_hz):
        return out
    bg = local_background(freqs, psd)
    ratio = psd / bg
    near = np.nonzero((np.abs(freqs - frequency_hz) <= res) & (freqs > 0))[0]
    if not len(near):
        return out
    top = int(near[np.argmax(ratio[near])])
    # The fit's window: four resolution widths either side, or down to a
    # third of the top frequency, whichever is narrower on the low side.
    lo_f = max(freqs[1], freqs[top] - 4.0 * res, freqs[top] / 3.0)
    hi_f = freqs[top] + (freqs[top] - lo_f)
    win = (freqs >= lo_f) & (freqs <= hi_f)
    fc, g, A = _fit_line(freqs[win], psd[win], bg[win], float(freqs[top]), 0.5 * res,
                         k_tapers)
    w = np.clip(psd - bg, 0.0, None)
    if not lo_f <= fc <= hi_f:
        # No line fits: the centroid over the top's resolution band alone.
        band = np.abs(freqs - freqs[top]) <= res
        out.update(top_hz=float(freqs[top]), prominence=float(ratio[top]),
                   centroid_hz=float(np.sum(freqs[band] * w[band]) / np.sum(w[band]))
                   if np.sum(w[band]) > 0 else float(freqs[top]))
        return out
    inside = win & (np.abs(freqs - fc) <= g + 0.5 * res)
    centroid = (float(np.sum(freqs[inside] * w[inside]) / np.sum(w[inside]))
                if inside.any() and np.sum(w[inside]) > 0 else fc)
    fwhm = 2.0 * g
    out.update(centroid_hz=centroid, fit_center_hz=fc, top_hz=float(freqs[top]), fwhm_hz=fwhm,
               q=fc / fwhm if fwhm > 0 else float("inf"), prominence=float(ratio[top]),
               band_hz=(fc - g, fc + g), resolved=bool(fwhm > RESOLVED_FACTOR * res),
               q_lower=fc / max(fwhm, RESOLVED_FACTOR * res))
    return out
