"""Protocol targets (calibration.protocol_targets, docs/output.md): the
HDF5 and CSV forms read back what was written, and bad inputs get one line
that names the file and the problem."""
import json

import numpy as np
import pytest

from jaxgran.calibration import protocol_targets as T
from jaxgran.engine import protocols as PR
from jaxgran.model.params import ParameterError


def _target():
    t = np.arange(64) * 8.5e-5
    rd = PR.Ringdown(kick_cm_s=0.02, record_s=0.05)
    ring = [dict(time=t, cover_height=0.22 + 1e-5 * np.exp(-9 * t) * np.cos(447 * t + k),
                 cover_force_y=540.0 + np.sin(447 * t)) for k in range(2)]
    sh = PR.SteadyShear(12.0, load_dyn=1082.0)
    shear = [dict(time=t, cover_force_x=-50 + np.cos(t), cover_force_y=540 + 0 * t,
                  cover_height=0.22 + 0 * t)]
    vs = PR.VelocityStep(12.0, 0.0)
    return T.ProtocolTarget([T.Experiment(rd, ring, "ringdown"), T.Experiment(sh, shear, "load1"),
                             T.Experiment(vs, shear, "shs")], preset="small")


def _same(a, b):
    assert [e.protocol for e in a.experiments] == [e.protocol for e in b.experiments]
    for ea, eb in zip(a.experiments, b.experiments):
        assert len(ea.records) == len(eb.records)
        for ra, rb in zip(ea.records, eb.records):
            for k in ea.protocol.signals:
                np.testing.assert_array_equal(ra[k], rb[k])


def test_hdf5_round_trip(tmp_path):
    t = _target()
    T.write_protocol_target(tmp_path / "t.h5", t)
    assert T.is_protocol_target(tmp_path / "t.h5")
    back = T.read_protocol_target(tmp_path / "t.h5")
    _same(t, back)
    assert back.preset == "small" and back.kinds() == ["ringdown", "steady", "velocity_step"]


def test_csv_round_trip(tmp_path):
    t = _target()
    paths = T.write_protocol_csv(tmp_path, t)
    assert len(paths) == 4 and T.is_protocol_target(paths)
    _same(t, T.read_protocol_target(paths))


def _csv(tmp_path, protocol='{"kind": "ringdown"}', version="2", extra="", cols=None, n=32):
    t = np.arange(n) * 1e-4
    cols = cols or ["time", "cover_height", "cover_force_y"]
    rows = "\n".join(",".join(str(v) for v in (ti, 0.2, 500.0)[:len(cols)]) for ti in t)
    p = tmp_path / "r.csv"
    p.write_text(f"# format = jaxgran-protocol-target\n# version = {version}\n"
                 f"# protocol = {protocol}\n# experiment = a\n{extra}" + ",".join(cols) + "\n"
                 + rows + "\n")
    return p


@pytest.mark.parametrize("kw, message", [
    (dict(version="3"), "protocol target version 3; this jaxgran reads versions 1 and 2"),
    (dict(protocol='{"kind": "wobble"}'), "protocol kind must be one of steady, velocity_step, "
                                          "ringdown, got 'wobble'"),
    (dict(protocol='{"kind": "ringdown", "kik": 1}'), "ringdown protocol has no field 'kik'"),
    (dict(protocol='{"kind": "ringdown", "kick_cm_s": -1}'), "kick_cm_s must be > 0, got -1"),
    (dict(protocol="kind=ringdown"), "protocol is not JSON"),
    (dict(cols=["time", "cover_height"]), "missing signal 'cover_force_y'"),
    (dict(n=8), "8 samples; at least 16 are needed"),
    (dict(extra="# units = SI\n"), "only cgs"),
])
def test_bad_csv(tmp_path, kw, message):
    p = _csv(tmp_path, **kw)
    with pytest.raises(ParameterError) as e:
        T.read_protocol_target([p])
    assert message in str(e.value) and "\n" not in str(e.value)
    assert str(p) in str(e.value)


def test_bad_hdf5(tmp_path):
    import h5py
    p = tmp_path / "x.h5"
    with h5py.File(p, "w") as f:
        f["signals/time"] = np.arange(3.0)
    with pytest.raises(ParameterError, match="not a protocol target"):
        T.read_protocol_target(p)
    T.write_protocol_target(p, _target())
    with h5py.File(p, "a") as f:
        f["experiments/0/records/1/cover_height"][5] = np.nan
    with pytest.raises(ParameterError, match="experiment 0 record 1: cover_height is not finite "
                                             "at sample 5"):
        T.read_protocol_target(p)
    with pytest.raises(ParameterError, match="no such file"):
        T.read_protocol_target(tmp_path / "none.h5")


def test_protocol_dicts_round_trip():
    for pr in (PR.Ringdown(), PR.SteadyShear(4.0, load_dyn=10.0), PR.VelocityStep(4, 12)):
        assert PR.from_dict(json.loads(json.dumps(PR.as_dict(pr)))) == pr
    assert [p.load_dyn for p in PR.load_series(12.0, [0, 100, 200])] == [0.0, 100.0, 200.0]


def test_version_1_ringdown_lag_in_samples_becomes_seconds(tmp_path):
    """Version 1 gave the mode fit's lag in samples of the file's records
    (1e-4 s here): read as lag_s = lag_records x the step."""
    p = _csv(tmp_path, protocol='{"kind": "ringdown", "lag_records": 7}', version="1")
    (exp,) = T.read_protocol_target([p]).experiments
    assert exp.protocol.lag_s == pytest.approx(7e-4)
    assert exp.protocol.lag_samples(1e-4) == 7


def test_select_experiments_keeps_the_named_ones_in_the_targets_order():
    t = _target()
    sub = T.select_experiments(t, ["shs", "load1"])
    assert [e.label for e in sub.experiments] == ["load1", "shs"]
    assert sub.experiments[0] is t.experiments[1] and sub.preset == "small"
    assert len(t.experiments) == 3                      # the target itself is unchanged
    for labels, message in ((["ring"], "experiment 'ring' is not in the target; its "
                             "experiments are: ringdown, load1, shs"),
                            (["load1", "load1"], "experiment 'load1' selected twice"),
                            ([], "no experiment selected")):
        with pytest.raises(ParameterError, match=message):
            T.select_experiments(t, labels)
