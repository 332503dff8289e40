"""Is a ringdown a linear mode? Kicks of several sizes on the same relaxed
beds, in jaxgran and in another code (issue 31: on a cohesionless bed the
kicked cover set off rearrangements in some packings, docs/calibration.md
14.14).

    python experiments/ringdown_linearity.py --protocols P.json --seeds 100,101,...
        [--set NAME=VALUE ...] [--switch NAME=VALUE ...] [--other L.h5] --out F.json

``P.json``: ringdown protocols (experiments/lammps_protocol_target.py's
``--protocols`` form: ``kind``, fields, ``label``), several kicks at each
load. ``--other``: the same protocols and seeds run by another code
(lammps_protocol_target.py with the same ``--protocols``, ``--seeds`` and
``--set``), read as a protocol target. jaxgran runs each from the same
beds as that script's LAMMPS runs start from: jaxgran's settled packing of
the protocol's spec at the constants (lammps_protocol_target.py's defaults,
K = 0 and 0.8 x the preset's gamma and mu, with ``--set`` over them) and
seed, springs zeroed, at the automatic step (``jaxgran_records`` of that
script), with ``--switch`` spec values that do not enter the settling
(e.g. ``half_step_dashpot=1``, LAMMPS's dashpot). A switch given to
``--set`` instead would settle another bed: the settled packing depends on
every value of its spec but the step and the drive
(``engine.packing``).

The test is superposition's: a linear system's response is proportional to
its drive. Every ringdown at one load starts from the same relaxed bed
(the relaxation does not depend on the kick), so the cover's displacement
per unit kick, ``u(t) = (h(t) - h(0)) / kick``, is the same curve for every
kick if the mode is linear. Per record, against the smallest kick at its
load on the same packing:

    defect = rms(u_kick - u_smallest) / rms(u_smallest)

(0 for a linear mode, to rounding; a rearrangement that one kick sets off
and the other does not gives O(1)). A record is called linear when its
defect is below ``--threshold`` (default 0.1; every defect is in the JSON,
so another threshold can be read off). Also per record: the mode fit's
frequency, damping ratio and beta (protocol_stats, the fit's own
statistics), and ``set``, the cover's mean displacement over the record's
last quarter over its largest displacement (a permanent sink or rise of the
bed; a decaying linear mode has a small one; ``end_displacement_cm``, that
mean itself). Per experiment and code: the
share of linear records, and beta's mean and spread (sd of its log) over
the packings that are linear at every kick of that load and over all with a
mode; between the codes, beta's log ratio packing by packing, and its mean
and se over the packings linear in both and over all.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from jaxgran.calibration import protocol_targets as PT
from jaxgran.calibration.protocol_stats import protocol_statistics
from jaxgran.calibration.protocol_targets import read_protocol_target, record_step
from jaxgran.calibration.screen import THRESHOLD, defect, displacement
from jaxgran.cli import common
from jaxgran.model import params as P

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from experiments.lammps_protocol_target import (  # noqa: E402
    PRESET, check_protocols, default_constants, jaxgran_records, parse_sets, read_protocols,
    record_counts)

def record_table(target) -> dict:
    """``{label: dict(protocol, h [n, T], dt)}`` of the ringdowns of
    ``target`` (records cut to their common length)."""
    out = {}
    for e in target.experiments:
        if e.protocol.kind != "ringdown":
            continue
        T = min(len(r["cover_height"]) for r in e.records)
        h = np.stack([np.asarray(r["cover_height"][:T], np.float64) for r in e.records])
        out[e.label] = dict(protocol=e.protocol, h=h, dt=record_step(e.records[0]["time"]))
    return out


def end_displacement(h):
    """``[n]``: the cover's mean displacement over the last quarter [cm]."""
    d = h - h[:, :1]
    return d[:, -max(1, d.shape[1] // 4):].mean(1)


def permanent_set(h):
    """``[n]``: :func:`end_displacement` / largest |displacement|."""
    return end_displacement(h) / np.abs(h - h[:, :1]).max(1)


def analyse(table: dict, threshold: float = THRESHOLD) -> dict:
    """Per experiment of ``table`` (:func:`record_table`): its load and
    kick, the defect of each record against the smallest kick at its load
    (None for that kick itself), linear or not, the set, and the mode fit's
    statistics; per load, the packings linear at every kick and beta over
    them."""
    by_load = {}
    for lab, e in table.items():
        by_load.setdefault(float(e["protocol"].load_dyn), []).append(lab)
    out, loads = {}, {}
    for load, labs in sorted(by_load.items()):
        if len({table[lab]["protocol"].kick_cm_s for lab in labs}) < 2:
            raise ValueError(f"load {load:.9g} dyn: ringdowns at two kicks or more are needed "
                             f"to test superposition, got {labs}")
        labs = sorted(labs, key=lambda lab: table[lab]["protocol"].kick_cm_s)
        ref = table[labs[0]]
        u_ref = displacement(ref["h"], ref["protocol"].kick_cm_s)
        n = ref["h"].shape[0]
        all_linear = np.ones(n, bool)
        for lab in labs:
            e = table[lab]
            p = e["protocol"]
            if e["h"].shape[0] != n:
                raise ValueError(f"experiment {lab}: {e['h'].shape[0]} records, {labs[0]} {n}")
            st = {k: np.asarray(v, np.float64) for k, v in protocol_statistics(
                p, {"cover_height": e["h"]}, e["dt"]).items()}
            d = None if lab == labs[0] else defect(displacement(e["h"], p.kick_cm_s), u_ref)
            lin = None if d is None else d < threshold
            if lin is not None:
                all_linear &= lin
            out[lab] = dict(load_dyn=load, kick_cm_s=p.kick_cm_s, reference=labs[0],
                            defect=None if d is None else d.tolist(),
                            linear=None if lin is None else lin.tolist(),
                            share_linear=None if lin is None else float(lin.mean()),
                            set=permanent_set(e["h"]).tolist(),
                            end_displacement_cm=end_displacement(e["h"]).tolist(),
                            **{k: v.tolist() for k, v in st.items()})
        loads[load] = dict(experiments=labs, linear_at_every_kick=all_linear.tolist(),
                           share=float(all_linear.mean()))
        for lab in labs:
            beta = np.asarray(out[lab]["beta"])
            for name, keep in (("linear", all_linear), ("all", np.ones(n, bool))):
                b = beta[keep & np.isfinite(beta)]
                out[lab][f"beta_{name}_mean"] = float(b.mean()) if b.size else None
                out[lab][f"beta_{name}_sd_log"] = (float(np.log(np.abs(b)).std(ddof=1))
                                                   if b.size > 1 else None)
                out[lab][f"n_{name}_packings"] = int(b.size)
    return dict(experiments=out, loads={f"{k:.9g}": v for k, v in loads.items()})


def compare(a: dict, b: dict) -> dict:
    """Per experiment in both analyses: beta's log ratio (a over b) per
    packing, its mean and se over the packings linear in both at every kick
    of that load, and over all finite pairs."""
    out = {}
    for lab in sorted(set(a["experiments"]) & set(b["experiments"])):
        ea, eb = a["experiments"][lab], b["experiments"][lab]
        if len(ea["beta"]) != len(eb["beta"]):
            raise ValueError(f"experiment {lab}: {len(ea['beta'])} records against "
                             f"{len(eb['beta'])}; the two codes must run the same packings")
        la = np.asarray(a["loads"][f"{ea['load_dyn']:.9g}"]["linear_at_every_kick"])
        lb = np.asarray(b["loads"][f"{eb['load_dyn']:.9g}"]["linear_at_every_kick"])
        with np.errstate(invalid="ignore", divide="ignore"):
            lr = np.log(np.abs(ea["beta"])) - np.log(np.abs(np.asarray(eb["beta"], float)))
        row = dict(log_ratio=[float(x) if np.isfinite(x) else None for x in lr])
        for name, keep in (("linear_both", la & lb & np.isfinite(lr)), ("all", np.isfinite(lr))):
            x = lr[keep]
            row[name] = dict(n=int(x.size), mean=float(x.mean()) if x.size else None,
                             se=float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else None)
        out[lab] = row
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocols", required=True)
    ap.add_argument("--seeds", required=True)
    ap.add_argument("--preset", default=PRESET)
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="NAME=VALUE", help="constants, settling included")
    ap.add_argument("--switch", dest="switches", action="append", default=[],
                    metavar="NAME=VALUE", help="jaxgran's runs only, after the settling")
    ap.add_argument("--other", default=None, help="the same ringdowns from another code")
    ap.add_argument("--threshold", type=float, default=THRESHOLD)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    try:
        protocols = read_protocols(a.protocols)
        check_protocols(protocols)
        if any(p.kind != "ringdown" for _, p in protocols):
            raise P.ParameterError("--protocols: ringdowns only")
        # as LAMMPS's data file starts, and lammps_protocol_target.py runs
        protocols = [(lab, dataclasses.replace(p, zero_springs=True)) for lab, p in protocols]
        seeds = common.check_packings(common.csv(a.seeds, "seeds", int), a.seeds)
        overrides = default_constants(a.preset) + parse_sets(a.overrides)
        switches = list(P.override_items(a.switches))
        P.apply_overrides(P.preset(a.preset), list(P.override_items(overrides)) + switches)
        if not (0 < a.threshold and math.isfinite(a.threshold)):
            raise P.ParameterError(f"--threshold must be > 0, got {a.threshold}")
        common.check_out_folder(a.out)
        other = read_protocol_target(a.other) if a.other else None
        if other is not None:
            labels = {lab for lab, _ in protocols}
            bad = [e.label for e in other.experiments
                   if e.label in labels and len(e.records) != len(seeds)]
            if bad:
                raise P.ParameterError(f"--other: experiment {bad[0]} has another record count "
                                       f"than the {len(seeds)} --seeds (record j is packing j)")
    except ValueError as e:                    # ParameterError is one
        print(f"ringdown_linearity.py: error: {e}", file=sys.stderr)
        return 2
    t0 = time.time()
    exps = []
    for lab, prot in protocols:
        _, starts, _, _ = record_counts(a.preset, prot, overrides, seeds)
        recs = jaxgran_records(a.preset, prot, overrides, seeds, starts, switches=switches)
        exps.append(PT.Experiment(prot, recs, lab))
    jpath = Path(a.out).with_suffix("").as_posix() + "_jaxgran.h5"
    PT.write_protocol_target(jpath, PT.ProtocolTarget(
        exps, preset=a.preset, source="experiments/ringdown_linearity.py"))
    res = dict(command="python experiments/ringdown_linearity.py " + " ".join(
        argv if argv is not None else sys.argv[1:]), seeds=seeds, overrides=overrides,
        switches=a.switches, threshold=a.threshold, jaxgran_target=jpath,
        jaxgran=analyse(record_table(PT.read_protocol_target(jpath)), a.threshold))
    if other is not None:
        res["other_target"] = a.other
        res["other"] = analyse(record_table(other), a.threshold)
        res["jaxgran_over_other"] = compare(res["jaxgran"], res["other"])
    res["wall_s"] = time.time() - t0
    with open(a.out, "w") as fh:
        json.dump(common.json_safe(res), fh, indent=1, allow_nan=False)
    for code in ("jaxgran", "other"):
        if code not in res:
            continue
        for load, v in res[code]["loads"].items():
            print(f"{code:8s} load {load} dyn: linear at every kick {v['share']:.2f}")
            for lab in v["experiments"]:
                e = res[code]["experiments"][lab]
                sh = "ref" if e["share_linear"] is None else f"{e['share_linear']:.2f}"
                bm, sl, sa = (e["beta_linear_mean"], e["beta_linear_sd_log"],
                              e["beta_all_sd_log"])
                print(f"   {lab:32s} linear {sh}  beta over linear packings "
                      f"{'-' if bm is None else f'{bm:.4g}'} (n={e['n_linear_packings']}, sd log "
                      f"{'-' if sl is None else f'{sl:.3f}'}; over all "
                      f"{'-' if sa is None else f'{sa:.3f}'})")
    for lab, row in res.get("jaxgran_over_other", {}).items():
        m = row["linear_both"]
        mean = "-" if m["mean"] is None else f"{100 * m['mean']:+.1f}"
        se = "-" if m["se"] is None else f"{100 * m['se']:.1f}"
        print(f"beta jaxgran/other {lab:32s} linear in both: n={m['n']} {mean} +- {se} %")
    print(f"wrote {a.out} ({res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
