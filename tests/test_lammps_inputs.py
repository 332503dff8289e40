"""The LAMMPS deck's inputs (benchmarks/lammps/make_inputs.py): constants
converted from a jaxgran spec, data file and regions. LAMMPS itself is not
needed (it comes with the bench extra; benchmarks/compare_lammps.py runs it)."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.lammps.make_inputs import constants, write_inputs  # noqa: E402
from jaxgran.model import params as P  # noqa: E402
from jaxgran.engine.packing import lattice_packing  # noqa: E402
from jaxgran.engine.system import make_spec


@pytest.fixture(scope="module")
def spec():
    return make_spec("paper-720", [("K", 0.0)])


def test_constants_match_the_contact_laws(spec):
    c = constants(spec)
    sc = P.contact_scales(spec)
    r = spec["d"] / 2
    # LAMMPS hooke: F = kn xi - m_eff gamma_n xi_dot. jaxgran (docs/model.md 1.1):
    # F = Y r_eff xi + (gamma / r_eff) m_eff xi_dot, r_eff = r/2 (pair), r (wall).
    for kn, gn, m_eff, s in ((c["kn"], c["gn"], spec["disk_mass"] / 2, sc["pair"]),
                             (c["knw"], c["gnw"], spec["disk_mass"], sc["wall"])):
        assert math.isclose(math.sqrt(kn / m_eff), s["omega0"], rel_tol=1e-12)
        assert math.isclose(gn / (2 * s["omega0"]), s["zeta"], rel_tol=1e-12)
    assert math.isclose(c["kt"], spec["kt_ratio"] * spec["Y"] * r / 2, rel_tol=1e-12)
    assert math.isclose(c["ktw"], 2 * c["kt"], rel_tol=1e-12)


@pytest.mark.parametrize("name,value", [("K", 1.0), ("rotation", True), ("blade_thickness", 1e-3)])
def test_unsupported_settings_are_refused(spec, name, value):
    with pytest.raises(ValueError, match=name):
        constants({**spec, name: value})


def test_data_file_and_regions(spec, tmp_path):
    pos, cover_y = lattice_packing(spec, 0)
    steps = 1000
    args = write_inputs(spec, dict(pos=pos, cover_y=cover_y), tmp_path, n_warm=0, n_run=steps)
    data = (tmp_path / "data.shear").read_text().splitlines()
    atoms = data[data.index("Atoms # sphere") + 2:]
    assert len(atoms) == spec["N"] + 1
    x, y = map(float, atoms[5].split()[4:6])
    assert (x, y) == (float(pos[5, 0]), float(pos[5, 1]))
    geom = (tmp_path / "geom.in").read_text()
    assert geom.count("region bb") == spec["n_blades"] + 1          # blades + their intersect
    # Cover blades cover [-s, L + s] over the whole travel of the cover.
    s = spec["L"] / spec["n_blades"]
    travel = spec["cover_velocity"] * steps * spec["dt"]
    xs = sorted(0.5 * (float(l.split()[3]) + float(l.split()[4]))   # blade centre lines
                for l in geom.splitlines() if l.startswith("region cb"))
    assert xs[0] + travel <= -s + 1e-9 and xs[-1] >= spec["L"] + s - 1e-9
    # One fix per moving cover part (plate + each blade copy), all summed into
    # the cover force.
    walls = (tmp_path / "walls.in").read_text().splitlines()
    n_cover = 1 + len(xs)
    assert sum(l.startswith("fix w_") for l in walls) == n_cover
    fcy = next(l for l in walls if l.startswith("variable fcy"))
    assert fcy.count("c_cfy[") == n_cover
    var = dict(zip(args[1::3], args[2::3]))
    assert float(var["dt"]) == spec["dt"] and int(var["nrun"]) == steps


def _min_gap_to_blades(spec, pos, cover_y):
    """Smallest clearance (centre distance to a capsule blade's axis, less
    r + t/2) of any disk, bottom and cover blades (cover at x = 0)."""
    L, h, nb, t, r = spec["L"], spec["h"], spec["n_blades"], spec["blade_thickness"], spec["d"] / 2
    s = L / nb
    gaps = []
    for x0, y0, y1 in [((k + 0.5) * s, 0.0, h) for k in range(nb)] + \
                      [(k * s, cover_y - h, cover_y) for k in range(nb)]:
        dx = (pos[:, 0] - x0 + 0.5 * L) % L - 0.5 * L
        dy = pos[:, 1] - np.clip(pos[:, 1], y0, y1)
        gaps.append(np.hypot(dx, dy) - r - 0.5 * t)
    return float(np.min(gaps))


@pytest.mark.parametrize("thickness_d", [0.0, 1.0, 2.0])
def test_lattice_packing_clears_capsule_blades(thickness_d):
    # A disk must start clear of every blade, tips included, whatever the
    # blade thickness (a start inside a thick blade's tip blew up the
    # settling: the skin bound was violated at step 0).
    sp = make_spec("paper-720", [("K", 0.0), ("blade_thickness", thickness_d * 0.02)])
    pos, cover_y = lattice_packing(sp, 0)
    assert _min_gap_to_blades(sp, np.asarray(pos), cover_y) > 0.0


def test_disk_walls_deck_inputs(spec, tmp_path):
    # in.shear_disks: the free disks first (ids 1..N, type 1), then the wall
    # disks: bottom row under y = 0 and bottom blade columns (type 2), cover
    # row over cover_y and cover blade columns (type 3); masses summing to
    # the cover mass; a packing that overlaps a column is refused.
    from benchmarks.lammps.make_inputs import wall_disks, write_inputs_disks
    sp = make_spec("paper-720", [("K", 0.0), ("blade_thickness", spec["d"])])
    pos, cover_y = lattice_packing(sp, 0)
    d, L, h, nb = sp["d"], sp["L"], sp["h"], sp["n_blades"]
    fixed, cover = wall_disks(sp, cover_y)
    n_row, n_col = round(L / d), math.ceil(h / d)
    assert len(fixed) == len(cover) == n_row + nb * n_col
    assert np.allclose(fixed[:n_row, 1], -d / 2) and np.allclose(cover[:n_row, 1], cover_y + d / 2)
    col = fixed[n_row:n_row + n_col]
    assert np.allclose(col[:, 0], 0.5 * L / nb) and math.isclose(col[:, 1].min(), d / 2) \
        and math.isclose(col[:, 1].max(), h - d / 2)
    ccol = cover[n_row:n_row + n_col]
    assert np.allclose(ccol[:, 0], 0.0) and math.isclose(ccol[:, 1].min(), cover_y - h + d / 2)
    args = write_inputs_disks(sp, dict(pos=pos, cover_y=cover_y), tmp_path, n_warm=0, n_run=10)
    var = dict(zip(args[1::3], args[2::3]))
    assert math.isclose(float(var["mcov_atom"]) * len(cover), sp["cover_mass"], rel_tol=1e-12)
    data = (tmp_path / "data.shear").read_text().splitlines()
    atoms = [l.split() for l in data[data.index("Atoms # sphere") + 2:]]
    types = [int(a[1]) for a in atoms]
    N = sp["N"]
    assert types == [1] * N + [2] * len(fixed) + [3] * len(cover)
    # A thin-blade packing puts disks within d/2 of a blade line: inside a column.
    thin_pos, thin_cy = lattice_packing(spec, 0)
    with pytest.raises(ValueError, match="overlaps the wall disks"):
        write_inputs_disks(spec, dict(pos=thin_pos, cover_y=thin_cy), tmp_path, n_warm=0, n_run=10)


def test_extra_load_and_schedule(spec, tmp_path):
    # The extra load goes to in.shear as the variable load (the deck's cover
    # atom gets v_fcy - load); in.shear_disks has no load and refuses it;
    # drive schedule steps are refused by every deck.
    from benchmarks.lammps.make_inputs import write_inputs_disks
    loaded = {**spec, "cover_load": 123.5}
    assert constants(loaded)["load"] == 123.5 and constants(spec)["load"] == 0.0
    pos, cover_y = lattice_packing(spec, 0)
    args = write_inputs(loaded, dict(pos=pos, cover_y=cover_y), tmp_path, n_warm=0, n_run=10)
    assert float(dict(zip(args[1::3], args[2::3]))["load"]) == 123.5
    sp = make_spec("paper-720", [("K", 0.0), ("blade_thickness", spec["d"]), ("cover_load", 1.0)])
    pos, cover_y = lattice_packing(sp, 0)
    with pytest.raises(ValueError, match="cover_load"):
        write_inputs_disks(sp, dict(pos=pos, cover_y=cover_y), tmp_path, n_warm=0, n_run=10)
    for name, value in (("step_duration", 0.01), ("load_step", 5.0)):
        with pytest.raises(ValueError, match="schedule"):
            constants({**spec, name: value})


def test_protocol_deck_inputs(tmp_path):
    # in.protocol's variables from a jaxgran protocol: steps = records x
    # record_every; the ringdown's drag as fix viscous gamma = drag m_disk,
    # scaled by M / m_disk on the cover (jaxgran's drag force is -drag m v
    # on every body); the protocol's own spec is required.
    from benchmarks.lammps.make_inputs import write_protocol_inputs
    from jaxgran.engine import protocols as PR
    rd = PR.Ringdown(kick_cm_s=0.02, relax_drag=500.0, load_dyn=7.0)
    sp = PR.protocol_specs("small", rd, 1, overrides=[("K", 0.0)])[0]
    pos, cover_y = lattice_packing(sp, 0)
    pk = dict(pos=pos, cover_y=cover_y)
    args = write_protocol_inputs(sp, pk, tmp_path, rd, n_prep=3, n_rec=5)
    var = dict(zip(args[1::3], args[2::3]))
    every = sp["record_every"]
    assert (int(var["ringdown"]), int(var["nprep"]), int(var["nrec"]), int(var["every"])) == \
        (1, 3 * every, 5 * every, every)
    assert math.isclose(float(var["gdisk"]), 500.0 * sp["disk_mass"], rel_tol=1e-12)
    assert math.isclose(float(var["covscale"]) * sp["disk_mass"], sp["cover_mass"], rel_tol=1e-12)
    assert (float(var["kick"]), float(var["load"])) == (0.02, 7.0)
    st = PR.SteadyShear(4.0, load_dyn=10.0)
    ssp = PR.protocol_specs("small", st, 1, overrides=[("K", 0.0)])[0]
    args = write_protocol_inputs(ssp, pk, tmp_path, st, n_prep=0, n_rec=2)
    var = dict(zip(args[1::3], args[2::3]))
    assert (int(var["ringdown"]), float(var["gdisk"]), float(var["load"])) == (0, 0.0, 10.0)
    geom = (tmp_path / "geom.in").read_text()
    assert "variable cx equal 0.4*" in geom                       # 4 mm/s
    with pytest.raises(ValueError, match="protocol_specs"):
        write_protocol_inputs(sp, pk, tmp_path, st, n_prep=0, n_rec=2)
    with pytest.raises(ValueError, match="velocity_step"):
        write_protocol_inputs(ssp, pk, tmp_path, PR.VelocityStep(4.0, 12.0), n_prep=0, n_rec=2)
