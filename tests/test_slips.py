"""jaxgran.analysis.slips: slip events on records whose drops are known exactly."""
import numpy as np
import pytest

from jaxgran.analysis import slips as SL

DT = 1e-4          # s per record
T = 4000


def sawtooth(period, size, *, noise=0.0, seed=0, drop_records=1):
    """Loading at size / period dyn/s for ``period`` s, then a drop of
    ``size`` over ``drop_records`` records; around a mean of 100 dyn."""
    k = round(period / DT)
    t = np.arange(T)
    phase = t % k
    rise = size * phase / (k - drop_records)
    fall = size * (1 - (phase - (k - drop_records)) / drop_records)
    f = 100.0 + np.where(phase < k - drop_records, rise, fall)
    return f + noise * np.random.default_rng(seed).standard_normal(T)


def test_drops_are_the_maximal_runs_of_decreases():
    a, b = SL.drops([0, 1, 0.5, 0.2, 0.3, 0.1, 0.1, 0.0])
    assert a.tolist() == [1, 4, 6] and b.tolist() == [3, 5, 7]
    assert [len(x) for x in SL.drops([1, 2, 3])] == [0, 0]


def test_sawtooth_gives_its_slips_their_size_interval_and_loading_rate():
    period, size = 0.02, 30.0
    f = sawtooth(period, size, noise=0.05)
    st = SL.slip_statistics(f, DT)
    n_cycles = T * DT / period
    assert abs(st["slip_events"] - n_cycles) <= 1
    # (Noise can move a drop's start by one record.)
    assert abs(st["slip_interval_s"] - period) <= DT
    assert st["slip_interval_cv"] < 0.02
    assert st["rise_events"] == 0          # the loading is slow: no rise beats the drift
    np.testing.assert_allclose(st["slip_size_median_dyn"], size, rtol=0.02)
    # Loading at size / (period - one record) dyn/s.
    np.testing.assert_allclose(st["loading_rate_dyn_s"], size / (period - DT), rtol=0.02)
    assert st["slip_fraction"] < 0.05
    assert SL.kind_of(st, periodic=True) == "stick-slip"
    np.testing.assert_allclose(st["noise_sigma_dyn"], 0.05 * np.sqrt(2), rtol=0.1)


def test_sawtooth_kind_does_not_hang_on_the_seed():
    kinds = [SL.kind_of(SL.slip_statistics(sawtooth(0.02, 30.0, noise=0.05, seed=s), DT),
                        periodic=True) for s in range(20)]
    assert set(kinds) == {"stick-slip"}


def test_white_noise_has_no_slip_events():
    for seed in range(5):
        f = 100.0 + np.random.default_rng(seed).standard_normal(T)
        st = SL.slip_statistics(f, DT)
        assert st["slip_events"] <= 1
        assert SL.kind_of(st, periodic=False) == "noise"


@pytest.mark.parametrize("seed", range(4))
def test_a_long_random_walk_is_noise(seed):
    # As long as the 10.5 s record of docs/reproduction.md 1.5: the
    # threshold grows with the record, and rises balance the drops.
    n = 124_136
    f = 100.0 + np.cumsum(np.random.default_rng(seed).standard_normal(n))
    st = SL.slip_statistics(f, DT)
    assert st["slip_z"] > SL.Z_SLIP
    assert st["slip_events"] < SL.MIN_EVENTS or st["slip_events"] < SL.ASYMMETRY * st["rise_events"]
    assert SL.kind_of(st, periodic=False) == "noise"


@pytest.mark.parametrize("width", [5, 20, 50])
def test_correlated_noise_is_not_slips(width):
    rng = np.random.default_rng(width)
    x = np.arange(-3 * width, 3 * width + 1)
    kernel = np.exp(-0.5 * (x / width) ** 2)
    for seed in range(3):
        e = np.random.default_rng([width, seed]).standard_normal(T + len(x))
        f = 100.0 + np.convolve(e, kernel / kernel.sum(), mode="valid")[:T]
        st = SL.slip_statistics(f, DT)
        assert SL.kind_of(st, periodic=False) == "noise", st
    del rng


def test_constant_quantised_and_short_records():
    st = SL.slip_statistics(np.full(100, 3.0), DT)
    assert st["slip_events"] == 0 and SL.kind_of(st, periodic=False) == "noise"
    f = np.full(1000, 3.0)
    f[::10] += 1e-6                         # most increments 0: sigma from the mean deviation
    st = SL.slip_statistics(f, DT)
    # Its bumps rise as they fall: no slips, whatever the counts.
    assert st["noise_sigma_dyn"] > 0 and abs(st["rise_events"] - st["slip_events"]) <= 1
    assert SL.kind_of(st, periodic=False) == "noise"
    assert SL.slip_statistics([1.0], DT)["slip_events"] == 0
    st = SL.slip_statistics(np.linspace(10, 0, 50), DT)      # one long fall, no noise
    assert st["slip_events"] <= 1


def test_non_finite_records_are_refused():
    with pytest.raises(ValueError, match="non-finite"):
        SL.slip_statistics([1.0, np.nan, 2.0], DT)


def test_a_sinusoid_is_a_resonance_not_stick_slip():
    t = np.arange(T) * DT
    f = 100.0 + 10.0 * np.sin(2 * np.pi * 50.0 * t) + 0.01 * np.random.default_rng(2).standard_normal(T)
    st = SL.slip_statistics(f, DT)
    # Its falls are found (large against the noise), but they take half of
    # each period: not the fast drops of a relaxation oscillation.
    assert st["slip_events"] >= SL.MIN_EVENTS
    np.testing.assert_allclose(st["slip_fraction"], 0.5, atol=0.05)
    assert st["slip_interval_cv"] < 0.05
    # It rises as it falls: as many rise events.
    assert abs(st["rise_events"] - st["slip_events"]) <= 1
    # A regular, symmetric oscillation: the spectrum decides.
    assert SL.kind_of(st, periodic=True) == "resonance"
    assert SL.kind_of(st, periodic=False) == "noise"


def test_slips_at_random_times_are_intermittent():
    rng = np.random.default_rng(3)
    f = np.full(T, 100.0)
    times = np.sort(rng.choice(np.arange(50, T - 50), size=25, replace=False))
    level = 100.0
    for k in range(T):
        level += 0.02                              # slow loading
        if k in set(times.tolist()):
            level -= 5.0
        f[k] = level
    f += 0.01 * rng.standard_normal(T)
    st = SL.slip_statistics(f, DT)
    assert abs(st["slip_events"] - 25) <= 1
    assert st["slip_interval_cv"] > 0.5
    assert SL.kind_of(st, periodic=False) == "intermittent slips"


# -- the detector calibrated against phase-randomised surrogates -----------

def _ar2(rng, n, f0, r):
    """A narrow-band Gaussian resonance: AR(2) with poles r exp(+-2 pi i f0)
    (f0 in cycles per record)."""
    a1, a2 = 2 * r * np.cos(2 * np.pi * f0), -r * r
    e = rng.standard_normal(n + 500)
    x = np.zeros(n + 500)
    for i in range(2, n + 500):
        x[i] = a1 * x[i - 1] + a2 * x[i - 2] + e[i]
    return x[500:]


def test_phase_surrogates_keep_the_periodogram_and_the_end_line():
    f = sawtooth(0.02, 30.0, noise=0.3, seed=4)
    sg = SL.phase_surrogates(f, 5, seed=1)
    line = f[0] + (f[-1] - f[0]) * np.arange(T) / (T - 1)
    amp = np.abs(np.fft.rfft(f - line))
    for s in sg:
        np.testing.assert_allclose(np.abs(np.fft.rfft(s - line)), amp, rtol=1e-9, atol=1e-9 * amp.max())
        assert not np.allclose(s, f)                       # the phases did change
    np.testing.assert_allclose(sg.mean(1), f.mean(), rtol=1e-12)


def test_calibrated_detector_keeps_the_slips_it_should():
    """Stick-slip and slips at random times are more asymmetric than every
    surrogate of themselves: the verdicts stand, for 10 of 10 noise seeds,
    and the surrogates' own slip rate is far below the record's."""
    for seed in range(10):
        f = sawtooth(0.02, 30.0, noise=0.3, seed=seed)
        out = SL.surrogate_test(f, DT, periodic=True, seed=seed)
        assert out["signal_kind"] == "stick-slip" and not out["slip_kind_rejected"], out
        assert out["asymmetry_p"] == out["slip_rate_p"] == 1 / 20
        assert out["slip_rate_surrogate_hz"] < 25.0              # the record: 50 Hz
    rng = np.random.default_rng(5)
    inc = 0.05 + 0.05 * rng.standard_normal(T)
    jumps = rng.random(T) < 0.01
    inc[jumps] -= rng.exponential(5.0, jumps.sum())
    out = SL.surrogate_test(np.cumsum(inc), DT, periodic=False)
    assert out["signal_kind"] == "intermittent slips", out


@pytest.mark.parametrize("kind", ["resonance", "slow resonance", "random walk"])
def test_the_slip_rate_test_has_its_size_on_linear_noise(kind):
    """Over 100 records of a linear Gaussian process (no slips: what the
    surrogates are), the rank tests of the slip-event rate and of the
    excess of slip over rise events each reject at the 5 % level in at
    most 10 % of them (the 1.1 % binomial tail at a true 5 %), and no slip
    kind survives the calibration in more than 5. Surrogates
    made with a least-squares trend instead of the end-point line failed
    this on the slow resonance (20 of 100, measured)."""
    n_rec, rejected, slips, asym = 400, 0, 0, 0
    for seed in range(100):
        rng = np.random.default_rng(seed)
        x = {"resonance": lambda: _ar2(rng, n_rec, 0.05, 0.97),
             "slow resonance": lambda: _ar2(rng, n_rec, 0.01, 0.995),
             "random walk": lambda: np.cumsum(rng.standard_normal(n_rec))}[kind]()
        out = SL.surrogate_test(x, DT, periodic=False, seed=seed)
        rejected += out["slip_rate_p"] <= 0.05
        asym += out["asymmetry_p"] <= 0.05
        slips += out["signal_kind"] in SL.KINDS[:2]
    assert rejected <= 10, rejected
    assert asym <= 10, asym                 # the test that gates the slip verdicts
    assert slips <= 5, slips
