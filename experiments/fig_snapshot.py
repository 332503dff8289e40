"""A snapshot of the cell (not in the paper): disks coloured by v_x / v.

    python experiments/fig_snapshot.py SWEEP.h5 OUT_DIR

The figure is ``jaxgran.viz.figures.fig_snapshot``;
its docstring says what it shows.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.viz.figures import fig_snapshot as make  # noqa: E402

if __name__ == "__main__":
    F.main(make)
