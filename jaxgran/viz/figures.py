"""The paper's figures and the extra ones, from a sweep file and its
analysis (``jaxgran reproduce`` draws them; experiments/fig*.py are their
command lines).

Every figure is ``name(sweep_h5, out_dir, analysis=None) -> [paths]``: it
writes ``OUT_DIR/name.png`` (fig_spectra: one per preset) and an HDF5
file with exactly the arrays it plots (units in the dataset attributes).
``analysis``: the sweep's ``report.analyze_file(..., profiles=True)``
result, computed when None.
The drawing shared with the per-run pictures (the cell, the spectrum, the
cover force) is jaxgran.viz.plot's. ``FIGURES`` maps the names to the
functions.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import h5py
import numpy as np

from jaxgran.analysis import spectra as A
from jaxgran.viz import plot
from jaxgran.io.result import load
from jaxgran.analysis.report import analyze_file, frequency_fits


def _plt():
    import matplotlib.pyplot as plt
    return plt


READING = {"paper-720": "C1 (K/Y kept)", "paper-1080": "C1 (K/Y kept)",
           "paper-720-weak": "C2 (weak cohesion)", "paper-1080-weak": "C2 (weak cohesion)",
           "paper-720-stiff": "C1s (Bond 46, 10x stiffer)",
           "paper-1080-stiff": "C1s (Bond 46, 10x stiffer)",
           "small": "small test cell"}


def label(s: dict) -> str:
    """A system's preset with its reading's name (``READING``), for titles."""
    return f"{s['preset']} {READING.get(s['preset'], '')}".strip()


class Sweep:
    """A sweep file with its analysis; systems picked by preset and velocity."""

    def __init__(self, path, analysis=None):
        self.path = Path(path)
        self.result = load(path)
        # The analysis with its profiles and spectra (jaxgran reproduce passes
        # its own, so the figures do not redo it).
        if analysis is None or "profiles" not in analysis:
            analysis = analyze_file(path, store=False, profiles=True)
        self.analysis = analysis
        self.systems = analysis["systems"]
        self.profiles = analysis["profiles"]       # per system, or None
        self.spectra = analysis["spectra"]         # per system: (freqs, power, background)

    def presets(self):
        """The sweep's presets in the order of its systems."""
        seen = []
        for s in self.systems:
            if s["preset"] not in seen:
                seen.append(s["preset"])
        return seen

    def velocities(self, preset):
        """The cover velocities (mm/s) of a preset's systems, sorted."""
        return sorted(s["velocity_mm_s"] for s in self.systems if s["preset"] == preset)

    def find(self, preset, velocity):
        """The system of a preset nearest to a velocity (None if no such preset)."""
        cands = [s for s in self.systems if s["preset"] == preset]
        if not cands:
            return None
        return min(cands, key=lambda s: abs(math.log((s["velocity_mm_s"] + 1e-3)
                                                     / (velocity + 1e-3))))

    def signal(self, b, name="cover_force_x"):
        """``(time, signal)`` of system ``b``, cut to its analysed records."""
        x = np.atleast_2d(self.result.signals[name])[b]
        n = self.systems[b]["n_records"]
        return np.atleast_2d(self.result.signals["time"])[b][:n], x[:n]

    def snapshot(self, b, k=-1):
        """Positions and velocities of the k-th snapshot with data, real disks only."""
        pos = self.result.snapshots["pos"]
        vel = self.result.snapshots["vel"]
        if pos.ndim == 3:
            pos, vel = pos[None], vel[None]
        ok = np.isfinite(pos[b, :, :, 1]).any(axis=1)
        idx = np.flatnonzero(ok)
        if not len(idx):
            return None
        i = idx[k]
        N = self.result.specs[b]["N"]
        t = np.atleast_2d(self.result.snapshots["time"])[b][i]
        return t, pos[b, i, :N], vel[b, i, :N]


BOX1 = ["paper-720", "paper-720-weak", "paper-720-stiff", "small"]


def box1_presets(sw):
    """The box-1 presets of a sweep (both readings), else its first preset."""
    return [p for p in BOX1 if p in sw.presets()] or sw.presets()[:1]


def finish(fig, out_dir, name, data, units, attrs=None, dpi=130):
    """Save the figure as OUT/name.png and its data as OUT/name.h5."""
    fig.tight_layout()
    out = Path(out_dir)
    png = out / f"{name}.png"
    fig.savefig(png, dpi=dpi)
    _plt().close(fig)
    return [png, save_data(out / f"{name}.h5", data, units, attrs)]


def save_data(path, arrays: dict, units: dict, attrs=None):
    """The data of a figure: one dataset per array, its unit as an attribute."""
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            ds = f.create_dataset(k, data=np.asarray(v))
            ds.attrs["unit"] = units.get(k.split("/")[-1], "")
        for k, v in (attrs or {}).items():
            f.attrs[k] = v
    return Path(path)


def stopped_note(s):
    """The reason a system stopped, shortened for a title ('' if it did not)."""
    return "stopped: " + s["stopped"].split(" in system")[0] if s.get("stopped") else ""


def fig2_stress_signal(sweep_h5, out_dir, analysis=None) -> list:
    """Figure 2: the force on the cover versus time in the permanent regime.

    The paper shows the total horizontal force on the cover at 0.2 mm/s (box 1).
    Here: box 1 (720 disks) at the lowest and at an intermediate rate of the
    sweep (30 mm/s, or the nearest), one row per cohesion reading present in the
    file.  The plotted force is the one the grains exert against the cover's
    motion, -F_x (dyn); the right axis gives it as a shear stress per unit cell
    length, -F_x / L (dyn/cm).

    Writes OUT_DIR/fig2_stress_signal.png and the arrays it plots
    (OUT_DIR/fig2_stress_signal.h5); returns their paths."""
    sw = Sweep(sweep_h5, analysis)
    rows = box1_presets(sw)
    vs = sorted({v for p in rows for v in sw.velocities(p)})
    cols = [vs[0], 30.0]
    fig, axes = _plt().subplots(len(rows), 2, figsize=(11, 3.2 * len(rows)), squeeze=False)
    data, units = {}, {"time": "s", "force": "dyn"}
    for i, pr in enumerate(rows):
        for j, v in enumerate(cols):
            s = sw.find(pr, v)
            ax = axes[i, j]
            t, fx = sw.signal(s["system"])
            f = -fx
            plot.draw_cover_force(ax, t, fx, s["L_cm"])
            verdict = {None: "undetermined (short record)", True: "periodic",
                       False: "no characteristic peak"}[s.get("periodic")]
            ax.set_title(f"{label(s)}, v = {s['velocity_mm_s']:g} mm/s: {verdict}"
                         + (f"\n{stopped_note(s)}" if s.get("stopped") else ""), fontsize=9)
            key = f"{pr}/v{s['velocity_mm_s']:g}"
            data[f"{key}/time"] = t
            data[f"{key}/force"] = f
    return finish(fig, out_dir, "fig2_stress_signal", data, units, {
        "description": "force the grains exert against the cover motion, -F_x"})


def fig3_density_profiles(sweep_h5, out_dir, analysis=None) -> list:
    """Figure 3: number density of disk centres versus height (in d).

    Box 1 at the lowest and the highest rate of the sweep (the paper: 0.2 and
    120 mm/s), one panel per cohesion reading; bins of d/10, pooled over the
    snapshots of the recorded phase (disks per unit height in d per snapshot).
    The layering height (jaxgran.analysis.spectra.layering_height) is marked, and the
    bottom blades' tips (y = h) are drawn.

    Writes OUT_DIR/fig3_density_profiles.png and the arrays it plots
    (OUT_DIR/fig3_density_profiles.h5); returns their paths."""
    sw = Sweep(sweep_h5, analysis)
    rows = box1_presets(sw)
    prof = sw.profiles
    fig, axes = _plt().subplots(1, len(rows), figsize=(6.5 * len(rows), 4), squeeze=False)
    data, units = {}, {"height": "d", "density": "disks per d of height per snapshot"}
    for i, pr in enumerate(rows):
        ax = axes[0, i]
        vs = sw.velocities(pr)
        for v, c in ((vs[0], "C0"), (vs[-1], "C3")):
            s = sw.find(pr, v)
            p = prof[s["system"]]
            if p is None:
                ax.plot([], [], color=c, label=f"v = {v:g} mm/s: no snapshot ({stopped_note(s)})")
                continue
            lab = f"v = {v:g} mm/s, layers to {s['layering_height_d']:.1f} d"
            if s.get("stopped"):
                lab += f" ({stopped_note(s)}, t < {s['duration_s'] + s['t_start_s']:.3g} s)"
            ax.plot(p["density_centres_d"], p["density"], color=c, lw=0.8, label=lab)
            ax.axvline(s["layering_height_d"], color=c, ls="--", lw=0.8)
            key = f"{pr}/v{v:g}"
            data[f"{key}/height"] = p["density_centres_d"]
            data[f"{key}/density"] = p["density"]
        h_d = sw.find(pr, vs[0])["h_cm"] / sw.find(pr, vs[0])["d_cm"]
        ax.axvline(h_d, color="k", lw=0.6, ls=":", label=f"bottom blade tips ({h_d:g} d)")
        ax.set_xlabel("height above the bottom plate (d)")
        ax.set_ylabel("disk centres per d of height")
        ax.set_title(label({"preset": pr}), fontsize=9)
        ax.legend(fontsize=7)
    return finish(fig, out_dir, "fig3_density_profiles", data, units, dpi=130)


def fig4_5_velocity_profiles(sweep_h5, out_dir, analysis=None) -> list:
    """Figures 4 and 5: horizontal velocities of the disks versus height.

    The paper's Figs. 4 (0.2 mm/s) and 5 (120 mm/s) are snapshots of the
    instantaneous horizontal velocity of every disk against its height.  Here,
    for box 1 at the lowest and highest rate of the sweep, one panel per
    (rate, reading): the last snapshot of the recorded phase as points
    (v_x / v against height in d), the time-averaged profile <v_x>/v over all
    snapshots (bins of d/2) as a line, with its 10 %-90 % shear band shaded.

    Writes OUT_DIR/fig4_5_velocity_profiles.png and the arrays it plots
    (OUT_DIR/fig4_5_velocity_profiles.h5); returns their paths."""
    sw = Sweep(sweep_h5, analysis)
    rows = box1_presets(sw)
    prof = sw.profiles
    vs = sorted({v for p in rows for v in sw.velocities(p)})
    cols = [vs[0], vs[-1]]
    fig, axes = _plt().subplots(len(rows), 2, figsize=(11, 3.6 * len(rows)), squeeze=False)
    data, units = {}, {"height": "d", "vx_over_v": "1", "mean_height": "d", "mean_vx_over_v": "1"}
    for i, pr in enumerate(rows):
        for j, v in enumerate(cols):
            ax = axes[i, j]
            s = sw.find(pr, v)
            snap = sw.snapshot(s["system"])
            vc = s["velocity_mm_s"] / 10.0
            title = f"Fig. {4 + j}: {label(s)}, v = {s['velocity_mm_s']:g} mm/s"
            if snap is None:
                ax.set_title(title + f"\nno snapshot ({stopped_note(s)})", fontsize=9)
                continue
            t, pos, vel = snap
            d = s["d_cm"]
            ax.plot(vel[:, 0] / vc, pos[:, 1] / d, ".", ms=2, alpha=0.6,
                    label=f"snapshot t = {t:.3g} s")
            p = prof[s["system"]]
            ax.plot(p["vx_mean"] / vc, p["velocity_centres_d"], "k-", lw=1.2,
                    label=f"time average ({s.get('n_snapshots', 0)} snapshots)")
            w = s.get("shear_band_width_d")
            if w is not None and np.isfinite(w):
                lo = float(A.crossing_height(p["velocity_centres_d"], p["vx_mean"] / vc, 0.1))
                ax.axhspan(lo, lo + w, color="C1", alpha=0.2, label=f"10-90 % band: {w:.1f} d")
            ax.axvline(0, color="grey", lw=0.5)
            ax.set_xlabel("v_x / v")
            ax.set_ylabel("height (d)")
            ax.set_xlim(-1.5, 2.5)
            if s.get("stopped"):
                title += f"\n{stopped_note(s)}"
            ax.set_title(title, fontsize=9)
            ax.legend(fontsize=7, loc="lower right")
            key = f"{pr}/v{s['velocity_mm_s']:g}"
            data[f"{key}/height"] = pos[:, 1] / d
            data[f"{key}/vx_over_v"] = vel[:, 0] / vc
            data[f"{key}/mean_height"] = p["velocity_centres_d"]
            data[f"{key}/mean_vx_over_v"] = p["vx_mean"] / vc
    return finish(fig, out_dir, "fig4_5_velocity_profiles", data, units, dpi=130)


def fig6_frequencies(sweep_h5, out_dir, analysis=None) -> list:
    """Figure 6: characteristic frequency of the force signal versus shear rate.

    For every preset of the sweep (both boxes; both cohesion readings when
    present): the frequency of the largest spectral peak of -F_x against the
    cover velocity.  Filled markers passed the red-noise peak test
    (jaxgran.analysis.report, 99 %), open ones did not (shown for completeness); error
    bars are the frequency resolution 1/T.  Lines: ordinary least-squares fits
    over the periodic systems with 8 <= v <= 120 mm/s, slope +- standard error
    and R^2 in the legend; dotted: the blade-passage frequency v n_blades / L.

    Writes OUT_DIR/fig6_frequencies.png and the arrays it plots
    (OUT_DIR/fig6_frequencies.h5); returns their paths."""
    sw = Sweep(sweep_h5, analysis)
    fits = frequency_fits(sw.analysis)
    fig, ax = _plt().subplots(figsize=(7.5, 5))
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
        lab = f"{label({'preset': pr})}"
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
    return finish(fig, out_dir, "fig6_frequencies", data, units,
                  {"fits_json": json.dumps(fits, default=float)})


def fig_snapshot(sweep_h5, out_dir, analysis=None) -> list:
    """A snapshot of the cell (not in the paper): disks coloured by v_x / v.

    Box 1 at the lowest and highest rate of the sweep, the last snapshot of the
    recorded phase, one row per cohesion reading; bottom and cover blades drawn
    (vertical segments of height h; the cover blades from the cover position of
    the snapshot).

    Writes OUT_DIR/fig_snapshot.png and the arrays it plots
    (OUT_DIR/fig_snapshot.h5); returns their paths."""
    sw = Sweep(sweep_h5, analysis)
    rows = box1_presets(sw)
    vs = sorted({v for p in rows for v in sw.velocities(p)})
    cols = [vs[0], vs[-1]]
    fig, axes = _plt().subplots(len(rows), 2, figsize=(13, 3.3 * len(rows)), squeeze=False)
    data, units = {}, {"x": "d", "y": "d", "vx_over_v": "1"}
    for i, pr in enumerate(rows):
        for j, v in enumerate(cols):
            ax = axes[i, j]
            s = sw.find(pr, v)
            b = s["system"]
            snap = sw.snapshot(b)
            title = f"{label(s)}, v = {s['velocity_mm_s']:g} mm/s"
            if snap is None:
                ax.set_title(title + f": no snapshot ({stopped_note(s)})", fontsize=9)
                ax.axis("off")
                continue
            t, pos, vel = snap
            sp = sw.result.specs[b]
            d = sp["d"]
            u = vel[:, 0] / sp["cover_velocity"]
            # The frame the snapshot is: jaxgran.viz.plot.cell draws it (disks by
            # v_x / v, plates, blades from the cover's recorded position).
            frames = np.atleast_2d(sw.result.trajectory["time"])[b]
            plot.cell(sw.result, system=b, frame=int(np.nanargmin(np.abs(frames - t))), ax=ax)
            ax.set_title(title + f", t = {t:.3g} s", fontsize=9)
            key = f"{pr}/v{s['velocity_mm_s']:g}"
            data[f"{key}/x"] = pos[:, 0] / d
            data[f"{key}/y"] = pos[:, 1] / d
            data[f"{key}/vx_over_v"] = u
    return finish(fig, out_dir, "fig_snapshot", data, units, dpi=120)


def fig_spectra(sweep_h5, out_dir, analysis=None) -> list:
    """The spectra behind Fig. 6 (not in the paper): one panel per rate.

    For every preset of the sweep, a grid with one panel per cover velocity:
    the one-sided power spectral density of -F_x (Hann window, linear detrend,
    dyn^2/Hz), the fitted AR(1) red-noise background, the 99 % (Sidak) detection
    threshold (background x threshold), the tested band (f >= 2/T) and the
    detected peak.  One PNG per preset.

    Writes OUT_DIR/fig_spectra_PRESET.png per preset and the arrays they plot as
    fig_spectra.h5; returns their paths."""
    sw = Sweep(sweep_h5, analysis)
    out = Path(out_dir)
    written = []
    data, units = {}, {"freq": "Hz", "power": "dyn^2/Hz", "background": "dyn^2/Hz"}
    for pr in sw.presets():
        rows = [s for s in sw.systems if s["preset"] == pr]
        nc = min(3, len(rows))
        nr = math.ceil(len(rows) / nc)
        fig, axes = _plt().subplots(nr, nc, figsize=(4.2 * nc, 3.0 * nr), squeeze=False)
        for ax in axes.ravel()[len(rows):]:
            ax.axis("off")
        for ax, s in zip(axes.ravel(), rows):
            title = f"v = {s['velocity_mm_s']:g} mm/s"
            if s["n_records"] < 8:
                ax.set_title(title + f": no data ({stopped_note(s)})", fontsize=8)
                continue
            freqs, power, bg = sw.spectra[s["system"]]
            plot.draw_spectrum(ax, freqs, power, bg, threshold=s["peak_threshold"],
                               fmin_hz=s["fmin_hz"], peak_hz=s["peak_frequency_hz"])
            verdict = {None: "undetermined", True: "periodic", False: "no peak"}[s.get("periodic")]
            ax.set_title(f"{title}: {verdict}, f = {s['peak_frequency_hz']:.3g} Hz, "
                         f"P/bg = {s['peak_ratio']:.3g}" + (" (stopped)" if s.get("stopped") else ""),
                         fontsize=7.5)
            key = f"{pr}/v{s['velocity_mm_s']:g}"
            data[f"{key}/freq"] = freqs
            data[f"{key}/power"] = power
            data[f"{key}/background"] = bg
        axes.ravel()[0].legend(fontsize=6)
        fig.suptitle(f"spectra of -F_x: {label({'preset': pr})}", fontsize=10)
        fig.tight_layout()
        png = out / f"fig_spectra_{pr}.png"
        fig.savefig(png, dpi=110)
        _plt().close(fig)
        written.append(png)
    written.append(save_data(out / "fig_spectra.h5", data, units))
    return written


FIGURES = {f.__name__: f for f in (fig2_stress_signal, fig3_density_profiles,
                                   fig4_5_velocity_profiles, fig6_frequencies, fig_snapshot,
                                   fig_spectra)}
