"""jaxgran.analysis.peaks: the multitaper spectrum and a peak's centre, width and Q,
on processes whose spectra are known exactly."""
import math

import numpy as np
from scipy.signal import lfilter

from jaxgran.analysis import peaks as PK

DT = 1e-4
T = 2 ** 15
R, F0 = 0.995, 0.02          # AR(2) poles R exp(+-2 pi i F0), F0 in cycles per sample


def _ar2(seed, n=T, r=R, f0=F0):
    a1, a2 = 2 * r * math.cos(2 * math.pi * f0), -r * r
    e = np.random.default_rng(seed).standard_normal(n + 2000)
    return lfilter([1.0], [1.0, -a1, -a2], e)[2000:], (a1, a2)


def test_multitaper_parseval():
    """sum(psd) df is the mean over the tapers of sum_t h_t^2 x_t^2 of the
    detrended signal (unit-energy tapers), to rounding."""
    from scipy.signal.windows import dpss
    x, _ = _ar2(0, n=4096)
    f, s = PK.multitaper_psd(x, DT)
    t = np.arange(len(x)) - (len(x) - 1) / 2
    y = x - x.mean()
    y = y - t * np.sum(t * y) / np.sum(t * t)
    h = dpss(len(x), PK.NW, Kmax=int(2 * PK.NW) - 1)
    np.testing.assert_allclose(np.sum(s) * (f[1] - f[0]), np.mean(np.sum(h ** 2 * y ** 2, -1)),
                               rtol=1e-10)


def test_a_line_is_centred_and_unresolved():
    t = np.arange(T) * DT
    x = np.sin(2 * np.pi * 123.4 * t) + 0.1 * np.random.default_rng(0).standard_normal(T)
    d = PK.describe_peak(x, DT, 120.0)
    assert abs(d["centroid_hz"] - 123.4) < 0.1 * d["resolution_hz"]
    assert not d["resolved"] and d["fwhm_hz"] < d["resolution_hz"]
    assert d["prominence"] > 1e4
    np.testing.assert_allclose(d["q_lower"], d["fit_center_hz"] / (1.5 * d["resolution_hz"]))


def test_a_resonance_has_its_exact_width_and_q():
    """A noise-driven AR(2) resonance: its exact spectrum
    S(f) ~ 1 / |1 - a1 e^{-i w} - a2 e^{-2 i w}|^2 peaks at 200 Hz with a
    half-power width of (1 - r) / (pi dt) = 15.92 Hz, Q = 12.57. The fit of
    the exact spectrum recovers that width to 5 % (measured 3.7 %: the line
    of an AR(2) is not exactly a Lorentzian, and the fit's model widens it
    by the tapers' window, which the exact spectrum has not been through);
    over 8 records of 3.3 s the estimates' mean is within 10 % of that
    fit, the centre within 1 %."""
    _, (a1, a2) = _ar2(0)
    f = np.fft.rfftfreq(T, DT)
    w = 2 * np.pi * f * DT
    exact = 2 * DT / np.abs(1 - a1 * np.exp(-1j * w) - a2 * np.exp(-2j * w)) ** 2
    ref = PK.spectrum_peak(f, exact, 200.0, resolution_hz=2 * PK.NW / (T * DT), k_tapers=10 ** 4)
    fc, g = ref["fit_center_hz"], 0.5 * ref["fwhm_hz"]
    fwhm = (1 - R) / (math.pi * DT)
    assert abs(2 * g / fwhm - 1) < 0.05 and abs(fc / (F0 / DT) - 1) < 0.002
    est = [PK.describe_peak(_ar2(s)[0], DT, 200.0) for s in range(8)]
    assert all(e["resolved"] for e in est)
    assert abs(np.mean([e["fwhm_hz"] for e in est]) / (2 * g) - 1) < 0.10
    assert abs(np.mean([e["centroid_hz"] for e in est]) / 200.0 - 1) < 0.01
    assert abs(np.mean([e["q"] for e in est]) / (fc / (2 * g)) - 1) < 0.15


def test_no_peak_where_asked_is_nan():
    x, _ = _ar2(1, n=1024)
    assert math.isnan(PK.describe_peak(x, DT, float("nan"))["centroid_hz"])
    assert math.isnan(PK.describe_peak(x, DT, 1e9)["centroid_hz"])
