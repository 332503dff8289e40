"""The characteristic frequency against the cover velocity, over packings:
per-rate summaries and the laws fitted to them.

The paper's claim 6 is that the frequency of the force's peak grows
linearly with the shear rate. This module takes one peak per (rate,
packing) -- the rows of :func:`jaxgran.analysis.report.analyze_file` with the peak
described by :func:`jaxgran.analysis.peaks.describe_peak` -- and answers with
replicates: at each rate the peak's mean over the packings where it is
significant and its standard error, and over all rates the laws below
fitted with errors.

Contract: host code (numpy, scipy); frequencies in Hz, velocities in mm/s,
lengths in disk diameters d.

Laws (``v`` the cover velocity, ``d`` the diameter; parameters in brackets):

* ``linear``: f = v / (lambda d)  [lambda]: one period per lambda of cover
  travel, the paper's claim (through the origin: a frequency set by the
  driving alone);
* ``constant``: f = f_s  [f_s]: a frequency the driving does not set;
* ``crossover``: f = v / (lambda d + v / f_s)  [lambda, f_s], i.e. 1/f =
  lambda d / v + 1 / f_s: f = v / (lambda d) at low v, f -> f_s at high v,
  the two equal at v_c = lambda d f_s;
* ``broken``: f = min(v / (lambda d), f_s)  [lambda, f_s]: the same with a
  sharp corner;
* ``power``: f = A v^beta  [A, beta]: a description, for the exponent.

Fits: least squares on log f (the packing-to-packing spread of a peak is a
factor, 1.04-1.37 in docs/reproduction.md, not a fixed number of Hz),
each significant (rate, packing) one point. Errors two ways: from the
Jacobian with the residual variance, and by a bootstrap over packings (the
packings, drawn with replacement, carry all their rates with them: the
unit that is replicated); ``aic`` = n ln(RSS / n) + 2 k ranks the laws.
"""

from __future__ import annotations

import math

import numpy as np

# The numbers of analyze_file's rows that the studies keep.
KEEP = ("system", "preset", "velocity_mm_s", "seed", "N", "d_cm", "duration_s", "n_records",
        "blade_passages", "cover_travel_d", "short", "periodic", "peak_frequency_hz",
        "peak_ratio", "peak_threshold", "peak_significance_p", "mu_eff", "force_mean_dyn",
        "signal_kind", "signal_kind_raw", "slip_kind_rejected", "slip_events", "rise_events",
        "slip_rate_hz", "slip_rate_surrogate_hz", "slip_rate_p", "asymmetry", "asymmetry_p",
        "height_periodic", "height_peak_frequency_hz", "grain_frequency_hz",
        "blade_frequency_hz", "stopped", "layering_height_d", "shear_band_width_d")


# The two rules of the peak test (analysis.characteristic_peak's
# candidate) and the suffix of their keys in peak_rows' rows.
RULES = {"ordinate": "", "ratio": "_by_ratio"}
PEAK_FIELDS = ("centroid_hz", "fwhm_hz", "q", "q_lower", "prominence", "resolution_hz",
               "resolved")


def describe(fx, dt: float, periodic: bool, frequency_hz: float) -> dict:
    """The PEAK_FIELDS of a record's significant peak
    (:func:`jaxgran.analysis.peaks.describe_peak` at the peak test's frequency); NaN
    where it has none."""
    from jaxgran.analysis import peaks as PK
    if periodic and len(fx) >= 64:
        pk = PK.describe_peak(fx, dt, frequency_hz)
        return {k: pk[k] for k in PEAK_FIELDS}
    return dict({k: float("nan") for k in PEAK_FIELDS}, resolved=None)


def record_peak(fx, dt: float, *, significance: float = 0.99,
                candidate: str = "ordinate") -> dict:
    """One record ``fx [T]`` alone (no file): the red-noise peak test of
    :func:`jaxgran.analysis.report.spectrum_stats` (``periodic``,
    ``peak_frequency_hz``, ``peak_ratio``, ``peak_threshold``; ``candidate``:
    which ordinate it tests) and its peak described (:func:`describe`)."""
    from jaxgran.analysis.report import spectrum_stats
    st, _ = spectrum_stats(np.asarray(fx, np.float64), dt, significance=significance,
                           candidate=candidate)
    out = {k: st[k] for k in ("periodic", "peak_frequency_hz", "peak_ratio", "peak_threshold")}
    out.update(describe(fx, dt, out["periodic"], out["peak_frequency_hz"]))
    return out


def peak_rows(paths, *, surrogates: int = 19):
    """Every system of the files ``paths``: its row of
    :func:`jaxgran.analysis.report.analyze_file` (the KEEP numbers, ``file``) with
    its significant peak described (:func:`jaxgran.analysis.peaks.describe_peak`:
    ``centroid_hz``, ``fwhm_hz``, ``q``, ``q_lower``, ``prominence``,
    ``resolution_hz``, ``resolved``; NaN where not periodic); the same by
    the other rule of the peak test, which tests the ordinate of the
    largest ratio to the background (:func:`record_peak` with
    ``candidate="ratio"``), under the keys with the suffix ``_by_ratio``
    (RULES); and the spectra ``(preset, velocity_mm_s, freqs, S / local
    background)`` of the records of 64 samples or more."""
    from jaxgran.io.result import load
    from jaxgran.analysis import peaks as PK
    from jaxgran.analysis.report import analyze_file
    rows, spectra = [], []
    for path in paths:
        res = analyze_file(path, store=False, surrogates=surrogates)
        r = load(path)
        for row in res["systems"]:
            b, n = row["system"], row["n_records"]
            keep = {k: row.get(k) for k in KEEP}
            keep["file"] = str(path)
            fx = -np.asarray(r.one(b).signals["cover_force_x"][:n], np.float64)
            dt = row["record_dt_s"]
            keep.update(describe(fx, dt, bool(row.get("periodic")),
                                 row.get("peak_frequency_hz", float("nan"))))
            if n >= 8:
                alt = record_peak(fx, dt, candidate="ratio")
                if row.get("short"):
                    alt["periodic"] = None
                keep.update({k + RULES["ratio"]: v for k, v in alt.items()})
            if n >= 64:
                f, s = PK.multitaper_psd(fx, dt)
                spectra.append((keep["preset"], keep["velocity_mm_s"], f,
                                s / PK.local_background(f, s)))
            rows.append(keep)
    return rows, spectra


LAWS = {
    "linear": ("lambda_d",),
    "constant": ("f_s_hz",),
    "crossover": ("lambda_d", "f_s_hz"),
    "broken": ("lambda_d", "f_s_hz"),
    "power": ("A_hz", "beta"),
}
N_BOOT = 1000


def law(name: str, v_mm_s, d_mm: float, theta):
    """f [Hz] of law ``name`` at velocities ``v_mm_s`` with parameters
    ``theta`` (LAWS' order; lambda in d, f_s and A in Hz)."""
    v = np.asarray(v_mm_s, np.float64)
    if name == "linear":
        return v / (theta[0] * d_mm)
    if name == "constant":
        return np.full_like(v, theta[0])
    if name == "crossover":
        return v / (theta[0] * d_mm + v / theta[1])
    if name == "broken":
        return np.minimum(v / (theta[0] * d_mm), theta[1])
    if name == "power":
        return theta[0] * v ** theta[1]
    raise ValueError(f"unknown law {name!r}; allowed: {', '.join(LAWS)}")


def _start(name, v, f, d_mm):
    lam = float(np.median(v / (f * d_mm)))
    fs = float(np.max(f))
    return {"linear": [lam], "constant": [float(np.exp(np.mean(np.log(f))))],
            "crossover": [0.5 * lam, 1.2 * fs], "broken": [lam, float(np.median(f))],
            "power": [float(np.exp(np.mean(np.log(f)))), 0.5]}[name]


def _fit(name, v, f, d_mm):
    """Least squares on log f; parameters are fitted as logs (beta as is)."""
    from scipy.optimize import least_squares
    th0 = _start(name, v, f, d_mm)
    to = (lambda q: [math.exp(q[0]), q[1]]) if name == "power" else \
        (lambda q: [math.exp(x) for x in q])
    q0 = [math.log(th0[0]), th0[1]] if name == "power" else [math.log(x) for x in th0]

    def resid(q):
        return np.log(law(name, v, d_mm, to(q))) - np.log(f)
    best = None
    starts = [q0]
    if name in ("crossover", "broken"):
        starts += [[q0[0] + 1.0, q0[1]], [q0[0], q0[1] + 1.0], [q0[0] - 1.0, q0[1] - 0.5]]
    for s in starts:
        r = least_squares(resid, s, method="lm" if len(v) > len(s) else "trf")
        if best is None or r.cost < best.cost:
            best = r
    return best, to


def fit_law(name: str, v_mm_s, f_hz, d_mm: float, *, packing=None, n_boot: int = N_BOOT,
            seed: int = 0) -> dict:
    """Fit law ``name`` to points ``(v_mm_s[i], f_hz[i])``; ``packing[i]``
    (the seed of each point's packing) for the bootstrap. Returns the
    parameters (``params``), their standard errors from the Jacobian
    (``se``), the bootstrap's 16th-84th percentiles (``boot_lo``,
    ``boot_hi``), ``rss`` (of log f), ``n``, ``k``, ``aic``, and for the
    two-parameter crossover laws ``v_c_mm_s`` = lambda d f_s with its
    bootstrap range."""
    v = np.asarray(v_mm_s, np.float64)
    f = np.asarray(f_hz, np.float64)
    ok = np.isfinite(v) & np.isfinite(f) & (f > 0) & (v > 0)
    v, f = v[ok], f[ok]
    pk = None if packing is None else np.asarray(packing)[ok]
    names = LAWS[name]
    k = len(names)
    out = dict(law=name, n=int(len(v)), k=k, names=list(names))
    if len(v) <= k:
        out.update(params=[float("nan")] * k, se=[float("nan")] * k, rss=float("nan"),
                   aic=float("nan"), note="fewer points than parameters + 1")
        return out
    r, to = _fit(name, v, f, d_mm)
    theta = to(r.x)
    rss = float(2.0 * r.cost)
    n = len(v)
    s2 = rss / (n - k)
    try:
        cov_q = s2 * np.linalg.inv(r.jac.T @ r.jac)
        # d theta / d q: exp for the logged parameters (beta is not logged).
        scale = np.array([theta[0], 1.0] if name == "power" else theta)
        se = [float(x) for x in np.sqrt(np.clip(np.diag(cov_q), 0, None)) * scale]
    except np.linalg.LinAlgError:
        se = [float("nan")] * k
    out.update(params=[float(x) for x in theta], se=se, rss=rss,
               aic=float(n * math.log(max(rss, 1e-300) / n) + 2 * k))
    if name in ("crossover", "broken"):
        out["v_c_mm_s"] = float(theta[0] * d_mm * theta[1])
    if pk is not None and n_boot:
        units = np.unique(pk)
        rng = np.random.default_rng(seed)
        boots = []
        for _ in range(n_boot):
            draw = rng.choice(units, size=len(units), replace=True)
            idx = np.concatenate([np.nonzero(pk == u)[0] for u in draw])
            if len(np.unique(v[idx])) <= k:
                continue
            rb, tob = _fit(name, v[idx], f[idx], d_mm)
            th = tob(rb.x)
            if name in ("crossover", "broken"):
                th = th + [th[0] * d_mm * th[1]]
            boots.append(th)
        if boots:
            b = np.array(boots)
            out["boot_lo"] = [float(x) for x in np.percentile(b, 16, axis=0)[:k]]
            out["boot_hi"] = [float(x) for x in np.percentile(b, 84, axis=0)[:k]]
            out["n_boot"] = len(boots)
            if name in ("crossover", "broken"):
                out["v_c_boot"] = [float(np.percentile(b[:, -1], 16)),
                                   float(np.percentile(b[:, -1], 84))]
    return out


def json_safe(x):
    """``x`` with numpy scalars as Python numbers and non-finite floats as
    None (strict JSON)."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def by_rule(rows, rule: str = "ordinate") -> list[dict]:
    """``rows`` of :func:`peak_rows` with the peak keys of ``rule`` (RULES)
    under their plain names."""
    sfx = RULES[rule]
    if not sfx:
        return list(rows)
    keys = ("periodic", "peak_frequency_hz", "peak_ratio", "peak_threshold") + PEAK_FIELDS
    return [dict(r, **{k: r.get(k + sfx) for k in keys}) for r in rows]


def has_peak(row) -> bool:
    """A record whose peak test passed and whose centroid was measured."""
    c = row.get("centroid_hz")
    return bool(row.get("periodic")) and c is not None and bool(np.isfinite(c))


def log_centroids(rows) -> dict:
    """The centroids of the records of ``rows`` that have a peak
    (:func:`has_peak`) on a log scale: ``n_periodic``, ``f_hz``,
    ``mean_log`` and its standard error ``se_log`` over the records (NaN
    below two), ``geo_mean_hz`` (absent when there are none)."""
    f = np.array([r["centroid_hz"] for r in rows if has_peak(r)], np.float64)
    m = len(f)
    if not m:
        return dict(n_periodic=0, mean_log=float("nan"), se_log=float("nan"), f_hz=[])
    lf = np.log(f)
    return dict(n_periodic=m, mean_log=float(lf.mean()),
                se_log=float(lf.std(ddof=1) / math.sqrt(m)) if m > 1 else float("nan"),
                f_hz=[float(x) for x in f], geo_mean_hz=float(np.exp(lf.mean())))


def rate_summary(rows) -> list[dict]:
    """Per (preset, velocity): the packings, how many have a significant
    peak (``n_periodic`` of ``n``), the peak's mean centroid over them with
    its standard deviation and standard error, the spatial period v / f in
    d (mean, s.e.), the median Q of the resolved peaks (``n_resolved`` of
    them) and the median ``q_lower`` of all, the median prominence, and the
    calibrated verdicts of the records. ``rows``: dicts with ``preset``,
    ``velocity_mm_s``, ``seed``, ``d_cm``, ``periodic``, ``centroid_hz``,
    ``q``, ``q_lower``, ``resolved``, ``prominence``, ``signal_kind``,
    ``short``."""
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((r["preset"], float(r["velocity_mm_s"])), []).append(r)
    out = []
    for (preset, v), rs in groups.items():
        d_mm = 10.0 * rs[0]["d_cm"]
        per = [r for r in rs if has_peak(r)]
        fc = np.array([r["centroid_hz"] for r in per])
        lam = v / (fc * d_mm) if len(fc) else np.zeros(0)
        m = len(fc)
        kinds: dict[str, int] = {}
        for r in rs:
            kinds[str(r.get("signal_kind"))] = kinds.get(str(r.get("signal_kind")), 0) + 1
        out.append(dict(
            preset=preset, velocity_mm_s=v, n=len(rs), n_periodic=m,
            short=any(r.get("short") for r in rs),
            seeds=[int(r["seed"]) for r in rs],
            centroid_mean_hz=float(fc.mean()) if m else float("nan"),
            centroid_sd_hz=float(fc.std(ddof=1)) if m > 1 else float("nan"),
            centroid_se_hz=float(fc.std(ddof=1) / math.sqrt(m)) if m > 1 else float("nan"),
            period_d_mean=float(lam.mean()) if m else float("nan"),
            period_d_se=float(lam.std(ddof=1) / math.sqrt(m)) if m > 1 else float("nan"),
            n_resolved=sum(bool(r.get("resolved")) for r in per),
            q_median=float(np.median([r["q"] for r in per if r.get("resolved")]))
            if any(r.get("resolved") for r in per) else float("nan"),
            q_lower_median=float(np.median([r["q_lower"] for r in per])) if m else float("nan"),
            prominence_median=float(np.median([r["prominence"] for r in per])) if m else
            float("nan"),
            kinds=kinds))
    return out
