"""LAMMPS runs jaxgran's protocols (benchmarks/lammps/in.protocol, issue 31):
experiments/lammps_protocol_target.py --quick writes a protocol target that
jaxgran reads back with the protocols and signals it ran, and LAMMPS's
records are jaxgran's at the same constants on the same packings (a
ringdown's kicked trace, the relaxed cover under an extra load).

Skipped without ``lmp`` on PATH (LAMMPS comes with the bench extra)."""
import importlib.util
import math
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

pytestmark = pytest.mark.skipif(shutil.which("lmp") is None, reason="LAMMPS (lmp) not on PATH")

EXP = Path(__file__).resolve().parents[1] / "experiments"
# jaxgran's side of the physics checks: the model switch that makes its
# normal dashpot see the half-step velocity as LAMMPS's does, and float64
# (LAMMPS computes in double).
SWITCHES = [("half_step_dashpot", True), ("dtype", "float64")]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, EXP / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    mod = _load("lammps_protocol_target")
    out = tmp_path_factory.mktemp("lammps_protocols") / "T.h5"
    assert mod.main(["--quick", "--out", str(out)]) == 0
    return mod, out


def test_quick_target_reads_back_with_its_protocols(quick):
    from jaxgran.calibration.protocol_targets import read_protocol_target
    mod, out = quick
    t = read_protocol_target(out)
    want = mod.default_protocols("small", quick=True)
    assert [(e.label, e.protocol) for e in t.experiments] == want
    assert t.kinds() == ["ringdown", "steady", "steady", "steady"]
    assert t.preset == "small"
    with h5py.File(out) as f:
        assert "LAMMPS" in f.attrs["source"] and "in.protocol" in f.attrs["source"]
    ov = mod.default_constants()
    seeds = list(mod.SEEDS[:2])
    for e in t.experiments:
        assert len(e.records) == 2
        specs, _, n_prep, n_rec = mod.record_counts("small", e.protocol, ov, seeds)
        every, dt = specs[0]["record_every"], specs[0]["dt"]
        # jaxgran's time axis: step * dt from the protocol's start, the
        # preparation (warm-up, relaxation) included.
        t_expect = (n_prep + np.arange(1, n_rec + 1)) * every * dt
        assert n_rec == round(e.protocol.record_s / (every * dt))
        for r in e.records:
            assert set(r) == set(e.protocol.signals)
            np.testing.assert_allclose(r["time"], t_expect, rtol=1e-12)
            assert np.all(np.isfinite(np.stack([r[k] for k in e.protocol.signals])))
    # The extra loads are felt: the higher the load, the harder the grains
    # push on the cover and the lower it sits. Only the order: 5 ms after a
    # load is put on a settled bed the cover still bounces (the quick's mean
    # forces were 0.94-1.0, 0.87-1.43 and 0.83-1.18 x weight + load); the
    # load's size is checked on a relaxed bed below.
    steady = t.experiments[1:]
    assert [e.protocol.load_dyn for e in steady] == sorted(e.protocol.load_dyn for e in steady)
    fy = [np.mean([r["cover_force_y"].mean() for r in e.records]) for e in steady]
    h = [np.mean([r["cover_height"].mean() for r in e.records]) for e in steady]
    assert fy == sorted(fy) and h == sorted(h, reverse=True), (fy, h)


def test_ringdown_trace_is_jaxgrans(quick):
    """The target's ringdown against jaxgran's on the same packings, the
    tangential springs zeroed there (LAMMPS's data file has none), with
    SWITCHES. Over the first 24 samples (2.0 ms) the kicked trace relative to
    its first sample agreed to 3.7e-5 and 6.9e-5 of its range (seeds 101,
    100; 3.3e-10 and 8.3e-10 cm), the force on the cover to 0.027 and
    0.0074 dyn, and the first samples' heights to 6.6e-7 and 2.2e-6 cm:
    the relaxation's packings differ a little (the springs, path-dependent
    friction), not the ringdown. The tolerances are 3x the largest of
    these. LAMMPS kicked 1 % too hard gave 9.8e-3 of the range on seed 100
    (47x the tolerance), and the window-mean height sampled instead of the
    instantaneous one 2.6e-2 (a slip found while writing the deck, on the
    preset's seed 0). (jaxgran's own predicted-velocity dashpot did as
    well here, 3.2e-5 and 4.4e-5: the check does not tell the two dashpots
    apart.)"""
    mod, out = quick
    from jaxgran.calibration.protocol_targets import read_protocol_target
    e = read_protocol_target(out).experiments[0]
    assert e.protocol.kind == "ringdown"
    # The target names its preparation: LAMMPS's packings have no springs.
    assert all(x.protocol.zero_springs for x in read_protocol_target(out).experiments)
    seeds = list(mod.SEEDS[:2])
    ov = mod.default_constants()
    _, starts, _, _ = mod.record_counts("small", e.protocol, ov, seeds)
    jax_recs = mod.jaxgran_records("small", e.protocol, ov, seeds, starts, switches=SWITCHES)
    n = 24
    for rj, rl in zip(jax_recs, e.records):
        np.testing.assert_array_equal(rj["time"], rl["time"])
        dj = rj["cover_height"][:n] - rj["cover_height"][0]
        dl = rl["cover_height"][:n] - rl["cover_height"][0]
        assert np.max(np.abs(dj - dl)) < 2.1e-4 * np.ptp(dl), np.max(np.abs(dj - dl)) / np.ptp(dl)
        assert np.max(np.abs(rj["cover_force_y"][:n] - rl["cover_force_y"][:n])) < 0.08
        assert abs(rj["cover_height"][0] - rl["cover_height"][0]) < 6.6e-6


def test_relaxed_cover_under_a_load_is_jaxgrans(quick, tmp_path):
    """A ringdown under an extra load of one cover weight, one packing: the
    deck's load (fix addforce) is jaxgran's (drive.extra_load). Measured:
    the relaxed cover 5.5e-7 cm from jaxgran's (the load itself lowers it by
    1.65e-3 cm, against the target's unloaded ringdown), the mean force on
    the cover 8.3e-4 dyn from jaxgran's; the tolerances are about 3x those.
    The mean force is 2 M g less 0.25 % (the kicked cover's deceleration)."""
    mod, out = quick
    from jaxgran.calibration.protocol_targets import read_protocol_target
    from jaxgran.engine import protocols as PR
    ov = mod.default_constants()
    seeds = [mod.SEEDS[1]]
    spec0 = PR.protocol_specs("small", PR.Ringdown(), 1, overrides=ov)[0]
    mg = spec0["cover_mass"] * spec0["gravity"]
    prot = PR.Ringdown(record_s=0.002, load_dyn=mg, zero_springs=True)
    specs, starts, n_prep, n_rec = mod.record_counts("small", prot, ov, seeds)
    rl = mod.run_one(specs[0], starts[0], prot, n_prep, n_rec, tmp_path)["record"]
    rj = mod.jaxgran_records("small", prot, ov, seeds, starts, switches=SWITCHES)[0]
    assert abs(rl["cover_height"][0] - rj["cover_height"][0]) < 2e-6
    assert abs(rl["cover_force_y"].mean() - rj["cover_force_y"].mean()) < 3e-3
    assert math.isclose(rl["cover_force_y"].mean(), 2 * mg, rel_tol=1e-2)
    # The load lowers the relaxed cover far more than the two codes differ:
    # against the target's unloaded ringdown on the same packing.
    unloaded = read_protocol_target(out).experiments[0].records[1]
    assert unloaded["cover_height"][0] - rl["cover_height"][0] > 1e-3


def test_refusals(tmp_path):
    """What the deck cannot run is refused before anything runs."""
    mod = _load("lammps_protocol_target")
    out = str(tmp_path / "T.h5")
    assert mod.main(["--out", out, "--set", "K=1e5"]) == 2
    assert mod.main(["--out", out, "--set", "cover_load=3"]) == 2
    bad = tmp_path / "p.json"
    bad.write_text('[{"kind": "velocity_step", "v1_mm_s": 4, "v2_mm_s": 12}]')
    assert mod.main(["--out", out, "--protocols", str(bad)]) == 2
    assert not Path(out).exists()
