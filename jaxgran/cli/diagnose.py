"""``jaxgran diagnose``: the pre-run diagnostics of a preset with
overrides; runs nothing (:func:`jaxgran.engine.api.print_diagnostics`)."""

from __future__ import annotations

from jaxgran.cli import common
from jaxgran.engine import system as S
from jaxgran.engine.api import print_diagnostics


def command(args) -> int:
    """Print the diagnostics of --preset with --set and --velocity."""
    spec = S.make_spec(common.preset_name(args.preset), common.spec_overrides(args))
    print_diagnostics([spec])
    return 0
