"""Export of saved frames for ParaView and OVITO: a VTK series.

    jaxgran export RUN.h5 --vtk DIR [--system B]
    jaxgran.io.export.to_vtk(result_or_path, "DIR")

writes ``DIR/cell_0000.vtu``, ``DIR/cell_0001.vtu``, ... (VTK XML
unstructured grids, written by meshio) and ``DIR/cell.pvd``, the collection
that ParaView opens as one time series (each file at its frame's time).

Each .vtu holds the real disks of one frame as points (x, y, 0) [cm] with
one vertex cell each, and the point data

    radius      [N]      cm
    velocity    [N, 3]   cm/s (z = 0), when the run saved ``vel``
    force       [N, 3]   contact force, dyn (z = 0), when it saved ``force``
    omega       [N]      1/s, when it saved ``omega``
    n_contacts  [N]      touching partners, when it saved ``contacts``
    n_bonds     [N]      capillary bonds, when it saved ``contacts``

In ParaView: open cell.pvd, apply the "Glyph" filter with glyph type
Sphere, scale array ``radius`` and scale factor 2 (the glyph's default
diameter is 1), colour by ``velocity``.
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np



def _xyz(a):
    return np.concatenate([a, np.zeros(a.shape[:-1] + (1,))], axis=-1)


def to_vtk(source, folder, *, system: int = 0, name: str = "cell", progress: bool = False):
    """Write the frames of ``source`` (a Result or a file) as a VTK series;
    returns the path of the .pvd collection."""
    import meshio
    from jaxgran.io.progress import Progress
    from jaxgran.io.result import open_result
    from jaxgran.io.hdf5 import make_folder
    r = open_result(source).one(system)
    tr = r.frames()
    folder = make_folder(folder, "export")
    N = r.spec["N"]
    radius = np.asarray(r.final_state["radius"], np.float64)[:N] if r.final_state is not None \
        else np.full(N, 0.5 * r.spec["d"])
    times = np.asarray(tr["time"], np.float64)
    n = len(times)
    entries = []
    bar = Progress(n, "export", enabled=progress)
    for k in range(n):
        pos = np.asarray(tr["pos"])[k, :N]
        ok = np.isfinite(pos[:, 0])
        data = {"radius": radius[ok]}
        if "vel" in tr:
            data["velocity"] = _xyz(np.asarray(tr["vel"])[k, :N][ok])
        if "force" in tr:
            data["force"] = _xyz(np.asarray(tr["force"])[k, :N][ok])
        if "omega" in tr:
            data["omega"] = np.asarray(tr["omega"])[k, :N][ok]
        for key, out in (("contacts", "n_contacts"), ("bonds", "n_bonds")):
            if key in tr:
                data[out] = np.sum(np.asarray(tr[key])[k, :N] >= 0, axis=1)[ok].astype(np.int32)
        pts = _xyz(pos[ok])
        cells = [("vertex", np.arange(len(pts), dtype=np.int64)[:, None])]
        fname = f"{name}_{k:04d}.vtu"
        meshio.write(folder / fname, meshio.Mesh(pts, cells, point_data=data))
        entries.append((times[k], fname))
        bar.update(k + 1)
    bar.close()
    pvd = folder / f"{name}.pvd"
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    lines += [f'    <DataSet timestep="{float(t)!r}" group="" part="0" file={quoteattr(f)}/>'
              for t, f in entries]
    lines += ["  </Collection>", "</VTKFile>", ""]
    pvd.write_text("\n".join(lines))
    return pvd
