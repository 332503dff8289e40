"""Golden outputs in float64, to prove a refactoring changes no result.

    python benchmarks/golden.py --write before.npz     # before the change
    python benchmarks/golden.py --check before.npz     # after: equal to the bit?

Four outputs, each through the public API (``import jaxgran as jg``):

* ``run``: the small cell with cohesion and rotation, float64, 20 records
  after a 20-record warm-up, frames saved: every signal, every frame and
  the final state.
* ``sweep``: a mixed-box sweep of two (the small cell and a smaller box,
  200 and 160 disks: two size groups merged into one file): its signals,
  frames and final states.
* ``oracle``: the oracle check of ``jaxgran calibrate --quick-oracle`` in
  float64 (synthetic windows at the truth, Gauss-Newton from 2x / 0.5x),
  two iterations: the target's statistics, the loss history and the
  estimate.
* ``fit``: two iterations (the fewest it takes) of the signals-only fit (``--quick``'s truth run,
  stripped to signals, fitted with its budget): the statistics of each
  member and the estimate.

``--check`` compares every array with ``np.array_equal`` (NaN equal to NaN)
and exits 1, naming the first arrays that differ, if any does.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

F64 = {"dtype": "float64"}
WALL_CLOCK = ("seconds", "wall_s")      # timings, not results: left out


def _flat(prefix, tree, out):
    if isinstance(tree, dict):
        for k, v in tree.items():
            _flat(f"{prefix}/{k}", v, out)
    elif isinstance(tree, (list, tuple)) and tree and isinstance(tree[0], (dict, list, tuple)):
        for i, v in enumerate(tree):
            _flat(f"{prefix}/{i}", v, out)
    elif tree is None:
        return
    else:
        a = np.asarray(tree)
        if a.dtype != object and not prefix.endswith(WALL_CLOCK):
            out[prefix] = a


def _module(*names):
    import importlib
    for n in names:
        try:
            return importlib.import_module(n)
        except ModuleNotFoundError:
            continue
    raise ModuleNotFoundError(names[0])


def golden(tmp: Path) -> dict:
    import jaxgran as jg
    out = {}
    t0 = time.time()
    # 1. the small cell, cohesion on (the small preset's K), rotation on.
    system = jg.build_system("small", velocity_mm_s=12.0, seed=0,
                             overrides={**F64, "rotation": 1})
    dt_rec = system.spec["dt"] * system.spec["record_every"]
    res = jg.run(system, duration=20 * dt_rec, warmup=20 * dt_rec, progress=False,
                 verbose=False, save=jg.Save(every=5 * dt_rec, fields=("pos", "vel", "omega",
                                                                     "force", "contacts")),
                 out=str(tmp / "run.h5"))
    _flat("run/signals", dict(res.signals), out)
    _flat("run/final", {k: v for k, v in res.system.state.__dict__.items()}, out)
    back = jg.load(str(tmp / "run.h5"))
    _flat("run/file_signals", dict(back.signals), out)
    _flat("run/frames", dict(back.trajectory or {}), out)
    print(f"run: {time.time() - t0:.1f} s", flush=True)

    # 2. a mixed-box sweep of two: the small cell (200 disks, L = 4 mm) and a
    # smaller box (160 disks, L = 3.2 mm, h = 0.3 mm), two size groups
    # merged into one file (tests/test_batch.py's pair of boxes).
    t0 = time.time()
    sweep = _module("jaxgran.engine.sweep", "jaxgran.sweep")
    S = _module("jaxgran.engine.system", "jaxgran.system")
    base = [("dtype", "float64"), ("cover_velocity", 0.8)]
    specs = [S.make_spec("small", base), S.make_spec("small", base + [("N", 160), ("L", 0.32),
                                                                      ("h", 0.03)])]
    rec = specs[0]["dt"] * specs[0]["record_every"]
    run_kw = dict(out=tmp / "sweep.h5", duration=19.5 * rec, warmup=9.5 * rec,
                  chunk_steps=10 * specs[0]["record_every"], save=jg.Save(every=10 * rec),
                  progress=False, verbose=False)
    try:        # the run settings as one object (issue 30), or as keywords before it
        from jaxgran.engine.options import sweep_options
        res = sweep.run_specs(specs, [0, 1], sweep_options(**run_kw))
    except ModuleNotFoundError:
        res = sweep.run_specs(specs, [0, 1], **run_kw)
    _flat("sweep/signals", dict(res.signals), out)
    back = jg.load(str(tmp / "sweep.h5"))
    _flat("sweep/file_signals", dict(back.signals), out)
    _flat("sweep/final", dict(back.final_state or {}), out)
    _flat("sweep/frames", dict(back.trajectory or {}), out)
    print(f"sweep: {time.time() - t0:.1f} s", flush=True)

    # 3. the oracle check, as calibrate --quick-oracle runs it, float64.
    t0 = time.time()
    C = _module("jaxgran.calibration.oracle", "jaxgran.calibrate")
    P = _module("jaxgran.model.params", "jaxgran.params")
    ov = [("dtype", "float64"), ("ramp_time", 0.005)]
    base = P.apply_overrides(P.preset("small"), ov)
    true = {k: float(base[k]) for k in ("K", "gamma")}
    target = C.make_target("small", (4.0, 12.0), true=true, overrides=ov, n_windows=2,
                           n_records=10, seed=0)
    _flat("oracle/target", {k: v for k, v in vars(target).items()
                            if isinstance(v, (np.ndarray, dict, list))}, out)
    init = {"K": 2.0 * true["K"], "gamma": 0.5 * true["gamma"]}
    r = C.calibrate(target, params=("K", "gamma"), init=init, steps=2, progress=False)
    out["oracle/recovered"] = np.array([r.recovered[k] for k in ("K", "gamma")])
    out["oracle/loss"] = np.asarray(r.loss)
    _flat("oracle/history", r.history if hasattr(r, "history") else {}, out)
    print(f"oracle: {time.time() - t0:.1f} s", flush=True)

    # 4. one step of the signals-only fit (--quick's truth and budget).
    t0 = time.time()
    Fs = _module("jaxgran.calibration.signals", "jaxgran.fit_signals")
    M = _module("jaxgran.calibration.targets", "jaxgran.measured")
    truth = {"K": 310500.0, "gamma": 121.24}
    sysm = jg.build_batch(["small", "small"], [12.0, 24.0], seeds=[7, 7],
                          overrides={**F64, **truth})
    jg.run(sysm, duration=0.15, warmup=0.03, out=str(tmp / "truth.h5"), progress=False,
           verbose=False)
    M.strip_to_signals(tmp / "truth.h5", tmp / "signals.h5")
    tgt = M.read_target(str(tmp / "signals.h5"))
    _flat("fit/target", {k: getattr(tgt, k) for k in ("mean", "sd", "velocities")
                         if hasattr(tgt, k)}, out)
    problem = dict(preset="small", names=("K", "gamma"), init={"K": 2 * truth["K"],
                                                               "gamma": 0.5 * truth["gamma"]},
                   overrides=[("dtype", "float64")], true=truth, progress=False)
    how = dict(method="surrogate", iterations=2, replicas=2, measure_seconds=0.02,
               warmup_seconds=0.03, probe_rounds=0)
    fit_config = getattr(Fs, "FitConfig", None)     # the 26 keywords became a FitConfig
    res = (Fs.fit(tgt, **problem, **how) if fit_config is None
           else Fs.fit(tgt, **problem, config=fit_config(**how)))
    out["fit/recovered"] = np.array([res.recovered[k] for k in ("K", "gamma")])
    _flat("fit/history", getattr(res, "history", {}), out)
    print(f"fit: {time.time() - t0:.1f} s", flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", metavar="F.npz")
    g.add_argument("--check", metavar="F.npz")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="jaxgran-golden-") as tmp:
        out = golden(Path(tmp))
    if a.write:
        np.savez(a.write, **out)
        print(f"wrote {a.write}: {len(out)} arrays")
        return 0
    ref = dict(np.load(a.check))
    missing = sorted(set(ref) - set(out))
    extra = sorted(set(out) - set(ref))
    diff = [k for k in sorted(set(ref) & set(out))
            if ref[k].shape != out[k].shape or not np.array_equal(ref[k], out[k],
                                                                  equal_nan=ref[k].dtype.kind in "fc")]
    print(f"{len(ref)} golden arrays: {len(diff)} differ, {len(missing)} missing, "
          f"{len(extra)} new")
    for k in (diff + missing)[:20]:
        print(f"  {'differs' if k in diff else 'missing'}: {k}")
    return 1 if diff or missing else 0


if __name__ == "__main__":
    sys.exit(main())
