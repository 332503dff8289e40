"""Per-contact state (tangential elongation, bond flag) across neighbour-list
rebuilds: it must follow the partner, never the slot."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran.engine.system as S
from jaxgran.model import neighbors
from jaxgran.model.advance import Differentiable, make_advance


def _by_partner(idx, values, n):
    """{(i, j): value} over the filled slots of a neighbour list."""
    idx, values = np.asarray(idx), np.asarray(values)
    out = {}
    for i in range(idx.shape[0]):
        for k in range(idx.shape[1]):
            j = int(idx[i, k])
            if j < n:
                assert (i, j) not in out, "partner listed twice"
                out[(i, j)] = values[i, k]
    return out


# ---------------------------------------------------------------------------
# (a) remap on synthetic lists
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("m_old,m_new", [(6, 6), (6, 9), (8, 5)])
def test_remap_follows_partners(m_old, m_new):
    rng = np.random.default_rng(m_old * 10 + m_new)
    n = 12
    idx_old = np.full((n, m_old), n)
    idx_new = np.full((n, m_new), n)
    for i in range(n):
        others = rng.permutation([j for j in range(n) if j != i])
        k_old = rng.integers(1, m_old + 1)
        old = others[:k_old]
        # keep a random subset, drop the rest, add new partners, shuffle
        keep = old[rng.uniform(size=k_old) < 0.7]
        fresh = others[k_old:k_old + rng.integers(0, 3)]
        new = rng.permutation(np.concatenate([keep, fresh]))[:m_new]
        # empty slots interleaved at random positions
        slots_o = rng.permutation(m_old)[:k_old]
        idx_old[i, slots_o] = old
        slots_n = rng.permutation(m_new)[:len(new)]
        idx_new[i, slots_n] = new
    vals = rng.normal(size=(n, m_old))
    vals[idx_old == n] = 99.0                 # junk in empty slots must not leak
    flags = rng.uniform(size=(n, m_old)) < 0.5
    flags[idx_old == n] = True
    out_v = np.asarray(neighbors.remap(jnp.asarray(vals), jnp.asarray(idx_old),
                                       jnp.asarray(idx_new), n))
    out_f = np.asarray(neighbors.remap(jnp.asarray(flags), jnp.asarray(idx_old),
                                       jnp.asarray(idx_new), n))
    assert out_v.shape == (n, m_new) and out_f.dtype == np.bool_
    old_v = _by_partner(idx_old, vals, n)
    old_f = _by_partner(idx_old, flags, n)
    n_kept = n_fresh = 0
    for i in range(n):
        for k in range(m_new):
            j = int(idx_new[i, k])
            if j == n:
                assert out_v[i, k] == 0.0 and not out_f[i, k]
            elif (i, j) in old_v:
                assert out_v[i, k] == old_v[(i, j)]            # bit-exact
                assert out_f[i, k] == old_f[(i, j)]
                n_kept += 1
            else:
                assert out_v[i, k] == 0.0 and not out_f[i, k]
                n_fresh += 1
    assert n_kept > 10 and n_fresh > 0


# ---------------------------------------------------------------------------
# A small dense cohesive frictional packing
# ---------------------------------------------------------------------------

def _packing(rows=4, per_row=8, spacing=0.995):
    d = 0.02
    a = spacing * d
    pts = []
    for r in range(rows):
        for k in range(per_row):
            pts.append((0.2 + (k - per_row / 2 + 0.5 * (r % 2)) * a,
                        0.5 * d * spacing + r * a * math.sqrt(3) / 2))
    return np.array(pts)


def _dense_system(rebuild_every=10, cell_list=1):
    pos = _packing()
    ov = [("dtype", "float64"), ("N", len(pos)), ("h", 1e-6), ("rotation", 1),
          ("rebuild_every", rebuild_every), ("record_every", 10), ("cell_list", cell_list),
          ("K", 41.4 * 3.0e4 / 10)]       # bonds weak enough to break at 10 cm/s
    spec = S.make_spec("small", ov, allow_sparse=True)
    sysm = S.assemble([spec], [0], [dict(pos=pos, cover_y=0.3)], batched=False)
    rng = np.random.default_rng(3)
    vel = rng.normal(size=pos.shape) * 10.0              # cm/s: contacts slide, bonds break
    om = rng.normal(size=len(pos)) * 10.0 / (0.5 * spec["d"])
    st = sysm.state.set(vel=jnp.asarray(vel), omega=jnp.asarray(om))
    return sysm, st


N_REC = 30                                               # 300 steps


def _trajectory(rebuild_every):
    sysm, st = _dense_system(rebuild_every)
    adv, stages = make_advance(sysm.config, sysm.builder)
    st = jax.jit(stages.initial_forces)(sysm.params, st)
    s, obs = jax.jit(lambda p, s: adv(p, s, N_REC))(sysm.params, st)
    assert int(s.nbr_error) == 0 and float(s.disp_ratio) < 1.0
    return sysm, stages, s, {k: np.asarray(v) for k, v in obs.items()}


@pytest.fixture(scope="module")
def dense():
    """The packing after 300 steps with the default cadence (rebuild_every=10)."""
    return _trajectory(10)


def test_dense_state_is_not_trivial(dense):
    sysm, stages, s, _ = dense
    n = sysm.config.n
    hist = _by_partner(s.nbr_idx, s.hist, n)
    bond = _by_partner(s.nbr_idx, s.bond, n)
    in_contact = sum(1 for v in hist.values() if v != 0.0)
    assert in_contact > 20
    assert sum(bond.values()) > 20
    # some bonds are alive between disks that no longer touch
    pos = np.asarray(s.pos)
    sep = [k for k, b in bond.items() if b and
           np.hypot(*(pos[k[1]] - pos[k[0]] - [0.4 * round((pos[k[1], 0] - pos[k[0], 0]) / 0.4), 0]))
           > 0.02]
    assert len(sep) > 0


# ---------------------------------------------------------------------------
# (b) a rebuild that reorders the slots keeps the per-contact state
# ---------------------------------------------------------------------------

def test_rebuild_after_slot_shuffle_keeps_history(dense):
    sysm, stages, s, _ = dense
    n, m = s.nbr_idx.shape
    rng = np.random.default_rng(7)
    perm = np.stack([rng.permutation(m) for _ in range(n)])
    take = lambda a: jnp.asarray(np.take_along_axis(np.asarray(a), perm, axis=1))
    shuffled = s.set(nbr_idx=take(s.nbr_idx), hist=take(s.hist), bond=take(s.bond))
    assert not np.array_equal(np.asarray(shuffled.nbr_idx), np.asarray(s.nbr_idx))
    rebuilt = jax.jit(stages.rebuild)(sysm.params, shuffled)
    assert int(rebuilt.nbr_error) == 0
    # the rebuilt list is in the builder's order, not the shuffled one
    assert not np.array_equal(np.asarray(rebuilt.nbr_idx), np.asarray(shuffled.nbr_idx))
    # ... holds every pair within the cutoff ...
    pairs = neighbors.brute_force_pairs(s.pos, sysm.spec["L"], sysm.builder.cutoff, s.mask)
    assert pairs <= neighbors.list_pairs(rebuilt.nbr_idx, s.mask)
    # ... and every persisting pair kept its elongation and bond, bit for bit
    for key in ("hist", "bond"):
        before = _by_partner(s.nbr_idx, getattr(s, key), n)
        after = _by_partner(rebuilt.nbr_idx, getattr(rebuilt, key), n)
        for pair, v in before.items():
            if pair in after:
                assert after[pair] == v, (key, pair)
            else:
                assert not v, (key, pair)        # only inactive pairs may drop out
    # the next step is the same physics from either list (up to summation order)
    step = jax.jit(stages.step)
    a, _ = step(sysm.params, s)
    b, _ = step(sysm.params, rebuilt)
    for key in ("pos", "vel", "omega", "force", "torque"):
        np.testing.assert_allclose(np.asarray(b.__getattribute__(key)),
                                   np.asarray(a.__getattribute__(key)), rtol=1e-12,
                                   atol=1e-12 * float(jnp.max(jnp.abs(getattr(a, key)))))


def test_rebuild_after_motion_keeps_history(dense):
    """Carry on with the default cadence (10 steps, rebuild) and check every
    rebuild: persisting contacts keep their (advanced) state, pairs that left
    the list had none, new pairs start empty; some rebuilds move partners to
    other slots, contacts with history among them."""
    sysm, stages, s, _ = dense
    n = sysm.config.n
    step = jax.jit(stages.step)
    rebuild = jax.jit(stages.rebuild)
    moved_with_history = 0
    for _ in range(20):
        for _ in range(sysm.config.rebuild_every):
            s, _o = step(sysm.params, s)
        r = rebuild(sysm.params, s)
        assert int(r.nbr_error) == 0
        for key in ("hist", "bond"):
            before = _by_partner(s.nbr_idx, getattr(s, key), n)
            after = _by_partner(r.nbr_idx, getattr(r, key), n)
            for pair, v in before.items():
                if pair in after:
                    assert after[pair] == v
                else:
                    assert not v
            for pair, v in after.items():
                if pair not in before:
                    assert not v                     # new pairs start empty
        old_slot, new_slot = _slot_of(s.nbr_idx, n), _slot_of(r.nbr_idx, n)
        h = _by_partner(s.nbr_idx, s.hist, n)
        moved_with_history += sum(1 for p in old_slot if p in new_slot
                                  and new_slot[p] != old_slot[p] and h[p] != 0.0)
        s = r
    print("contacts with history that changed slot at a rebuild:", moved_with_history)
    assert moved_with_history > 0


def _slot_of(idx, n):
    idx = np.asarray(idx)
    return {(i, int(j)): k for i in range(idx.shape[0]) for k, j in enumerate(idx[i]) if j < n}


# ---------------------------------------------------------------------------
# (c) rebuild cadence does not change the trajectory
# ---------------------------------------------------------------------------

def test_trajectory_independent_of_rebuild_cadence(dense):
    """300 steps rebuilding every step equal 300 steps rebuilding every 10 (the
    list then holds different sets of pairs in between, and the slots move)."""
    out = {rb: (t[0], t[2], t[3]) for rb, t in ((1, _trajectory(1)), (10, dense))}
    (sys1, s1, o1), (sys10, s10, o10) = out[1], out[10]
    n = sys1.config.n
    d = sys1.spec["d"]
    print(f"rebuild_every 1 vs 10: max |dpos| = {np.max(np.abs(np.asarray(s1.pos - s10.pos))) / d:.2e} d, "
          f"max |dvel| = {np.max(np.abs(np.asarray(s1.vel - s10.vel))):.2e} cm/s; "
          f"contacts {o1['n_contacts'].min():.0f}..{o1['n_contacts'].max():.0f}, "
          f"bonds {o1['n_bonds'].min():.0f}..{o1['n_bonds'].max():.0f}; "
          f"slot orders differ at the end: {not np.array_equal(np.asarray(s1.nbr_idx), np.asarray(s10.nbr_idx))}")
    np.testing.assert_allclose(np.asarray(s1.pos), np.asarray(s10.pos), rtol=0, atol=1e-10 * d)
    vscale = float(np.max(np.abs(np.asarray(s1.vel))))
    np.testing.assert_allclose(np.asarray(s1.vel), np.asarray(s10.vel), rtol=0, atol=1e-10 * vscale)
    wscale = float(np.max(np.abs(np.asarray(s1.omega))))
    np.testing.assert_allclose(np.asarray(s1.omega), np.asarray(s10.omega), rtol=0,
                               atol=1e-10 * wscale)
    # per-contact state, by partner
    h1, h10 = _by_partner(s1.nbr_idx, s1.hist, n), _by_partner(s10.nbr_idx, s10.hist, n)
    b1, b10 = _by_partner(s1.nbr_idx, s1.bond, n), _by_partner(s10.nbr_idx, s10.bond, n)
    hscale = max(abs(v) for v in h1.values())
    assert hscale > 0
    for pair in set(h1) | set(h10):
        assert abs(h1.get(pair, 0.0) - h10.get(pair, 0.0)) <= 1e-10 * hscale, pair
        assert bool(b1.get(pair, False)) == bool(b10.get(pair, False)), pair
    np.testing.assert_allclose(np.asarray(s1.wall_hist), np.asarray(s10.wall_hist), rtol=0,
                               atol=1e-10 * float(np.max(np.abs(np.asarray(s1.wall_hist)))))
    for key in ("kinetic_energy", "potential_energy", "n_contacts", "n_bonds"):
        np.testing.assert_allclose(o1[key], o10[key], rtol=1e-10)
    # the runs are not trivially identical: contacts came and went, bonds broke
    assert np.ptp(o1["n_contacts"]) > 0 and np.ptp(o1["n_bonds"]) > 0


def test_rebuilds_on_demand(dense):
    """Rebuilding when the path bound reaches REBUILD_AT of skin/2 (the CPU's
    automatic policy) gives the trajectory of a fixed cadence to rounding, it
    does rebuild (the disks move fast here), the path bound stays below the
    trigger plus one step, and a run cut in two chunks equals the
    uninterrupted one bit for bit (the wall candidates listed again at the
    cut change nothing)."""
    import dataclasses
    sysm, st = _dense_system(0)
    cfg = dataclasses.replace(sysm.config, rebuild_on_demand=True)
    adv, stages = make_advance(cfg, sysm.builder)
    st = jax.jit(stages.initial_forces)(sysm.params, st)
    run = jax.jit(adv, static_argnums=2)
    s, obs = run(sysm.params, st, N_REC)
    _, _, s10, o10 = dense
    d = sysm.spec["d"]
    assert int(s.nbr_error) == 0 and float(s.disp_ratio) < 1.0
    np.testing.assert_allclose(np.asarray(s.pos), np.asarray(s10.pos), rtol=0, atol=1e-10 * d)
    vscale = float(np.max(np.abs(np.asarray(s10.vel))))
    np.testing.assert_allclose(np.asarray(s.vel), np.asarray(s10.vel), rtol=0, atol=1e-10 * vscale)
    for key in ("kinetic_energy", "n_contacts", "n_bonds"):
        np.testing.assert_allclose(np.asarray(obs[key]), o10[key], rtol=1e-10)
    # It rebuilt: the list belongs to later positions than the start's.
    assert np.max(np.abs(np.asarray(s.pos_ref - st.pos))) > 0.05 * d
    trigger = neighbors.REBUILD_AT * 0.5 * sysm.spec["skin"]
    assert float(s.path) < trigger                       # it looks ahead a step
    # Two chunks of 15 records equal one of 30.
    a, oa = run(sysm.params, st, N_REC // 2)
    b, ob = run(sysm.params, a, N_REC // 2)
    for f in ("pos", "vel", "omega", "hist", "bond", "wall_hist", "nbr_idx", "path"):
        np.testing.assert_array_equal(np.asarray(getattr(b, f)), np.asarray(getattr(s, f)))
    np.testing.assert_array_equal(np.concatenate([oa["cover_force_x"], ob["cover_force_x"]]),
                                  np.asarray(obs["cover_force_x"]))


def test_on_demand_rebuild_checks_the_skin_first():
    """A path past skin/2 when a rebuild falls due is flagged (disp_ratio >
    1) before the rebuild resets it: the on-demand policy checks, it does not
    trust. And it looks ahead: a disk about to move 0.3 of the trigger in
    one step, with the path at 0.85 of it, is rebuilt for before that step
    (a trigger on the path alone would let the path reach 1.15 of the
    trigger, past skin/2, a violation; a heavier cover falling while
    settling did)."""
    import dataclasses
    sysm, st = _dense_system(0)
    cfg = dataclasses.replace(sysm.config, rebuild_on_demand=True)
    adv, stages = make_advance(cfg, sysm.builder)
    st = jax.jit(stages.initial_forces)(sysm.params, st)
    run = jax.jit(adv, static_argnums=2)
    s, _ = run(sysm.params, st.set(path=jnp.asarray(sysm.spec["skin"], st.path.dtype)), 1)
    assert float(s.disp_ratio) >= 2.0 - 1e-9             # 2 x skin/2 moved: flagged
    assert float(s.path) < float(sysm.spec["skin"])       # and it did rebuild
    trigger = neighbors.REBUILD_AT * 0.5 * sysm.spec["skin"]
    fast = st.vel.at[0].set(jnp.asarray([0.3 * trigger / sysm.spec["dt"], 0.0], st.vel.dtype))
    ahead = st.set(path=jnp.asarray(0.85 * trigger, st.path.dtype), vel=fast)
    assert float(ahead.path + stages.look_ahead(sysm.params, ahead)[1]) > trigger
    s, _ = run(sysm.params, ahead, 1)
    assert float(s.disp_ratio) < 1.0 and float(s.path) < trigger


def test_on_demand_while_loops_equal_the_differentiable_scan():
    """The forward form of on-demand records (while loops that carry the
    lists, make_advance's default policy Forward) takes the same steps with
    the same lists as the differentiable form (Differentiable: a scan with a
    conditional rebuild per step):
    the same lists (bit-equal), and the trajectory, the positions of the
    last rebuild and the signals to rounding, float64; a chunk that runs only
    its first records (n_active) stops where the full one passed and gives
    zeros after."""
    import dataclasses
    sysm, st = _dense_system(0)
    cfg = dataclasses.replace(sysm.config, rebuild_on_demand=True)
    fwd, stages = make_advance(cfg, sysm.builder)
    rev, _ = make_advance(cfg, sysm.builder, Differentiable(remat=False))
    st = jax.jit(stages.initial_forces)(sysm.params, st)
    run_f = jax.jit(lambda p, s, k: fwd(p, s, N_REC, k))
    run_r = jax.jit(lambda p, s: rev(p, s, N_REC))
    sf, of = run_f(sysm.params, st, N_REC)
    sr, orr = run_r(sysm.params, st)
    assert np.max(np.abs(np.asarray(sr.pos_ref - st.pos))) > 0     # it rebuilt
    for f in ("nbr_idx", "bond", "step"):
        np.testing.assert_array_equal(np.asarray(getattr(sf, f)), np.asarray(getattr(sr, f)))
    d = sysm.spec["d"]
    for f in ("pos", "pos_ref"):              # pos_ref: the positions at the last rebuild
        np.testing.assert_allclose(np.asarray(getattr(sf, f)), np.asarray(getattr(sr, f)),
                                   rtol=0, atol=1e-12 * d)
    np.testing.assert_allclose(np.asarray(sf.path), np.asarray(sr.path), rtol=1e-12)
    for key in ("cover_force_x", "cover_force_y", "kinetic_energy", "potential_energy",
                "n_contacts", "n_bonds"):
        np.testing.assert_allclose(np.asarray(of[key]), np.asarray(orr[key]), rtol=1e-9,
                                   atol=1e-12 * float(np.max(np.abs(np.asarray(orr[key])))))
    # Only the first 11 records, then the other 19 from there: the same
    # records and the same final state as the uninterrupted run, bit for
    # bit (one program for both lengths), and zeros after each chunk's end.
    k = 11
    sa, oa = run_f(sysm.params, st, k)
    sb, ob = run_f(sysm.params, sa, N_REC - k)
    assert int(sa.step) == int(st.step) + k * cfg.record_every
    for f in ("pos", "vel", "omega", "hist", "bond", "wall_hist", "nbr_idx", "path"):
        np.testing.assert_array_equal(np.asarray(getattr(sb, f)), np.asarray(getattr(sf, f)))
    for key in ("cover_force_x", "kinetic_energy", "n_bonds"):
        got = np.concatenate([np.asarray(oa[key])[:k], np.asarray(ob[key])[:N_REC - k]])
        np.testing.assert_array_equal(got, np.asarray(of[key]))
        assert not np.any(np.asarray(oa[key])[k:]) and not np.any(np.asarray(ob[key])[N_REC - k:])


def test_observe_equals_a_force_evaluation(dense):
    """A record's observables come from the overlaps and the state's bonds
    alone (step.observe): they equal the by-products of a full force
    evaluation at the same state (energy, contacts, bonds, largest overlap),
    after a run in which contacts came and went and bonds broke."""
    sysm, stages, s, _ = dense
    p = sysm.params
    s2, lists = jax.jit(stages.contact_lists)(p, s)
    got = jax.jit(stages.observe)(p, s2, lists)
    _, aux = jax.jit(lambda p, s, l: stages.forces(p, s, s.vel, s.omega, s.cover_x,
                                                   lists=l))(p, s2, lists)
    assert float(aux["n_bonds"]) > 0 and float(aux["n_contacts"]) > 0
    assert float(got["n_bonds"]) == float(aux["n_bonds"])
    assert float(got["n_contacts"]) == float(aux["n_contacts"])
    assert float(got["max_overlap"]) == pytest.approx(float(aux["max_overlap"]), rel=1e-12)
    grav = float(p.gravity) * (float(jnp.sum(jnp.where(s2.mask, s2.mass * s2.pos[:, 1], 0.0)))
                               + float(p.cover_mass) * float(s2.cover_y))
    assert float(aux["pe"]) > 0
    assert float(got["potential_energy"]) - grav == pytest.approx(float(aux["pe"]), rel=1e-9)
