"""``jaxgran presets``: the presets, and with --params every parameter with
its unit and range."""

from __future__ import annotations

from jaxgran.model.params import CONFIG_DOC, PARAM_DOC, PRESET_DOC


def command(args) -> int:
    """Print the presets (and with --params the parameters)."""
    for k, v in PRESET_DOC.items():
        print(f"{k:20s} {v}")
    if args.params:
        print("\nparameters (--set NAME=VALUE, CGS units):")
        print(f"  {'N':16s} {'-':12s} number of disks (>= 2)")
        for k, (unit, doc, rng) in {**PARAM_DOC, **CONFIG_DOC}.items():
            r = ""
            if rng:
                lo, hi = rng
                r = "" if lo is None else f" [{lo}, {'inf' if hi is None else hi})"
            print(f"  {k:16s} {unit:12s} {doc}{r}")
    return 0
