"""Slip events of a shear-force record: the force drops, their sizes and spacing.

Stick-slip is a relaxation oscillation: while the bed sticks, the force on
the cover rises at the rate the drive loads it; when the bed slips, the
force drops, fast. A record can instead show a resonance (a spectral peak
from a symmetric oscillation, rises and falls alike) or noise. This module
finds the drops of a record and says which of these it shows; the spectral
side is :func:`jaxgran.analysis.spectra.characteristic_peak`, and
:func:`jaxgran.analysis.report.analyze_file` combines the two with :func:`kind_of`.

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

Calibrated against surrogates (:func:`surrogate_test`, issue 29): the
detector's threshold scales with the increments' spread, so its event
count and its slip kinds are functions of the spectrum as well as of
slips. Each record is therefore compared with ``n`` surrogates of itself
that keep its periodogram but randomise the Fourier phases
(:func:`phase_surrogates`; the surrogate test of Theiler et al., Physica
D 58, 77, 1992). A surrogate is a time-symmetric process with the record's
spectrum: whatever the surrogates earn, the record's spectrum alone
earns. (The amplitude-adjusted IAAFT surrogates
of Schreiber & Schmitz, Phys. Rev. Lett. 77, 635, 1996, keep the values'
distribution too, but on a near-periodic record such as a sawtooth they
converge to shifted copies of the record itself, stick-slip included:
measured on the test's sawtooth, 1 surrogate of 19 at any number of
iterations; they are no null for this test.) So

* ``slip_rate_surrogate_hz`` (their median rate) is the rate of events
  that the record's spectrum makes by itself, and ``slip_rate_p`` the
  one-sided rank p-value of the record's rate among them (``(1 + #{surr
  >= record}) / (n + 1)``);
* ``asymmetry`` = (slip events - rise events) / (their sum); its test
  statistic is the excess of slip events over rise events, with the rank
  p-value ``asymmetry_p``: stick-slip is time-asymmetric, surrogates are
  not;
* a slip kind (stick-slip, intermittent slips) stands only where the
  record's excess beats every surrogate's (the rank test at the level
  ``1 / (n + 1)``, 0.05 with the default 19); otherwise the surrogates
  earn the evidence it rests on, the verdict is the spectral one
  (resonance or noise) and ``slip_kind_rejected`` says so. Surrogates may
  earn a slip kind themselves (``surrogate_slip_kinds``): a near-periodic
  record's surrogates are random periodic waveforms, and some of those
  have a fast drop; what decides is whether the record is more asymmetric
  than all of them. The spectral
  verdict is not tested this way: the surrogates keep the spectrum, so they
  would earn any spectral verdict the record earns; its null is the AR(1)
  red noise of :func:`jaxgran.analysis.spectra.characteristic_peak`.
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


def phase_surrogates(force, n: int, *, seed: int = 0):
    """``[n, T]`` phase-randomised surrogates of ``force [T]`` (module
    docstring): the line through the record's end points removed, the phase of every
    Fourier component but the mean (and the Nyquist one, which stays real)
    drawn uniformly at random, the amplitudes kept, the line added back.
    Each keeps exactly the periodogram of the record less its end-point
    line; it is a realisation of a time-symmetric process (Gaussian in the
    limit of many incommensurate components; a near-periodic record's
    surrogates are random periodic waveforms)."""
    f = np.asarray(force, np.float64)
    T = len(f)
    # The line through the end points: the rest starts and ends at 0, so
    # its periodic continuation has no jump, whose broadband power the
    # surrogates would otherwise spread over the whole record.
    trend = f[0] + (f[-1] - f[0]) * np.arange(T) / max(T - 1, 1)
    spec = np.fft.rfft(f - trend)
    rng = np.random.default_rng(seed)
    phase = np.exp(2j * np.pi * rng.random((n, len(spec))))
    phase[:, 0] = 1.0
    if T % 2 == 0:
        phase[:, -1] = rng.choice([-1.0, 1.0], size=n)
    return np.fft.irfft(spec[None, :] * phase, n=T, axis=-1) + trend[None, :]


def _asymmetry(n_slip, n_rise):
    tot = n_slip + n_rise
    return (n_slip - n_rise) / tot if tot else 0.0


def _excess(stats):
    return stats["slip_events"] - stats["rise_events"]


N_SURROGATES = 19


def surrogate_test(force, dt: float, *, periodic, n: int = N_SURROGATES, seed: int = 0,
                   z: float = Z_SLIP, stats: dict | None = None) -> dict:
    """The detector calibrated against ``n`` phase-randomised surrogates of its own
    record (module docstring): ``signal_kind`` (the calibrated verdict),
    ``signal_kind_raw`` (:func:`kind_of` alone), ``slip_kind_rejected``,
    ``slip_rate_surrogate_hz``, ``slip_rate_p``, ``asymmetry``,
    ``asymmetry_p``, ``surrogate_slip_kinds`` (how many surrogates earn a
    slip kind), ``n_surrogates``. ``stats``: the record's
    :func:`slip_statistics`, if already computed."""
    f = np.asarray(force, np.float64)
    st = slip_statistics(f, dt, z=z) if stats is None else stats
    raw = kind_of(st, periodic=periodic)
    T = len(f) * dt
    rates, excess, slip_kinds = [], [], 0
    for sg in phase_surrogates(f, n, seed=seed):
        ss = slip_statistics(sg, dt, z=z)
        rates.append(ss["slip_events"] / T)
        excess.append(_excess(ss))
        slip_kinds += kind_of(ss, periodic=False) in KINDS[:2]
    rates, excess = np.array(rates), np.array(excess)
    rate0 = st["slip_events"] / T
    p_rate = (1 + int(np.sum(rates >= rate0))) / (n + 1)
    p_asym = (1 + int(np.sum(excess >= _excess(st)))) / (n + 1)
    alpha = 1.0 / (n + 1)
    kind = raw
    rejected = False
    if raw in KINDS[:2] and not p_asym <= alpha:
        rejected = True
        kind = None if periodic is None else ("resonance" if periodic else "noise")
    return dict(signal_kind=kind, signal_kind_raw=raw, slip_kind_rejected=rejected,
                slip_rate_surrogate_hz=float(np.median(rates)) if n else float("nan"),
                slip_rate_p=p_rate,
                asymmetry=float(_asymmetry(st["slip_events"], st["rise_events"])),
                asymmetry_p=p_asym,
                surrogate_slip_kinds=int(slip_kinds), n_surrogates=int(n))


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
