"""``jaxgran analyze``: spectra, the peak test and the profiles of a run or
sweep file (:func:`jaxgran.analysis.report.analyze_file`), stored under
/analysis where the file may be written."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from jaxgran.analysis.report import analyze_file, format_table, frequency_fits
from jaxgran.analysis.slips import N_SURROGATES
from jaxgran.cli import common
from jaxgran.io import hdf5 as jio
from jaxgran.model.params import ParameterError


def command(args) -> int:
    """Analyse --file, store /analysis where it may be written, print the table
    (or --json)."""
    if not (0.0 < args.significance < 1.0):
        raise ParameterError(f"--significance must be in (0, 1), got {args.significance}")
    n_sur = N_SURROGATES if args.surrogates is None else args.surrogates
    if n_sur < 0:
        raise ParameterError(f"--surrogates must be >= 0, got {n_sur}")
    if not Path(args.file).exists():
        raise FileNotFoundError(f"{args.file}: no such file")
    store, lock = not args.no_store, None
    if store:
        # Stored only where a run may write: not into a read-only file, nor
        # into one a running run is appending to (its lock).
        why = f"{args.file} is read-only" if jio.is_read_only(args.file) else None
        if why is None:
            try:
                lock = jio.OutputLock(args.file)
            except jio.OutputLockedError:
                why = f"{args.file} is being written by a running jaxgran run"
        if why:
            print(f"note: {why}: the analysis is printed, not stored in the file "
                  "(--no-store says so without this note)", file=sys.stderr)
            store = False
    try:
        res = analyze_file(args.file, significance=args.significance, store=store,
                           surrogates=n_sur)
    finally:
        if lock is not None:
            lock.release()
    res["frequency_fits"] = frequency_fits(res)
    if args.json:
        print(json.dumps(common.json_safe(res), indent=1, allow_nan=False))
    else:
        print(format_table(res))
    return 0
