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

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402
from jaxgran.report import frequency_fits  # noqa: E402


def make(sweep_h5, out_dir, analysis=None):
    sw = F.Sweep(sweep_h5, analysis)
    fits = frequency_fits(sw.analysis)
    fig, ax = F.plt.subplots(figsize=(7.5, 5))
    data, units = {}, {"velocity": "mm/s", "frequency": "Hz", "resolution": "Hz",
                       "periodic": "bool"}
    vmax = max(s["velocity_mm_s"] for s in sw.systems)
    for i, pr in enumerate(sw.presets()):
        c = f"C{i}"
        rows = [s for s in sw.systems if s["preset"] == pr and not s.get("stopped")
                and s.get("peak_frequency_hz") is not None]
        v = np.array([s["velocity_mm_s"] for s in rows])
        f = np.array([s["peak_frequency_hz"] for s in rows])
        per = np.array([bool(s.get("periodic")) for s in rows])
        res = np.array([1.0 / s["duration_s"] for s in rows])
        if len(rows):
            ax.errorbar(v[per], f[per], yerr=res[per], fmt="o", color=c, ms=5)
            ax.errorbar(v[~per], f[~per], yerr=res[~per], fmt="o", mfc="none", color=c, ms=5)
        fit = fits[pr]["periodic"]
        lab = f"{F.label({'preset': pr})}"
        if np.isfinite(fit["slope"]):
            xx = np.linspace(8, 120, 50)
            ax.plot(xx, fit["intercept"] + fit["slope"] * xx, "-", color=c,
                    label=f"{lab}: slope {fit['slope']:.3g} +- {fit['slope_se']:.2g} Hz/(mm/s), "
                          f"R^2 = {fit['r2']:.3f} (n = {fit['n']})")
        else:
            ax.plot([], [], "o", color=c, label=f"{lab}: fewer than 2 periodic rates in 8-120 mm/s")
        bs = fits[pr]["blade_slope_hz_per_mm_s"]
        ax.plot([0, vmax], [0, bs * vmax], ":", color=c, lw=0.8)
        data[f"{pr}/velocity"] = v
        data[f"{pr}/frequency"] = f
        data[f"{pr}/resolution"] = res
        data[f"{pr}/periodic"] = per
    ax.plot([], [], "k:", lw=0.8, label="blade passage v n_blades / L")
    ax.set_xlabel("cover velocity v (mm/s)")
    ax.set_ylabel("characteristic frequency (Hz)")
    ax.set_title("filled: peak significant at 99 %; open: not significant", fontsize=9)
    ax.legend(fontsize=6.5)
    import json
    return F.finish(fig, out_dir, "fig6_frequencies", data, units,
                    {"fits_json": json.dumps(fits, default=float)})

if __name__ == "__main__":
    F.main(make)
