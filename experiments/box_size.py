"""Claim 7, the box size: the frequency law of two boxes compared, from
their rate scans (issue 29).

    python experiments/box_size.py OUT_DIR SCAN_A.json SCAN_B.json [--law broken]

SCAN_*.json: ``rate_scan.json`` of :mod:`experiments.rate_scan`, one box
each (docs/reproduction.md sections 0.1 and 0.2). For each rule of the
peak test and each parameter of the chosen law (default: the broken law,
lambda and f_s, and its corner v_c): A's value, B's, the difference and
its z (the Jacobian standard errors added in quadrature; the two boxes'
packings are independent). Per rate where both boxes have a significant
peak: the ratio of the mean centroids f_A / f_B, its s.e. by the delta
method where each mean has two packings or more, against the ratio that a
frequency set by the blade passage (or any frequency proportional to
1 / L at fixed v) would give, L_B / L_A. Writes ``box_size.json`` and the
table on stdout.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from jaxgran.model import params as P
from jaxgran.analysis import rate_law as RL


def _finite(x):
    return x is not None and np.isfinite(x)


def _box_length(preset: str) -> float:
    return float(P.preset(preset)["L"])


def compare(a: dict, b: dict, *, law: str = "broken") -> dict:
    """The comparison of two rate-scan results (their JSON, loaded)."""
    out = {}
    for rule in a["rules"]:
        ra, rb = a["rules"][rule], b["rules"][rule]
        pa = ra["summary"][0]["preset"] if ra["summary"] else None
        pb = rb["summary"][0]["preset"] if rb["summary"] else None
        la = next(iter(ra["fits"].values()), {}).get(law)
        lb = next(iter(rb["fits"].values()), {}).get(law)
        params = []
        if la is None or lb is None:  # no significant peak to fit in one box
            la = lb = dict(names=[], params=[], se=[])
        for i, name in enumerate(la["names"]):
            x, y = la["params"][i], lb["params"][i]
            sx, sy = la["se"][i], lb["se"][i]
            se = math.hypot(sx, sy)
            params.append(dict(name=name, a=x, a_se=sx, b=y, b_se=sy, diff=x - y, diff_se=se,
                               z=(x - y) / se if se > 0 else float("nan")))
        if "v_c_mm_s" in la:
            params.append(dict(name="v_c_mm_s", a=la["v_c_mm_s"], b=lb["v_c_mm_s"],
                               a_boot=la.get("v_c_boot"), b_boot=lb.get("v_c_boot")))
        rates = []
        sa = {s["velocity_mm_s"]: s for s in ra["summary"]}
        sb = {s["velocity_mm_s"]: s for s in rb["summary"]}
        for v in sorted(set(sa) & set(sb)):
            x, y = sa[v], sb[v]
            if not (x["n_periodic"] and y["n_periodic"]):
                continue
            r = x["centroid_mean_hz"] / y["centroid_mean_hz"]
            se = float("nan")
            if x["n_periodic"] > 1 and y["n_periodic"] > 1:
                se = r * math.hypot(x["centroid_se_hz"] / x["centroid_mean_hz"],
                                    y["centroid_se_hz"] / y["centroid_mean_hz"])
            rates.append(dict(velocity_mm_s=v, f_a_hz=x["centroid_mean_hz"],
                              f_b_hz=y["centroid_mean_hz"], n_a=x["n_periodic"],
                              n_b=y["n_periodic"], ratio=r, ratio_se=se))
        out[rule] = dict(preset_a=pa, preset_b=pb, law=law, params=params, rates=rates,
                         blade_ratio=_box_length(pb) / _box_length(pa))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("scan_a")
    ap.add_argument("scan_b")
    ap.add_argument("--law", default="broken", choices=sorted(RL.LAWS))
    args = ap.parse_args(argv)
    a, b = (json.loads(Path(p).read_text()) for p in (args.scan_a, args.scan_b))
    res = dict(files=[args.scan_a, args.scan_b], rules=compare(a, b, law=args.law))
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "box_size.json").write_text(json.dumps(RL.json_safe(res), indent=1, allow_nan=False))
    g = lambda x: "-" if not _finite(x) else f"{x:.4g}"
    for rule, c in res["rules"].items():
        print(f"## rule {rule}: {c['preset_a']} (A) against {c['preset_b']} (B), "
              f"law {c['law']}; 1/L would give f_A / f_B = {g(c['blade_ratio'])}")
        for p in c["params"]:
            if "z" in p:
                print(f"{p['name']}: A {g(p['a'])} +- {g(p['a_se'])}, B {g(p['b'])} +- "
                      f"{g(p['b_se'])}; A - B = {g(p['diff'])} +- {g(p['diff_se'])} "
                      f"(z = {g(p['z'])})")
            else:
                print(f"{p['name']}: A {g(p['a'])} {p['a_boot']}, B {g(p['b'])} {p['b_boot']}")
        print("| v (mm/s) | f_A (Hz) | f_B (Hz) | significant A / B | f_A / f_B +- s.e. |")
        print("| ---: | ---: | ---: | ---: | ---: |")
        for r in c["rates"]:
            print(f"| {r['velocity_mm_s']:g} | {g(r['f_a_hz'])} | {g(r['f_b_hz'])} | "
                  f"{r['n_a']} / {r['n_b']} | {g(r['ratio'])} +- {g(r['ratio_se'])} |")
    print(f"wrote {out / 'box_size.json'}")
    return res


if __name__ == "__main__":
    main()
