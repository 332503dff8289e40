"""Neighbour list (jax-md) and per-contact state carried across rebuilds.

Contract:

* The list is a ``Dense`` neighbour list (jax-md's format; built by jax-md's
  cell list, or, for boxes with an aspect ratio above ``OWN_CELLS_ASPECT``,
  on jaxgran's own grid with one cell size per dimension), ``idx`` of shape
  ``[n, capacity]``, entry ``n`` meaning "empty slot". It holds every pair
  whose centre distance is below ``cutoff = max(d_max + skin, d_max (1 +
  bond_rupture))`` at the time of the rebuild (``params.list_cutoff``: why
  that is enough for contacts and bonds).
* It is built in fractional coordinates (x / L, y / Ybox) with the box passed
  at call time, so that one compiled function serves systems of different
  L in a vmapped batch. The cell grid is fixed at allocation from the
  *smallest* box of the batch, so that its cells are at least one cutoff
  wide in every system (jax-md also flags ``CELL_SIZE_TOO_SMALL`` if not).
  y is periodic for jax-md only; ``Ybox`` is taller than the cell plus a
  cutoff, so no pair is ever formed across it.
* Rebuilds happen on demand where batches are mapped (CPU): before a step
  after which the path bound would reach ``REBUILD_AT`` of skin/2; or on a
  fixed cadence (every ``rebuild_every`` steps) under vmap, where a
  ``lax.cond`` evaluates both branches and a trigger would rebuild every
  step (``Config.rebuild_on_demand``, advance.make_advance). The skin makes
  either safe; :func:`max_displacement` and the path bound measure it at
  every rebuild and record, and the driver stops (or, at an automatic fixed
  cadence, redoes the chunk) if ``2 max|dr| > skin``.
* Per-contact state (tangential elongation, bond flag) lives in arrays of
  the same shape as ``idx``. :func:`remap` moves each entry to the slot that
  the new list gives the same partner (keyed by partner identity, not by
  slot), so a persisting contact keeps its history exactly.
"""

from __future__ import annotations

import dataclasses as _dc
import functools
import math

import jax.numpy as jnp
import numpy as np
from jaxgran.model._jaxmd import partition, space

from jaxgran.model.cell import wrap_dx

MIN_CAPACITY = 8
# Disks per cell of the cell list (cells are one cutoff, 1.2 d, wide: a
# settled packing puts at most 3 in one, the sheared pile 4-5 now and then;
# jax-md's allocation on the settled packing gives 3, and the overflow
# would cost a reallocation and a recompilation in most runs).
MIN_CELL_CAPACITY = 5
# Box aspect ratio above which jaxgran's own cell grid replaces jax-md's.
OWN_CELLS_ASPECT = 1.5
# Errors that mean the list may be incomplete: neighbour overflow, cell-list
# overflow, cells smaller than the cutoff.
ERROR_MASK = int(partition.PEC.NEIGHBOR_LIST_OVERFLOW | partition.PEC.CELL_LIST_OVERFLOW
                 | partition.PEC.CELL_SIZE_TOO_SMALL)
# Set when more disks are within reach of a wall slot than Config.wall_capacity
# (a bound that holds while no overlap exceeds MAX_OVERLAP: step.contact_lists).
# No capacity cures it; it means the packing is exploding.
WALL_LIST_OVERFLOW = 1 << 6
# The errors that more capacity cures (NeighborBuilder.grown).
GROWABLE = int(partition.PEC.NEIGHBOR_LIST_OVERFLOW | partition.PEC.CELL_LIST_OVERFLOW)

# On-demand rebuilds (Config.rebuild_on_demand): the list is rebuilt before a
# step after which the path bound (State.path) would reach this fraction of
# skin/2 (step's look_ahead: one drift ahead). Only a single step moving a
# disk by more than skin/2 can then break MAX_DISP_RATIO, which the check at
# every record still catches.
REBUILD_AT = 0.9


def make_neighbor_fn(cutoff: float, *, cell_list: bool = True,
                     capacity_multiplier: float = 1.25):
    """jax-md neighbour function in fractional coordinates; every call
    (``allocate``, ``update``) must pass ``box=`` (the box is data).

    One function per set of arguments, kept for the process: jax-md's
    ``allocate`` runs jitted pieces that close over the function's own
    displacement, so a new function recompiles them (0.28 s per allocation
    on the small cell, against 5 ms for the same function again), and every
    system built would pay it. With fractional coordinates jax-md's
    displacement and cell list take the box of the call's ``box=`` keyword,
    never the one the function was made with, so the function does not
    depend on a box: packings whose boxes differ in height share it. It is
    made with a NaN box, so that a call without ``box=`` finds no pair (NaN
    distances) instead of silently listing the pairs of some other box."""
    return _neighbor_fn(float(cutoff), bool(cell_list), float(capacity_multiplier))


@functools.lru_cache(maxsize=64)
def _neighbor_fn(cutoff, cell_list, capacity_multiplier):
    box = jnp.full((2,), jnp.nan)
    displacement, _ = space.periodic_general(box, fractional_coordinates=True)
    return partition.neighbor_list(
        displacement, box, r_cutoff=cutoff, dr_threshold=0.0,
        capacity_multiplier=capacity_multiplier, disable_cell_list=not cell_list,
        fractional_coordinates=True, format=partition.NeighborListFormat.Dense)


def fractional(pos, box):
    """Real positions -> fractional coordinates in [0, 1)^2."""
    return jnp.mod(pos / box, 1.0)


class NeighborBuilder:
    """Allocates a template neighbour list for a batch and rebuilds it in-graph.

    ``build(pos, box) -> (idx, error_code)`` is pure and vmappable; ``box`` is
    the per-system ``[L, Ybox]``.
    """

    def __init__(self, cutoff: float, boxes: np.ndarray, positions: np.ndarray, *,
                 cell_list: bool = True, capacity: int = 0, extra: int = 0):
        boxes = np.atleast_2d(np.asarray(boxes, dtype=np.float64))
        positions = np.asarray(positions)
        if positions.ndim == 2:
            positions = positions[None]
        self.cutoff = float(cutoff)
        self.cell_list = cell_list
        # Allocate on a box a hair smaller than the smallest of the batch: the
        # box passed at call time is rounded to the run's dtype, and a box
        # even one ulp smaller than the allocation one makes jax-md flag
        # CELL_SIZE_TOO_SMALL, which no reallocation of capacity can cure.
        box_min = boxes.min(axis=0) * (1.0 - 1e-5)
        self.box_alloc = box_min
        self.fn = make_neighbor_fn(cutoff, cell_list=cell_list)
        dtype = positions.dtype
        # jaxgran's own cell grid, one cell size per dimension (jax-md's
        # fractional cell list uses cutoff / min(L, Y) for both, so the cells
        # of a wide cell are many cutoffs wide, and its cost and memory grow
        # as N^2: docs/performance.md, section 4). Used where jax-md's cells
        # would be more than 1.5 cutoffs long in one dimension; on the
        # near-square paper cells jax-md's build is faster (0.77 ms against
        # 1.25 ms for 720 disks, measured).
        self.grid = tuple(int(g) for g in np.floor(box_min / self.cutoff))
        self.own_cells = (bool(cell_list) and min(self.grid) >= 3
                          and float(box_min.max() / box_min.min()) > OWN_CELLS_ASPECT)
        # With the own grid, jax-md's allocation only makes the list's
        # container, on a few disks (on all of them it would need N^2 memory).
        n_alloc = min(positions.shape[1], 64) if self.own_cells else positions.shape[1]
        templates = []
        for b in range(positions.shape[0]):
            frac = fractional(jnp.asarray(positions[b, :n_alloc]), jnp.asarray(boxes[b], dtype))
            templates.append(self.fn.allocate(frac, box=jnp.asarray(box_min, dtype),
                                              extra_capacity=extra))
        occ = max(t.max_occupancy for t in templates)
        caps = [max(t.cell_list_capacity, MIN_CELL_CAPACITY) for t in templates
                if t.cell_list_capacity is not None]
        if self.own_cells:
            caps = [MIN_CELL_CAPACITY]
            for b in range(positions.shape[0]):
                c = np.asarray(self._cell_of(jnp.asarray(positions[b]),
                                             jnp.asarray(boxes[b], positions.dtype)))
                caps.append(int(math.ceil(1.25 * np.bincount(c).max())) + 1)
            occ = self._own_occupancy(positions, boxes, max(caps))
        # Room for the densest packing (6 touching + 2 within the skin) even
        # when allocated on a loose lattice; the settled presets have at most
        # 6-7 partners within the cutoff (1.2 d). More than 8 is an overflow,
        # which the driver cures by growing the list and redoing the chunk.
        occ = max(occ, MIN_CAPACITY)
        if capacity:
            occ = int(capacity)
        occ = min(occ, positions.shape[1] - 1)
        t0 = templates[0]
        n = positions.shape[1]
        self.template = _dc.replace(
            t0, idx=jnp.full((n, occ), n, jnp.int32), max_occupancy=occ,
            cell_list_capacity=(max(caps) if caps else None))
        self.capacity = occ

    def _own_occupancy(self, positions, boxes, ccap: int) -> int:
        """1.25 x the largest number of partners within the cutoff (own grid)."""
        cnt = 0
        for b in range(positions.shape[0]):
            pos = jnp.asarray(positions[b])
            idx, _ = self._build_cells(pos, jnp.asarray(boxes[b], positions.dtype),
                                       ccap, 4 * MIN_CAPACITY)
            cnt = max(cnt, int(np.max(np.sum(np.asarray(idx) < pos.shape[0], axis=1))))
        return int(math.ceil(1.25 * cnt))

    def _cell_of(self, pos, box):
        nx, ny = self.grid
        u = fractional(pos, box)
        ci = jnp.clip(jnp.floor(u[:, 0] * nx).astype(jnp.int32), 0, nx - 1)
        cj = jnp.clip(jnp.floor(u[:, 1] * ny).astype(jnp.int32), 0, ny - 1)
        return ci * ny + cj

    def _build_cells(self, pos, box, ccap: int, m: int):
        """Dense list from a cell grid with its own cell size per dimension.

        Cells: grid = floor(allocation box / cutoff) per dimension, in
        fractional coordinates, so a cell is at least one cutoff wide in every
        system whose box is at least the allocation box. Each disk's
        candidates are the disks of its 3 x 3 cells (periodic in x and y, as
        jax-md's), kept if closer than the cutoff; the first ``m`` of them
        fill the row (``ccap``: disks per cell). Error bits as jax-md's:
        neighbour overflow, cell overflow, cells smaller than the cutoff.
        """
        n = pos.shape[0]
        nx, ny = self.grid
        ncell = nx * ny
        cell = self._cell_of(pos, box)
        order = jnp.argsort(cell)
        sc = cell[order]
        start = jnp.searchsorted(sc, jnp.arange(ncell, dtype=sc.dtype))
        rank = jnp.arange(n) - start[sc]
        slot = jnp.where(rank < ccap, sc * ccap + rank, ncell * ccap)
        table = jnp.full((ncell * ccap,), n, jnp.int32).at[slot].set(
            order.astype(jnp.int32), mode="drop").reshape(ncell, ccap)
        ci, cj = cell // ny, cell % ny
        offs = jnp.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)], jnp.int32)
        nb = ((ci[:, None] + offs[:, 0]) % nx) * ny + (cj[:, None] + offs[:, 1]) % ny
        cand = table[nb].reshape(n, 9 * ccap)
        j = jnp.where(cand < n, cand, 0)
        dx = pos[j, 0] - pos[:, None, 0]
        dx = dx - box[0] * jnp.round(dx / box[0])
        dy = pos[j, 1] - pos[:, None, 1]
        dy = dy - box[1] * jnp.round(dy / box[1])
        within = (cand < n) & (cand != jnp.arange(n)[:, None]) & (
            dx * dx + dy * dy < self.cutoff * self.cutoff)
        # The first m valid candidates of each row, in candidate order (a
        # running count and one scatter: 15x faster than a per-row sort here).
        col = jnp.cumsum(within, axis=1) - 1
        col = jnp.where(within & (col < m), col, m)
        rows = jnp.broadcast_to(jnp.arange(n)[:, None], within.shape)
        idx = jnp.full((n, m + 1), n, jnp.int32).at[rows, col].set(cand.astype(jnp.int32))[:, :m]
        err = jnp.where(jnp.max(jnp.sum(within, axis=1)) > m,
                        int(partition.PEC.NEIGHBOR_LIST_OVERFLOW), 0)
        err = err | jnp.where(jnp.max(rank) >= ccap, int(partition.PEC.CELL_LIST_OVERFLOW), 0)
        small = jnp.any(box / jnp.array(self.grid, box.dtype) < self.cutoff)
        err = err | jnp.where(small, int(partition.PEC.CELL_SIZE_TOO_SMALL), 0)
        return idx.astype(jnp.int32), jnp.asarray(err, jnp.uint8)

    def build(self, pos, box):
        """The neighbour list of ``pos [n, 2]`` in ``box = [L, Ybox]``: ``(idx [n,
        capacity], error code)`` (jit-able)."""
        if self.own_cells:
            return self._build_cells(pos, box, int(self.template.cell_list_capacity), self.capacity)
        frac = fractional(pos, box)
        # Start from a clean error code: jax-md's update with a box keyword
        # starts from the previous list's code, so an overflow flagged at
        # allocation (its capacity estimate can be short) would otherwise
        # stick to every rebuild, however much capacity is added.
        clean = _dc.replace(self.template, error=partition.PartitionError(jnp.zeros((), jnp.uint8)))
        nbrs = self.fn.update(frac, clean, box=box)
        # jax-md 0.2.29 sets MALFORMED_BOX when the box *is* valid
        # (err.update(MALFORMED_BOX, is_box_valid(box))): ignore that bit.
        return nbrs.idx, nbrs.error.code & jnp.uint8(ERROR_MASK)

    def program_key(self) -> tuple:
        """What ``build`` depends on besides its arguments, as a hashable
        value. Two builders with equal keys build the same list from the
        same positions and box, so their programs are interchangeable
        (driver.Runner and system.assemble share them, programs.py).

        The own grid: the cutoff, the grid and the capacities (the box comes
        at call time). jax-md's cells: the cutoff, the capacities, the
        format and the fractional cell size fixed at allocation (from the
        smallest box side; its value is a constant of the program, so its
        bytes, not its printout). Not the allocation box's other side or the
        template's positions: jax-md's update with ``dr_threshold = 0``
        rebuilds every call from the positions and the box passed at call
        time (its ``_always_rebuild``), never reading the template's
        ``reference_position``, so packings of one cell that differ only in
        their height share their programs instead of each tracing its own
        (a settle, a candidate's members: docs/performance.md 5)."""
        t = self.template
        if self.own_cells:
            return (self.cutoff, True, True, self.grid, int(self.capacity),
                    int(t.cell_list_capacity))
        cs = None if t.cell_size is None else (str(np.asarray(t.cell_size).dtype),
                                             np.asarray(t.cell_size).tobytes())
        return (self.cutoff, bool(self.cell_list), False, int(self.capacity),
                tuple(t.idx.shape), t.cell_list_capacity, int(t.max_occupancy), str(t.format), cs)

    def grown(self, code: int | None = None) -> "NeighborBuilder":
        """A builder with more capacity, after an overflow with jax-md error ``code``.

        Grows only what overflowed (``code`` None: both): neighbour slots by
        max(2, 25 %), cell-list slots by 50 %. The step's cost is about
        proportional to the neighbour slots (docs/performance.md: 8 slots ran
        a paper-720 step about twice as fast as 13), so the list grows in
        small steps rather than by half at once.
        """
        new = object.__new__(NeighborBuilder)
        new.__dict__.update(self.__dict__)
        nbr = code is None or bool(int(code) & int(partition.PEC.NEIGHBOR_LIST_OVERFLOW))
        cel = code is None or bool(int(code) & int(partition.PEC.CELL_LIST_OVERFLOW))
        occ = self.capacity
        if nbr:
            occ = max(occ + 2, int(math.ceil(occ * 1.25)))
        n = self.template.idx.shape[0]
        occ = min(occ, n - 1)
        ccap = self.template.cell_list_capacity
        if ccap is not None and cel:
            ccap = int(math.ceil(ccap * 1.5)) + 1
        new.template = _dc.replace(self.template, idx=jnp.full((n, occ), n, jnp.int32),
                                   max_occupancy=occ, cell_list_capacity=ccap)
        new.capacity = occ
        return new


# Reallocations of the list before an overflow counts as an explosion.
MAX_REALLOCATIONS = 8


def until_it_fits(attempt, grow, give_up):
    """The grow-and-retry loop of every caller (system.assemble, driver.
    Runner.chunk, oracle, signals), in one place.

    ``attempt() -> (out, code, finite)``; while ``code`` holds a growable
    overflow and the results are finite, ``grow(code)`` and attempt again,
    at most MAX_REALLOCATIONS times, then ``raise give_up(code)``. Returns
    ``(out, code)`` of the first attempt that does not call for growing: a
    code that no capacity cures, or an overflow beside non-finite results (an
    explosion scatters disks over arbitrary cells, and its first bad step is
    what the caller's checks report), is the caller's to judge."""
    for n in range(MAX_REALLOCATIONS + 1):
        out, code, finite = attempt()
        if not (code & GROWABLE and finite):
            return out, code
        if n == MAX_REALLOCATIONS:
            raise give_up(code)
        grow(code)


def error_code(nbr_error) -> int:
    """Host int: the OR of the neighbour error codes of one system or a batch."""
    return int(np.bitwise_or.reduce(np.atleast_1d(np.asarray(nbr_error))))


def remap(values, idx_old, idx_new, n: int):
    """Move per-slot values to the slots the new list gives the same partner.

    Args:
      values: ``[n, m_old]`` (float or bool) per-contact state.
      idx_old: ``[n, m_old]`` the list the values belong to.
      idx_new: ``[n, m_new]`` the rebuilt list.
    Returns ``[n, m_new]``; slots of new partners get 0 / False.
    """
    match = (idx_old[:, :, None] == idx_new[:, None, :]) & (idx_new[:, None, :] < n)
    if values.dtype == jnp.bool_:
        return jnp.any(match & values[:, :, None], axis=1)
    return jnp.sum(jnp.where(match, values[:, :, None], 0), axis=1).astype(values.dtype)


def max_displacement(pos, pos_ref, L, mask):
    """Largest displacement of a real disk since the last rebuild [cm]."""
    d = pos - pos_ref
    dx = wrap_dx(d[:, 0], L)
    r2 = dx * dx + d[:, 1] * d[:, 1]
    return jnp.sqrt(jnp.max(jnp.where(mask, r2, 0.0)))


def brute_force_pairs(pos, L, cutoff, mask):
    """All pairs (i, j), i != j, closer than cutoff (numpy; for tests)."""
    pos = np.asarray(pos, dtype=np.float64)
    dx = wrap_dx(pos[:, None, 0] - pos[None, :, 0], L)
    dy = pos[:, None, 1] - pos[None, :, 1]
    r = np.sqrt(dx * dx + dy * dy)
    m = np.asarray(mask, bool)
    ok = (r < cutoff) & m[:, None] & m[None, :]
    np.fill_diagonal(ok, False)
    return {(int(i), int(j)) for i, j in zip(*np.nonzero(ok))}


def list_pairs(idx, mask):
    """The set of pairs ``(i, j)``, i < j, of a neighbour list ``idx`` among the real disks
    ``mask`` (for tests and checks, on the host)."""
    idx = np.asarray(idx)
    n = idx.shape[0]
    m = np.asarray(mask, bool)
    out = set()
    for i in range(n):
        if not m[i]:
            continue
        for j in idx[i]:
            if j < n and m[j]:
                out.add((i, int(j)))
    return out
