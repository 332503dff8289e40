"""``jaxgran reproduce``: the paper's sweep, its analysis and figures
(:func:`jaxgran.viz.reproduce.reproduce`)."""

from __future__ import annotations

import matplotlib

from jaxgran.viz.reproduce import reproduce


def command(args) -> int:
    """The whole reproduction into --out (or its --quick smoke test)."""
    matplotlib.use("Agg")                   # files only: no display is needed or opened
    reproduce(args.out, quick=args.quick, resume=args.resume, progress=not args.quiet)
    return 0
