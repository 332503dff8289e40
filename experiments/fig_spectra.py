"""The spectra behind Fig. 6 (not in the paper): one panel per rate.

For every preset of the sweep, a grid with one panel per cover velocity:
the one-sided power spectral density of -F_x (Hann window, linear detrend,
dyn^2/Hz), the fitted AR(1) red-noise background, the 99 % (Sidak) detection
threshold (background x threshold), the tested band (f >= 2/T) and the
detected peak.  One PNG per preset.

    python experiments/fig_spectra.py SWEEP.h5 OUT_DIR
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.figures import fig_spectra as make  # noqa: E402,F401  (the figure: jaxgran/figures.py)

if __name__ == "__main__":
    F.main(make)
