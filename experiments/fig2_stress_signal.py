"""Figure 2: the force on the cover versus time in the permanent regime.

    python experiments/fig2_stress_signal.py SWEEP.h5 OUT_DIR

The figure is ``jaxgran.viz.figures.fig2_stress_signal``;
its docstring says what it shows.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.viz.figures import fig2_stress_signal as make  # noqa: E402

if __name__ == "__main__":
    F.main(make)
