"""The issue-29 studies' command lines at their smallest size: they run,
and what they write holds what they say."""
import importlib.util
import json
from pathlib import Path

import h5py
import numpy as np

EXP = Path(__file__).resolve().parents[1] / "experiments"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, EXP / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_controls_quick(tmp_path):
    """experiments/controls.py --quick: a base and the load variant on two
    packings; the variant's file holds the load (3 M g) in its specs and
    the same seeds, the base none; the summary has both at the one rate."""
    res = _load("controls").main([str(tmp_path), "--quick"])
    with h5py.File(tmp_path / "variant_load4.h5") as f:
        specs = json.loads(f.attrs["spec_json"])
        seeds = f["systems"]["seed"][()].tolist()
    M, g = specs[0]["cover_mass"], specs[0]["gravity"]
    assert [sp["cover_load"] for sp in specs] == [3 * M * g] * 2 and seeds == [0, 1]
    with h5py.File(tmp_path / "variant_base.h5") as f:
        assert [sp.get("cover_load", 0.0) for sp in json.loads(f.attrs["spec_json"])] == [0.0] * 2
    assert [(s["variant"], s["n"]) for s in res["summary"]] == [("base", 2), ("load4", 2)]
    saved = json.loads((tmp_path / "controls.json").read_text())
    assert saved["seeds"] == [0, 1] and (tmp_path / "fig_controls.png").stat().st_size > 1000
    # The load is felt: the grains push up on the cover harder than the base.
    fy = {}
    for name in ("base", "load4"):
        with h5py.File(tmp_path / f"variant_{name}.h5") as f:
            fy[name] = np.nanmean(f["signals"]["cover_force_y"][()])
    assert fy["load4"] > 1.5 * fy["base"]


def test_equal_strain_quick(tmp_path):
    """experiments/equal_strain.py --quick: frames grouped by the cover's
    travel; every window's numbers come from frames inside it, one row per
    packing."""
    mod = _load("equal_strain")
    res = mod.main([str(tmp_path), "--quick"])
    assert {r["seed"] for r in res["rows"]} == {0, 1}
    assert all(r["n_frames"] >= 2 for r in res["rows"])
    np.testing.assert_allclose(mod.travel_of([0.005, 0.02], 1.0, 0.01), [0.00125, 0.015])
    # travel counted from the end of the ramp; windows [lo, hi), the last closed
    np.testing.assert_allclose(mod.after_ramp([0.01, 0.02], 1.0, 0.01), [0.0, 0.01])
    assert mod.in_window([0.0, 0.1, 0.2], 0.0, 0.1).tolist() == [True, False, False]
    assert mod.in_window([0.1, 0.2], 0.1, 0.2, last=True).tolist() == [True, True]
    assert (tmp_path / "fig_equal_strain.png").stat().st_size > 1000
    for s in res["summary"]:
        assert s["n"] == 2 and s["window_d"][1] <= 0.2
