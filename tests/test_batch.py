"""Batches: neighbour-list completeness, vmap == separate runs, gradients.

One mixed batch of two boxes (the "small" preset and a smaller variant with
other L, h and N), float64, sheared at 8 mm/s. Every compiled shape is
shared through module-scoped fixtures: the batch advance, the two single
systems, and the gradient functions.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran
import jaxgran.engine.system as S
from jaxgran.model import neighbors as NB
from jaxgran.engine.runner import Runner
from jaxgran.model.step import make_step
from jaxgran.engine import packing

V = 0.8                      # cm/s (8 mm/s)
BASE = [("dtype", "float64"), ("cover_velocity", V)]
VARIANT = [("N", 160), ("L", 0.32), ("h", 0.03)]
CHUNK = 10                   # records per chunk (one compilation per system)
N_CHUNKS = 2                 # 2 x 10 records x 20 steps = 400 steps
GRAD_RECORDS = 5             # 100 steps


def _specs():
    return [S.make_spec("small", BASE), S.make_spec("small", BASE + VARIANT)]


def _member(state, b):
    return jax.tree_util.tree_map(lambda x: np.asarray(x[b]), state)


def _cat(parts, axis):
    return {k: np.concatenate([p[k] for p in parts], axis=axis) for k in parts[0]}


@pytest.fixture(scope="module")
def batch():
    specs = _specs()
    system = packing.build_from_specs(specs, [0, 0])
    assert system.batched and system.size == 2
    state0 = system.state
    runner = Runner(system, verbose=False)
    sig = _cat([runner.chunk(CHUNK) for _ in range(N_CHUNKS)], axis=1)
    return dict(system=system, specs=specs, state0=state0, state1=system.state, sig=sig)


@pytest.fixture(scope="module")
def singles(batch):
    out = []
    for sp in batch["specs"]:
        system = packing.build_from_specs([sp], [0], batched=False)
        assert not system.batched
        runner = Runner(system, verbose=False)
        sig = _cat([runner.chunk(CHUNK) for _ in range(N_CHUNKS)], axis=0)
        out.append(dict(system=system, sig=sig))
    return out


# ---------------------------------------------------------------------------
# Neighbour list completeness
# ---------------------------------------------------------------------------

def _check_complete(st, pos, spec, cutoff, n, pairs_per_disk=4, built_at_pos=True):
    """The list of one member holds every pair within the cutoff of ``pos``
    (and there are more than ``pairs_per_disk`` N of them); if it was
    built at ``pos``, no other pair but at the cutoff's boundary."""
    N = spec["N"]
    idx = np.asarray(st.nbr_idx)
    mask = np.asarray(st.mask)
    assert mask.sum() == N and mask[:N].all()
    assert int(st.nbr_error) == 0
    # Real disks list real partners only (padded slots never appear), never
    # themselves, never twice.
    real_rows = idx[:N]
    assert np.all((real_rows < N) | (real_rows == n))
    assert not np.any(real_rows == np.arange(N)[:, None])
    for row in real_rows:
        filled = row[row < n]
        assert len(np.unique(filled)) == len(filled)
    listed = NB.list_pairs(idx, mask)
    brute = NB.brute_force_pairs(pos, spec["L"], cutoff * (1.0 - 1e-9), mask)
    assert len(brute) > pairs_per_disk * N     # a dense packing, not a vacuous check
    missing = brute - listed
    assert not missing, f"{len(missing)} pairs within the cutoff are missing, e.g. {sorted(missing)[:5]}"
    # The list is symmetric (each pair is evaluated from both sides).
    assert listed == {(j, i) for i, j in listed}
    if not built_at_pos:
        return
    # Extra pairs are allowed only at the cutoff boundary.
    p = np.asarray(pos, np.float64)
    for i, j in listed - brute:
        dx = p[j, 0] - p[i, 0]
        dx -= spec["L"] * np.round(dx / spec["L"])
        r = np.hypot(dx, p[j, 1] - p[i, 1])
        assert r <= cutoff * (1.0 + 1e-6), (i, j, r, cutoff)


def test_neighbour_list_complete_at_allocation(batch):
    system = batch["system"]
    for b, sp in enumerate(batch["specs"]):
        st = _member(batch["state0"], b)
        np.testing.assert_array_equal(st.pos_ref, st.pos)
        _check_complete(st, st.pos, sp, system.builder.cutoff, system.config.n)


def test_neighbour_list_complete_after_advance(batch):
    """chunk() ends on a skin check, not a rebuild: the list belongs to pos_ref,
    and at the current positions it holds every pair the path bound says it
    must (within the cutoff less twice the largest path since the rebuild)."""
    system = batch["system"]
    for b, sp in enumerate(batch["specs"]):
        st = _member(batch["state1"], b)
        st0 = _member(batch["state0"], b)
        N = sp["N"]
        assert int(st.step) == N_CHUNKS * CHUNK * sp["record_every"]
        moved = np.max(np.abs(st.pos[:N] - st0.pos[:N]))
        assert moved > 1e-3 * sp["d"]
        if system.config.rebuild_on_demand:
            # Rebuilt whenever the path bound came near skin/2 (the last
            # step may have crossed the trigger: one step's path more).
            assert float(st.path) < 1.1 * NB.REBUILD_AT * 0.5 * sp["skin"]
        else:
            # The list was rebuilt since the allocation, at the fixed cadence.
            assert np.max(np.abs(st.pos_ref[:N] - st0.pos[:N])) > 0
        assert float(st.disp_ratio) <= 1.0
        _check_complete(st, st.pos_ref, sp, system.builder.cutoff, system.config.n)
        _check_complete(st, st.pos, sp, system.builder.cutoff - 2.0 * float(st.path),
                        system.config.n, pairs_per_disk=2, built_at_pos=False)


def test_neighbour_list_complete_after_rebuild(batch):
    system = batch["system"]
    stages = make_step(system.config, system.builder)
    rebuilt = jax.jit(jax.vmap(stages.rebuild))(system.params, batch["state1"])
    for b, sp in enumerate(batch["specs"]):
        st = _member(rebuilt, b)
        np.testing.assert_array_equal(st.pos_ref, st.pos)
        _check_complete(st, st.pos, sp, system.builder.cutoff, system.config.n)


def test_padded_slots_inert(batch):
    """The smaller member's padded slots do not move and have no partners."""
    n = batch["system"].config.n
    N = batch["specs"][1]["N"]
    assert n == batch["specs"][0]["N"] > N
    st0, st1 = _member(batch["state0"], 1), _member(batch["state1"], 1)
    np.testing.assert_array_equal(st1.pos[N:], st0.pos[N:])
    assert np.all(st1.vel[N:] == 0)
    assert not st1.mask[N:].any()
    for st in (st0, st1):
        assert not np.any((st.nbr_idx[:N] >= N) & (st.nbr_idx[:N] < n))
        assert np.all(st.force[N:] == 0)


# ---------------------------------------------------------------------------
# vmap == separate runs
# ---------------------------------------------------------------------------

def test_vmap_equals_separate_runs(batch, singles):
    sig = batch["sig"]
    for b, (sp, single) in enumerate(zip(batch["specs"], singles)):
        one = single["sig"]
        assert one["cover_force_x"].shape == (N_CHUNKS * CHUNK,)
        np.testing.assert_array_equal(sig["time"][b], one["time"])
        np.testing.assert_array_equal(sig["cover_x"][b], one["cover_x"])
        for k in ("cover_force_x", "cover_force_y", "cover_height", "kinetic_energy"):
            ref = one[k]
            scale = np.max(np.abs(ref))
            assert scale > 0, k
            np.testing.assert_allclose(sig[k][b], ref, rtol=1e-9, atol=1e-9 * scale,
                                       err_msg=f"{k} of member {b}")
        N = sp["N"]
        st = _member(batch["state1"], b)
        s1 = single["system"].state
        np.testing.assert_allclose(st.pos[:N], np.asarray(s1.pos), rtol=0, atol=1e-9 * sp["d"])
        vscale = np.max(np.abs(np.asarray(s1.vel)))
        np.testing.assert_allclose(st.vel[:N], np.asarray(s1.vel), rtol=0, atol=1e-9 * vscale)
        np.testing.assert_allclose(float(st.cover_y), float(s1.cover_y), rtol=1e-12)
    # The two members are different systems (not a copy of one another).
    assert not np.allclose(sig["cover_force_x"][0], sig["cover_force_x"][1], rtol=1e-3)


# ---------------------------------------------------------------------------
# Gradients
# ---------------------------------------------------------------------------

def _fd(f, v0, name, rel=1e-6):
    h = rel * v0[name]
    vp, vm = dict(v0), dict(v0)
    vp[name] += h
    vm[name] -= h
    return (float(f(vp)) - float(f(vm))) / (2.0 * h)


@pytest.fixture(scope="module")
def grad_system():
    return packing.build_from_specs([_specs()[0]], [0], batched=False)


@pytest.fixture(scope="module")
def grads(grad_system):
    p = grad_system.params
    v0 = {"K": float(p.K), "gamma": float(p.gamma)}
    out = dict(v0=v0)
    for remat in (True, False):
        f = jaxgran.window_mean_fn(grad_system, GRAD_RECORDS, remat=remat)
        g = jax.jit(jax.grad(f))(v0)
        out[remat] = dict(f=jax.jit(f), g={k: float(v) for k, v in g.items()})
    return out


def test_grad_matches_finite_differences(grads):
    v0 = grads["v0"]
    f, g = grads[True]["f"], grads[True]["g"]
    assert np.isfinite(float(f(v0)))
    for name in ("K", "gamma"):
        fd = _fd(f, v0, name)
        assert g[name] != 0 and np.isfinite(g[name])
        assert abs(g[name] - fd) <= 1e-4 * abs(fd), (name, g[name], fd)


def test_grad_remat_agrees(grads):
    v0 = grads["v0"]
    assert float(grads[True]["f"](v0)) == pytest.approx(float(grads[False]["f"](v0)), rel=1e-12)
    for name in ("K", "gamma"):
        assert grads[False]["g"][name] == pytest.approx(grads[True]["g"][name], rel=1e-10)


def test_grad_batched_jit(batch):
    """vmap + grad + jit compose; the batched gradient matches finite differences."""
    system = packing.build_from_specs(batch["specs"], [0, 0])
    p = system.params
    v0 = {"K": float(p.K[0]), "gamma": float(p.gamma[0])}
    f = jaxgran.window_mean_fn(system, GRAD_RECORDS, remat=True)
    g = jax.jit(jax.grad(f))(v0)
    fj = jax.jit(f)
    for name in ("K", "gamma"):
        gv = float(g[name])
        assert np.isfinite(gv) and gv != 0
        fd = _fd(fj, v0, name)
        assert abs(gv - fd) <= 1e-4 * abs(fd), (name, gv, fd)
