"""Figure 6: characteristic frequency of the force signal versus shear rate.

For every preset of the sweep (both boxes; both cohesion readings when
present): the frequency of the largest spectral peak of -F_x against the
cover velocity.  Filled markers passed the red-noise peak test
(jaxgran.report, 99 %), open ones did not (shown for completeness); error
bars are the frequency resolution 1/T.  Lines: ordinary least-squares fits
over the periodic systems with 8 <= v <= 120 mm/s, slope +- standard error
and R^2 in the legend; dotted: the blade-passage frequency v n_blades / L.

    python experiments/fig6_frequencies.py SWEEP.h5 OUT_DIR
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.figures import fig6_frequencies as make  # noqa: E402,F401  (the figure: jaxgran/figures.py)

if __name__ == "__main__":
    F.main(make)
