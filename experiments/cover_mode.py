"""The cover's vertical mode on the bed, computed: a kick and its ringdown (issue 13).

    python experiments/cover_mode.py --out DIR [--presets A,B] [--kick CM_PER_S]
        [--duration S] [--compare ANALYSIS_JSON] [--quick]

For each preset: the settled packing with the cover at rest (no shear, v = 0)
and the cover given an upward velocity ``kick`` (default 0.01 cm/s, an
amplitude of order 1e-3 d). The cover height is recorded every record for
``duration`` seconds. From its ringdown:

* the mode frequency: the largest peak of the PSD of h(t) - <h>
  (jaxgran.analysis.spectra.psd), refined by a parabola through the log power of the
  peak bin and its neighbours;
* the damping ratio zeta: the slope of the log of the envelope |h + i H(h)|
  (H the Hilbert transform, by FFT) against time, -zeta omega, fitted over
  the part of the record where the envelope stays above 5 % of its start;
* the linear stiffness of the bed under the cover, k = M omega_0^2 with
  omega_0 = omega / sqrt(1 - zeta^2), M the cover mass.

``--compare``: an analysis.json of a sweep of the same presets
(experiments/analyze_reading.py): its characteristic frequencies (peaks of
-F_x) and the peaks of the sheared cover height, beside the mode.

Writes DIR/cover_mode.json. ``--quick``: the small cell for 0.02 s.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import jaxgran as jg
from jaxgran.analysis import spectra as A


def envelope(x):
    """|x + i H(x)|, the analytic signal's modulus (FFT Hilbert transform)."""
    n = len(x)
    X = np.fft.fft(x)
    h = np.zeros(n)
    h[0] = 1.0
    if n % 2 == 0:
        h[n // 2] = 1.0
        h[1:n // 2] = 2.0
    else:
        h[1:(n + 1) // 2] = 2.0
    return np.abs(np.fft.ifft(X * h))


def ringdown(t, h):
    """``(f_hz, zeta, amplitude)`` of a damped oscillation h(t)."""
    x = np.asarray(h, np.float64) - np.mean(h)
    dt = float(t[1] - t[0])
    freqs, power = (np.asarray(a) for a in A.psd(x, dt, detrend="none"))
    k = int(np.argmax(power[1:])) + 1
    f = freqs[k]
    if 1 <= k < len(power) - 1:
        a, b, c = np.log(power[k - 1:k + 2] + 1e-300)
        den = a - 2 * b + c
        if den < 0:
            f = freqs[k] + 0.5 * (a - c) / den * (freqs[1] - freqs[0])
    env = envelope(x)
    # Skip the edges of the FFT envelope (a tenth of a period-ish each end).
    edge = max(1, int(0.1 / (f * dt))) if f > 0 else 1
    e, tt = env[edge:-edge], np.asarray(t)[edge:-edge]
    keep = e > 0.05 * e[0]
    stop = np.argmin(keep) if not keep.all() else len(keep)
    slope = np.polyfit(tt[:stop], np.log(e[:stop]), 1)[0] if stop > 3 else np.nan
    zeta = -slope / (2 * np.pi * f) if f > 0 else np.nan
    return float(f), float(zeta), float(e[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--presets", default="paper-720-spring,paper-1080-spring")
    ap.add_argument("--kick", type=float, default=0.01, help="upward cover velocity, cm/s")
    ap.add_argument("--duration", type=float, default=0.1)
    ap.add_argument("--compare", default=None, help="analysis.json of a sweep of these presets")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.presets, a.duration = "small", 0.02
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for preset in a.presets.split(","):
        t0 = time.time()
        system = jg.build_system(preset, velocity_mm_s=0.0)
        st = system.state
        system.state = st.set(cover_vy=st.cover_vy + np.asarray(a.kick, st.cover_vy.dtype))
        r = jg.run(system, duration=a.duration, warmup=0.0, progress=False, verbose=False,
                   save=jg.Save(fields=()))
        t, h = r.signals["time"], r.signals["cover_height"]
        f, zeta, amp = ringdown(t, h)
        sp = r.spec
        M = sp["cover_mass"]
        w0 = 2 * np.pi * f / np.sqrt(max(1.0 - zeta ** 2, 1e-12)) if np.isfinite(zeta) else np.nan
        row = dict(preset=preset, N=sp["N"], d_cm=sp["d"], cover_mass_g=M, kick_cm_s=a.kick,
                   duration_s=float(t[-1] - t[0]), record_dt_s=float(t[1] - t[0]),
                   mode_frequency_hz=f, damping_ratio=zeta, amplitude_d=amp / sp["d"],
                   bed_stiffness_dyn_cm=float(M * w0 ** 2), mean_height_d=float(np.mean(h) / sp["d"]),
                   wall_s=time.time() - t0)
        rows.append(row)
        print(json.dumps(row))
    res = dict(command="python experiments/cover_mode.py " + " ".join(
        f"--{k} {v}" for k, v in (("out", a.out), ("presets", a.presets), ("kick", a.kick),
                                  ("duration", a.duration)) ) + (
        f" --compare {a.compare}" if a.compare else ""), systems=rows)
    if a.compare:
        ana = json.loads(Path(a.compare).read_text())
        res["sheared"] = [dict(preset=s["preset"], velocity_mm_s=s["velocity_mm_s"],
                               force_peak_hz=s.get("peak_frequency_hz"),
                               force_periodic=s.get("periodic"),
                               height_peak_hz=s.get("height_peak_frequency_hz"),
                               height_periodic=s.get("height_periodic"))
                          for s in ana["systems"] if s["preset"] in a.presets.split(",")]
    (out / "cover_mode.json").write_text(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
