"""Recovery of K and gamma from signals alone (docs/calibration.md, section 6).

Makes the synthetic truth with the ordinary driver (a sweep of the small
cell at 4, 12 and 24 mm/s, packing seed 7, which no calibrator replica
uses), strips the file to /signals and /systems, and calibrates from four
starts off by 2x in each parameter with each method. Writes
``OUT/signals_recovery.json`` (every result, with the command) and one
history file per run.

    python experiments/calibrate_signals.py --out docs/calibration [--methods surrogate,eki]
    python experiments/calibrate_signals.py --quick --out /tmp/cs      # one start, short
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

TRUE = {"K": 310500.0, "gamma": 121.24}
STARTS = [(2.0, 2.0), (0.5, 0.5), (2.0, 0.5), (0.5, 2.0)]


def make_truth(out: Path, *, duration, warmup, velocities, seed=7):
    from jaxgran import measured
    from jaxgran import system as Sy
    from jaxgran.api import run
    full, stripped = out / "signals_truth.h5", out / "signals_target.h5"
    if not stripped.exists():
        specs = [Sy.make_spec("small", [(k, v) for k, v in TRUE.items()] +
                              [("cover_velocity", v / 10.0)]) for v in velocities]
        t0 = time.time()
        run(Sy.build_batch(specs, [seed] * len(specs)), duration=duration, warmup=warmup,
            out=str(full), overwrite=True, progress=False, verbose=False)
        print(f"truth: {time.time() - t0:.1f} s", flush=True)
        measured.strip_to_signals(full, stripped)
        full.unlink()
    return stripped


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--methods", default="surrogate,eki")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--starts", default="0,1,2,3",
                    help="which of the four starts (2K,2g), (K/2,g/2), (2K,g/2), (K/2,2g)")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    from jaxgran import fit_signals as F
    from jaxgran import measured
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    vel = (4.0, 12.0, 24.0)
    dur, warm = (0.15, 0.03) if a.quick else (1.0, 0.05)
    target = measured.read_target(str(make_truth(out, duration=dur, warmup=warm, velocities=vel)))
    starts = STARTS[2:3] if a.quick else [STARTS[int(i)] for i in a.starts.split(",")]
    path = out / "signals_recovery.json"
    runs = json.loads(path.read_text())["runs"] if path.exists() and not a.quick else []
    done = {r["tag"] for r in runs}
    for method in a.methods.split(","):
        for fK, fg in starts:
            init = {"K": fK * TRUE["K"], "gamma": fg * TRUE["gamma"]}
            tag = f"{method}_K{fK:g}_g{fg:g}"
            if tag in done:
                continue
            res = F.fit(target, preset="small", init=init, method=method,
                        iterations=4 if a.quick else a.iterations, true=TRUE,
                        progress=sys.stderr.isatty())
            F.save_history(out / f"history_signals_{tag}.h5", res)
            info = res.as_json()
            info["tag"] = tag
            runs.append(info)
            print(tag, json.dumps({k: info[k] for k in ("estimate", "uncertainty",
                                                        "relative_error", "true_inside_2sd",
                                                        "identifiable", "wall_s")}), flush=True)
            path.write_text(json.dumps(dict(command="python experiments/calibrate_signals.py " +
                                            " ".join(argv if argv is not None else sys.argv[1:]),
                                            true=TRUE, velocities_mm_s=vel,
                                            target_seconds=dur, target_warmup=warm,
                                            runs=runs), indent=1, default=float))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
