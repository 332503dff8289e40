"""Figure 3: number density of disk centres versus height (in d).

    python experiments/fig3_density_profiles.py SWEEP.h5 OUT_DIR

The figure is ``jaxgran.viz.figures.fig3_density_profiles``;
its docstring says what it shows.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.viz.figures import fig3_density_profiles as make  # noqa: E402

if __name__ == "__main__":
    F.main(make)
