"""Recovery study: calibrate K and gamma against a synthetic target.

The target: jaxgran's own windows on the small cell (200 disks, float64) at
the documented true values K* = 1.242e6 g cm^-1 s^-2 and gamma* = 121.24
cm/s (the small preset's), at 4, 12 and 24 mm/s, 2 windows of 10 records
(200 steps) per rate. The calibrator starts from the four corners (2 K*,
2 gamma*), (K*/2, gamma*/2), (2 K*, gamma*/2), (K*/2, 2 gamma*) and must
recover both within 5 % in at most 200 iterations.

Also: the loss over a (K, gamma) grid (identifiability contour) with the four
trajectories, the loss curves, and the sensitivity of every observable to
each parameter at the truth (d log S / d log theta), which says which
observable pins down which parameter. ``--adam``: the same four starts with
the Adam calibrator, for comparison.

    python experiments/calibrate_k_gamma.py --out results/calibration [--quick] [--adam]

Writes calibration.json, target.h5, history_<start>.h5, recovery.png,
contours.png into --out.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jaxgran  # noqa: F401
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxgran.calibration.oracle as C  # noqa: E402
from jaxgran.calibration.quick import QUICK_OVERRIDES  # noqa: E402
import jaxgran.model.params as P  # noqa: E402

STARTS = {"2K_2g": (2.0, 2.0), "K/2_g/2": (0.5, 0.5), "2K_g/2": (2.0, 0.5), "K/2_2g": (0.5, 2.0)}
VELOCITIES = (4.0, 12.0, 24.0)


def sensitivities(target, windows):
    """d log S_o,r / d log theta at the truth (forward mode)."""
    stat = C.window_statistics(windows, target.n_records, target.observables)
    names = tuple(target.true)

    def logs(theta):
        s, _ = stat({k: jnp.exp(theta[i]) for i, k in enumerate(names)})
        return s
    theta = jnp.log(jnp.asarray([target.true[k] for k in names]))
    s0 = logs(theta)
    J = jax.jit(jax.jacfwd(logs))(theta)
    return {o: {k: (np.asarray(J[o][:, i]) / np.asarray(s0[o])).tolist()
                for i, k in enumerate(names)} for o in target.observables}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true", help="two starts, a 7 x 7 loss grid")
    ap.add_argument("--adam", action="store_true", help="also run the Adam calibrator")
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.time()
    base = P.apply_overrides(P.preset("small"), QUICK_OVERRIDES)
    true = {"K": base["K"], "gamma": base["gamma"]}
    t = time.time()
    target = C.make_target("small", VELOCITIES, true=true, overrides=QUICK_OVERRIDES,
                           n_windows=2, n_records=10)
    target.save(out / "target.h5", overwrite=True)
    t_target = time.time() - t
    print(f"target: {t_target:.1f} s; stats {({k: np.round(v, 4).tolist() for k, v in target.stats.items()})}",
          flush=True)
    starts = dict(list(STARTS.items())[:2]) if args.quick else STARTS
    runs = {}
    # (method, staged): the default, then the unstaged ablation (why the
    # staged start exists), then Adam on request.
    variants = [("gauss-newton", True), ("gauss-newton", False)] + (
        [("adam", True)] if args.adam else [])
    for method, staged in variants:
        for name, (fk, fg) in starts.items():
            init = {"K": fk * true["K"], "gamma": fg * true["gamma"]}
            tag = f"{method}{'' if staged else '-unstaged'}_{name.replace('/', '-')}"
            res = C.calibrate(target, init=init, steps=args.steps, method=method, staged=staged,
                              progress=True, out=out / f"history_{tag}.h5", overwrite=True)
            runs[tag] = dict(res.as_json(), start=name, staged=staged,
                             failures=res.failures[:5], history={
                k: res.history[k].tolist() for k in ("loss", "K", "gamma", "accepted")})
            e = res.errors()
            print(f"{tag.split('_')[0]:22s} start {name:8s}: {res.iterations:3d} iterations, {res.seconds:6.1f} s, "
                  f"K error {100 * e['K']:+.2e} %, gamma error {100 * e['gamma']:+.2e} %, "
                  f"loss {res.loss:.2e}", flush=True)
    windows = C.windows_from_target(target)
    t = time.time()
    sens = sensitivities(target, windows)
    res_fn = C.residual_fn(C.window_statistics(windows, target.n_records, target.observables),
                            target, ("K", "gamma"))
    J = np.asarray(jax.jit(jax.jacfwd(lambda t: res_fn(t)[0]))(
        jnp.log(jnp.asarray([true["K"], true["gamma"]]))))
    col = np.linalg.norm(J, axis=0)
    n = 7 if args.quick else 15
    fK = np.geomspace(0.4, 2.5, n)
    fg = np.geomspace(0.25, 4.5, n)
    grid = C.loss_grid(target, ("K", "gamma"), {"K": true["K"] * fK, "gamma": true["gamma"] * fg},
                       windows=windows)
    t_grid = time.time() - t
    gn = [r for k, r in runs.items() if k.startswith("gauss-newton_")]
    summary = dict(
        true=true, velocities_mm_s=list(VELOCITIES), n_windows=2, n_records=10,
        observables=list(target.observables), target_seconds=t_target,
        runs=runs, sensitivities=sens,
        residual_jacobian_column_norms=dict(K=float(col[0]), gamma=float(col[1]),
                                            ratio=float(col[0] / col[1])),
        grid=dict(K_over_true=fK.tolist(), gamma_over_true=fg.tolist(), loss=grid.tolist(),
                  seconds=t_grid),
        max_abs_error=dict(K=max(abs(r["relative_error"]["K"]) for r in gn),
                           gamma=max(abs(r["relative_error"]["gamma"]) for r in gn)),
        max_iterations=max(r["iterations"] for r in gn),
        calibration_seconds=sum(r["seconds"] for r in gn),
        all_within_5_percent=all(abs(v) < 0.05 for r in gn for v in r["relative_error"].values()),
        total_seconds=time.time() - t_all,
        command="python experiments/calibrate_k_gamma.py --out " + str(args.out)
        + (" --quick" if args.quick else "") + (" --adam" if args.adam else ""))
    (out / "calibration.json").write_text(json.dumps(summary, indent=1, default=float))
    print(json.dumps({k: summary[k] for k in ("max_abs_error", "max_iterations",
                                              "calibration_seconds", "all_within_5_percent",
                                              "total_seconds")}), flush=True)
    plot(summary, out)
    return summary


def plot(summary, out):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: no figures", file=sys.stderr)
        return
    true = summary["true"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    shown = {t: r for t, r in summary["runs"].items() if "unstaged" not in t}
    for tag, r in shown.items():
        ls = "-" if tag.startswith("gauss") else ":"
        ax[0].semilogy(np.arange(1, len(r["history"]["loss"]) + 1),
                       np.maximum(r["history"]["loss"], 1e-30), ls, marker=".", label=tag)
        ax[1].semilogy(np.arange(1, len(r["history"]["K"]) + 1),
                       np.abs(np.array(r["history"]["K"]) / true["K"] - 1) + 1e-12, ls, label=f"K {tag}")
        ax[1].semilogy(np.arange(1, len(r["history"]["gamma"]) + 1),
                       np.abs(np.array(r["history"]["gamma"]) / true["gamma"] - 1) + 1e-12, ls,
                       label=f"gamma {tag}", alpha=0.6)
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("loss (mean squared relative residual)")
    ax[0].legend(fontsize=7)
    ax[1].axhline(0.05, color="k", lw=0.8, ls="--")
    ax[1].set_xlabel("iteration")
    ax[1].set_ylabel("|value / true - 1|")
    ax[1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "recovery.png", dpi=120)
    g = summary["grid"]
    fig, ax = plt.subplots(figsize=(6, 5))
    L = np.clip(np.log10(np.maximum(np.array(g["loss"]), 1e-12)), None, 2.0)
    cs = ax.contourf(g["gamma_over_true"], g["K_over_true"], L, levels=24, cmap="viridis")
    fig.colorbar(cs, label="log10 loss (clipped at 2: above ~4 gamma* windows explode)")
    for tag, r in summary["runs"].items():
        style = ("w-" if "unstaged" not in tag else "m--") if tag.startswith("gauss") else "r:"
        h = r["history"]
        ok = np.isfinite(h["loss"])
        ax.plot(np.array(h["gamma"])[ok] / true["gamma"], np.array(h["K"])[ok] / true["K"],
                style, marker=".", ms=3, lw=1)
    ax.plot([1], [1], "r*", ms=12)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(min(g["gamma_over_true"]), max(g["gamma_over_true"]))
    ax.set_ylim(min(g["K_over_true"]), max(g["K_over_true"]))
    from matplotlib.ticker import FixedLocator, NullLocator, ScalarFormatter
    for axis, ticks in ((ax.xaxis, [0.25, 0.5, 1, 2, 4]), (ax.yaxis, [0.5, 1, 2])):
        axis.set_major_locator(FixedLocator(ticks))
        axis.set_minor_locator(NullLocator())
        axis.set_major_formatter(ScalarFormatter())
    ax.set_xlabel("gamma / gamma*")
    ax.set_ylabel("K / K*")
    ax.set_title("loss; LM staged (white), unstaged (magenta), Adam (red)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "contours.png", dpi=120)


if __name__ == "__main__":
    main()
