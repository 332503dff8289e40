"""A snapshot of the cell (not in the paper): disks coloured by v_x / v.

Box 1 at the lowest and highest rate of the sweep, the last snapshot of the
recorded phase, one row per cohesion reading; bottom and cover blades drawn
(vertical segments of height h; the cover blades from the cover position of
the snapshot).

    python experiments/fig_snapshot.py SWEEP.h5 OUT_DIR
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.figures import fig_snapshot as make  # noqa: E402,F401  (the figure: jaxgran/figures.py)

if __name__ == "__main__":
    F.main(make)
