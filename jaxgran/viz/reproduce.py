"""``jaxgran reproduce``: the paper's sweep, its analysis and Figures 2-6.

One sweep (:func:`jaxgran.engine.sweep.run_sweep`) of both boxes under three
cohesion readings (docs/model.md: C3, the default, K a spring constant,
presets ``paper-*-spring``; C1 keeps K/Y, presets ``paper-720`` /
``paper-1080``; C2 keeps the paper's capillary force / weight, presets
``paper-*-weak``) over the paper's cover velocities, then
:func:`jaxgran.analysis.report.analyze_file`, then the figures of
:mod:`jaxgran.viz.figures` (each writes its PNG and the HDF5 data it plots;
experiments/fig*.py are their command lines).

Modes (simulated seconds; wall times in docs/reproduction.md):

* ``FULL``: 6 presets x 9 velocities = 54 systems, 0.04 s warm-up + 0.36 s
  recorded.
* ``QUICK``: 2 presets x 3 velocities, 2 ms + 4 ms: a smoke test of the whole
  chain (the figures are drawn, their content is not meaningful).

``--resume`` continues an interrupted sweep; a complete ``sweep.h5`` with the
same parameters is reused, so the figures can be redrawn without rerunning.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

FULL = dict(group=True, presets=["paper-720-spring", "paper-1080-spring", "paper-720", "paper-1080",
                                 "paper-720-weak", "paper-1080-weak"],
            velocities=[0.2, 1, 2, 4, 8, 16, 30, 60, 120],
            warmup=0.04, duration=0.36, chunk_steps=2000)
# QUICK pads both boxes into one batch: one compilation instead of two for a
# run of a few milliseconds (the test suite's budget is compile time).
QUICK = dict(group=False, presets=["paper-720", "paper-1080"], velocities=[0.2, 8, 120],
             warmup=0.002, duration=0.004, chunk_steps=400)

def sweep_command(mode: dict, out) -> str:
    """The equivalent ``jaxgran sweep`` command line (for the docs)."""
    return (f"jaxgran sweep --presets {','.join(mode['presets'])} --velocities "
            f"{','.join(f'{v:g}' for v in mode['velocities'])} --warmup {mode['warmup']:g} "
            f"--duration {mode['duration']:g} --chunk-steps {mode['chunk_steps']}"
            f"{'' if mode.get('group', True) else ' --pad'} --out {out}")


def reproduce(out_dir, *, quick: bool = False, resume: bool = False, progress: bool = True):
    """Run the sweep of ``FULL`` (or ``QUICK``) into ``out_dir/sweep.h5``, analyse it and
    draw every figure of ``jaxgran.viz.figures``; returns the summary written to
    ``reproduce.json``."""
    from jaxgran.io import hdf5 as jio
    from jaxgran.engine.sweep import run_sweep
    mode = QUICK if quick else FULL
    out_dir = jio.make_output_folder(out_dir)
    h5 = out_dir / "sweep.h5"
    t0 = time.time()
    print(f"reproduce ({'quick' if quick else 'full'}): {sweep_command(mode, h5)}", flush=True)
    if h5.exists() and jio.is_complete(h5):
        resume = True           # a complete sweep is reused (checked against the parameters)
    # A frame per chunk, as the profiles of the figures were always pooled.
    from jaxgran.io.save import Save
    from jaxgran.engine.system import make_spec
    every = mode["chunk_steps"] * make_spec(mode["presets"][0])["dt"]
    run_sweep(mode["presets"], mode["velocities"], duration=mode["duration"],
              warmup=mode["warmup"], out=h5, resume=resume, overwrite=not resume,
              chunk_steps=mode["chunk_steps"], progress=progress, group=mode["group"],
              save=Save(every=every))
    t_sweep = time.time() - t0
    from jaxgran.analysis.report import analyze_file
    # One analysis pass (with the profiles and spectra) serves every figure.
    res = analyze_file(h5, store=True, profiles=True)
    table = {k: v for k, v in res.items() if k not in ("profiles", "spectra")}
    (out_dir / "analysis.json").write_text(json.dumps(table, indent=1, default=float))
    from jaxgran.analysis.report import claim_numbers
    (out_dir / "claims.json").write_text(json.dumps(claim_numbers(res), indent=1, default=float))
    from jaxgran.viz.figures import FIGURES
    written = []
    for make in FIGURES.values():
        written += make(h5, out_dir, analysis=res)
    t_all = time.time() - t0
    summary = dict(mode="quick" if quick else "full", sweep_wall_s=t_sweep, total_wall_s=t_all,
                   files=[str(p) for p in written], command=sweep_command(mode, h5))
    (out_dir / "reproduce.json").write_text(json.dumps(summary, indent=1))
    print(f"reproduce: sweep {t_sweep:.0f} s, total {t_all:.0f} s; wrote "
          + ", ".join(Path(p).name for p in written), flush=True)
    return summary


if __name__ == "__main__":  # pragma: no cover
    reproduce(sys.argv[1], quick="--quick" in sys.argv)
