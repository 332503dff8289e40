"""The command line of the figure scripts (not a figure itself).

The figures themselves are jaxgran/viz/figures.py's (``jaxgran reproduce`` draws
them too); each experiments/fig*.py is ``python experiments/<script>.py
SWEEP.h5 OUT_DIR``, which writes a PNG and an HDF5 file with exactly the
arrays it plots (units in the dataset attributes).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")                   # the scripts write files only


def main(make):
    import sys
    if len(sys.argv) != 3:
        raise SystemExit(f"usage: python {sys.argv[0]} SWEEP.h5 OUT_DIR")
    out = Path(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    for p in make(sys.argv[1], out):
        print(f"wrote {p}")
