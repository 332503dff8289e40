"""Figures of a run or a sweep, for notebooks, scripts and ``jaxgran show``.

Every function takes a ``source`` -- a :class:`jaxgran.Result` or the path
of a run/sweep file -- and ``system`` (the index of a batch's system; 0 for
a single run), draws into ``ax`` (a new figure when None) and returns the
axes, so that figures can be composed:

    import jaxgran as jg
    from jaxgran.viz import plot as jp
    r = jg.run(jg.build_system("small"), duration=0.02, save=jg.Save(every=1e-3))
    jp.signal(r); jp.spectrum(r); jp.cell(r, frame=-1); jp.profiles(r)
    jp.animate(r, "cell.gif")

What each draws:

* ``signal``: a signal against time; for the cover force, ``-F_x`` (the
  force against the cover's motion) with ``-F_x / L`` on the right axis
  (the paper's Fig. 2).
* ``spectrum``: the PSD of ``-F_x`` with the AR(1) red-noise background,
  the detection threshold, the untested band and the peak
  (``report.spectrum_stats``, the numbers of ``jaxgran analyze``).
* ``profiles``: density and mean horizontal velocity against height,
  pooled over the saved frames (Figs. 3-5).
* ``cell``: one frame of the cell: disks coloured by ``v_x / v`` (or
  ``None``), the plates and blades, the capillary bonds of the frame (when
  the run saved ``contacts``), the time.
* ``disk_path``: the path of one disk over the frames (x unwrapped across
  the periodic boundary).
* ``frequencies``: the characteristic frequency against the cover velocity
  per preset, with the cell's kinematic frequencies v/L, blade passage and
  v/d (the paper's Fig. 6).
* ``animate``: the frames of ``cell`` as a GIF (Pillow, always there) or an
  MP4 (needs ffmpeg on PATH or the imageio-ffmpeg package: the ``movie``
  extra), with a
  progress bar; returns the number of frames written.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from jaxgran.io.result import open_result
from jaxgran.model.cell import wrap_dx
from jaxgran.io.hdf5 import is_read_only, make_folder
from jaxgran.model.params import ParameterError


def _axes(ax, **fig_kw):
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt
    return plt.subplots(**fig_kw)[1]


def _title(r):
    sp = r.spec
    return f"{sp.get('preset', '?')}, v = {10 * sp['cover_velocity']:g} mm/s"


def signal(source, name: str = "cover_force_x", *, system: int = 0, ax=None):
    """A recorded signal against time (``-F_x`` for ``cover_force_x``)."""
    r = open_result(source).one(system)
    if name not in r.signals:
        raise ParameterError(f"no signal {name!r}; the run recorded {', '.join(sorted(r.signals))}")
    ax = _axes(ax, figsize=(8, 3))
    t = np.asarray(r.signals["time"])
    y = np.asarray(r.signals[name], np.float64)
    if name == "cover_force_x":
        draw_cover_force(ax, t, y, r.spec["L"])
    else:
        ax.plot(t, y, lw=0.6)
        ax.set_ylabel(name)
        ax.set_xlabel("t (s)")
    ax.set_title(_title(r), fontsize=9)
    return ax


def draw_cover_force(ax, t, fx, L):
    """The force the grains exert against the cover's motion, ``-F_x``
    (dyn), against ``t``, with ``-F_x / L`` (dyn/cm) on the right axis
    (``signal``, figures.fig2_stress_signal)."""
    ax.plot(t, -np.asarray(fx), lw=0.6)
    ax.set_ylabel("-F_x on the cover (dyn)")
    sec = ax.secondary_yaxis("right", functions=(lambda x: x / L, lambda x: x * L))
    sec.set_ylabel("-F_x / L (dyn/cm)")
    ax.set_xlabel("t (s)")
    return ax


def spectrum(source, *, system: int = 0, significance: float = 0.99, ax=None):
    """The spectrum of ``-F_x`` with its background, threshold and peak."""
    from jaxgran.analysis.report import spectrum_stats
    r = open_result(source).one(system)
    fx = -np.asarray(r.signals["cover_force_x"], np.float64)
    fx = fx[np.isfinite(fx)]
    if len(fx) < 8:
        raise ParameterError(f"a spectrum needs at least 8 records, this system has {len(fx)}")
    dt = r.spec["dt"] * r.spec["record_every"]
    st, (freqs, power, bg) = spectrum_stats(fx, dt, significance=significance)
    ax = _axes(ax, figsize=(6, 4))
    draw_spectrum(ax, freqs, power, bg, threshold=st["peak_threshold"], fmin_hz=st["fmin_hz"],
                  peak_hz=st["peak_frequency_hz"], significance=significance)
    verdict = "periodic" if st["periodic"] else "no characteristic peak"
    ax.set_title(f"{_title(r)}: {verdict}, f = {st['peak_frequency_hz']:.3g} Hz", fontsize=9)
    ax.legend(fontsize=7)
    return ax


def draw_spectrum(ax, freqs, power, background, *, threshold, fmin_hz, peak_hz,
                  significance: float = 0.99):
    """A spectrum of ``-F_x`` on log axes with its AR(1) background, the
    significance threshold (``threshold`` x background), the band below
    ``fmin_hz`` that the test leaves out, and the peak (``spectrum``,
    figures.fig_spectra; the numbers are report.spectrum_stats')."""
    m = freqs > 0
    ax.loglog(freqs[m], power[m], lw=0.6, label="PSD of -F_x")
    ax.loglog(freqs[m], background[m], "k-", lw=0.8, label="AR(1) background")
    ax.loglog(freqs[m], background[m] * threshold, "r--", lw=0.8,
              label=f"{100 * significance:g} % threshold")
    ax.axvspan(freqs[m][0], fmin_hz, color="grey", alpha=0.2, label="not tested")
    ax.axvline(peak_hz, color="C2", lw=0.8)
    ax.set_xlabel("f (Hz)")
    ax.set_ylabel("PSD (dyn^2/Hz)")
    return ax


def profiles(source, *, system: int = 0, axes=None):
    """Density and mean v_x against height, pooled over the saved frames;
    ``axes``: two axes (a new figure when None)."""
    from jaxgran.analysis.report import profile_arrays
    r = open_result(source).one(system)
    tr = r.frames()
    if "vel" not in tr:
        raise ParameterError("profiles need saved velocities: save fields ('pos', 'vel')")
    sp = r.spec
    pos, vel = np.asarray(tr["pos"]), np.asarray(tr["vel"])
    keep = np.isfinite(pos[:, :, 1]).any(axis=1)
    pos, vel = pos[keep], vel[keep]
    d = sp["d"]
    y_max = float(np.nanmax(pos[..., 1])) + d
    prof = profile_arrays(pos, vel, np.arange(pos.shape[1]) < sp["N"], d, y_max)
    if axes is None:
        import matplotlib.pyplot as plt
        axes = plt.subplots(1, 2, figsize=(8, 4), sharey=True)[1]
    a0, a1 = axes
    a0.plot(prof["density"], prof["density_centres_d"], lw=0.8)
    a0.set_xlabel("disks per d of height")
    a0.set_ylabel("y (d)")
    v = sp["cover_velocity"]
    u = prof["vx_mean"] / v if v > 0 else prof["vx_mean"]
    a1.plot(u, prof["velocity_centres_d"], "o-", ms=3, lw=0.8)
    a1.set_xlabel("<v_x> / v" if v > 0 else "<v_x> (cm/s)")
    a0.set_title(f"{_title(r)}, {len(pos)} frames", fontsize=9)
    return axes


def _cover_at(r, t):
    """Cover position (x, y) at time t, from the recorded signals."""
    ts = np.asarray(r.signals["time"])
    k = int(np.argmin(np.abs(ts - t)))
    return float(r.signals["cover_x"][k]), float(r.signals["cover_height"][k])


def cell(source, *, system: int = 0, frame: int = -1, color: str | None = "vx",
         bonds: bool = True, ax=None):
    """One saved frame of the cell, in units of d."""
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle
    r = open_result(source).one(system)
    tr = r.frames()
    n_frames = len(tr["pos"])
    if not -n_frames <= frame < n_frames:
        raise ParameterError(f"frame {frame} out of range: {n_frames} frames saved")
    sp = r.spec
    d, L, h, nb = sp["d"], sp["L"], sp["h"], sp["n_blades"]
    N = sp["N"]
    t = float(np.asarray(tr["time"])[frame])
    pos = np.asarray(tr["pos"])[frame, :N]
    ok = np.isfinite(pos[:, 0])
    ax = _axes(ax, figsize=(10, 10 * 0.5))
    radius = np.asarray(r.final_state["radius"])[:N] if r.final_state is not None \
        else np.full(N, 0.5 * d)
    pc = PatchCollection([Circle((x / d, y / d), rr / d) for (x, y), rr in
                          zip(pos[ok], radius[ok])], edgecolor="none",
                         cmap="coolwarm" if color else None)
    if color == "vx" and "vel" in tr:
        u = np.asarray(tr["vel"])[frame, :N, 0][ok] / max(sp["cover_velocity"], 1e-30)
        pc.set_array(np.clip(u, -1.0, 2.0))
        pc.set_clim(-1.0, 2.0)
        ax.figure.colorbar(pc, ax=ax, label="v_x / v (clipped to [-1, 2])", shrink=0.7)
    else:
        pc.set_facecolor("0.6")
    ax.add_collection(pc)
    if bonds and "bonds" in tr:
        row = np.asarray(tr["bonds"])[frame, :N]
        i, k = np.nonzero((row >= 0) & (row > np.arange(N)[:, None]))
        j = row[i, k]
        a, b = pos[i], pos[j]
        b = b.copy()
        b[:, 0] = a[:, 0] + wrap_dx(b[:, 0] - a[:, 0], L)   # across the periodic edge
        ax.add_collection(LineCollection(np.stack([a, b], 1) / d, colors="k", lw=0.5))
    cx, cy = _cover_at(r, t)
    from jaxgran.model.cell import blade_segments
    seg = np.asarray(blade_segments(L, h, cx, cy, nb))
    ax.add_collection(LineCollection(seg / d, colors="k", lw=2.0))
    ax.axhline(0, color="k", lw=2)
    ax.axhline(cy / d, color="k", lw=2)
    ax.set_xlim(0, L / d)
    ax.set_ylim(-0.5, cy / d + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (d)")
    ax.set_ylabel("y (d)")
    ax.set_title(f"{_title(r)}, t = {t:.4g} s", fontsize=9)
    return ax


def disk_path(source, disk: int, *, system: int = 0, ax=None):
    """The path of disk ``disk`` over the saved frames, x unwrapped."""
    r = open_result(source).one(system)
    tr = r.frames()
    sp = r.spec
    if not 0 <= disk < sp["N"]:
        raise ParameterError(f"disk {disk} out of range: the system has {sp['N']} disks")
    p = np.asarray(tr["pos"])[:, disk]
    x = p[:, 0] + sp["L"] * np.concatenate([[0.0], np.cumsum(-np.round(np.diff(p[:, 0]) / sp["L"]))])
    ax = _axes(ax, figsize=(6, 4))
    d = sp["d"]
    ax.plot(x / d, p[:, 1] / d, "-o", ms=2, lw=0.8)
    ax.set_xlabel("x (d, unwrapped)")
    ax.set_ylabel("y (d)")
    ax.set_title(f"disk {disk}: {_title(r)}", fontsize=9)
    return ax


def frequencies(source, *, ax=None, significance: float = 0.99):
    """Characteristic frequency against cover velocity (Fig. 6): a sweep
    file or its ``analyze_file`` dict."""
    from jaxgran.analysis.report import analyze_file
    res = source if isinstance(source, dict) else analyze_file(source, store=False,
                                                                significance=significance)
    rows = res["systems"]
    ax = _axes(ax, figsize=(6, 4))
    for k, pr in enumerate(dict.fromkeys(s["preset"] for s in rows)):
        ss = sorted((s for s in rows if s["preset"] == pr and "peak_frequency_hz" in s),
                    key=lambda s: s["velocity_mm_s"])
        if not ss:
            continue
        v = np.array([s["velocity_mm_s"] for s in ss])
        f = np.array([s["peak_frequency_hz"] for s in ss])
        per = np.array([bool(s.get("periodic")) for s in ss])
        ax.plot(v, f, "-", color=f"C{k}", lw=0.6)
        ax.plot(v[per], f[per], "o", color=f"C{k}", label=f"{pr} (periodic)")
        ax.plot(v[~per], f[~per], "x", color=f"C{k}", label=f"{pr} (no peak)")
        vv = np.linspace(v.min(), v.max(), 50)
        s0 = ss[0]
        for key, style, name in (("grain_frequency_hz", ":", "v/d"),
                                 ("blade_frequency_hz", "--", "blade passage")):
            ax.plot(vv, s0[key] * vv / s0["velocity_mm_s"], style, color=f"C{k}", lw=0.6,
                    label=f"{name} ({pr})")
    ax.set_xlabel("cover velocity (mm/s)")
    ax.set_ylabel("characteristic frequency (Hz)")
    ax.legend(fontsize=6)
    return ax


def one_frame_warning(name, r, out) -> str:
    """The warning of an animation ``out`` made from the single saved frame
    of ``r`` (one system; ``name``: where it came from): a still, and how to
    save more frames, with a cadence that would give about 50 for a run as
    long as this one."""
    t = np.asarray(r.signals.get("time", []), dtype=float)
    t = t[np.isfinite(t)]
    hint = ""
    if t.size > 1:
        every = (t[-1] - t[0]) / 50
        hint = f" (e.g. --save-every {every:.2g} gives about 50 frames of a run this long)"
    return (f"warning: {name} holds one saved frame, so {out} is a still picture: save more "
            f"frames with `jaxgran run --save-every SECONDS`{hint}, or "
            "save=jaxgran.Save(every=SECONDS) in Python")


def animate(source, out, *, system: int = 0, fps: int = 10, color: str | None = "vx",
            bonds: bool = True, progress: bool = True, dpi: int = 80) -> int:
    """Write the saved frames as an animation (``.gif`` or ``.mp4``);
    returns the number of frames. A source of one frame (a default run
    shorter than the default cadence keeps its last frame only) still
    gives a file, a still picture, with a warning line on stderr saying how
    to save more (:func:`one_frame_warning`)."""
    import matplotlib
    import matplotlib.pyplot as plt
    from matplotlib import animation
    from jaxgran.io.progress import Progress
    out = Path(out)
    r = open_result(source).one(system)
    n = len(r.frames()["pos"])
    make_folder(out.parent, "animation")
    if out.is_dir() or (out.exists() and is_read_only(out)):
        raise ParameterError(f"{out}: cannot write the animation there (a folder, or a read-only "
                             "file); choose another --out")
    suffix = out.suffix.lower()
    if suffix == ".gif":
        writer = animation.PillowWriter(fps=fps)
    elif suffix == ".mp4":
        if not animation.writers.is_available("ffmpeg"):
            try:
                import imageio_ffmpeg
                matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
            except ImportError:
                raise ParameterError(f"{out}: an .mp4 needs ffmpeg (on PATH, or `pip install "
                                     "imageio-ffmpeg`: jaxgran's movie extra); write a .gif "
                                     "instead") from None
        writer = animation.FFMpegWriter(fps=fps)
    else:
        raise ParameterError(f"{out}: the animation is written as .gif or .mp4, got "
                             f"{suffix or 'no suffix'!r}")
    fig, ax = plt.subplots(figsize=(10, 5))
    if n == 1:
        print(one_frame_warning(source if isinstance(source, (str, Path)) else "the result",
                                r, out), file=sys.stderr, flush=True)
    bar = Progress(n, "animate", enabled=progress)
    with writer.saving(fig, str(out), dpi):
        for k in range(n):
            fig.clear()
            ax = fig.add_subplot()
            cell(r, frame=k, color=color, bonds=bonds, ax=ax)
            writer.grab_frame()
            bar.update(k + 1)
    bar.close()
    plt.close(fig)
    return n


def show(source, folder, *, systems=None, dpi: int = 100) -> list:
    """The standard figures of a run or sweep into ``folder``: per system
    ``sB_signal.png``, ``sB_spectrum.png`` and, with saved frames,
    ``sB_profiles.png`` and ``sB_cell.png``; for several systems also
    ``frequencies.png``. ``systems``: the indices to draw (default all).
    Returns the paths written."""
    import matplotlib.pyplot as plt
    r = open_result(source)
    folder = make_folder(folder, "figure")
    n = len(r) if r.batched else 1
    systems = list(range(n)) if systems is None else list(systems)
    bad = [b for b in systems if not 0 <= b < n]
    if bad:
        raise ParameterError(f"system {bad[0]} out of range: the file holds {n} (0..{n - 1})")
    written = []

    def save(fig, name):
        fig.tight_layout()
        path = folder / name
        fig.savefig(path, dpi=dpi)
        plt.close(fig)
        written.append(path)
    has_frames = bool(r.trajectory) and "pos" in r.trajectory
    for b in systems:
        one = r.one(b)
        n_rec = int(np.sum(np.isfinite(np.asarray(one.signals["cover_force_x"]))))
        fig, ax = plt.subplots(figsize=(8, 3))
        signal(one, ax=ax)
        save(fig, f"s{b}_signal.png")
        if n_rec >= 8:
            fig, ax = plt.subplots(figsize=(6, 4))
            spectrum(one, ax=ax)
            save(fig, f"s{b}_spectrum.png")
        if has_frames and np.isfinite(np.asarray(one.trajectory["pos"])).any():
            if "vel" in one.trajectory:
                fig, axes = plt.subplots(1, 2, figsize=(8, 4), sharey=True)
                profiles(one, axes=axes)
                save(fig, f"s{b}_profiles.png")
            fig, ax = plt.subplots(figsize=(10, 5))
            cell(one, ax=ax)
            save(fig, f"s{b}_cell.png")
    if n > 1 and r.path is not None:
        fig, ax = plt.subplots(figsize=(6, 4))
        frequencies(r.path, ax=ax)
        save(fig, "frequencies.png")
    return written
