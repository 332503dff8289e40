"""``jaxgran show``: the analysis table and the standard figures of a run
or sweep file (:func:`jaxgran.viz.plot.show`)."""

from __future__ import annotations

import matplotlib

from jaxgran.analysis.report import analyze_file, format_table
from jaxgran.viz import plot


def command(args) -> int:
    """The table, then the figures of each system (or of --system)."""
    matplotlib.use("Agg")                   # files only: no display is needed or opened
    print(format_table(analyze_file(args.file, store=False)))
    for p in plot.show(args.file, args.out,
                       systems=None if args.system is None else [args.system]):
        print(f"wrote {p}")
    return 0
