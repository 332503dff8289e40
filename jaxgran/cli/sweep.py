"""``jaxgran sweep``: a grid of presets x cover velocities
(:func:`jaxgran.engine.sweep.run_sweep`)."""

from __future__ import annotations

from jaxgran.cli import common
from jaxgran.engine.sweep import replicate, run_sweep
from jaxgran.model import params as P


def command(args) -> int:
    """Every --presets x --velocities pair (x --seeds) as a sweep into --out."""
    presets = common.sweep_presets(args.presets)
    velocities = common.csv(args.velocities, "velocities", float)
    seeds = None
    if args.seeds is not None:
        if args.seed is not None:
            raise P.ParameterError("give --seed or --seeds, not both")
        seeds = common.csv(args.seeds, "seeds", int)
        replicate([], seeds)               # bad seeds fail before any settling
    seed = 0 if args.seed is None else args.seed
    P.check_seed(seed, "--seed")
    options = common.run_options(args, sweep=True)
    run_sweep(presets, velocities, options=options, overrides=args.overrides, seed=seed,
              seeds=seeds, cache=not args.no_cache, group=not args.pad,
              passages=args.passages, max_duration=args.max_duration)
    print(f"wrote {args.out}")
    return 0
