"""The spectra behind Fig. 6 (not in the paper): one panel per rate.

For every preset of the sweep, a grid with one panel per cover velocity:
the one-sided power spectral density of -F_x (Hann window, linear detrend,
dyn^2/Hz), the fitted AR(1) red-noise background, the 99 % (Sidak) detection
threshold (background x threshold), the tested band (f >= 2/T) and the
detected peak.  One PNG per preset.

    python experiments/fig_spectra.py SWEEP.h5 OUT_DIR
"""

from __future__ import annotations

import math
import sys
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent))
import _figlib as F  # noqa: E402


def make(sweep_h5, out_dir, analysis=None):
    sw = F.Sweep(sweep_h5, analysis)
    out = Path(out_dir)
    written = []
    data, units = {}, {"freq": "Hz", "power": "dyn^2/Hz", "background": "dyn^2/Hz"}
    for pr in sw.presets():
        rows = [s for s in sw.systems if s["preset"] == pr]
        nc = min(3, len(rows))
        nr = math.ceil(len(rows) / nc)
        fig, axes = F.plt.subplots(nr, nc, figsize=(4.2 * nc, 3.0 * nr), squeeze=False)
        for ax in axes.ravel()[len(rows):]:
            ax.axis("off")
        for ax, s in zip(axes.ravel(), rows):
            title = f"v = {s['velocity_mm_s']:g} mm/s"
            if s["n_records"] < 8:
                ax.set_title(title + f": no data ({F.stopped_note(s)})", fontsize=8)
                continue
            freqs, power, bg = sw.spectra[s["system"]]
            m = freqs > 0
            ax.loglog(freqs[m], power[m], lw=0.6, label="PSD")
            ax.loglog(freqs[m], bg[m], "k-", lw=0.8, label="AR(1) background")
            ax.loglog(freqs[m], bg[m] * s["peak_threshold"], "r--", lw=0.8,
                      label="99 % threshold")
            ax.axvspan(freqs[m][0], s["fmin_hz"], color="grey", alpha=0.2)
            verdict = {None: "undetermined", True: "periodic", False: "no peak"}[s.get("periodic")]
            ax.axvline(s["peak_frequency_hz"], color="C2", lw=0.8)
            ax.set_title(f"{title}: {verdict}, f = {s['peak_frequency_hz']:.3g} Hz, "
                         f"P/bg = {s['peak_ratio']:.3g}" + (" (stopped)" if s.get("stopped") else ""),
                         fontsize=7.5)
            ax.set_xlabel("f (Hz)", fontsize=8)
            ax.set_ylabel("PSD (dyn^2/Hz)", fontsize=8)
            key = f"{pr}/v{s['velocity_mm_s']:g}"
            data[f"{key}/freq"] = freqs
            data[f"{key}/power"] = power
            data[f"{key}/background"] = bg
        axes.ravel()[0].legend(fontsize=6)
        fig.suptitle(f"spectra of -F_x: {F.label({'preset': pr})}", fontsize=10)
        fig.tight_layout()
        png = out / f"fig_spectra_{pr}.png"
        fig.savefig(png, dpi=110)
        F.plt.close(fig)
        written.append(png)
    written.append(F.save_data(out / "fig_spectra.h5", data, units))
    return written


if __name__ == "__main__":
    F.main(make)
