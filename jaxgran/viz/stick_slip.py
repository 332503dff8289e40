"""Where stick-slip lives: the kind of the drive force's signal over the drive
spring, the drive velocity, the bonds' spring constant and the drive's
damping (issue 32), the spring-slider laws inside the stick-slip region, and
the map drawn.

* :func:`stick_slip_map` runs every cell ``(k_drive, velocity, K, zeta)`` on
  each packing seed (replicates) with the compliant drive (docs/model.md
  1.7): the cover pulled through a spring ``k_drive`` (dyn/cm) from an
  anchor at the velocity (mm/s), with a dashpot at ``zeta`` of the spring's
  critical damping on the cover's mass, ``c_drive = 2 zeta sqrt(k_drive M)``
  (zeta 0: the spring alone, as the spring-sliders of Nasuno, Kudrolli and
  Gollub, PRL 79, 949, 1997). All cells and seeds run as one sweep
  (:func:`jaxgran.engine.sweep.run_specs`: the spring, the dashpot, the
  velocity and K are leaves; with ``passages`` the slow rates record longer,
  in batches by duration, :func:`jaxgran.engine.sweep.rate_durations`). Then
  :func:`jaxgran.analysis.report.analyze_file` judges each system's
  ``drive_force`` record (the spring's force: what a gauge in the drive
  measures) with the surrogate-calibrated slip detector
  (:mod:`jaxgran.analysis.slips`): stick-slip, intermittent slips,
  resonance, noise, or None where the record is too short to judge (fewer
  than 64 records or one blade passage), reported as ``undetermined``, never
  guessed.
* :func:`cell_verdict`: a cell's verdict is the kind shared by more than
  half of its seeds, else ``mixed``.
* :func:`spring_slider_laws`: over the systems judged stick-slip (or, where
  there are none, intermittent slips), the classic relations of a
  spring-slider: while the slider sticks the spring loads at ``k v``
  (``loading_rate_dyn_s`` over ``k v``: 1 for a slider at rest), and a cycle
  lasts its force drop over that rate (``slip_interval_s`` over
  ``slip_size / (k v)``: 1 when every drop unloads what the stick loaded);
  and the power of v in the recurrence frequency at each spring (1: the
  paper's "frequency linear in the shear rate").
* :func:`plot_map`: one panel per (K, zeta), velocity against k_drive, each
  cell marked by its verdict with its seeds' agreement.

Returns and writes (``out_dir/stick_slip_map.json``) a dict: the grid, the
wall time, ``systems`` (per system its cell, seed and the analysis row's
kind and slip numbers), ``cells`` (per cell its seeds' kinds and verdict)
and ``laws``. Host orchestration; nothing here is differentiated.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from jaxgran.analysis.report import analyze_file
from jaxgran.engine import options as O
from jaxgran.engine import sweep as SW
from jaxgran.engine import system as S
from jaxgran.io.save import Save
from jaxgran.model import params as P

SLIP_KEYS = ("force_signal", "slip_events", "rise_events", "slip_size_median_dyn", "slip_interval_s",
             "slip_interval_cv", "slip_fraction", "loading_rate_dyn_s", "force_mean_dyn",
             "force_std_dyn", "n_records", "blade_passages", "short", "peak_frequency_hz")

# The verdicts a cell can get, in the order the map's legend lists them.
VERDICTS = ("stick-slip", "intermittent slips", "resonance", "noise", "mixed", "undetermined")


def cell_verdict(kinds) -> str:
    """The kind shared by more than half of a cell's seeds (None:
    ``undetermined``), else ``mixed``."""
    named = ["undetermined" if k is None else k for k in kinds]
    top = max(set(named), key=named.count)
    return top if named.count(top) * 2 > len(named) else "mixed"


def drive_dashpot(zeta: float, k_drive: float, cover_mass: float) -> float:
    """``c_drive = 2 zeta sqrt(k_drive M)`` (g/s): the dashpot at ``zeta`` of
    the critical damping of the spring ``k_drive`` on the cover's mass."""
    return 2.0 * zeta * math.sqrt(k_drive * cover_mass)


def map_cells(k_drive, velocities_mm_s, K, drive_zeta) -> list[tuple]:
    """The grid's cells ``(k_drive, velocity_mm_s, K, zeta)``, zeta innermost."""
    return [(k, v, bk, z) for k in k_drive for v in velocities_mm_s for bk in K for z in drive_zeta]


def cell_rows(systems, cells, n_seeds: int) -> list[dict]:
    """Per cell (``cells`` in grid order, each on ``n_seeds`` consecutive
    systems): its seeds' kinds, its verdict (:func:`cell_verdict`) and how
    many of its systems were stopped by a check (their records end there:
    a kind judged on the part before the stop)."""
    out = []
    for j, (k, v, bk, z) in enumerate(cells):
        mine = systems[j * n_seeds:(j + 1) * n_seeds]
        kinds = [s["kind"] for s in mine]
        out.append(dict(k_drive=k, velocity_mm_s=v, K=bk, zeta=z, kinds=kinds,
                        verdict=cell_verdict(kinds),
                        stopped=sum(1 for s in mine if s.get("stopped"))))
    return out


def _finite(x):
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def spring_slider_laws(systems, *, kinds=("stick-slip", "intermittent slips")) -> dict:
    """The spring-slider relations over the systems of the first of
    ``kinds`` that any system shows (see the module docstring).

    Returns ``kind`` (None where no system shows any of ``kinds``: then
    nothing else), ``n_systems``, per system ``rows`` (k_drive, velocity,
    K, zeta, seed, ``k_v_dyn_s``, ``loading_over_kv``, ``interval_over_spring_slider``),
    the medians of the two ratios, and ``frequency_power``: per (k_drive,
    K, zeta) with two or more velocities, the least-squares slope of log
    (1 / slip_interval) against log v over its systems."""
    kind = next((k for k in kinds if any(s["kind"] == k for s in systems)), None)
    if kind is None:
        return dict(kind=None, n_systems=0)
    rows = []
    for s in systems:
        if s["kind"] != kind:
            continue
        kv = s["k_drive"] * s["velocity_mm_s"] / 10.0            # dyn/s
        lr, iv, size = s.get("loading_rate_dyn_s"), s.get("slip_interval_s"), \
            s.get("slip_size_median_dyn")
        rows.append(dict(k_drive=s["k_drive"], velocity_mm_s=s["velocity_mm_s"], K=s["K"],
                         zeta=s["zeta"], seed=s["seed"], k_v_dyn_s=kv,
                         loading_over_kv=lr / kv if _finite(lr) and kv > 0 else None,
                         interval_over_spring_slider=(iv / (size / kv)
                                                      if _finite(iv) and _finite(size)
                                                      and size > 0 and kv > 0 else None),
                         slip_interval_s=iv, slip_size_median_dyn=size))

    def med(key):
        vals = [r[key] for r in rows if r[key] is not None]
        return float(np.median(vals)) if vals else None

    power = []
    for key in sorted({(r["k_drive"], r["K"], r["zeta"]) for r in rows}):
        mine = [r for r in rows if (r["k_drive"], r["K"], r["zeta"]) == key
                and _finite(r["slip_interval_s"]) and r["slip_interval_s"] > 0]
        if len({r["velocity_mm_s"] for r in mine}) < 2:
            continue
        x = np.log([r["velocity_mm_s"] for r in mine])
        y = -np.log([r["slip_interval_s"] for r in mine])
        slope = float(np.polyfit(x, y, 1)[0])
        power.append(dict(k_drive=key[0], K=key[1], zeta=key[2], n_systems=len(mine),
                          velocities_mm_s=sorted({r["velocity_mm_s"] for r in mine}),
                          power=slope))
    return dict(kind=kind, n_systems=len(rows), rows=rows,
                loading_over_kv_median=med("loading_over_kv"),
                interval_over_spring_slider_median=med("interval_over_spring_slider"),
                frequency_power=power)


def stick_slip_map(out_dir, *, preset: str = "paper-720", k_drive=(1e3, 1e4, 1e5, 1e6, 1e7),
                   velocities_mm_s=(0.2, 2, 12, 120), K=None, drive_zeta=(0.0,),
                   seeds=(0, 1, 2), duration: float = 1.0, warmup: float = 0.05,
                   passages: float | None = None, max_duration: float | None = None,
                   surrogates: int = 19, resume: bool = False, progress: bool = False,
                   command: str | None = None) -> dict:
    """Run and judge the map (module docstring); ``K`` None: 0 and the
    preset's. Writes ``out_dir/stick_slip_map.h5`` (the sweep; ``resume``
    continues an interrupted one) and ``out_dir/stick_slip_map.json`` (the
    returned dict). Raises :class:`jaxgran.ParameterError` on a bad grid."""
    if preset not in P.PRESETS:
        raise P.ParameterError(f"unknown preset {preset!r}; allowed: {', '.join(P.PRESETS)}")
    base = P.PRESETS[preset]
    K = [0.0, float(base["K"])] if K is None else [float(x) for x in K]
    grid = dict(k_drive=[float(x) for x in k_drive],
                velocities_mm_s=[float(x) for x in velocities_mm_s], K=K,
                drive_zeta=[float(x) for x in drive_zeta])
    for name, vals in grid.items():
        if not vals or not all(math.isfinite(v) and v >= 0 for v in vals):
            raise P.ParameterError(f"{name} needs one or more numbers >= 0, got {vals}")
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise P.ParameterError(f"seeds must be distinct integers, one or more, got {seeds}")
    if not (isinstance(surrogates, int) and surrogates >= 0):
        raise P.ParameterError(f"surrogates must be an integer >= 0, got {surrogates}")
    cells = map_cells(grid["k_drive"], grid["velocities_mm_s"], K, grid["drive_zeta"])
    specs, sds = [], []
    for k, v, bk, z in cells:
        sp = S.make_spec(preset, [("compliant_drive", 1), ("k_drive", k),
                                  ("c_drive", drive_dashpot(z, k, base["cover_mass"])),
                                  ("cover_velocity", v / 10.0), ("K", bk)])
        specs += [sp] * len(seeds)
        sds += seeds
    durations = None
    if passages is not None:
        durations = SW.rate_durations(specs, duration=duration, passages=passages,
                                      max_duration=max_duration)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    h5 = out / "stick_slip_map.h5"
    t0 = time.time()
    opts = O.sweep_options(duration=duration, warmup=warmup, out=h5, overwrite=not resume,
                           resume=resume, progress=progress, verbose=False,
                           save=Save(fields=()))
    SW.run_specs(specs, sds, opts, durations=durations)
    run_s = time.time() - t0
    rows = analyze_file(h5, surrogates=surrogates)["systems"]
    systems = []
    for i, row in enumerate(rows):
        k, v, bk, z = cells[i // len(seeds)]
        systems.append(dict(k_drive=k, velocity_mm_s=v, K=bk, zeta=z, seed=sds[i],
                            duration_s=duration if durations is None else durations[i],
                            kind=row.get("signal_kind"), stopped=row.get("stopped"),
                            **{key: row.get(key) for key in SLIP_KEYS}))
    verdicts = cell_rows(systems, cells, len(seeds))
    summary = dict(command=command, preset=preset, **grid, seeds=seeds, duration_s=duration,
                   warmup_s=warmup, passages=passages, max_duration_s=max_duration,
                   surrogates=surrogates, run_wall_s=run_s, wall_s=time.time() - t0,
                   cells=verdicts, laws=spring_slider_laws(systems), systems=systems)
    (out / "stick_slip_map.json").write_text(json.dumps(summary, indent=1, default=float))
    return summary


_MARKERS = {"stick-slip": ("o", "tab:red"), "intermittent slips": ("D", "tab:orange"),
            "resonance": ("s", "tab:blue"), "noise": ("x", "tab:gray"),
            "mixed": ("*", "tab:purple"), "undetermined": (".", "black")}


def plot_map(summary: dict, *, axes=None):
    """One panel per (K, zeta) of ``summary`` (:func:`stick_slip_map`'s dict
    or its JSON read back): the drive velocity (mm/s, log) against k_drive
    (dyn/cm, log), each cell marked by its verdict and labelled with how
    many of its seeds share it and how many were stopped by a check.
    Returns the axes (a new figure when None)."""
    import matplotlib.pyplot as plt
    panels = sorted({(c["K"], c["zeta"]) for c in summary["cells"]})
    if axes is None:
        fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6),
                                 squeeze=False, sharey=True)
        axes = list(axes[0])
    for ax, (bk, z) in zip(axes, panels):
        seen = set()
        for c in summary["cells"]:
            if (c["K"], c["zeta"]) != (bk, z):
                continue
            m, col = _MARKERS[c["verdict"]]
            named = ["undetermined" if k is None else k for k in c["kinds"]]
            lab = c["verdict"] if c["verdict"] not in seen else None
            seen.add(c["verdict"])
            ax.scatter([c["velocity_mm_s"]], [c["k_drive"]], marker=m, color=col, s=60, label=lab)
            label = (f"{named.count(c['verdict'])}/{len(named)}"
                     if c["verdict"] not in ("mixed", "undetermined") else "")
            if c.get("stopped"):
                label += f" ({c['stopped']} stopped)"
            if label:
                ax.annotate(label.strip(), (c["velocity_mm_s"], c["k_drive"]),
                            textcoords="offset points", xytext=(5, 4), fontsize=7)
        for scale in ("x", "y"):
            vals = [c["velocity_mm_s" if scale == "x" else "k_drive"] for c in summary["cells"]]
            if min(vals) > 0:
                getattr(ax, f"set_{scale}scale")("log")
        ax.set_xlabel("drive velocity (mm/s)")
        ax.set_title(f"K = {bk:g}, zeta = {z:g}", fontsize=9)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3,
                  frameon=False)
    axes[0].set_ylabel("k_drive (dyn/cm)")
    return axes
