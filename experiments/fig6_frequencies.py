"""Figure 6: characteristic frequency of the force signal versus shear rate.

    python experiments/fig6_frequencies.py SWEEP.h5 OUT_DIR

The figure is ``jaxgran.viz.figures.fig6_frequencies``;
its docstring says what it shows.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.viz.figures import fig6_frequencies as make  # noqa: E402

if __name__ == "__main__":
    F.main(make)
