"""Figures 4 and 5: horizontal velocities of the disks versus height.

    python experiments/fig4_5_velocity_profiles.py SWEEP.h5 OUT_DIR

The figure is ``jaxgran.viz.figures.fig4_5_velocity_profiles``;
its docstring says what it shows.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.viz.figures import fig4_5_velocity_profiles as make  # noqa: E402

if __name__ == "__main__":
    F.main(make)
