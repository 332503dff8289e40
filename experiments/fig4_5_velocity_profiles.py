"""Figures 4 and 5: horizontal velocities of the disks versus height.

The paper's Figs. 4 (0.2 mm/s) and 5 (120 mm/s) are snapshots of the
instantaneous horizontal velocity of every disk against its height.  Here,
for box 1 at the lowest and highest rate of the sweep, one panel per
(rate, reading): the last snapshot of the recorded phase as points
(v_x / v against height in d), the time-averaged profile <v_x>/v over all
snapshots (bins of d/2) as a line, with its 10 %-90 % shear band shaded.

    python experiments/fig4_5_velocity_profiles.py SWEEP.h5 OUT_DIR
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.figures import fig4_5_velocity_profiles as make  # noqa: E402,F401  (the figure: jaxgran/figures.py)

if __name__ == "__main__":
    F.main(make)
