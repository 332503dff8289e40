"""The notebooks (notebooks/*.py, jupytext percent format, outputs never in
git) execute from top to bottom on an ipykernel, as in Jupyter, at their
small size (``FULL = False``). A cell that raises fails the test.

Each notebook runs in its own kernel process; the small shapes are those of
the other tests (the persistent compilation cache serves them).
"""

import os
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("[0-9][0-9]_*.py"))


def test_four_notebooks():
    assert [p.name for p in NOTEBOOKS] == ["01_quickstart.py", "02_sweeps_and_spectra.py",
                                           "03_calibration.py", "04_stick_slip.py"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path):
    nb = jupytext.read(path)
    src = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert "FULL = False" in src, "the suite runs the small size; FULL = True is the user's"
    env = dict(os.environ, MPLBACKEND="Agg")
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    # The kernel inherits the environment of the test process (the XLA
    # cache folder, the device count) with a non-interactive backend.
    old = dict(os.environ)
    os.environ.update(env)
    try:
        client.execute()
    finally:
        os.environ.clear()
        os.environ.update(old)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
