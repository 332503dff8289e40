"""Systems: a spec checked, a start assembled into a padded batch.

A :class:`System` is everything needed to advance one or several cells:
the flat ``spec`` dicts (host side), the stacked :class:`~jaxgran.model.params.Params`
pytree, the static :class:`~jaxgran.model.params.Config`, the
:class:`~jaxgran.model.state.State` and the neighbour builder. A batch pads every
member to a common number of disk slots ``n``; padded slots are parked
above the cell (mask False) and never interact.

Packings and settling are ``jaxgran.engine.packing``'s.
"""

from __future__ import annotations

import dataclasses as _dc
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.engine import batching
from jaxgran.model import cell
from jaxgran.model import params as P
from jaxgran.engine.programs import shared_program
from jaxgran.model.neighbors import MAX_REALLOCATIONS, NeighborBuilder, error_code, until_it_fits
from jaxgran.model.state import State
from jaxgran.model.step import make_step


def _dtype(name):
    # Process-wide, not scoped: JAX's x64 switch is a global flag (said at
    # api.build_system and docs/api.md).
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
        cover_x_ref=jnp.zeros((), dtype), cover_y_ref=jnp.asarray(arr["cover_y"], dtype),
        cover_vx=jnp.asarray(extra.get("cover_vx", 0.0), dtype),
        drive_stretch=jnp.asarray(extra.get("drive_stretch", 0.0), dtype))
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
    # (A stored spec may lack the switches added since: their defaults.)
    s0 = P.fill_defaults(dict(specs[0]))
    static = ("n_blades", "rotation", "rebuild_every", "record_every", "skin", "dtype", "cell_list",
              *P.CONFIG_DEFAULTS)
    for sp in specs[1:]:
        sp = P.fill_defaults(dict(sp))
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
                        rebuild_on_demand=on_demand,
                        half_step_dashpot=bool(s0["half_step_dashpot"]),
                        cover_blade_wrap_reset=bool(s0["cover_blade_wrap_reset"]),
                        compliant_drive=bool(s0["compliant_drive"]))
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
            stages = make_step(cfg, b)
            init_f = lambda p, s: stages.initial_forces(p, stages.rebuild(p, s))
            return jax.jit(jax.vmap(init_f) if batched else init_f)
        # One program for every system of this set-up (programs.shared_program).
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


