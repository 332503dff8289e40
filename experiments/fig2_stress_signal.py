"""Figure 2: the force on the cover versus time in the permanent regime.

The paper shows the total horizontal force on the cover at 0.2 mm/s (box 1).
Here: box 1 (720 disks) at the lowest and at an intermediate rate of the
sweep (30 mm/s, or the nearest), one row per cohesion reading present in the
file.  The plotted force is the one the grains exert against the cover's
motion, -F_x (dyn); the right axis gives it as a shear stress per unit cell
length, -F_x / L (dyn/cm).

    python experiments/fig2_stress_signal.py SWEEP.h5 OUT_DIR
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.figures import fig2_stress_signal as make  # noqa: E402,F401  (the figure: jaxgran/figures.py)

if __name__ == "__main__":
    F.main(make)
