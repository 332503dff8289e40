"""``jaxgran export``: the saved frames of one system as a VTK series
(:func:`jaxgran.io.export.to_vtk`)."""

from __future__ import annotations

from jaxgran.io.export import to_vtk


def command(args) -> int:
    """The frames of --system as .vtu files and a .pvd collection in --vtk."""
    pvd = to_vtk(args.file, args.vtk, system=args.system, progress=not args.quiet)
    print(f"wrote {pvd}")
    return 0
