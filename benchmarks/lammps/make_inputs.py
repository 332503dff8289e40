"""Write the LAMMPS inputs of a jaxgran system: data file, geometry include,
and the -var arguments of ``in.shear`` (``write_inputs``), ``in.protocol``
(``write_protocol_inputs``: jaxgran's steady and ringdown protocols) or
``in.shear_disks`` (``write_inputs_disks``).

    from benchmarks.lammps.make_inputs import write_inputs
    args = write_inputs(spec, packing, workdir, n_warm=..., n_run=..., ...)
    subprocess.run(["lmp", "-in", DECK, *args], cwd=workdir)

``spec`` is a jaxgran spec (``jaxgran.engine.system.make_spec``) and ``packing`` the
settled packing jaxgran starts from (``jaxgran.engine.packing.settled_packing``): the
two codes start from the same disk positions and cover height. The contact
constants are converted as in the header of ``in.shear``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

DECK = Path(__file__).with_name("in.shear")
DISKS_DECK = Path(__file__).with_name("in.shear_disks")
PROTOCOL_DECK = Path(__file__).with_name("in.protocol")
EPS = 1e-4  # blade half-width, in d (a blade is a segment in jaxgran)


def constants(spec: dict) -> dict:
    """LAMMPS coefficients of a monodisperse jaxgran spec (CGS); ValueError
    naming what the decks cannot run (K, rotation, thick blades, schedule
    steps). ``load``: the extra downward force on the cover beside its
    weight (``cover_load``, drive.extra_load), which in.shear and
    in.protocol apply (in.shear_disks does not: write_inputs_disks refuses
    it)."""
    d, Y, gamma = spec["d"], spec["Y"], spec["gamma"]
    if spec.get("K", 0.0) != 0.0:
        raise ValueError(f"K must be 0 for the LAMMPS comparison (no capillary bonds there), got {spec['K']}")
    if spec.get("rotation"):
        raise ValueError("rotation must be off for the LAMMPS deck (fix nve, omega = 0)")
    if spec.get("blade_thickness", 0.0) != 0.0:
        raise ValueError("blade_thickness must be 0 for the LAMMPS deck")
    if spec.get("step_duration", 0.0) != 0.0 or spec.get("load_step", 0.0) != 0.0:
        raise ValueError("the LAMMPS decks have no drive schedule steps: step_duration and "
                         f"load_step must be 0, got {spec.get('step_duration')}, "
                         f"{spec.get('load_step')}")
    r = d / 2
    r_pair = r / 2                       # r_eff of two equal disks
    return dict(kn=Y * r_pair, kt=spec["kt_ratio"] * Y * r_pair, gn=gamma / r_pair,
                knw=Y * r, ktw=spec["kt_ratio"] * Y * r, gnw=gamma / r, mu=spec["mu"],
                dt=spec["dt"], g=spec["gravity"], vx=spec["cover_velocity"],
                tramp=spec["ramp_time"], mdisk=spec["disk_mass"], mcover=spec["cover_mass"],
                load=float(spec.get("cover_load", 0.0)))


def write_inputs(spec: dict, packing: dict, workdir, *, n_warm: int, n_run: int,
                 thermo_every: int = 1000, dump_every: int = 0, skin_d: float = 0.2,
                 blades: bool = True, out: str = "lmp") -> list[str]:
    """Write ``data.shear``, ``geom.in`` (regions) and ``walls.in`` (the
    region walls and the cover force) into ``workdir``; return the
    ``-var`` command-line arguments for ``in.shear``.

    ``blades=False`` leaves the blades out (flat plates only): not the
    paper's cell, a bound on what LAMMPS costs without its region walls."""
    c = write_cell(spec, packing, workdir, n_steps=n_warm + n_run, blades=blades)
    d = spec["d"]
    var = dict(data="data.shear", geom="geom.in", walls="walls.in", kn=c["kn"], kt=c["kt"], gn=c["gn"],
               knw=c["knw"], ktw=c["ktw"], gnw=c["gnw"], mu=c["mu"], dt=c["dt"], g=c["g"],
               vx=c["vx"], load=c["load"], skin=skin_d * d, nwarm=n_warm, nrun=n_run,
               thermo_every=thermo_every, out=out, dump_every=dump_every, blades=int(blades))
    return _as_args(var)


def write_cell(spec: dict, packing: dict, workdir, *, n_steps: int, blades: bool = True) -> dict:
    """Write the cell of in.shear and in.protocol (``data.shear``,
    ``geom.in``, ``walls.in``) into ``workdir`` for a run of ``n_steps``
    steps (the cover blades' copies cover its travel); return
    ``constants(spec)``."""
    w = Path(workdir)
    w.mkdir(parents=True, exist_ok=True)
    N, L, h, d = spec["N"], spec["L"], spec["h"], spec["d"]
    pos = np.asarray(packing["pos"])[:N]
    cy0 = float(packing["cover_y"])
    ytop = 1.5 * cy0 + 2 * d              # jaxgran's cell top (explosion check) + margin
    # Atoms: N disks (type 1) and the cover's bookkeeping atom (type 2, last id).
    lines = ["jaxgran shear cell (benchmarks/lammps/make_inputs.py)", "",
             f"{N + 1} atoms", "2 atom types", "",
             f"0.0 {L!r} xlo xhi", f"0.0 {ytop!r} ylo yhi", "-0.5 0.5 zlo zhi", "", "Atoms # sphere", ""]
    # density is a placeholder: masses are set exactly in geom.in.
    for i, (x, y) in enumerate(pos):
        lines.append(f"{i + 1} 1 {d!r} 1.0 {float(x)!r} {float(y)!r} 0.0")
    lines.append(f"{N + 1} 2 {d!r} 1.0 {0.5 * L!r} {cy0!r} 0.0")
    (w / "data.shear").write_text("\n".join(lines) + "\n")

    c = constants(spec)
    nb = spec["n_blades"]
    s = L / nb
    eps = EPS * d
    travel = c["vx"] * n_steps * c["dt"]
    move = "move v_cx v_cy NULL units box"
    g = [f"set group disks mass {c['mdisk']!r}", f"set group cov mass {c['mcover']!r}",
         # The imposed cover displacement, start-up ramp included (jaxgran's
         # drive.cover_motion): v t^2 / (2 t_r) during the ramp, v (t - t_r/2) after.
         (f"variable cx equal {c['vx']!r}*ternary(step*dt<{c['tramp']!r},"
          f"(step*dt)^2/(2*{max(c['tramp'], 1e-300)!r}),step*dt-0.5*{c['tramp']!r})")]
    names = []
    for k in range(nb if blades else 0):
        xb = (k + 0.5) * s
        g.append(f"region bb{k} block {xb - eps!r} {xb + eps!r} {-d!r} {h!r} INF INF units box side out")
        names.append(f"bb{k}")
    # The space outside every blade: an intersect of side-out blocks (a union
    # of blocks gives no contacts in fix wall/gran/region).
    if blades:
        g.append(f"region bblades intersect {len(names)} {' '.join(names)}")
    # Cover blades at cover_x + k s; enough copies that the moving cover
    # covers [-s, L + s] over the whole run (regions are not periodic).
    # Each moving part is a region of its own with a fix of its own: fix
    # wall/gran/region takes the wall velocity of a moving block, but of a
    # moving intersect/union of blocks it takes zero (measured with a disk
    # under a moving plate: kt v t for the block, 0 for an intersect holding
    # it), which would drop the cover's friction drag and mis-damp its
    # contacts.
    k_lo = -1 - int(math.ceil(travel / s))
    k_hi = nb + 1
    cover = [("cplate", f"region cplate block {(k_lo - 1) * s!r} {(k_hi + 1) * s!r} {cy0!r} "
                        f"{cy0 + d!r} INF INF {move} side out")]
    for k in range(k_lo, k_hi + 1) if blades else ():
        xc = k * s
        cover.append((f"cb{k - k_lo}", f"region cb{k - k_lo} block {xc - eps!r} {xc + eps!r} "
                                        f"{cy0 - h!r} {cy0 + d!r} INF INF {move} side out"))
    g += [line for _, line in cover]
    walls = []
    if blades:
        walls.append("fix bbl disks wall/gran/region ${wmodel} region bblades")
    for name, _ in cover:
        walls.append(f"fix w_{name} disks wall/gran/region ${{wmodel}} region {name} contacts")
    # Force of the disks on the cover: minus the cover walls' force on them.
    for comp, col in (("x", 2), ("y", 3)):
        walls.append(f"compute cf{comp} disks reduce sum "
                     + " ".join(f"f_w_{name}[{col}]" for name, _ in cover))
        walls.append(f"variable fc{comp} equal -("
                     + "+".join(f"c_cf{comp}[{i + 1}]" for i in range(len(cover))) + ")")
    (w / "walls.in").write_text("\n".join(walls) + "\n")
    (w / "geom.in").write_text("\n".join(g) + "\n")
    return c


def write_protocol_inputs(spec: dict, packing: dict, workdir, protocol, *, n_prep: int,
                          n_rec: int, skin_d: float = 0.2, out: str = "lmp") -> list[str]:
    """Write the cell (``write_cell``) into ``workdir`` and return the
    ``-var`` arguments of ``in.protocol`` for ``protocol`` (a jaxgran
    ``SteadyShear`` or ``Ringdown``, jaxgran.engine.protocols) run on
    ``spec``: ``n_prep`` records of preparation (the steady warm-up, the
    ringdown's relaxation) and ``n_rec`` recorded, of ``spec["record_every"]``
    steps each (protocols.protocol_records gives jaxgran's counts).

    ``spec`` must be the protocol's own (protocols.protocol_specs: its
    cover_velocity and cover_load are the protocol's); ValueError
    otherwise, and for a protocol the deck does not run (velocity_step)."""
    kind = getattr(protocol, "kind", None)
    if kind not in ("steady", "ringdown"):
        raise ValueError(f"in.protocol runs steady and ringdown protocols, not {kind!r}")
    vx = protocol.velocity_mm_s / 10.0 if kind == "steady" else 0.0
    if not (math.isclose(spec["cover_velocity"], vx, rel_tol=1e-12, abs_tol=0.0)
            and float(spec.get("cover_load", 0.0)) == float(protocol.load_dyn)):
        raise ValueError(f"spec (cover_velocity {spec['cover_velocity']!r} cm/s, cover_load "
                         f"{spec.get('cover_load', 0.0)!r} dyn) is not the {kind} protocol's "
                         f"({vx!r} cm/s, {protocol.load_dyn!r} dyn): make it with "
                         "protocols.protocol_specs")
    if n_prep < 0 or n_rec <= 0:
        raise ValueError(f"n_prep must be >= 0 and n_rec > 0, got {n_prep}, {n_rec}")
    every = int(spec["record_every"])
    c = write_cell(spec, packing, workdir, n_steps=(n_prep + n_rec) * every)
    drag = float(protocol.relax_drag) if kind == "ringdown" else 0.0
    var = dict(data="data.shear", geom="geom.in", walls="walls.in", kn=c["kn"], kt=c["kt"],
               gn=c["gn"], knw=c["knw"], ktw=c["ktw"], gnw=c["gnw"], mu=c["mu"], dt=c["dt"],
               g=c["g"], skin=skin_d * spec["d"], load=c["load"],
               ringdown=int(kind == "ringdown"), nprep=n_prep * every, nrec=n_rec * every,
               every=every, gdisk=drag * c["mdisk"], covscale=c["mcover"] / c["mdisk"],
               kick=float(protocol.kick_cm_s) if kind == "ringdown" else 0.0, out=out)
    return _as_args(var)


def _as_args(var: dict) -> list[str]:
    args = []
    for k, v in var.items():
        args += ["-var", k, repr(v) if isinstance(v, float) else str(v)]
    return args


def wall_disks(spec: dict, cover_y: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres of the wall disks of ``in.shear_disks``: ``(fixed [n, 2],
    cover [m, 2])``. The bottom plate is a row of disks under y = 0 and the
    cover plate a row over y = cover_y, spaced L / round(L/d); each blade is
    a column of ceil(h/d) disks spanning [0, h] (bottom, at (k + 1/2) L/n_b)
    or [cover_y - h, cover_y] (cover, at k L/n_b), ends flush with the
    blade's."""
    L, h, d, nb = spec["L"], spec["h"], spec["d"], spec["n_blades"]
    n_row = max(1, round(L / d))
    xr = (np.arange(n_row) + 0.5) * (L / n_row)
    n_col = max(1, math.ceil(h / d - 1e-9))
    yc = np.linspace(0.5 * d, h - 0.5 * d, n_col) if n_col > 1 else np.array([0.5 * h])
    s = L / nb
    fixed = [np.stack([xr, np.full(n_row, -0.5 * d)], 1)]
    cover = [np.stack([xr, np.full(n_row, cover_y + 0.5 * d)], 1)]
    for k in range(nb):
        fixed.append(np.stack([np.full(n_col, (k + 0.5) * s), yc], 1))
        cover.append(np.stack([np.full(n_col, k * s), cover_y - h + yc], 1))
    return np.concatenate(fixed), np.concatenate(cover)


def write_inputs_disks(spec: dict, packing: dict, workdir, *, n_warm: int, n_run: int,
                       thermo_every: int = 1000, dump_every: int = 0, skin_d: float = 0.2,
                       out: str = "lmp", max_overlap_d: float = 0.02) -> list[str]:
    """Write ``data.shear`` (free disks, then the wall disks of
    ``wall_disks``) into ``workdir`` for ``in.shear_disks``; return its
    ``-var`` arguments.

    ``packing`` must leave room for blades d wide: a packing settled with
    ``blade_thickness = d`` does (its capsule blades contain the columns).
    A free disk overlapping a wall disk by more than ``max_overlap_d`` d is
    refused (ValueError), since LAMMPS would start with a large repulsion
    (a settled packing presses on its walls by about 0.01 d)."""
    w = Path(workdir)
    w.mkdir(parents=True, exist_ok=True)
    N, L, d = spec["N"], spec["L"], spec["d"]
    # The deck's blades are d wide whatever the spec says; the overlap test
    # below is what guards the packing.
    c = constants({**spec, "blade_thickness": 0.0})
    if c["load"] != 0.0:
        raise ValueError("cover_load must be 0 for in.shear_disks (its rigid cover feels its "
                         f"weight only), got {c['load']}")
    pos = np.asarray(packing["pos"], float)[:N]
    cy0 = float(packing["cover_y"])
    fixed, cover = wall_disks(spec, cy0)
    walls = np.concatenate([fixed, cover])
    dx = pos[:, None, :] - walls[None, :, :]
    dx[..., 0] -= L * np.round(dx[..., 0] / L)
    gap = np.sqrt((dx ** 2).sum(-1)).min() - d
    if gap < -max_overlap_d * d:
        raise ValueError(f"the packing overlaps the wall disks by {-gap / d:.3g} d (allowed "
                         f"{max_overlap_d} d): settle it with blade_thickness = d")
    ylo = -2.0 * d
    ytop = 1.5 * cy0 + 2 * d
    atoms = [(1, x, y) for x, y in pos] + [(2, x, y) for x, y in fixed] + [(3, x, y) for x, y in cover]
    lines = ["jaxgran shear cell, walls of disks (benchmarks/lammps/make_inputs.py)", "",
             f"{len(atoms)} atoms", "3 atom types", "",
             f"0.0 {L!r} xlo xhi", f"{ylo!r} {ytop!r} ylo yhi", "-0.5 0.5 zlo zhi", "",
             "Atoms # sphere", ""]
    # density is a placeholder: masses are set exactly in the deck.
    for i, (t, x, y) in enumerate(atoms):
        lines.append(f"{i + 1} {t} {d!r} 1.0 {float(x) % L!r} {float(y)!r} 0.0")
    (w / "data.shear").write_text("\n".join(lines) + "\n")
    var = dict(data="data.shear", kn=c["kn"], kt=c["kt"], gn=c["gn"], mu=c["mu"], dt=c["dt"],
               g=c["g"], vx=c["vx"], skin=skin_d * d, mdisk=c["mdisk"],
               mcov_atom=c["mcover"] / len(cover), mcover=c["mcover"], nwarm=n_warm, nrun=n_run,
               thermo_every=thermo_every, out=out, dump_every=dump_every)
    return _as_args(var)
