"""Neighbour builder: the error code of a rebuild reflects that rebuild only."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.model import neighbors as NB
import pytest

from jaxgran.model._jaxmd import partition


def _lattice():
    rng = np.random.default_rng(0)
    L, d, nx = 1.0, 0.02, 40
    xs, ys = np.meshgrid((np.arange(nx) + 0.5) * L / nx, (np.arange(5) + 0.5) * 1.05 * d)
    pos = np.stack([xs.ravel(), ys.ravel()], 1) + rng.uniform(-1e-3, 1e-3, (5 * nx, 2))
    return pos, np.array([L, 1.0]), d


def test_allocation_error_does_not_stick():
    # jax-md's allocation can flag CELL_LIST_OVERFLOW (its capacity estimate
    # uses another grid than the hashing); seen on a settled paper-720 packing
    # with K = 41.4. Emulate that flag on the template: the next rebuild, with
    # enough capacity, must report no error (it used to report the old one).
    pos, box, d = _lattice()
    b = NB.NeighborBuilder(1.3 * d, box[None], pos[None])
    b.template = dataclasses.replace(
        b.template, error=partition.PartitionError(jnp.array(2, jnp.uint8)))
    idx, err = b.build(jnp.asarray(pos), jnp.asarray(box))
    assert int(err) == 0
    mask = np.ones(len(pos), bool)
    assert NB.brute_force_pairs(pos, box[0], 1.3 * d * (1 - 1e-9), mask) <= NB.list_pairs(idx, mask)


def test_overflow_reported_then_cured_by_growing():
    pos, box, d = _lattice()
    b = NB.NeighborBuilder(1.3 * d, box[None], pos[None], capacity=2)
    _, err = b.build(jnp.asarray(pos), jnp.asarray(box))
    assert int(err) & int(partition.PEC.NEIGHBOR_LIST_OVERFLOW)
    for _ in range(8):
        b = b.grown()
        _, err = b.build(jnp.asarray(pos), jnp.asarray(box))
        if not int(err):
            break
    assert int(err) == 0


def _wide_packing(k=6):
    rng = np.random.default_rng(1)
    d, L, H = 0.02, 0.6 * k, 0.3
    nx, ny = int(L / (1.02 * d)), 12
    xs, ys = np.meshgrid((np.arange(nx) + 0.5) * L / nx, (np.arange(ny) + 0.5) * 1.0 * d)
    pos = np.stack([xs.ravel(), ys.ravel()], 1) + rng.uniform(-2e-3, 2e-3, (nx * ny, 2))
    pos[:, 0] %= L
    return pos, np.array([L, H]), d


def test_own_cell_grid_on_a_wide_box_finds_every_pair():
    # A box 12x wider than tall: jaxgran's own grid (one cell size per
    # dimension) replaces jax-md's uniform fractional cells.
    pos, box, d = _wide_packing()
    cutoff = 1.2 * d
    b = NB.NeighborBuilder(cutoff, box[None], pos[None])
    assert b.own_cells and b.grid == tuple(int(g) for g in np.floor(box * (1 - 1e-5) / cutoff))
    idx, err = b.build(jnp.asarray(pos), jnp.asarray(box))
    assert int(err) == 0
    mask = np.ones(len(pos), bool)
    assert NB.list_pairs(idx, mask) == NB.brute_force_pairs(pos, box[0], cutoff, mask)


def test_own_cell_grid_flags_its_overflows():
    pos, box, d = _wide_packing()
    b = NB.NeighborBuilder(1.2 * d, box[None], pos[None], capacity=3)
    _, err = b.build(jnp.asarray(pos), jnp.asarray(box))
    assert int(err) & int(partition.PEC.NEIGHBOR_LIST_OVERFLOW)
    # All disks into one cell's worth of space: the cell table overflows.
    crowd = np.asarray(pos).copy()
    crowd[:40] = crowd[0] + np.random.default_rng(2).uniform(0, 1e-3, (40, 2))
    _, err = b.build(jnp.asarray(crowd), jnp.asarray(box))
    assert int(err) & int(partition.PEC.CELL_LIST_OVERFLOW)
    grown = b.grown(int(err))
    assert grown.template.cell_list_capacity > b.template.cell_list_capacity


def test_until_it_fits_grows_only_a_finite_overflow():
    """The one grow-and-retry loop: grows while the code is a growable
    overflow and the results are finite, hands anything else back, and
    gives up after MAX_REALLOCATIONS growths."""
    from jaxgran.model.neighbors import GROWABLE, MAX_REALLOCATIONS, until_it_fits
    over = int(partition.PEC.NEIGHBOR_LIST_OVERFLOW)
    grown = []
    codes = iter([over, over, 0])
    out, code = until_it_fits(lambda: ("ok", next(codes), True), grown.append, RuntimeError)
    assert (out, code, grown) == ("ok", 0, [over, over])
    # An overflow beside NaN is an explosion: handed back, not grown.
    grown.clear()
    assert until_it_fits(lambda: (1, over, False), grown.append, RuntimeError) == (1, over)
    assert grown == []
    # A code no capacity cures is handed back too.
    cell = int(partition.PEC.CELL_SIZE_TOO_SMALL)
    assert not cell & GROWABLE
    assert until_it_fits(lambda: (1, cell, True), grown.append, RuntimeError) == (1, cell)
    with pytest.raises(RuntimeError, match="gave up"):
        until_it_fits(lambda: (1, over, True), grown.append, lambda c: RuntimeError("gave up"))
    assert len(grown) == MAX_REALLOCATIONS


def test_boxes_of_other_heights_share_one_function_and_interchangeable_programs():
    """Two packings of one cell differ in their box's height (the cover's):
    their builders share the jax-md function and the program key, and the
    first's build, given the second's positions and box, gives the second's
    own list, complete against brute force (so a settle or a candidate's
    members reuse the compiled programs instead of tracing their own). A
    narrower box (another cell size) keys another program."""
    pos, _, d = _lattice()
    rc = 1.3 * d
    pos2 = pos + np.random.default_rng(1).uniform(-1e-3, 1e-3, pos.shape)
    box_a, box_b = np.array([1.0, 1.2]), np.array([1.0, 1.35])
    a = NB.NeighborBuilder(rc, box_a[None], pos[None])
    b = NB.NeighborBuilder(rc, box_b[None], pos2[None])
    assert a.fn is b.fn and a.program_key() == b.program_key()
    ia, ea = jax.jit(a.build)(jnp.asarray(pos2), jnp.asarray(box_b))
    ib, eb = jax.jit(b.build)(jnp.asarray(pos2), jnp.asarray(box_b))
    assert int(ea) == int(eb) == 0 and np.array_equal(np.asarray(ia), np.asarray(ib))
    mask = np.ones(len(pos), bool)
    assert NB.brute_force_pairs(pos2, 1.0, rc * (1 - 1e-9), mask) <= NB.list_pairs(ia, mask)
    c = NB.NeighborBuilder(rc, np.array([[0.9, 1.2]]), pos[None] * [0.9, 1.0])
    assert c.program_key() != a.program_key()
    # Made with a NaN box: a call that forgets box= finds no pair.
    frac = NB.fractional(jnp.asarray(pos), jnp.asarray(box_a))
    assert not np.any(np.asarray(a.fn.allocate(frac).idx) < len(pos))
