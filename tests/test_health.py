"""jaxgran.model.health: the one check of a state's bounds, used by the
runner, the oracle check's windows and the signals fit's members."""

import numpy as np

from jaxgran.model import health as H


def test_problems_names_the_first_bound_broken():
    ov = np.array([0.1, 0.3, 0.1, np.nan, 0.3, 0.1, np.inf])
    dr = np.array([0.5, 0.5, 1.5, 0.5, 1.5, np.nan, 0.5])
    got = H.problems(ov, dr).tolist()
    assert got == ["", H.OVERLAP, H.SKIN, H.NON_FINITE, H.OVERLAP, H.NON_FINITE, H.NON_FINITE]
    np.testing.assert_array_equal(H.healthy(ov, dr), [True] + [False] * 6)


def test_bounds_are_strict_and_broadcast():
    assert H.problems(H.MAX_OVERLAP, H.MAX_DISP_RATIO)[()] == ""
    assert H.problems(np.nextafter(H.MAX_OVERLAP, 1.0), 0.0)[()] == H.OVERLAP
    assert H.problems(0.0, np.nextafter(H.MAX_DISP_RATIO, 2.0))[()] == H.SKIN
    assert H.problems(np.zeros((2, 3)), 0.0).shape == (2, 3)
