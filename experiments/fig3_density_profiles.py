"""Figure 3: number density of disk centres versus height (in d).

Box 1 at the lowest and the highest rate of the sweep (the paper: 0.2 and
120 mm/s), one panel per cohesion reading; bins of d/10, pooled over the
snapshots of the recorded phase (disks per unit height in d per snapshot).
The layering height (jaxgran.analysis.layering_height) is marked, and the
bottom blades' tips (y = h) are drawn.

    python experiments/fig3_density_profiles.py SWEEP.h5 OUT_DIR
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.figures import fig3_density_profiles as make  # noqa: E402,F401  (the figure: jaxgran/figures.py)

if __name__ == "__main__":
    F.main(make)
