"""Trajectories: the steps of ``jaxgran.model.step`` strung into records,
with the neighbour-list rebuilds between them.

``make_advance(config, builder, policy)`` returns ``advance(params, state,
n_records, n_active=None) -> (state, signals)`` and the step's
:class:`~jaxgran.model.step.Stages`. The policy says how the steps are
laid out for the transformation that will be applied, as diffrax's
``adjoint=`` does; it never changes which steps are taken, nor with which
lists, so every policy gives the same trajectory, to rounding
(tests/test_history_remap.py):

* :class:`Forward` (the default): for runs and ``jax.jacfwd``. With
  on-demand rebuilds (``Config.rebuild_on_demand``) each record's steps
  run as while loops that rebuild between them;
* :class:`Differentiable`: a form ``jax.grad`` can go through: with
  on-demand rebuilds a ``lax.scan`` of steps with a conditional rebuild in
  each, and with ``remat`` every rebuild block (on demand: every record)
  wrapped in ``jax.checkpoint``, so the backward pass keeps one block's
  residuals at a time.

A fixed cadence (every ``rebuild_every`` steps) has one form for both
(scans of rebuild blocks), checkpointed where ``remat`` asks for it. Which
of the four code paths runs is decided when ``make_advance`` is called, by
the policy and the config.

:func:`records_multiple` is the multiple of records that ``n_records``
must be (a property of the config alone).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Union

import jax
import jax.numpy as jnp

from jaxgran.model.neighbors import REBUILD_AT
from jaxgran.model.params import Config
from jaxgran.model.step import Stages, make_step, obs_names


@dataclasses.dataclass(frozen=True)
class Forward:
    """The advance of runs (and of ``jax.jacfwd``): on-demand rebuilds as
    while loops that carry the contact lists in place and rebuild between
    the loops, with no rebuild conditional (carrying the lists through a
    conditional at every step cost 16 us a step of 83: paper-720 on one
    core, docs/performance.md 4.5); a fixed cadence as scans of rebuild
    blocks. ``jax.grad`` cannot go through the while loops."""


@dataclasses.dataclass(frozen=True)
class Differentiable:
    """An advance that ``jax.grad`` can go through: on-demand rebuilds as a
    ``lax.scan`` of steps with a conditional rebuild in each (the same
    steps with the same lists as :class:`Forward`'s loops, slower).

    ``remat``: wrap each rebuild block (on demand: each record) in
    ``jax.checkpoint``, so that the memory of the backward pass grows with
    the number of blocks instead of steps, at the cost of recomputing each
    block's steps once."""
    remat: bool = True


Policy = Union[Forward, Differentiable]


def records_multiple(cfg: Config) -> int:
    """The multiple of records that an advance of ``cfg`` runs (its
    ``n_records`` and ``n_active`` must be multiples of it): the records
    per rebuild block of a fixed cadence slower than the records
    (``rebuild_every // record_every``), else 1."""
    if not cfg.rebuild_on_demand and cfg.record_every <= cfg.rebuild_every:
        return cfg.rebuild_every // cfg.record_every
    return 1


def make_advance(cfg: Config, builder, policy: Policy = Forward()):
    """``(advance, stages)``: ``advance(params, state, n_records,
    n_active=None) -> (state, signals)`` (jit/vmap-able) and the
    :class:`~jaxgran.model.step.Stages` it is made of.

    Runs ``n_records * record_every`` steps. ``signals`` holds one entry per
    record: window means of the cover forces, instantaneous values of the
    rest (see OBS_MEAN, OBS_INST). ``n_records`` is static. ``n_active`` (a
    traced integer, a multiple of ``records_multiple(cfg)``; None: all)
    runs only the first ``n_active`` records: the state stops there and the
    signals after it are zeros, so one compiled length serves every shorter
    chunk of a run (the driver's tail chunks and frame cuts). In the scan
    forms a conditional per record skips them; it is not batched (every
    member runs the same count), so it stays a conditional under vmap. In
    the while loops of on-demand records a skipped record runs no step and
    its outputs are zeroed. The neighbour list is rebuilt

    * on demand (``cfg.rebuild_on_demand``): before a step after which the
      path bound ``state.path`` would reach ``REBUILD_AT`` of skin/2 (the
      coming drift is known from the half kick: a fast disk or a falling
      cover cannot overshoot the trigger in one step). The pairs'
      coefficients come from ``state.nbr_idx`` and the wall candidates from
      the positions of the last rebuild (``pos_ref``, ``cover_x_ref``,
      ``cover_y_ref``) at the start of each call, so a chunked run and an
      uninterrupted one take the same steps with the same lists, bit for
      bit;
    * or every ``rebuild_every`` steps, at step counts that are multiples of
      it (what a vmapped batch needs: under vmap a conditional runs both
      branches).

    Either way the skin bound is checked at every record or rebuild
    (``check_skin``: ``state.disp_ratio``).

    ``policy``: :class:`Forward` or :class:`Differentiable` (the module
    docstring); every policy takes the same steps with the same lists (the
    trajectory the same to rounding).
    """
    stages = make_step(cfg, builder)
    remat = isinstance(policy, Differentiable) and policy.remat
    if cfg.rebuild_on_demand:
        if isinstance(policy, Differentiable):
            return functools.partial(_on_demand_scan, stages, cfg, remat), stages
        return functools.partial(_on_demand_loops, stages, cfg), stages
    if cfg.record_every <= cfg.rebuild_every:
        return functools.partial(_records_per_block, stages, cfg, remat), stages
    return functools.partial(_blocks_per_record, stages, cfg, remat), stages


# -- pieces common to the paths ---------------------------------------------

def _gated(f, n_active, step_of):
    """A scan body ``(c, k) -> f(c)`` that leaves the carry as it is, with
    zero outputs, from index ``k = n_active`` on (a traced count; None:
    always ``f``). One compiled program then runs any shorter count.
    ``step_of(c)``: the carry's step count, which the zeros are made from
    (under shard_map they must vary over the devices as f's outputs do)."""
    if n_active is None:
        return lambda c, k: f(c)

    def skip(c, out):
        zero = step_of(c) * 0
        return c, jax.tree.map(lambda a: jnp.full(a.shape, zero, a.dtype), out)

    def body(c, k):
        out = jax.eval_shape(f, c)[1]
        return jax.lax.cond(k < n_active, f, lambda c: skip(c, out), c)
    return body


def _window_signals(st: Stages, p, s, lists, fx, fy):
    """The signals of a record that ends at ``s``: the means of the cover
    forces ``fx, fy [k]`` over its steps, the rest at ``s``.

    Only the cover forces are needed every step; the instantaneous
    observables are evaluated once, at the end of a window, from the
    overlaps there and the state's bonds (``observe``). Keeping the last
    step's force by-products instead was slower: XLA drops the by-products'
    reductions from the steps that discard them, and keeping them costs
    every step (a driver chunk 98-101 against 106-110 us per step, one
    core, benchmarks/profile_step.py, 2026-12-17; docs/performance.md 4.4).
    """
    out = st.observe(p, s, lists)
    out.update(cover_force_x=fx.mean(0), cover_force_y=fy.mean(0))
    return out


def _run_steps(st: Stages, p, s, k: int, lists):
    """``k`` steps with the lists of the last rebuild, and their record's
    signals."""
    def body(s, _):
        s, _ = st.integrate(p, s, lists)
        return s, (s.cover_fx, s.cover_fy)
    s, (fx, fy) = jax.lax.scan(body, s, None, length=k)
    return s, _window_signals(st, p, s, lists, fx, fy)


# -- on-demand rebuilds --------------------------------------------------------

def _due(cfg: Config, s, ahead):
    """A rebuild is due before the step whose drift ``ahead`` (``look_ahead``)
    would take the path bound to the trigger, REBUILD_AT of skin/2."""
    return s.path + ahead[1] >= REBUILD_AT * 0.5 * cfg.skin


def _renew(st: Stages, p, s):
    """Rebuild now: ``(state, lists)``; the skin bound is checked before
    the rebuild resets the path."""
    return st.contact_lists(p, st.rebuild(p, st.check_skin(p, s)))


def _on_demand_step(st: Stages, cfg: Config, p, c):
    """One step of carry ``c = (state, lists)``, after a rebuild if one is
    due (a conditional: what ``jax.grad`` can go through)."""
    s, lists = c
    ahead = st.look_ahead(p, s)
    s, lists = jax.lax.cond(_due(cfg, s, ahead), lambda s, _: _renew(st, p, s),
                            lambda s, lists: (s, lists), s, lists)
    s, _ = st.integrate(p, s, lists, ahead)
    return (s, lists), (s.cover_fx, s.cover_fy)


def _on_demand_record(st: Stages, cfg: Config, p, c):
    """One record of ``_on_demand_step``s, the skin bound checked at its end."""
    c, (fx, fy) = jax.lax.scan(lambda c, _: _on_demand_step(st, cfg, p, c), c, None,
                               length=cfg.record_every)
    s, lists = c
    return (st.check_skin(p, s), lists), _window_signals(st, p, s, lists, fx, fy)


def _on_demand_record_loops(st: Stages, cfg: Config, p, c, n_steps):
    """The first ``n_steps`` steps of a record (``record_every`` or 0) as
    while loops: segments, each a rebuild if one is due (then one step
    always, as in ``_on_demand_step``: a single drift past the trigger
    cannot stall the loop) and the steps up to the next rebuild due or the
    record's end. The rebuild's conditional is taken once a segment, not
    once a step, and the step is traced once: a form that traced it three
    times (the first segment, the forced step, the later segments) took
    twice as long to compile (docs/performance.md 9.6)."""
    rec = cfg.record_every
    s, lists = c
    # (Made from the state: under shard_map they must vary over the devices.)
    zeros = jnp.full((rec,), s.step * 0, s.cover_fx.dtype)

    def one(c):
        s, lists, ahead, k, fx, fy, _ = c
        s, _ = st.integrate(p, s, lists, ahead)
        return (s, lists, st.look_ahead(p, s), k + 1, fx.at[k].set(s.cover_fx),
                fy.at[k].set(s.cover_fy), False)

    def renew(c):
        return _renew(st, p, c[0]) + c[2:6] + (True,)

    def segment(c):
        c = jax.lax.cond(_due(cfg, c[0], c[2]), renew, lambda c: c, c)
        # c[6]: the step after a rebuild is taken whatever the trigger says.
        return jax.lax.while_loop(lambda c: (c[3] < n_steps) & (c[6] | ~_due(cfg, c[0], c[2])),
                                  one, c)

    c = (s, lists, st.look_ahead(p, s), 0, zeros, zeros, False)
    s, lists, _, _, fx, fy, _ = jax.lax.while_loop(lambda c: c[3] < n_steps, segment, c)
    # A record that runs no step leaves the state as it was.
    s = s.set(disp_ratio=jnp.where(n_steps > 0, st.check_skin(p, s).disp_ratio, s.disp_ratio))
    return (s, lists), _window_signals(st, p, s, lists, fx, fy)


def _on_demand_loops(st: Stages, cfg: Config, p, s, n_records: int, n_active=None):
    """On-demand rebuilds, :class:`Forward`: a scan of records, each record's
    steps as while loops (``_on_demand_record_loops``)."""
    c = st.contact_lists(p, s)

    def body(c, r):
        active = True if n_active is None else r < n_active
        c, out = _on_demand_record_loops(st, cfg, p, c, jnp.where(active, cfg.record_every, 0))
        return c, jax.tree.map(lambda a: jnp.where(active, a, jnp.zeros_like(a)), out)
    (s, _), obs = jax.lax.scan(body, c, jnp.arange(n_records))
    return s, obs


def _on_demand_scan(st: Stages, cfg: Config, remat: bool, p, s, n_records: int,
                    n_active=None):
    """On-demand rebuilds, :class:`Differentiable`: a scan of records, each a
    scan of steps with a conditional rebuild (``_on_demand_record``),
    checkpointed with ``remat``."""
    record = functools.partial(_on_demand_record, st, cfg)
    if remat:
        record = jax.checkpoint(record)
    c = st.contact_lists(p, s)
    (s, _), obs = jax.lax.scan(_gated(lambda c: record(p, c), n_active, lambda c: c[0].step),
                               c, jnp.arange(n_records))
    return s, obs


# -- a fixed cadence -------------------------------------------------------------

def _block_of_records(st: Stages, cfg: Config, p, s):
    """A rebuild, then the ``rebuild_every // record_every`` records up to
    the next one; the skin bound checked at the end."""
    s, lists = st.contact_lists(p, st.rebuild(p, s))

    def one(s, _):
        return _run_steps(st, p, s, cfg.record_every, lists)
    s, obs = jax.lax.scan(one, s, None, length=cfg.rebuild_every // cfg.record_every)
    return st.check_skin(p, s), obs


def _records_per_block(st: Stages, cfg: Config, remat: bool, p, s, n_records: int,
                       n_active=None):
    """A fixed cadence no faster than the records (``record_every <=
    rebuild_every``): a scan of rebuild blocks of several records
    (``_block_of_records``), each checkpointed with ``remat``."""
    per_block = cfg.rebuild_every // cfg.record_every
    block = functools.partial(_block_of_records, st, cfg)
    if remat:
        block = jax.checkpoint(block)
    if n_records % per_block:
        raise ValueError(f"n_records={n_records} must be a multiple of "
                         f"rebuild_every/record_every={per_block}")
    s, obs = jax.lax.scan(
        _gated(lambda s: block(p, s), None if n_active is None else n_active // per_block,
               lambda s: s.step), s, jnp.arange(n_records // per_block))
    return s, {k: v.reshape((-1,) + v.shape[2:]) for k, v in obs.items()}


def _rebuild_block(st: Stages, cfg: Config, p, s):
    """A rebuild, then the ``rebuild_every`` steps up to the next one; the
    skin bound checked at the end."""
    s, lists = st.contact_lists(p, st.rebuild(p, s))
    s, obs = _run_steps(st, p, s, cfg.rebuild_every, lists)
    return st.check_skin(p, s), obs


def _blocks_per_record(st: Stages, cfg: Config, remat: bool, p, s, n_records: int,
                       n_active=None):
    """A fixed cadence faster than the records (``record_every >
    rebuild_every``): a scan of records, each a scan of
    ``record_every // rebuild_every`` rebuild blocks (``_rebuild_block``,
    each checkpointed with ``remat``) whose signals make one record's."""
    block = functools.partial(_rebuild_block, st, cfg)
    if remat:
        block = jax.checkpoint(block)

    def record(s):
        s, obs = jax.lax.scan(lambda s, _: block(p, s), s, None,
                              length=cfg.record_every // cfg.rebuild_every)
        mean, inst = obs_names(cfg)
        out = {k: obs[k].mean(0) for k in mean}
        out.update({k: obs[k][-1] for k in inst})
        return s, out

    return jax.lax.scan(_gated(record, n_active, lambda s: s.step), s, jnp.arange(n_records))
