"""Slip events of a shear-force record: the force drops, their sizes and spacing.

Stick-slip is a relaxation oscillation: while the bed sticks, the force on
the cover rises at the rate the drive loads it; when the bed slips, the
force drops, fast. A record can instead show a resonance (a spectral peak
from a symmetric oscillation, rises and falls alike) or noise. This module
finds the drops of a record and says which of these it shows; the spectral
side is :func:`jaxgran.analysis.characteristic_peak`, and
:func:`jaxgran.report.analyze_file` combines the two with :func:`kind_of`.

Contract: ``force [T]`` (numpy, finite floats), one record every ``dt``
seconds (the window means of ``-cover_force_x``: the force the grains exert
against the cover's motion, dyn). Host code, not differentiated.

Definitions (the choices, named; docs/reproduction.md 1.6):

* **increments** ``delta_k = F[k+1] - F[k]``; their **drift** ``mu`` (the
  median: the loading per record of a record that mostly rises) and
  **noise scale** ``sigma`` (1.4826 x their median absolute deviation, the
  standard deviation of Gaussian increments, robust against the few slips;
  1.2533 x the mean absolute deviation where more than half the increments
  are equal and the median one is 0);
* **drop**: a maximal run of decreases, ``F[a] > F[a+1] > ... > F[b]``; its
  size ``F[a] - F[b]`` and duration ``(b - a) dt``; a **rise** the same
  for increases;
* **slip event**: a drop that beats the drift by more than ``z`` standard
  deviations of a sum of ``b - a`` independent increments, ``F[a] - F[b] +
  mu (b - a) > z sigma sqrt(b - a)``; a **rise event** the same for a rise,
  against the drift. ``z`` is ``Z_SLIP = 4`` or, for long records, the
  one-sided Gaussian quantile of ``1 - 0.5 / T`` (about half a false event
  per record for one-record drops of Gaussian noise; longer drops of a
  random walk make about 2.5 times that, measured);
* **asymmetry**: noise, a random walk and a sinusoid rise as they fall, so
  their rise events are as many as their slip events; a stick-slip record
  loads slowly (no rise events) and slips fast. The slip kinds need at
  least ``ASYMMETRY`` slip events per rise event;
* **intervals**: the times between the starts of consecutive slip events;
  their coefficient of variation ``interval_cv`` (std / mean) is about 1
  for events at random (a Poisson process) and 0 for a clock;
* **slip fraction**: the events' mean duration over the mean interval: the
  part of a cycle the force spends dropping (a sinusoid: one half). A drop
  lasts at least one record, so a stick-slip period shorter than 4 records
  cannot pass ``MAX_SLIP_FRACTION``;
* **loading rate**: the median over the gaps between events of the rise
  ``(F[a_next] - F[b]) / (t_a_next - t_b)`` [dyn/s].

Kinds (:func:`kind_of`):

* ``"stick-slip"``: at least ``MIN_EVENTS`` slip events, asymmetric,
  regular (``interval_cv < MAX_CV_REGULAR``) and fast (slip fraction below
  ``MAX_SLIP_FRACTION``);
* ``"intermittent slips"``: at least ``MIN_EVENTS`` slip events, asymmetric,
  at irregular times (``interval_cv >= MAX_CV_REGULAR``: avalanches, not a
  clock);
* otherwise (few events, as many rises, or regular ones that fall as
  slowly as they rise) ``"resonance"`` if the spectrum has a significant
  peak, else ``"noise"``.
"""

from __future__ import annotations

from statistics import NormalDist

import numpy as np

Z_SLIP = 4.0
MIN_EVENTS = 5
ASYMMETRY = 3.0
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


def drift_and_noise(force):
    """``(mu, sigma)`` of the increments of ``force`` [dyn per record]: the
    median and the robust standard deviation (module docstring)."""
    inc = np.diff(np.asarray(force, np.float64))
    if not len(inc):
        return float("nan"), float("nan")
    mu = float(np.median(inc))
    sigma = 1.4826 * float(np.median(np.abs(inc - mu)))
    if sigma == 0.0:
        sigma = 1.2533 * float(np.mean(np.abs(inc - mu)))
    return mu, sigma


def threshold_z(n_records: int, z: float = Z_SLIP) -> float:
    """``max(z, q)`` with ``q`` the one-sided Gaussian quantile of ``1 - 0.5 /
    n_records``."""
    return max(z, NormalDist().inv_cdf(1.0 - 0.5 / max(n_records, 1)))


def _events(f, mu, sigma, z):
    a, b = drops(f)
    size = f[a] - f[b]
    k = b - a
    keep = size + mu * k > z * sigma * np.sqrt(k)
    return a[keep], b[keep], size[keep]


def slip_events(force, dt: float, *, z: float = Z_SLIP) -> dict:
    """The slip events of ``force [T]`` sampled every ``dt`` s (module
    docstring) as arrays: ``start``, ``end`` (indices), ``size`` [dyn],
    ``duration`` [s]; and the record's ``mu``, ``sigma`` [dyn per record],
    the threshold ``z`` used and the number of rise events ``rises``."""
    f = np.asarray(force, np.float64)
    if not np.all(np.isfinite(f)):
        raise ValueError("slip_events: the force record has non-finite values; pass its finite "
                         "part")
    mu, sigma = drift_and_noise(f)
    zz = threshold_z(len(f), z)
    if not sigma > 0:               # constant (or fewer than two records): no events
        e = np.zeros(0, int)
        return dict(start=e, end=e, size=np.zeros(0), duration=np.zeros(0), mu=mu,
                    sigma=sigma, z=zz, rises=0)
    a, b, size = _events(f, mu, sigma, zz)
    rises = len(_events(-f, -mu, sigma, zz)[0])
    return dict(start=a, end=b, size=size, duration=(b - a) * dt, mu=mu, sigma=sigma, z=zz,
                rises=rises)


def slip_statistics(force, dt: float, *, z: float = Z_SLIP) -> dict:
    """Numbers of the slip events of one record (floats; NaN where there are
    too few events for a number): ``slip_events``, ``rise_events``,
    ``slip_rate_hz``, ``slip_size_median_dyn``, ``slip_size_p90_dyn``,
    ``slip_size_max_dyn``, ``slip_size_over_mean`` (median size / mean
    force), ``slip_interval_s`` (mean), ``slip_interval_cv``,
    ``slip_fraction``, ``loading_rate_dyn_s``, ``noise_sigma_dyn``,
    ``drift_dyn_s`` (mu / dt) and ``slip_z`` (the threshold used)."""
    f = np.asarray(force, np.float64)
    ev = slip_events(f, dt, z=z)
    n = len(ev["size"])
    T = len(f) * dt
    nan = float("nan")
    out = dict(slip_events=n, rise_events=ev["rises"], slip_rate_hz=n / T if T > 0 else nan,
               noise_sigma_dyn=ev["sigma"], drift_dyn_s=ev["mu"] / dt, slip_z=ev["z"],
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
    n = stats["slip_events"]
    if n >= MIN_EVENTS and n >= ASYMMETRY * stats["rise_events"]:
        regular = stats["slip_interval_cv"] < MAX_CV_REGULAR
        if regular and stats["slip_fraction"] < MAX_SLIP_FRACTION:
            return "stick-slip"
        if not regular:
            return "intermittent slips"
        # Regular but slow falls: a symmetric oscillation, for the spectrum.
    if periodic is None:
        return None
    return "resonance" if periodic else "noise"
