"""``jaxgran analyze``: the analysis of a run or sweep file, system by system.

``analyze_file(path)`` reads a jaxgran HDF5 file (one system or a sweep with
a leading system axis), applies :mod:`jaxgran.analysis.spectra` to every system and
returns (and stores under ``/analysis``) a JSON-able dict::

    {"file": ..., "significance": 0.99,
     "systems": [ {per-system numbers, see below}, ... ]}

Per system (units in the key names or stated here):

* identity: ``preset``, ``velocity_mm_s``, ``seed`` (the packing), ``N``, ``L_cm``, ``h_cm``, ``d_cm``,
  ``stopped`` (reason, or null) and ``steady`` (the warm-up test);
* record: ``n_records``, ``record_dt_s``, ``duration_s``, ``cover_travel_d``
  (v T / d), ``blade_passages`` (v T / blade spacing, spacing L / n_blades),
  ``short`` (True when fewer than one blade passage is recorded or fewer than
  64 records: the spectral verdict is then *undetermined*);
* stress signal (the horizontal force the grains exert on the cover, resisting
  its motion: ``-cover_force_x``, dyn; under the compliant drive the drive
  spring's force ``drive_force``, what a gauge in the drive measures:
  ``force_signal`` names it, ``k_drive`` the spring), judged by the spectrum and
  the slip detector below: ``force_mean_dyn``, ``force_std_dyn``,
  ``mu_eff`` (<-F_x> / |<F_y>|, :func:`jaxgran.analysis.sigstats.effective_friction`);
* spectrum (:func:`jaxgran.analysis.spectra.characteristic_peak`, Hann window, linear
  detrend, AR(1) red-noise background, Sidak-corrected chi^2_2 test at
  ``significance``, ordinates from ``fmin = 2 / T`` up, i.e. at least two
  periods in the record): ``periodic`` (bool, or null when ``short``),
  ``peak_frequency_hz``, ``peak_ratio`` (P / background at the peak),
  ``peak_threshold``, ``peak_significance_p`` (the family-wise p-value of
  the largest ordinate: 1 - (1 - exp(-ratio))^M), ``ar1``, ``soft_peak_hz``
  (:func:`jaxgran.analysis.spectra.soft_peak_frequency`, whitened), and the cell's
  kinematic frequencies for comparison: ``lap_frequency_hz`` = v / L (one
  lap of the cover), ``blade_frequency_hz`` = v / spacing (blade passage),
  ``grain_frequency_hz`` = v / d (one grain per period); the cover's own
  vertical motion: ``height_peak_frequency_hz``, ``height_peak_ratio`` and
  ``height_periodic``, the same peak test on the cover height;
* slip events (:mod:`jaxgran.analysis.slips`: drops of the force record larger than
  its increments' noise could make): ``slip_events``, ``slip_rate_hz``,
  ``slip_size_median_dyn``, ``slip_size_p90_dyn``, ``slip_size_max_dyn``,
  ``slip_size_over_mean``, ``slip_interval_s``, ``slip_interval_cv``,
  ``slip_fraction``, ``loading_rate_dyn_s``, ``noise_sigma_dyn``, and
  ``signal_kind``, what the record shows: "stick-slip" (regular, fast
  drops), "intermittent slips", "resonance" (a significant peak without
  them) or "noise" (null when ``short``), calibrated against
  phase-randomised surrogates of the record (``signal_kind_raw`` the
  detector alone; ``slip_kind_rejected``, ``slip_rate_surrogate_hz``,
  ``slip_rate_p``, ``asymmetry``, ``asymmetry_p``: :func:`jaxgran.analysis.slips.surrogate_test`);
* profiles (pooled over the snapshots of the recorded phase, one per chunk):
  ``layering_height_d`` and ``n_layers`` (:func:`~jaxgran.analysis.spectra.layering_height`
  of the density of centres in bins of d/10, smoothed by 0.05 d),
  ``shear_band_width_d`` (10 %-90 % rise of the time-averaged <v_x>/v,
  :func:`~jaxgran.analysis.spectra.shear_band_width`), ``backward_fraction_bottom``
  (fraction of disk samples below 5 d with v_x < 0) and
  ``backward_fraction_bulk`` (the same above 5 d and below the cover blades'
  tips), ``cover_height_d``;
* steadiness (:func:`jaxgran.analysis.steady.steady_report`): ``steady`` and
  ``steady_judged`` for the warm-up, ``record_stationary`` and
  ``record_judged`` for the recorded signals (not judged: fewer than 5
  effective samples per quarter).

The profiles themselves are stored in the file (``/analysis/density``,
``/analysis/vx_mean`` ... with their bin centres) and returned under
``"profiles"`` (and the spectra, ``(freqs, power, background)`` per system,
under ``"spectra"``) when ``profiles=True``.
"""

from __future__ import annotations

import functools
import json
import math

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.analysis import spectra as A
from jaxgran.model.params import ParameterError
from jaxgran.analysis.slips import N_SURROGATES, kind_of as slip_kind_of, slip_statistics, surrogate_test
from jaxgran.io.result import load, valid_prefix
from jaxgran.analysis.sigstats import effective_friction

MIN_RECORDS = 64
DENSITY_BIN = 0.1      # d
VELOCITY_BIN = 0.5     # d
BOTTOM_ZONE = 5.0      # d: "near the bottom" of claim 4


# The analyses of a file as compiled programs, one per signal length and
# cell: run op by op they compiled each primitive for each new shape,
# 18.8 s for the six systems of `reproduce --quick` (2026-12-17, /tmp probe).
@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4))
def _spectrum(x, dt, significance, fmin, candidate="ordinate"):
    pk = A.characteristic_peak(x, dt, significance=significance, fmin=fmin, candidate=candidate)
    soft = A.soft_peak_frequency(x, dt, fmin=fmin, whiten=True)
    freqs, power = A.psd(x, dt)
    return pk, soft, freqs, power, A.red_noise_background(freqs, power, dt, pk["r"])


@functools.partial(jax.jit, static_argnums=(3, 4))
def _profile_core(y, vx, ok, d, y_max):
    c_rho, rho = A.density_profile(y, d, y_max, bin_width=DENSITY_BIN, mask=ok)
    c_v, vmean, vstd = A.velocity_profile(y, vx, d, y_max, bin_width=VELOCITY_BIN, mask=ok)
    # The last snapshot alone: the instantaneous profile of Figs. 4-5.
    _, vinst, _ = A.velocity_profile(y[-1:], vx[-1:], d, y_max, bin_width=VELOCITY_BIN,
                                     mask=ok[-1:])
    lay = A.layering_height(c_rho, rho, d, smooth=0.05, bin_width=DENSITY_BIN)
    return c_rho, rho, c_v, vmean, vstd, vinst, lay


def spectrum_stats(signal, dt, *, significance=0.99, candidate="ordinate"):
    """Peak test and soft peak of one signal [T] (numpy in, floats out), and
    the spectrum ``(freqs, power, background)`` they were read from.
    ``candidate``: which ordinate is tested
    (:func:`jaxgran.analysis.spectra.characteristic_peak`)."""
    T = len(signal)
    dt = float(dt)
    fmin = 2.0 / (T * dt)
    # float64 whatever the global setting: for long, finely sampled records
    # the AR(1) coefficient is within 1e-5 of 1 and cos(2 pi f dt) within
    # 1e-7 of 1, so the red-noise denominator 1 - 2 r cos + r^2 cancels to
    # nothing in float32.
    with jax.enable_x64(True):
        x = jnp.asarray(np.asarray(signal, np.float64))
        pk, soft, freqs, power, bg = _spectrum(x, dt, float(significance), fmin, candidate)
        pk = {k: np.asarray(v) for k, v in pk.items()}
        soft, freqs, power, bg = (np.asarray(a) for a in (soft, freqs, power, bg))
    m = float(pk["n_tested"])
    ratio = float(pk["ratio"])
    # Family-wise p-value of the largest of M Exp(1) ordinates.
    p = -math.expm1(m * math.log1p(-math.exp(-ratio))) if ratio < 700 else 0.0
    return dict(periodic=bool(pk["periodic"]), peak_frequency_hz=float(pk["frequency"]),
                peak_ratio=ratio, peak_threshold=float(pk["threshold"]),
                peak_significance_p=p, ar1=float(pk["r"]), n_tested=int(m),
                soft_peak_hz=float(soft), fmin_hz=fmin), (freqs, power, bg)


def profile_arrays(pos, vel, mask_real, d, y_max) -> dict:
    """The profiles of frames ``pos``, ``vel`` [S, n, 2] (real slots
    ``mask_real`` [n]): density (bins of DENSITY_BIN d) and mean, spread and
    last-frame v_x (bins of VELOCITY_BIN d), numpy arrays."""
    return _profile_and_layering(pos, vel, mask_real, d, y_max)[0]


def _profile_and_layering(pos, vel, mask_real, d, y_max):
    y = pos[..., 1]
    vx = vel[..., 0]
    ok = np.isfinite(y) & mask_real[None, :]
    c_rho, rho, c_v, vmean, vstd, vinst, lay = _profile_core(y, vx, ok, float(d), float(y_max))
    return dict(density_centres_d=np.asarray(c_rho), density=np.asarray(rho),
                velocity_centres_d=np.asarray(c_v), vx_mean=np.asarray(vmean),
                vx_std=np.asarray(vstd), vx_inst=np.asarray(vinst)), lay


def structure(pos, vel, mask_real, d, y_max, v_cover, blade_top):
    """The structure numbers of frames ``pos``, ``vel`` [S, n, 2] (real
    slots ``mask_real``; heights up to ``y_max``; the cover at
    ``v_cover``, its blades' tips at ``blade_top``), as analyze_file reports
    them: ``(numbers, profiles)``, numbers ``layering_height_d``,
    ``n_layers``, ``shear_band_width_d``, ``backward_fraction_bottom``,
    ``backward_fraction_bulk``; profiles those of :func:`profile_arrays`."""
    prof, lay = _profile_and_layering(pos, vel, mask_real, d, y_max)
    y = pos[..., 1]
    vx = vel[..., 0]
    ok = np.isfinite(y) & mask_real[None, :]
    width = A.shear_band_width(prof["velocity_centres_d"], prof["vx_mean"], v_cover) \
        if v_cover > 0 else jnp.nan
    yd = y / d
    bottom = ok & (yd < BOTTOM_ZONE)
    bulk = ok & (yd >= BOTTOM_ZONE) & (y < blade_top)
    frac = lambda m: float(np.sum(m & (vx < 0)) / max(1, np.sum(m)))
    return dict(
        layering_height_d=float(lay["height"]), n_layers=int(lay["n_layers"]),
        shear_band_width_d=float(width),
        backward_fraction_bottom=frac(bottom), backward_fraction_bulk=frac(bulk),
    ), prof


def analyze_file(path, *, significance: float = 0.99, store: bool = True,
                 profiles: bool = False, surrogates: int = N_SURROGATES) -> dict:
    """Analyse every system of a jaxgran file; see the module docstring.
    ``surrogates``: phase-randomised surrogates per record that calibrate
    the slip verdicts (:func:`jaxgran.analysis.slips.surrogate_test`; 0: the raw
    detector alone, ``signal_kind_raw`` = ``signal_kind``)."""
    r = load(path)
    if not r.signals:
        raise ParameterError(f"{path} has no recorded signals (a run stopped before its first "
                             "record, or a file of another kind)")
    sig = {k: np.atleast_2d(np.asarray(v, np.float64)) for k, v in r.signals.items()}
    B = sig["time"].shape[0]
    snaps = r.snapshots or {}
    spos = snaps.get("pos")
    svel = snaps.get("vel")
    if spos is None or svel is None:          # profiles need both (--save pos,vel)
        spos = svel = None
    if spos is not None and spos.ndim == 3:
        spos, svel = spos[None], svel[None]
    # Steadiness re-judged from /warmup with the current test (files written
    # before the autocorrelation-aware test carry the old verdict).
    from jaxgran.analysis.steady import steady_report
    warm = {k: np.atleast_2d(np.asarray(v, np.float64)) for k, v in (r.warmup or {}).items()}
    steady_each = [None] * B
    judged_each = [None] * B
    if warm:
        for b in range(B):
            n_w = valid_prefix(warm["cover_force_x"][b])
            if n_w == warm["cover_force_x"].shape[1]:
                rep_w = steady_report({k: v[b] for k, v in warm.items()})
                steady_each[b] = rep_w["steady"]
                judged_each[b] = (rep_w.get("judged_each") or [None])[0]
    with h5py.File(path, "r") as f:
        seeds = (np.atleast_1d(f["systems"]["seed"][()]).astype(int).tolist()
                 if "systems" in f and "seed" in f["systems"] else [0] * B)
    out, prof_all, spec_all = [], [], []
    for b in range(B):
        sp = r.specs[b]
        d, v = sp["d"], sp["cover_velocity"]
        spacing = sp["L"] / sp["n_blades"]
        # The force judged: under the compliant drive the spring's, what a
        # gauge in the drive measures (docs/model.md 1.7); else the force
        # the grains exert against the cover's motion.
        compliant = "drive_force" in sig
        fx = sig["drive_force"][b] if compliant else -sig["cover_force_x"][b]
        n = valid_prefix(fx)
        t = sig["time"][b][:n]
        rdt = float(sp["dt"] * sp["record_every"])
        T = n * rdt
        row = dict(system=b, preset=sp.get("preset", ""), velocity_mm_s=10.0 * v,
                   seed=int(seeds[b]), N=sp["N"],
                   force_signal="drive_force" if compliant else "-cover_force_x",
                   k_drive=float(sp.get("k_drive", 0.0)) if compliant else None,
                   L_cm=sp["L"], h_cm=sp["h"], d_cm=d, n_blades=sp["n_blades"],
                   stopped=(r.stopped.get(b) or {}).get("reason"),
                   steady=steady_each[b],
                   steady_judged=judged_each[b],
                   n_records=n, record_dt_s=rdt, duration_s=T,
                   t_start_s=float(t[0]) if n else float("nan"),
                   cover_travel_d=v * T / d, blade_passages=v * T / spacing,
                   lap_frequency_hz=v / sp["L"], blade_frequency_hz=v / spacing,
                   grain_frequency_hz=v / d)
        row["short"] = bool(n < MIN_RECORDS or row["blade_passages"] < 1.0)
        spectrum = (np.zeros(0),) * 3
        if n >= 8:
            # Stationarity of the record itself: the warm-up test applied to
            # the recorded signals (its last two quarters).
            rec = steady_report({k: sig[k][b][:n] for k in ("cover_force_x", "cover_height")})
            row["record_stationary"] = rec.get("steady")
            row["record_judged"] = (rec.get("judged_each") or [None])[0]
            fy = sig["cover_force_y"][b][:n]
            row.update(force_mean_dyn=float(fx[:n].mean()), force_std_dyn=float(fx[:n].std()),
                       mu_eff=float(effective_friction(sig["cover_force_x"][b][:n], fy)),
                       cover_height_d=float(sig["cover_height"][b][:n].mean() / d))
            st, spectrum = spectrum_stats(fx[:n], rdt, significance=significance)
            hst, _ = spectrum_stats(sig["cover_height"][b][:n], rdt, significance=significance)
            if row["short"]:
                st["periodic"] = hst["periodic"] = None
            row.update(st)
            row.update(slip_statistics(fx[:n], rdt))
            periodic = None if row["short"] else row["periodic"]
            if surrogates and n >= 8:
                row.update(surrogate_test(fx[:n], rdt, periodic=periodic, n=surrogates,
                                          seed=b, stats=row))
            else:
                row["signal_kind_raw"] = row["signal_kind"] = slip_kind_of(row, periodic=periodic)
            if row["short"]:
                row["signal_kind"] = row["signal_kind_raw"] = None
            row.update(height_periodic=hst["periodic"],
                       height_peak_frequency_hz=hst["peak_frequency_hz"],
                       height_peak_ratio=hst["peak_ratio"])
        spec_all.append(spectrum)
        if spos is not None:
            p_b, v_b = spos[b], svel[b]
            keep = np.isfinite(p_b[:, :, 1]).any(axis=1)
            p_b, v_b = p_b[keep], v_b[keep]
            if len(p_b):
                mask_real = np.arange(p_b.shape[1]) < sp["N"]
                y_max = float(np.nanmax(p_b[..., 1])) + d
                cover_y = float(np.nanmean(sig["cover_height"][b][:n])) if n else y_max
                stats, prof = structure(p_b, v_b, mask_real, d, y_max, v, cover_y - sp["h"])
                row.update(stats)
                row["n_snapshots"] = int(len(p_b))
                prof_all.append(prof)
            else:
                prof_all.append(None)
        out.append(row)
    res = dict(file=str(path), significance=significance, systems=out)
    if store:
        _store(path, res, prof_all, spec_all)
    if profiles:
        res["profiles"] = prof_all
        res["spectra"] = spec_all
    return res


def _padded(arrs):
    """Stack 1-D arrays of different lengths, NaN-padded; [B, max len]."""
    m = max([len(a) for a in arrs if a is not None] + [0])
    out = np.full((len(arrs), m), np.nan)
    for i, a in enumerate(arrs):
        if a is not None:
            out[i, :len(a)] = a
    return out


def _store(path, res, prof_all, spec_all):
    with h5py.File(path, "a") as f:
        if "analysis" in f:
            del f["analysis"]
        g = f.create_group("analysis")
        g.attrs["json"] = json.dumps({k: v for k, v in res.items()}, default=float)
        g.attrs["significance"] = res["significance"]
        # Numeric keys of every system, in order of first appearance (a
        # stopped system has no spectral numbers).
        keys = list(dict.fromkeys(k for s in res["systems"] for k, v in s.items()
                                  if isinstance(v, (int, float, bool))))
        for k in keys:
            vals = [s.get(k) for s in res["systems"]]
            g[k] = np.array([np.nan if x is None else float(x) for x in vals])
        g["spectrum_freq_hz"] = _padded([s[0] for s in spec_all])
        g["spectrum_power"] = _padded([s[1] for s in spec_all])
        g["spectrum_background"] = _padded([s[2] for s in spec_all])
        if prof_all and any(p is not None for p in prof_all):
            for k in ("density_centres_d", "density", "velocity_centres_d", "vx_mean",
                      "vx_std", "vx_inst"):
                g[k] = _padded([None if p is None else p[k] for p in prof_all])


def read_analysis(path) -> dict:
    """The stored ``/analysis`` of a file: the JSON dict plus its arrays."""
    with h5py.File(path, "r") as f:
        g = f["analysis"]
        res = json.loads(g.attrs["json"])
        res["arrays"] = {k: g[k][()] for k in g.keys()}
    return res


def format_table(res: dict) -> str:
    """One line per system: the numbers a reader checks first."""
    head = (f"{'sys':>3} {'preset':16} {'v mm/s':>7} {'T s':>6} {'travel d':>8} {'periodic':>9} "
            f"{'f_peak Hz':>9} {'P/bg':>7} {'thr':>5} {'p':>8} {'f_blade':>7} {'layers d':>8} "
            f"{'band d':>6} {'mu_eff':>6}  note")
    lines = [f"analysis of {res['file']} (peak test at {res['significance']:g})", head]
    for s in res["systems"]:
        per = s.get("periodic")
        per = "?" if per is None else ("yes" if per else "no")
        note = []
        if s.get("stopped"):
            note.append("STOPPED: " + s["stopped"].split(";")[0])
        if s.get("short"):
            note.append("short record")
        if s.get("steady") is False:
            note.append("warm-up not steady")
        g = lambda k, fmt: (format(s[k], fmt) if isinstance(s.get(k), (int, float))
                            and math.isfinite(s[k]) else "-")
        lines.append(
            f"{s['system']:>3} {s['preset']:16} {s['velocity_mm_s']:>7g} {g('duration_s', '6.3f')} "
            f"{g('cover_travel_d', '8.2f')} {per:>9} {g('peak_frequency_hz', '9.1f')} "
            f"{g('peak_ratio', '7.1f')} {g('peak_threshold', '5.1f')} {g('peak_significance_p', '8.1e')} "
            f"{g('blade_frequency_hz', '7.1f')} {g('layering_height_d', '8.1f')} "
            f"{g('shear_band_width_d', '6.1f')} {g('mu_eff', '6.3f')}  {'; '.join(note)}")
    return "\n".join(lines)


def linear_fit(x, y):
    """Ordinary least squares y = a + b x with standard errors and R^2.

    Returns dict(slope, slope_se, intercept, intercept_se, r2, n); the
    standard errors are the usual ones from the residual variance with n - 2
    degrees of freedom (NaN for n < 3).
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    n = len(x)
    if n < 2:
        return dict(slope=float("nan"), slope_se=float("nan"), intercept=float("nan"),
                    intercept_se=float("nan"), r2=float("nan"), n=n)
    xm, ym = x.mean(), y.mean()
    sxx = np.sum((x - xm) ** 2)
    b = np.sum((x - xm) * (y - ym)) / sxx
    a = ym - b * xm
    res = y - a - b * x
    ss_tot = np.sum((y - ym) ** 2)
    r2 = 1.0 - np.sum(res ** 2) / ss_tot if ss_tot > 0 else float("nan")
    if n > 2:
        s2 = np.sum(res ** 2) / (n - 2)
        b_se = math.sqrt(s2 / sxx)
        a_se = math.sqrt(s2 * (1.0 / n + xm ** 2 / sxx))
    else:
        b_se = a_se = float("nan")
    return dict(slope=float(b), slope_se=b_se, intercept=float(a), intercept_se=a_se,
                r2=float(r2), n=n)


def frequency_fits(res: dict, *, v_min: float = 8.0, v_max: float = 120.0) -> dict:
    """Claim 6/7 numbers: per preset, a linear fit of the characteristic
    frequency against v over the systems in [v_min, v_max] mm/s that passed
    the peak test (not stopped, not short); slopes in Hz per (mm/s).

    Also the fit of *all* peak frequencies in the range (significant or not),
    and the blade-passage slope n_blades / L for comparison."""
    out = {}
    for pr in dict.fromkeys(s["preset"] for s in res["systems"]):
        rows = [s for s in res["systems"] if s["preset"] == pr
                and v_min <= s["velocity_mm_s"] <= v_max and not s.get("stopped")
                and s.get("peak_frequency_hz") is not None]
        per = [s for s in rows if s.get("periodic")]
        fit = linear_fit([s["velocity_mm_s"] for s in per], [s["peak_frequency_hz"] for s in per])
        fit_all = linear_fit([s["velocity_mm_s"] for s in rows],
                             [s["peak_frequency_hz"] for s in rows])
        s0 = next(s for s in res["systems"] if s["preset"] == pr)
        out[pr] = dict(periodic=fit, all_peaks=fit_all,
                       velocities_periodic=[s["velocity_mm_s"] for s in per],
                       n_in_range=len(rows),
                       blade_slope_hz_per_mm_s=s0["n_blades"] / (10.0 * s0["L_cm"]))
    return out


READINGS = {"C1": ("paper-720", "paper-1080"), "C2": ("paper-720-weak", "paper-1080-weak"),
            "C1s": ("paper-720-stiff", "paper-1080-stiff"),
            "C3": ("paper-720-spring", "paper-1080-spring"),
            "C3-elastic": ("paper-720-elastic", "paper-1080-elastic"),
            "C3-rolling": ("paper-720-rolling", "paper-1080-rolling"),
            "C3-G2": ("paper-720-g2", "paper-1080-g2")}


def claim_numbers(res: dict) -> dict:
    """The numbers docs/reproduction.md judges the paper's seven claims on,
    per cohesion reading present in ``res`` (box 1 = the 720-disk preset,
    box 2 = the 1080-disk one).  Pure bookkeeping over ``analyze_file``."""
    fits = frequency_fits(res)
    by = {(s["preset"], s["velocity_mm_s"]): s for s in res["systems"]}
    out = {}
    for reading, (b1, b2) in READINGS.items():
        if not any(s["preset"] == b1 for s in res["systems"]):
            continue
        rows1 = sorted((s for s in res["systems"] if s["preset"] == b1),
                       key=lambda s: s["velocity_mm_s"])
        lo, hi = rows1[0], rows1[-1]

        def peak(s):
            return {k: s.get(k) for k in ("preset", "velocity_mm_s", "periodic", "peak_frequency_hz",
                                          "peak_ratio", "peak_threshold", "peak_significance_p",
                                          "short", "blade_passages", "stopped",
                                          "lap_frequency_hz", "blade_frequency_hz",
                                          "grain_frequency_hz", "height_peak_frequency_hz",
                                          "height_periodic")}
        both = [s for s in res["systems"] if s["preset"] in (b1, b2)]
        fast = [peak(s) for s in both if 8.0 <= s["velocity_mm_s"] <= 120.0]
        slow = [peak(s) for s in both if s["velocity_mm_s"] < 8.0]
        f1, f2 = fits.get(b1, {}).get("periodic", {}), fits.get(b2, {}).get("periodic", {})
        ratio = ratio_se = float("nan")
        if f1 and f2 and f1.get("slope") and f2.get("slope"):
            ratio = f1["slope"] / f2["slope"]
            ratio_se = abs(ratio) * math.hypot(f1["slope_se"] / f1["slope"],
                                               f2["slope_se"] / f2["slope"])
        # Frequency ratio box1/box2 rate by rate, where both are periodic.
        pair = []
        for s in rows1:
            t = by.get((b2, s["velocity_mm_s"]))
            if t and s.get("periodic") and t.get("periodic"):
                pair.append((s["velocity_mm_s"], s["peak_frequency_hz"] / t["peak_frequency_hz"]))
        prof = lambda s: {k: s.get(k) for k in (
            "velocity_mm_s", "layering_height_d", "n_layers", "shear_band_width_d",
            "backward_fraction_bottom", "backward_fraction_bulk", "stopped", "n_snapshots",
            "cover_travel_d")}
        out[reading] = dict(
            boxes=[b1, b2],
            claim1=peak(lo), slow_rates=slow, claim2=fast,
            claim3=dict(low=prof(lo), high=prof(hi)),
            claim4=prof(lo), claim5=prof(hi),
            claim6={b1: fits.get(b1), b2: fits.get(b2)},
            claim7=dict(slope_ratio_box1_over_box2=ratio, slope_ratio_se=ratio_se,
                        blade_ratio=(fits[b1]["blade_slope_hz_per_mm_s"]
                                     / fits[b2]["blade_slope_hz_per_mm_s"])
                        if b1 in fits and b2 in fits else float("nan"),
                        per_rate_ratio=pair))
    return out
