"""In-graph statistics of a batch (jaxgran.engine.sweep.make_block_statistics):
the block statistics that one jitted, vmapped function returns equal those
computed on the host from the driver's recorded signals of the same run."""

import numpy as np
import pytest

from jaxgran.analysis import sigstats
from jaxgran.engine import system as Sy
from jaxgran.engine.runner import Runner
from jaxgran.engine.sweep import make_block_statistics
from jaxgran.engine import packing

NAMES = ("force_x_mean", "height_mean", "force_y_std", "band_x_300_1000", "peak_hz")


def test_in_graph_statistics_equal_the_host_statistics_of_the_recorded_signals():
    specs = [Sy.make_spec("small", [("cover_velocity", v / 10.0)]) for v in (12.0, 24.0)]
    sysm = packing.build_from_specs(specs, [7, 7])
    n_block = 16
    run, mult = make_block_statistics(sysm, NAMES, n_block)
    n = -(-3 * n_block // mult) * mult
    start = sysm.state
    state, per, health = run(sysm.params, start, 0, n)
    assert set(per) == set(NAMES) and per["peak_hz"].shape == (2, n // n_block)
    assert np.all(np.asarray(health["overlap"]) < 0.25)
    sig = Runner(sysm, verbose=False).chunk(n)       # from the same start state
    np.testing.assert_array_equal(np.asarray(state.step), np.asarray(sysm.state.step))
    for b, sp in enumerate(specs):
        host = sigstats.block_statistics({k: np.asarray(sig[k][b], np.float64)
                                          for k in sigstats.SIGNALS},
                                         sp["dt"] * sp["record_every"], n_block, NAMES)
        for k in NAMES:
            np.testing.assert_allclose(np.asarray(per[k][b]), np.asarray(host[k]),
                                       rtol=2e-4, atol=1e-6, err_msg=k)
    with pytest.raises(ValueError, match="n_block must be >= 4"):
        make_block_statistics(sysm, NAMES, 2)[0](sysm.params, start, 0, n)
