"""The spectra behind Fig. 6 (not in the paper): one panel per rate.

    python experiments/fig_spectra.py SWEEP.h5 OUT_DIR

The figure is ``jaxgran.viz.figures.fig_spectra``;
its docstring says what it shows.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.viz.figures import fig_spectra as make  # noqa: E402

if __name__ == "__main__":
    F.main(make)
