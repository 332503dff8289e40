"""Packings: a seeded lattice, settled under gravity, cached; and the
systems built on them (``build_from_specs``).

Packings are reproducible: a seeded jittered lattice above the bottom
blades, the cover placed above with its blades clear of the disks, then
settled under gravity with an extra viscous drag (at 3x the run's dt) until
the kinetic energy per disk is below ``1e-6 m g d`` at the end of two
chunks in a row and the disks carry the cover's weight to 1% (or a time
limit, with a warning). Settled packings are cached on disk
(``$JAXGRAN_CACHE`` or ``~/.cache/jaxgran``) keyed by every parameter that
affects settling and by the seed.

Above ``system`` (assembly) and ``runner`` (settling is a run): the
packing is where a spec becomes a System one can run.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

from jaxgran.engine.runner import Runner
from jaxgran.engine.runtime import ensure_configured
from jaxgran.engine.system import System, assemble, extract
from jaxgran.model import params as P
PACKING_VERSION = 5


SETTLE_DT_FACTOR = 3.0


# Parameters that do not change the settled packing.
# cover_load is not among them: a packing is settled under at most the
# cover's weight, min(cover_load, 0) (settling_load), and an extra load
# acts from the run's first step on, as a weight put on a settled bed: a
# cover dropped with several times its weight onto the loose lattice
# overlaps disks by more than 25 % of d (the small cell at 4 M g,
# measured), and a positive load's variants share the packings of the
# unloaded run. A negative load (a heavier cover with its weight kept)
# settles with it, so that the bed is never settled under more than the
# run's own load.
# The drive schedule's steps are off while settling (settle), so they do not
# change the packing either.
_NOT_SETTLING = {"cover_velocity", "drag", "dt", "record_every", "rebuild_every",
                 "capacity", "cell_list", "ramp_time", "half_step_dashpot", *P.SCHEDULE,
                 "compliant_drive", "k_drive", "c_drive"}
# The dashpot's form (half_step_dashpot, LAMMPS's) is a run's switch, not
# the bed's: packings settle with the preset's (settle), so that the two
# forms of a comparison, and a LAMMPS run, which starts from jaxgran's
# packing of its spec, start from one bed. (Settled with it, the half-step
# members of docs/calibration.md 14.14 stood on beds slightly other than
# the LAMMPS target's they were paired with: 14.16.)
# The drive's compliance (compliant_drive, k_drive, c_drive) is the run's
# too: a packing settles with the cover held in x, as under the rigid drive.


def settling_load(spec: dict) -> float:
    """The extra cover load a packing of ``spec`` is settled under:
    ``min(cover_load, 0)`` (see _NOT_SETTLING)."""
    return min(float(spec.get("cover_load", 0.0)), 0.0)


def lattice_packing(spec: dict, seed: int) -> tuple[np.ndarray, float]:
    """Seeded loose lattice of N disks; returns positions and cover height."""
    rng = np.random.default_rng(seed)
    d, L, h, N, nb = spec["d"], spec["L"], spec["h"], spec["N"], spec["n_blades"]
    a = 1.15 * d
    per_row = int(L // a)
    dxr = L / per_row
    xb = (np.arange(nb) + 0.5) * L / nb
    # A blade is a capsule of half-width t/2 around its segment: a disk clears
    # it when its centre is r + t/2 from the segment, above the tip too.
    hw = 0.5 * spec["blade_thickness"]
    pts = []
    row = 0
    while len(pts) < N:
        y = 0.5 * d + 0.1 * d + row * a
        off = 0.5 * dxr * (row % 2)
        for k in range(per_row):
            x = (k + 0.5) * dxr + off
            if y < h + hw + 0.6 * d:
                dxb = np.abs((x - xb + 0.5 * L) % L - 0.5 * L)
                if np.any(dxb < 0.5 * d + hw + 0.1 * d):
                    continue
            pts.append((x, y))
            if len(pts) == N:
                break
        row += 1
    pts = np.array(pts)
    jitter = (a - d) * 0.4
    pts += rng.uniform(-jitter, jitter, pts.shape)
    pts[:, 0] %= L
    pts[:, 1] = np.maximum(pts[:, 1], 0.5 * d + 1e-3 * d)
    cover_y = pts[:, 1].max() + 0.5 * d + hw + h + 0.2 * d
    return pts, cover_y


def _settle_key(spec: dict, seed: int) -> str:
    # A parameter or switch at the default it had before it existed is left
    # out, so that packings cached before it stay valid.
    spec = dict(spec, cover_load=settling_load(spec))
    defaults = {**P.PARAM_DEFAULTS, **P.CONFIG_DEFAULTS}
    key = {k: spec[k] for k in sorted(spec) if k not in _NOT_SETTLING
           and not (k in defaults and spec[k] == defaults[k])}
    key["seed"] = seed
    key["packing_version"] = PACKING_VERSION
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]


def cache_dir() -> Path:
    """Where settled packings are cached: ``$JAXGRAN_CACHE``, else ``~/.cache/jaxgran``."""
    return Path(os.environ.get("JAXGRAN_CACHE", Path.home() / ".cache" / "jaxgran"))


def settle(spec: dict, seed: int, *, max_time: float = 0.3, drag: float = 100.0,
           progress=None, verbose: bool = True) -> dict:
    """Settle a seeded packing under gravity with the cover resting on it."""
    pos, cover_y = lattice_packing(spec, seed)
    sspec = dict(spec)
    sspec["cover_velocity"] = 0.0
    sspec["step_duration"] = 0.0                  # the schedule's steps are the run's
    sspec["load_step"] = 0.0
    sspec["drag"] = drag
    sspec["cover_load"] = settling_load(spec)     # at most the weight (_NOT_SETTLING)
    sspec["half_step_dashpot"] = P.CONFIG_DEFAULTS["half_step_dashpot"]   # (_NOT_SETTLING)
    sspec["compliant_drive"] = False                                      # (_NOT_SETTLING)
    # Settling only has to reach a static equilibrium, which does not depend
    # on dt: use 3x the run's step; the warm-up then relaxes the packing at
    # the run's dt.
    # Capped at 0.98 of the lattice stability limit: the margin the presets
    # always settled with (their 3x step is 0.98 of it); a strongly damped
    # spec (gamma = 1.5x the preset) exploded at 3x (issue 11).
    sspec["dt"] = min(spec["dt"] * SETTLE_DT_FACTOR,
                      0.98 * P.stability_limit(sspec, P.LATTICE_FACTOR))
    P.validate(sspec, allow_sparse=True)
    sys_ = assemble([sspec], [seed], [dict(pos=pos, cover_y=cover_y)], batched=False)
    runner = Runner(sys_, verbose=verbose)
    per = runner.records_multiple
    n_rec = max(per, (2000 // sys_.config.record_every) // per * per)
    steps_per_chunk = n_rec * sys_.config.record_every
    n_chunks = max(1, int(math.ceil(max_time / sspec["dt"] / steps_per_chunk)))
    m, g, d = spec["disk_mass"], spec["gravity"], spec["d"]
    tol = 1e-6 * m * g * d * spec["N"]
    weight = P.cover_weight(sspec)
    ke, imbalance, calm = float("nan"), float("nan"), 0
    for c in range(n_chunks):
        obs = runner.chunk(n_rec)
        ke = float(obs["kinetic_energy"][-1])
        imbalance = abs(float(np.mean(obs["cover_force_y"])) - weight) / weight
        # Settled: kinetic energy low at the end of two chunks in a row (one
        # reading can fall on the turning point of an oscillation) and the
        # cover's weight carried by the disks to 1% over the last chunk.
        calm = calm + 1 if ke < tol else 0
        if verbose:
            print(f"  settling: t = {float(obs['time'][-1]):.4f} s, KE = {ke:.3e} erg, "
                  f"cover at {float(sys_.state.cover_y) / d:.2f} d, "
                  f"cover force balance {100 * imbalance:.2f} %", flush=True)
        if calm >= 2 and imbalance < 0.01:
            break
    else:
        print(f"  WARNING: packing not fully settled after {max_time} s (KE = {ke:.3e} erg, "
              f"tolerance {tol:.3e}; cover force balance {100 * imbalance:.2f} %); the warm-up "
              "continues the relaxation", flush=True)
    out = extract(sys_)
    out["vel"] = np.zeros_like(out["vel"])
    out["omega"] = np.zeros_like(out["omega"])
    out["cover_vy"] = 0.0
    out["step"] = 0
    out["settle_ke"] = ke
    return out


def settled_packing(spec: dict, seed: int, *, cache: bool = True, verbose: bool = True) -> dict:
    """Settled packing for (spec, seed), from the cache when present."""
    path = cache_dir() / "packings" / f"{_settle_key(spec, seed)}.npz"
    if cache and path.exists():
        with np.load(path) as z:
            out = {k: z[k] for k in z.files}
        out["cover_y"] = float(out["cover_y"])
        out["cover_vy"] = 0.0
        out["step"] = 0
        if verbose:
            print(f"  packing: cached {path}", flush=True)
        return out
    out = settle(spec, seed, verbose=verbose)
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        # A name of its own: two processes may settle the same packing at once.
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez(tmp, **{k: v for k, v in out.items()})
        os.replace(tmp, path)
    return out


def build_from_specs(specs: list, seeds: list, *, settle_packing: bool = True,
                     cache: bool = True, verbose: bool = False, batched: bool = True) -> System:
    """A System of the ``specs`` with packing ``seeds``: each settled (or
    loaded from the packing cache), or a loose lattice when
    ``settle_packing`` is False, assembled by ``assemble`` (padded to a
    common disk count; ``batched=False`` for one spec: an unbatched system).
    What api.build_system / build_batch, the sweeps and the calibrators build
    with, from flat specs (``system.make_spec``) rather than presets."""
    for sd in seeds:
        P.check_seed(sd)
    # The process-wide defaults (devices, compilation cache) before the first
    # JAX computation of the process, unless the user configured them.
    ensure_configured()
    starts = []
    for sp, sd in zip(specs, seeds):
        if settle_packing:
            starts.append(settled_packing(sp, sd, cache=cache, verbose=verbose))
        else:
            pos, cy = lattice_packing(sp, sd)
            starts.append(dict(pos=pos, cover_y=cy))
    return assemble(specs, seeds, starts, batched=batched)
