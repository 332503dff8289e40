"""jaxgran.slips: slip events on records whose drops are known exactly."""
import numpy as np

from jaxgran import slips as SL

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
    np.testing.assert_allclose(st["slip_interval_s"], period, rtol=1e-9)
    assert st["slip_interval_cv"] < 1e-6
    np.testing.assert_allclose(st["slip_size_median_dyn"], size, rtol=0.02)
    # Loading at size / (period - one record) dyn/s.
    np.testing.assert_allclose(st["loading_rate_dyn_s"], size / (period - DT), rtol=0.02)
    assert st["slip_fraction"] < 0.05
    assert SL.kind_of(st, periodic=True) == "stick-slip"
    np.testing.assert_allclose(st["noise_sigma_dyn"], 0.05 * np.sqrt(2), rtol=0.1)


def test_white_noise_has_no_slip_events():
    for seed in range(5):
        f = 100.0 + np.random.default_rng(seed).standard_normal(T)
        st = SL.slip_statistics(f, DT)
        assert st["slip_events"] <= 1
        assert SL.kind_of(st, periodic=False) == "noise"


def test_random_walk_noise_has_no_slip_events():
    f = 100.0 + np.cumsum(np.random.default_rng(1).standard_normal(T))
    assert SL.slip_statistics(f, DT)["slip_events"] <= 1


def test_a_sinusoid_is_a_resonance_not_stick_slip():
    t = np.arange(T) * DT
    f = 100.0 + 10.0 * np.sin(2 * np.pi * 50.0 * t) + 0.01 * np.random.default_rng(2).standard_normal(T)
    st = SL.slip_statistics(f, DT)
    # Its falls are found (large against the noise), but they take half of
    # each period: not the fast drops of a relaxation oscillation.
    assert st["slip_events"] >= SL.MIN_EVENTS
    np.testing.assert_allclose(st["slip_fraction"], 0.5, atol=0.05)
    assert st["slip_interval_cv"] < 0.05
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
