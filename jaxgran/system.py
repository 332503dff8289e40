"""Building systems: initial packing, padding, batching, settling, cache.

A :class:`System` is everything needed to advance one or several cells:
the flat ``spec`` dicts (host side), the stacked :class:`~jaxgran.params.Params`
pytree, the static :class:`~jaxgran.params.Config`, the
:class:`~jaxgran.step.State` and the neighbour builder. A batch pads every
member to a common number of disk slots ``n``; padded slots are parked
above the cell (mask False) and never interact.

Packings are reproducible: a seeded jittered lattice above the bottom
blades, the cover placed above with its blades clear of the disks, then
settled under gravity with an extra viscous drag (at 3x the run's dt) until
the kinetic energy per disk is below ``1e-6 m g d`` at the end of two
chunks in a row and the disks carry the cover's weight to 1% (or a time
limit, with a warning). Settled packings are
cached on disk (``$JAXGRAN_CACHE`` or ``~/.cache/jaxgran``) keyed by every
parameter that affects settling and by the seed.
"""

from __future__ import annotations

import dataclasses as _dc
import hashlib
import json
import math
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import batching, cell
from . import params as P
from .driver import Runner, shared_program
from .neighbors import MAX_REALLOCATIONS, NeighborBuilder, error_code, until_it_fits
from .runtime import ensure_configured
from .step import State, make_step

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
_NOT_SETTLING = {"cover_velocity", "drag", "dt", "record_every", "rebuild_every",
                 "capacity", "cell_list", "ramp_time"}


def settling_load(spec: dict) -> float:
    """The extra cover load a packing of ``spec`` is settled under:
    ``min(cover_load, 0)`` (see _NOT_SETTLING)."""
    return min(float(spec.get("cover_load", 0.0)), 0.0)


def _dtype(name):
    if name == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    return jnp.float64 if name == "float64" else jnp.float32


def make_spec(preset: str = P.DEFAULT_PRESET, overrides=None, *, allow_sparse: bool = False) -> dict:
    """Flat, validated parameter dict of a preset with NAME=VALUE overrides."""
    spec = P.preset(preset)
    spec["preset"] = preset
    if overrides:
        spec = P.apply_overrides(spec, overrides)
    spec.setdefault("dt", None)
    spec = P.finalize(spec, allow_sparse=allow_sparse)
    return spec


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
    # A parameter at the default it had before it existed is left out, so
    # that packings cached before it stay valid.
    spec = dict(spec, cover_load=settling_load(spec))
    key = {k: spec[k] for k in sorted(spec) if k not in _NOT_SETTLING
           and not (k in P.PARAM_DEFAULTS and spec[k] == P.PARAM_DEFAULTS[k])}
    key["seed"] = seed
    key["packing_version"] = PACKING_VERSION
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]


def cache_dir() -> Path:
    """Where settled packings are cached: ``$JAXGRAN_CACHE``, else ``~/.cache/jaxgran``."""
    return Path(os.environ.get("JAXGRAN_CACHE", Path.home() / ".cache" / "jaxgran"))


@_dc.dataclass
class System:
    """Host-side handle on one system or a padded batch of systems.

    ``params`` and ``state`` have a leading batch axis of size ``B`` when
    ``batched`` is True.
    """
    specs: list
    seeds: list
    params: P.Params
    config: P.Config
    state: State
    builder: NeighborBuilder
    batched: bool
    cover_y0: list = _dc.field(default_factory=list)

    @property
    def spec(self):
        return self.specs[0]

    @property
    def size(self):
        return len(self.specs)


def _ybox(spec, cover_y0, n_park, rc):
    per_row = max(1, int(spec["L"] // (1.5 * rc)))
    park_rows = math.ceil(n_park / per_row) if n_park else 0
    y_cell = cell.cell_top(cover_y0) + 2 * rc
    return y_cell, y_cell + park_rows * 1.5 * rc + 2 * rc, per_row


def _state_arrays(spec, pos_real, cover_y, n_slots, dtype, rc=None):
    """Padded per-slot arrays for one system (parked slots spaced by 1.5 rc,
    rc = the batch's neighbour cutoff, so they never neighbour each other)."""
    N = spec["N"]
    rc = P.list_cutoff(spec) if rc is None else rc
    y_park, ybox, per_row = _ybox(spec, cover_y, n_slots - N, rc)
    pos = np.zeros((n_slots, 2))
    pos[:N] = pos_real
    for k in range(n_slots - N):
        pos[N + k] = ((k % per_row + 0.5) * 1.5 * rc, y_park + (k // per_row + 0.5) * 1.5 * rc)
    radius = np.full(n_slots, 0.5 * spec["d"])
    mass = np.full(n_slots, spec["disk_mass"])
    mask = np.arange(n_slots) < N
    out = dict(pos=pos, radius=radius, mass=mass, mask=mask, cover_y=cover_y, ybox=ybox)
    return out


def _make_state(arr, cfg, nbr_idx, extra, dtype):
    n = cfg.n
    nw = cell.n_walls(cfg.n_blades)
    m = nbr_idx.shape[1]
    z = lambda *s: jnp.zeros(s, dtype)
    st = State(
        pos=jnp.asarray(arr["pos"], dtype), vel=jnp.asarray(extra.get("vel", np.zeros((n, 2))), dtype),
        omega=jnp.asarray(extra.get("omega", np.zeros(n)), dtype), force=z(n, 2), torque=z(n),
        radius=jnp.asarray(arr["radius"], dtype), mass=jnp.asarray(arr["mass"], dtype),
        mask=jnp.asarray(arr["mask"]), nbr_idx=jnp.asarray(nbr_idx, jnp.int32),
        pos_ref=jnp.asarray(arr["pos"], dtype),
        hist=jnp.asarray(extra.get("hist", np.zeros((n, m))), dtype),
        bond=jnp.asarray(extra.get("bond", np.zeros((n, m), bool))),
        wall_hist=jnp.asarray(extra.get("wall_hist", np.zeros((n, nw))), dtype),
        cover_y=jnp.asarray(arr["cover_y"], dtype), cover_vy=jnp.asarray(extra.get("cover_vy", 0.0), dtype),
        cover_fx=jnp.zeros((), dtype), cover_fy=jnp.zeros((), dtype),
        step=jnp.asarray(extra.get("step", 0), jnp.int32), ybox=jnp.asarray(arr["ybox"], dtype),
        nbr_error=jnp.zeros((), jnp.uint8), disp_ratio=jnp.zeros((), dtype),
        pos_lo=z(n, 2), cover_x=jnp.zeros((), dtype), cover_x_lo=jnp.zeros((), dtype),
        cover_y_lo=jnp.zeros((), dtype),
        path=jnp.zeros((), dtype), ov_max=jnp.zeros((), dtype),
        cover_x_ref=jnp.zeros((), dtype), cover_y_ref=jnp.asarray(arr["cover_y"], dtype))
    return st


def _pad_contact(extra, N, n_slots, m):
    """Per-contact arrays saved with N real disks -> n_slots slots, m columns."""
    out = dict(extra)
    idx = np.asarray(extra["nbr_idx"])
    idx = np.where(idx >= N, n_slots, idx)
    mm = idx.shape[1]
    full = np.full((n_slots, max(m, mm)), n_slots, np.int64)
    full[:N, :mm] = idx
    out["nbr_idx"] = full
    for key, fill in (("hist", 0.0), ("bond", False)):
        v = np.asarray(extra[key])
        a = np.full((n_slots, max(m, mm)), fill, v.dtype)
        a[:N, :mm] = v
        out[key] = a
    for key in ("vel", "wall_hist"):
        v = np.asarray(extra[key])
        a = np.zeros((n_slots,) + v.shape[1:], v.dtype)
        a[:N] = v
        out[key] = a
    for key in ("omega",):
        v = np.asarray(extra[key])
        a = np.zeros(n_slots, v.dtype)
        a[:N] = v
        out[key] = a
    return out


def assemble(specs: list, seeds: list, starts: list, *, batched: bool | None = None,
             capacity: int = 0) -> System:
    """Pad and stack systems whose starting configurations are given.

    ``starts[b]`` is a dict with ``pos`` [N_b, 2] and ``cover_y`` and
    optionally the per-contact arrays of a settled packing (``nbr_idx``,
    ``hist``, ``bond``, ``wall_hist``, ``vel``, ``omega``, ``cover_vy``).
    """
    if batched is None:
        batched = len(specs) > 1
    s0 = specs[0]
    static = ("n_blades", "rotation", "rebuild_every", "record_every", "skin", "dtype", "cell_list")
    for sp in specs[1:]:
        for k in static:
            if sp[k] != s0[k]:
                raise P.ParameterError(
                    f"{k} must be the same for every system of a batch; got {s0[k]!r} and {sp[k]!r}")
    dtype = _dtype(s0["dtype"])
    n_slots = max(sp["N"] for sp in specs)
    rc = max(P.list_cutoff(sp) for sp in specs)
    arrs = [_state_arrays(sp, st["pos"], st["cover_y"], n_slots, dtype, rc)
            for sp, st in zip(specs, starts)]
    boxes = np.array([[sp["L"], a["ybox"]] for sp, a in zip(specs, arrs)])
    positions = np.stack([a["pos"] for a in arrs]).astype(np.float32 if dtype == jnp.float32 else np.float64)
    cap = capacity or int(s0.get("capacity", 0))
    builder = NeighborBuilder(rc, boxes, positions, cell_list=s0["cell_list"], capacity=cap)

    # An automatic cadence rebuilds on demand where batches are mapped (each
    # member's while loops rebuild when it needs to; under vmap the loops
    # would run in lockstep, every member computing every member's
    # rebuilds; on an accelerator the loops would also read their predicate
    # back every step, so a single system keeps the fixed cadence there
    # too): docs/model.md 1.6.
    on_demand = P.automatic_cadence(specs) and batching.batch_mode() == "map"

    def config(builder):
        return P.Config(n=n_slots, n_blades=s0["n_blades"], rotation=bool(s0["rotation"]),
                        rebuild_every=P.rebuild_cadence(specs), record_every=s0["record_every"],
                        skin=float(s0["skin"]), dtype=s0["dtype"], capacity=builder.capacity,
                        cell_list=s0["cell_list"],
                        wall_capacity=max(P.wall_capacity(sp) for sp in specs),
                        rebuild_on_demand=on_demand)
    cfg = config(builder)
    # Common column count of the starting per-contact arrays: a saved
    # packing may have more columns than this builder's capacity (its list
    # grew while settling from the loose lattice); every member is padded to
    # the widest, and the first rebuild below remaps them to the builder's
    # capacity (members of different widths could not be stacked).
    m = max([builder.capacity] + [np.asarray(st["nbr_idx"]).shape[1]
                                  for st in starts if "nbr_idx" in st])
    states = []
    for sp, a, st in zip(specs, arrs, starts):
        if "nbr_idx" in st:
            extra = _pad_contact(st, sp["N"], n_slots, m)
        else:
            extra = dict(nbr_idx=np.full((n_slots, m), n_slots))
        extra = {k: v for k, v in extra.items() if k not in ("pos", "cover_y")}
        # Saved arrays may have fewer columns than m: pad with empty slots.
        for key, fill in (("nbr_idx", n_slots), ("hist", 0.0), ("bond", False)):
            if key in extra:
                v = np.asarray(extra[key])
                if v.shape[1] < m:
                    pad = np.full((n_slots, m - v.shape[1]), fill, v.dtype)
                    extra[key] = np.concatenate([v, pad], 1)
        states.append(_make_state(a, cfg, np.asarray(extra.pop("nbr_idx")), extra, dtype))
    plist = [P.params_array(P.split(sp)[0], dtype) for sp in specs]
    if batched:
        params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *plist)
        state0 = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)
    else:
        params, state0 = plist[0], states[0]
    # The first rebuild must hold every pair: an overflowing (truncated) list
    # would drop the bonds and tangential history of a saved packing for good
    # (the driver's overflow recovery redoes a chunk from *this* state), so
    # grow the buffers until it fits.
    grown = {"builder": builder}

    def attempt():
        b = grown["builder"]
        cfg = config(b)

        def make():
            fns = make_step(cfg, b)
            init_f = lambda p, s: fns["initial_forces"](p, fns["rebuild"](p, s))
            return jax.jit(jax.vmap(init_f) if batched else init_f)
        # One program for every system of this set-up (driver.shared_program).
        init = shared_program(("initial_forces", cfg, b.program_key(), batched), make)
        state = init(params, state0)
        return (cfg, state), error_code(state.nbr_error), True

    def grow(code):
        grown["builder"] = grown["builder"].grown(code)

    (cfg, state), code = until_it_fits(attempt, grow, lambda code: RuntimeError(
        f"neighbour list of the initial configuration kept overflowing after "
        f"{MAX_REALLOCATIONS} reallocations (capacity {grown['builder'].capacity}, jax-md "
        f"error code {code})"))
    builder = grown["builder"]
    if code:
        raise RuntimeError(f"neighbour list of the initial configuration: jax-md error code "
                           f"{code} (cells smaller than the cutoff), which no capacity cures")
    return System(specs=list(specs), seeds=list(seeds), params=params, config=cfg,
                  state=state, builder=builder, batched=batched,
                  cover_y0=[a["cover_y"] for a in arrs])


def extract(system: System, b: int = 0) -> dict:
    """Host arrays of member b with its real disks only (for saving/caching)."""
    st = system.state
    if system.batched:
        st = jax.tree_util.tree_map(lambda x: x[b], st)
    N = system.specs[b]["N"]
    n = system.config.n
    idx = np.asarray(st.nbr_idx)[:N]
    idx = np.where(idx >= n, N, idx)
    return dict(pos=np.asarray(st.pos)[:N], vel=np.asarray(st.vel)[:N],
                omega=np.asarray(st.omega)[:N], nbr_idx=idx, hist=np.asarray(st.hist)[:N],
                bond=np.asarray(st.bond)[:N], wall_hist=np.asarray(st.wall_hist)[:N],
                cover_y=float(st.cover_y), cover_vy=float(st.cover_vy), step=int(st.step))


def settle(spec: dict, seed: int, *, max_time: float = 0.3, drag: float = 100.0,
           progress=None, verbose: bool = True) -> dict:
    """Settle a seeded packing under gravity with the cover resting on it."""
    pos, cover_y = lattice_packing(spec, seed)
    sspec = dict(spec)
    sspec["cover_velocity"] = 0.0
    sspec["drag"] = drag
    sspec["cover_load"] = settling_load(spec)     # at most the weight (_NOT_SETTLING)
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


def build_system(preset: str = P.DEFAULT_PRESET, *, seed: int = 0, overrides=None,
                 settle_packing: bool = True, cache: bool = True, verbose: bool = False) -> System:
    """One system from a preset with overrides, on a settled packing."""
    ensure_configured()
    spec = make_spec(preset, overrides)
    return build_batch([spec], [seed], settle_packing=settle_packing, cache=cache,
                       verbose=verbose, batched=False)


def build_batch(specs: list, seeds: list, *, settle_packing: bool = True, cache: bool = True,
                verbose: bool = False, batched: bool = True) -> System:
    """A System of the ``specs`` with packing ``seeds``: each settled (or
    loaded from the packing cache), or a loose lattice when
    ``settle_packing`` is False, assembled by ``assemble`` (padded to a
    common disk count; ``batched=False`` for one spec: an unbatched system).
    What api.build_batch, the CLI and the calibrators build with."""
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
