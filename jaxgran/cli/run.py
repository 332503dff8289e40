"""``jaxgran run``: one system, settled (or from the packing cache), warmed
up and recorded (:func:`jaxgran.run`)."""

from __future__ import annotations

import jaxgran as jg
from jaxgran.cli import common
from jaxgran.engine import packing
from jaxgran.engine import system as S
from jaxgran.model import params as P


def command(args) -> int:
    """Settle (or load) the packing of --preset with --set and --velocity, then run it
    with the run options; the header line comes before any settling."""
    preset = common.preset_name(args.preset)
    spec = S.make_spec(preset, common.spec_overrides(args))
    P.check_seed(args.seed, "--seed")
    options = common.run_options(args)
    print(f"jaxgran {jg.__version__}: preset {preset}, v = {10 * spec['cover_velocity']:g} mm/s, "
          f"N = {spec['N']}, seed {args.seed}", flush=True)
    system = packing.build_from_specs([spec], [args.seed], cache=not args.no_cache, verbose=True,
                                      batched=False)
    # jg.run looked up at the call: tests put their own in its place.
    jg.run(system, options=options)
    print(f"wrote {args.out}")
    return 0
