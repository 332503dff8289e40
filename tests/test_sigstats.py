"""Signal statistics (jaxgran.analysis.sigstats) against exact results, and the
signal-target readers (jaxgran.calibration.targets): CSV, run files, bad targets."""

import numpy as np
import pytest

from jaxgran import cli
from jaxgran.calibration import targets as measured
from jaxgran.analysis import sigstats as G
from jaxgran.model.params import ParameterError


def _signals(T=512, dt=1e-4, f0=1000.0, seed=0):
    rng = np.random.default_rng(seed)
    t = dt * np.arange(1, T + 1)
    x = -300.0 + 40.0 * np.sin(2 * np.pi * f0 * t) + rng.normal(0, 1.0, T)
    y = 540.0 + 5.0 * rng.normal(size=T)
    h = 0.2 + 1e-4 * rng.normal(size=T)
    return dict(time=t, cover_force_x=x, cover_force_y=y, cover_height=h)


def test_means_and_stds_per_block_are_numpy_values():
    s = _signals()
    per = G.block_statistics(s, 1e-4, 128, ("force_x_mean", "force_y_std", "height_mean",
                                             "height_std"))
    blocks = lambda k: s[k].reshape(4, 128)
    np.testing.assert_allclose(per["force_x_mean"], blocks("cover_force_x").mean(1), rtol=1e-6)
    np.testing.assert_allclose(per["force_y_std"], blocks("cover_force_y").std(1), rtol=1e-5)
    np.testing.assert_allclose(per["height_mean"], blocks("cover_height").mean(1), rtol=1e-6)
    np.testing.assert_allclose(per["height_std"], blocks("cover_height").std(1), rtol=1e-4)
    mean, se = G.summarize(per)
    assert mean["force_x_mean"] == pytest.approx(s["cover_force_x"].mean(), rel=1e-6)
    assert se["force_x_mean"] == pytest.approx(
        blocks("cover_force_x").mean(1).std(ddof=1) / 2.0, rel=1e-5)


def test_blocking_se_counts_correlation():
    """White blocks: the plain standard error. A persistent offset over half
    the record (two correlated halves): the blocking level that sees it."""
    rng = np.random.default_rng(3)
    white = rng.normal(size=(200, 64))
    se = G.blocking_se(white)
    assert np.median(se) == pytest.approx(1 / 8, rel=0.15)
    drift = white + np.repeat([-1.0, 1.0], 32)[None, :]
    assert np.median(G.blocking_se(drift)) > 2.5 * np.median(se)
    v = rng.normal(size=16)
    lvl = [v.std(ddof=1) / 4]
    w = 0.5 * (v[0::2] + v[1::2])
    lvl.append(w.std(ddof=1) / np.sqrt(8))
    w = 0.5 * (w[0::2] + w[1::2])
    lvl.append(w.std(ddof=1) / 2)
    assert G.blocking_se(v) == pytest.approx(max(lvl), rel=1e-12)


def test_band_power_obeys_parseval_and_finds_the_tone():
    """The band over every non-zero frequency holds var(w x) of the detrended
    windowed block (analysis.psd's convention, exact); the soft peak sits on
    the tone; a band without the tone holds only the noise."""
    dt, n = 1e-4, 256
    s = _signals(T=n, dt=dt)
    per = G.block_statistics(s, dt, n, ("band_x_1_5001", "band_x_900_1100", "band_x_2000_4000",
                                         "peak_hz"))
    x = s["cover_force_x"]
    t = np.arange(n) - (n - 1) / 2
    xd = x - x.mean()
    xd = xd - np.sum(xd * t) / np.sum(t * t) * t
    w = np.sin(np.pi * np.arange(n) / (n - 1)) ** 2
    assert np.exp(per["band_x_1_5001"][0]) == pytest.approx(np.var(w * xd), rel=1e-6)
    assert np.exp(per["band_x_900_1100"][0]) > 0.9 * np.var(w * xd)
    assert np.exp(per["band_x_2000_4000"][0]) < 1e-3 * np.var(w * xd)
    df = 1 / (n * dt)
    assert abs(per["peak_hz"][0] - 1000.0) < df


def test_statistic_names_are_checked():
    with pytest.raises(ValueError, match="unknown statistic 'band_z_1_2'"):
        G.check_names(["band_z_1_2"])
    with pytest.raises(ValueError, match="LO < HI"):
        G.check_names(["band_x_300_100"])


def _write_csv(path, s, *, velocity="12", units="cgs", header=None, drop=None):
    cols = header or ["time", "cover_force_x", "cover_force_y", "cover_height"]
    keys = ["time", "cover_force_x", "cover_force_y", "cover_height"]
    with open(path, "w") as f:
        if velocity is not None:
            f.write(f"# velocity_mm_s = {velocity}\n")
        if units is not None:
            f.write(f"# units = {units}\n")
        use = [(c, k) for c, k in zip(cols, keys) if k != drop]
        f.write(",".join(c for c, _ in use) + "\n")
        for i in range(len(s["time"])):
            f.write(",".join(repr(float(s[k][i])) for _, k in use) + "\n")
    return path


def test_csv_round_trip(tmp_path):
    s = _signals(T=200)
    v, sig = measured.read_csv(_write_csv(tmp_path / "a.csv", s))
    assert v == 12.0
    for k in measured.COLUMNS:
        np.testing.assert_array_equal(sig[k], s[k])
    s2 = _signals(T=200, seed=1)
    tgt = measured.read_target([_write_csv(tmp_path / "b.csv", s2, velocity="24"),
                                tmp_path / "a.csv"])
    assert tgt.velocities_mm_s.tolist() == [12.0, 24.0]
    mean, se, nb = tgt.statistics(("force_x_mean",), 0.005)
    assert nb.tolist() == [4, 4]
    assert mean["force_x_mean"][0] == pytest.approx(s["cover_force_x"].mean(), rel=1e-9)


def test_repeats_at_one_velocity_are_pooled(tmp_path):
    """Two records at 12 mm/s (repeats of the experiment) give one rate; its
    statistic is their mean, its error the larger of the pooled block error
    and the spread between them over sqrt 2."""
    s1, s2, s3 = (_signals(T=200, seed=i) for i in range(3))
    s2["cover_force_x"] = s2["cover_force_x"] + 5.0
    tgt = measured.read_target([_write_csv(tmp_path / "a.csv", s1),
                                _write_csv(tmp_path / "b.csv", s2),
                                _write_csv(tmp_path / "c.csv", s3, velocity="24")])
    assert tgt.rates.tolist() == [12.0, 24.0] and tgt.n_records == 3 and tgt.repeats() == 1
    assert tgt.records_at(0) == [0, 1]
    mean, se, nb = tgt.statistics(("force_x_mean",), 0.005)
    m1, m2 = s1["cover_force_x"].mean(), s2["cover_force_x"].mean()
    assert mean["force_x_mean"][0] == pytest.approx((m1 + m2) / 2, rel=1e-9)
    assert nb.tolist() == [8, 4]
    (_, se1, _), (_, se2, _) = (measured.read_target(str(tmp_path / f)).statistics(
        ("force_x_mean",), 0.005) for f in ("a.csv", "b.csv"))
    own = np.hypot(se1["force_x_mean"][0], se2["force_x_mean"][0]) / 2
    spread = abs(m1 - m2) / np.sqrt(2) / np.sqrt(2)
    assert se["force_x_mean"][0] == pytest.approx(max(own, spread), rel=1e-9)
    assert spread > own                             # the 5 dyn offset dominates


@pytest.mark.parametrize("case, kw, mutate, message", [
    ("missing column", dict(drop="cover_height"), None, "missing column 'cover_height'"),
    ("no velocity", dict(velocity=None), None, "no '# velocity_mm_s = V' line"),
    ("SI units", dict(units="SI"), None, "only cgs"),
    ("units in the header", dict(header=["time", "cover_force_x[N]", "cover_force_y",
                                         "cover_height"]), None, "give plain names"),
    ("time not increasing", {}, lambda s: s["time"].__setitem__(50, s["time"][10]),
     "time is not increasing at sample 50"),
    ("NaN", {}, lambda s: s["cover_force_x"].__setitem__(7, np.nan),
     "cover_force_x is not finite at sample 7"),
    ("height in mm", {}, lambda s: s["cover_height"].__setitem__(slice(None), 200.0),
     "is not a height in cm"),
])
def test_bad_csv_targets_are_one_line_exit_2(tmp_path, capsys, case, kw, mutate, message):
    s = _signals(T=100)
    if mutate:
        mutate(s)
    path = _write_csv(tmp_path / "bad.csv", s, **kw)
    with pytest.raises(ParameterError, match=message.replace("[", r"\[").replace("(", r"\(")):
        measured.read_csv(path)
    rc = cli.main(["calibrate", "--target", str(path), "--preset", "small", "--json"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and message.split("'")[0] in err[0], err


def test_bad_signal_files(tmp_path, capsys):
    import h5py
    p = tmp_path / "nosys.h5"
    with h5py.File(p, "w") as f:
        f["signals/time"] = np.arange(10.0)
    rc = cli.main(["calibrate", "--target", str(p), "--preset", "small"])
    assert rc == 2 and "/systems/velocity_mm_s" in capsys.readouterr().err
    txt = tmp_path / "notes.h5"
    txt.write_text("not hdf5")
    rc = cli.main(["calibrate", "--target", str(txt), "--preset", "small"])
    assert rc == 2 and "is not an HDF5 file" in capsys.readouterr().err
