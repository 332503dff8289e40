"""Slip events of a shear-force record: the force drops, their sizes and spacing.

Stick-slip is a relaxation oscillation: while the bed sticks, the force on
the cover rises at the rate the drive loads it; when the bed slips, the
force drops, fast. A record can instead show a resonance (a spectral peak
from a symmetric oscillation, rises and falls alike) or noise. This module
finds the drops of a record and says which of these it shows; the spectral
side is :func:`jaxgran.analysis.characteristic_peak` (report.py combines
the two in :func:`signal_kind`).

Contract: ``force [T]`` (numpy, float), one record every ``dt`` seconds (the
window means of ``-cover_force_x``: the force the grains exert against the
cover's motion, dyn). Host code, not differentiated.

Definitions (the choices, named; docs/reproduction.md 1.6):

* **drop**: a maximal run of consecutive decreases, ``F[a] > F[a+1] > ... >
  F[b]``; its size ``F[a] - F[b]`` and duration ``(b - a) dt``;
* **noise scale** ``sigma``: 1.4826 x the median absolute deviation of the
  record-to-record increments ``F[k+1] - F[k]`` (the standard deviation for
  Gaussian increments, and robust against the slips themselves, which are
  few);
* **slip event**: a drop larger than ``Z_SLIP = 4`` standard deviations of
  the sum of its ``b - a`` increments were they independent noise, size >
  ``Z_SLIP sigma sqrt(b - a)``. Independent Gaussian increments make such a
  drop about once in 3e4 drops (a 4-sigma tail), under one per record here;
* **intervals**: the times between the starts of consecutive events; their
  coefficient of variation ``interval_cv`` (std / mean) is about 1 for
  events at random (a Poisson process) and 0 for a clock;
* **slip fraction**: the events' mean duration over the mean interval: the
  part of a cycle the force spends dropping. A relaxation oscillation drops
  fast (a small fraction); a sinusoid spends half of each period falling;
* **loading rate**: the median over the gaps between events of the rise
  ``(F[a_next] - F[b]) / (t_a_next - t_b)`` [dyn/s].

Kinds (:func:`kind_of`):

* ``"stick-slip"``: at least ``MIN_EVENTS`` events, regular (``interval_cv <
  MAX_CV_REGULAR``) and fast (slip fraction below ``MAX_SLIP_FRACTION``);
* ``"intermittent slips"``: at least ``MIN_EVENTS`` events at irregular
  times (``interval_cv >= MAX_CV_REGULAR``: avalanches, not a clock);
* otherwise (few events, or regular ones that fall as slowly as they rise:
  a symmetric oscillation) ``"resonance"`` if the spectrum has a
  significant peak, else ``"noise"``.
"""

from __future__ import annotations

import numpy as np

Z_SLIP = 4.0
MIN_EVENTS = 5
MAX_CV_REGULAR = 0.5
MAX_SLIP_FRACTION = 0.25
KINDS = ("stick-slip", "intermittent slips", "resonance", "noise")


def drops(force):
    """The drops of ``force [T]``: ``(start, end)`` index arrays, each drop a
    maximal run of decreases from ``force[start]`` to ``force[end]``."""
    f = np.asarray(force, np.float64)
    down = np.diff(f) < 0
    if not down.any():
        return np.zeros(0, int), np.zeros(0, int)
    edge = np.diff(np.concatenate([[0], down.astype(np.int8), [0]]))
    return np.nonzero(edge == 1)[0], np.nonzero(edge == -1)[0]


def noise_scale(force) -> float:
    """1.4826 x the median absolute deviation of the increments [dyn]."""
    inc = np.diff(np.asarray(force, np.float64))
    return float(1.4826 * np.median(np.abs(inc - np.median(inc)))) if len(inc) else float("nan")


def slip_events(force, dt: float, *, z: float = Z_SLIP) -> dict:
    """The slip events of ``force [T]`` sampled every ``dt`` s (module
    docstring) as arrays: ``start``, ``end`` (indices), ``size`` [dyn],
    ``duration`` [s], and the record's ``sigma`` [dyn]."""
    f = np.asarray(force, np.float64)
    a, b = drops(f)
    sigma = noise_scale(f)
    size = f[a] - f[b] if len(a) else np.zeros(0)
    keep = size > z * sigma * np.sqrt(np.maximum(b - a, 1))
    return dict(start=a[keep], end=b[keep], size=size[keep], duration=(b[keep] - a[keep]) * dt,
                sigma=sigma)


def slip_statistics(force, dt: float, *, z: float = Z_SLIP) -> dict:
    """Numbers of the slip events of one record (floats; NaN where there are
    too few events for a number): ``slip_events``, ``slip_rate_hz``,
    ``slip_size_median_dyn``, ``slip_size_p90_dyn``, ``slip_size_max_dyn``,
    ``slip_size_over_mean`` (median size / mean force), ``slip_interval_s``
    (mean), ``slip_interval_cv``, ``slip_fraction``,
    ``loading_rate_dyn_s``, ``noise_sigma_dyn``."""
    f = np.asarray(force, np.float64)
    ev = slip_events(f, dt, z=z)
    n = len(ev["size"])
    T = len(f) * dt
    nan = float("nan")
    out = dict(slip_events=n, slip_rate_hz=n / T if T > 0 else nan,
               noise_sigma_dyn=ev["sigma"],
               slip_size_median_dyn=float(np.median(ev["size"])) if n else nan,
               slip_size_p90_dyn=float(np.percentile(ev["size"], 90)) if n else nan,
               slip_size_max_dyn=float(ev["size"].max()) if n else nan)
    mean_f = float(np.mean(f)) if len(f) else nan
    out["slip_size_over_mean"] = (out["slip_size_median_dyn"] / mean_f
                                  if n and mean_f != 0 else nan)
    if n >= 2:
        gaps = np.diff(ev["start"]) * dt
        out["slip_interval_s"] = float(gaps.mean())
        out["slip_interval_cv"] = float(gaps.std() / gaps.mean())
        out["slip_fraction"] = float(ev["duration"].mean() / gaps.mean())
        t_rise = (ev["start"][1:] - ev["end"][:-1]) * dt
        rise = f[ev["start"][1:]] - f[ev["end"][:-1]]
        ok = t_rise > 0
        out["loading_rate_dyn_s"] = float(np.median(rise[ok] / t_rise[ok])) if ok.any() else nan
    else:
        out.update(slip_interval_s=nan, slip_interval_cv=nan, slip_fraction=nan,
                   loading_rate_dyn_s=nan)
    return out


def kind_of(stats: dict, *, periodic) -> str | None:
    """What a record shows (module docstring): one of ``KINDS`` from its
    :func:`slip_statistics` and its spectral verdict ``periodic`` (bool;
    None: unknown, and then None unless the drops decide)."""
    if stats["slip_events"] >= MIN_EVENTS:
        regular = stats["slip_interval_cv"] < MAX_CV_REGULAR
        if regular and stats["slip_fraction"] < MAX_SLIP_FRACTION:
            return "stick-slip"
        if not regular:
            return "intermittent slips"
        # Regular but slow falls: a symmetric oscillation, for the spectrum.
    if periodic is None:
        return None
    return "resonance" if periodic else "noise"
