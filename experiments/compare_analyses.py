"""Two analyses of the same sweep grid side by side, as a markdown table.

    python experiments/compare_analyses.py BEFORE/analysis.json AFTER/analysis.json [OUT.md]

(analysis.json: experiments/analyze_reading.py.) One row per system, each
column "before / after": the peak test's verdict and frequency of -F_x,
mu_eff, the mean cover height (d), the cover height's own peak test and
frequency, the layering height and the shear-band width (d).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

KEYS = ["periodic", "peak_frequency_hz", "mu_eff", "cover_height_d", "height_periodic",
        "height_peak_frequency_hz", "layering_height_d", "shear_band_width_d"]


def table(before: list, after: list) -> str:
    def f(x):
        return f"{x:.4g}" if isinstance(x, float) else str(x)
    lines = ["| preset | v (mm/s) | " + " | ".join(f"{k} before / after" for k in KEYS) + " |",
             "| --- | ---: | " + " | ".join("---" for _ in KEYS) + " |"]
    for a, b in zip(before, after):
        if (a["preset"], a["velocity_mm_s"]) != (b["preset"], b["velocity_mm_s"]):
            raise SystemExit("the two analyses are not of the same grid")
        lines.append(f"| {a['preset']} | {a['velocity_mm_s']:g} | "
                     + " | ".join(f"{f(a.get(k))} / {f(b.get(k))}" for k in KEYS) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (2, 3):
        raise SystemExit(__doc__.splitlines()[2].strip())
    before, after = (json.loads(Path(p).read_text())["systems"] for p in argv[:2])
    text = table(before, after)
    if len(argv) == 3:
        Path(argv[2]).write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
