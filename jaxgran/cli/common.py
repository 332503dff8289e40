"""What several commands share: reading list and NAME=VALUE options, the
package defaults of options left unset, a run's options from the
command line, strict JSON."""

from __future__ import annotations

import math
import os
from pathlib import Path

from jaxgran.cli.parser import DEFAULT_VELOCITY, DEFAULT_WARMUP
from jaxgran.engine.options import RunOptions, check_run_options, sweep_options
from jaxgran.io import hdf5 as jio
from jaxgran.io.save import Save
from jaxgran.model import params as P


def csv(text, name, conv=str) -> list:
    """``--name A,B,C`` as a list (``conv`` each item), refused in one line
    when empty or unreadable."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise P.ParameterError(f"--{name} needs at least one value")
    try:
        return [conv(t) for t in items]
    except ValueError:
        raise P.ParameterError(f"--{name}: cannot read {text!r} as comma-separated numbers") \
            from None


def check_packings(seeds, text, name="seeds") -> list:
    """``seeds`` (read from ``--name text``) if they are at least 2 distinct
    packings (an error bar over packings), else one line naming them."""
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        raise P.ParameterError(f"--{name}: at least 2 distinct packings, got {text!r}")
    return seeds


def values(text, name) -> dict:
    """``K=1e6,gamma=120`` -> {"K": 1e6, "gamma": 120.0}."""
    out = {}
    for item in [t.strip() for t in text.split(",") if t.strip()]:
        if "=" not in item:
            raise P.ParameterError(f"--{name}: expected NAME=VALUE pairs, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise P.ParameterError(f"--{name}: {k.strip()} must be a number, got {v!r}") from None
    return out


def check_out_folder(path, name: str = "--out") -> None:
    """ParameterError unless the folder of ``path`` exists and this process
    can write there (a study's output checked before it runs)."""
    folder = Path(path).resolve().parent
    if not (folder.is_dir() and os.access(folder, os.W_OK)):
        raise P.ParameterError(f"{name}: {folder} is not a folder this process can write")


def json_safe(x):
    """NaN/inf -> null, numpy scalars -> Python (strict JSON for other tools)."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if hasattr(x, "item"):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def preset_name(arg) -> str:
    """``--preset``, or the package's default preset."""
    return P.DEFAULT_PRESET if arg is None else arg


def sweep_presets(arg) -> list:
    """``--presets``, or the package's default presets (both boxes)."""
    return list(P.DEFAULT_PRESETS) if arg is None else csv(arg, "presets")


def spec_overrides(args) -> list:
    """The ``--set`` overrides of run and diagnose, with the cover velocity
    of ``--velocity`` (mm/s; default DEFAULT_VELOCITY) last."""
    v = DEFAULT_VELOCITY if args.velocity is None else args.velocity
    P.check_velocity(v)
    return list(args.overrides) + [f"cover_velocity={v / 10.0!r}"]


def run_options(args, *, sweep: bool = False) -> RunOptions:
    """The RunOptions of ``jaxgran run`` (``sweep``: ``jaxgran sweep``),
    checked before any time is spent on settling, the output file included
    (it is not clobbered without --overwrite, and can be written). Options
    left unset take the API's defaults; the warm-up's is DEFAULT_WARMUP,
    and a run's summary is told it was not the user's choice."""
    settings = dict(duration=args.duration,
                    warmup=DEFAULT_WARMUP if args.warmup is None else args.warmup,
                    out=args.out, resume=args.resume, overwrite=args.overwrite,
                    progress=not args.quiet,
                    # (a sweep's summary has never been told: kept so)
                    warmup_is_default=args.warmup is None and not sweep)
    if args.chunk_steps is not None:
        settings["chunk_steps"] = args.chunk_steps
    if sweep:
        settings["keep_going"] = not args.stop_on_failure
    options = sweep_options(**settings) if sweep else RunOptions(**settings)
    check_run_options(options, flags=True)
    if args.save_every is not None or args.save is not None:
        options = options.replace(save=Save.parse(args.save_every, args.save))
    jio.check_output(args.out, overwrite=args.overwrite, resume=args.resume)
    return options


def check_history_out(out, overwrite) -> None:
    """Before a calibration: its history file may be written (folder,
    writability, lock) and is not replaced without --overwrite, so minutes
    of fitting do not end in a file that cannot be written."""
    if not out:
        return
    if Path(out).exists() and not overwrite:
        raise jio.OutputExistsError(f"{out} exists; pass --overwrite")
    jio.check_output(out, overwrite=True)
