"""``jaxgran animate``: the saved frames of one system as a .gif or .mp4
(:func:`jaxgran.viz.plot.animate`)."""

from __future__ import annotations

import matplotlib

from jaxgran.model.params import ParameterError
from jaxgran.viz import plot


def command(args) -> int:
    """One animation of the frames of --system."""
    matplotlib.use("Agg")                   # files only: no display is needed or opened
    if args.fps < 1:
        raise ParameterError(f"--fps must be >= 1, got {args.fps}")
    n = plot.animate(args.file, args.out, system=args.system, fps=args.fps,
                     progress=not args.quiet)
    print(f"wrote {args.out} ({n} frames)")
    return 0
