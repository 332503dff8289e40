"""The superposition screen: which packings ring down as a linear mode
(docs/calibration.md 14.16-14.17).

A kicked cover on a cohesionless bed sets off rearrangements in some
packings: their ringdown is not the bed's mode, and its beta is not the
damping's (14.14: beta's spread over packings 25-137 % against 3.3-5.0 %
over the linear ones). Superposition tells them apart. Ringdowns that
differ only in the kick start from the same relaxed bed (the relaxation
does not depend on the kick), so a linear bed gives one displacement per
unit kick,

.. math::  u(t) = (h(t) - h(0)) / v_{kick},

whatever the kick; per packing, against the smallest kick of its pair,

.. math::  \\mathrm{defect} = \\mathrm{rms}(u_{kick} - u_{smallest}) / \\mathrm{rms}(u_{smallest})

is 0 for a linear mode (to rounding) and O(1) for a rearrangement that one
kick sets off and the other does not. A packing passes when every pair's
defect is below ``threshold`` (``THRESHOLD``, 0.1).

Screen pairs (:func:`screen_pairs`): a target's ringdown experiments that
differ only in ``kick_cm_s``, at least two kicks. The smallest kick of each
only screens; the others are fitted. In the target the packings (records,
aligned by index over every experiment) that fail are left out of every
experiment (:func:`screen_target`); the members are the first packings of
a pool that pass at the fit's start (:func:`choose_members`) and are
screened again at its end point. The reading is that linearity is the
packing's: the same packings fail in jaxgran and in LAMMPS, at every kick
size (14.16). The end point's screen measures how far that holds.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgran.model import params as P

__all__ = ["THRESHOLD", "displacement", "defect", "screen_pairs", "pair_defects",
           "screen_target", "choose_members"]

THRESHOLD = 0.1


def displacement(h, kick):
    """``u [n, T] = (h - h[:, :1]) / kick`` (from the record's first sample,
    one record interval after the kick; superposition holds from any common
    origin)."""
    h = np.asarray(h, np.float64)
    return (h - h[:, :1]) / kick


def defect(u, u_ref):
    """``[n]``: rms(u - u_ref) / rms(u_ref) per record (module docstring),
    over the records' common length."""
    T = min(u.shape[1], u_ref.shape[1])
    u, u_ref = u[:, :T], u_ref[:, :T]
    return np.sqrt(np.mean((u - u_ref) ** 2, 1) / np.mean(u_ref ** 2, 1))


def _key(protocol) -> tuple:
    d = dataclasses.asdict(protocol)
    d.pop("kick_cm_s")
    return tuple(sorted(d.items()))


def screen_pairs(protocols) -> list:
    """``[(ref, [others])]``: indices into ``protocols`` of the ringdowns
    that differ only in the kick, grouped, ``ref`` the smallest kick of a
    group of two kicks or more (in order of first appearance)."""
    groups = {}
    for i, p in enumerate(protocols):
        if p.kind == "ringdown":
            groups.setdefault(_key(p), []).append(i)
    out = []
    for idx in groups.values():
        if len({protocols[i].kick_cm_s for i in idx}) < 2:
            continue
        idx = sorted(idx, key=lambda i: protocols[i].kick_cm_s)
        out.append((idx[0], idx[1:]))
    return out


def pair_defects(protocols, heights, pairs) -> np.ndarray:
    """``[n]``: each packing's largest defect over ``pairs``
    (:func:`screen_pairs`), from ``heights[i]`` the cover heights ``[n,
    T]`` of protocol ``i``'s records."""
    worst = None
    for ref, others in pairs:
        u_ref = displacement(heights[ref], protocols[ref].kick_cm_s)
        for i in others:
            d = defect(displacement(heights[i], protocols[i].kick_cm_s), u_ref)
            worst = d if worst is None else np.maximum(worst, d)
    return worst


def screen_target(target, threshold: float = THRESHOLD):
    """``(screened, info)``: ``target`` (a ProtocolTarget) with its screen
    pairs' smallest kicks removed and, in every experiment, only the
    packings whose defect is below ``threshold``; ``info``: the threshold,
    the labels that screened, every packing's defect and which passed.
    ParameterError where the target has no screen pair, where its
    experiments differ in their record counts (the packings must align),
    or where fewer than 2 packings pass."""
    if not threshold > 0:
        raise P.ParameterError(f"the screen's threshold must be > 0, got {threshold}")
    exps = target.experiments
    protocols = [e.protocol for e in exps]
    pairs = screen_pairs(protocols)
    if not pairs:
        raise P.ParameterError("the screen needs ringdowns that differ only in their kick "
                               "(two kicks or more at one load); the target has none")
    counts = {len(e.records) for e in exps}
    if len(counts) != 1:
        raise P.ParameterError(f"the screen drops packings from every experiment, so every "
                               f"experiment must hold the same packings; their record counts "
                               f"differ: {sorted(counts)}")
    heights = {}
    for ref, others in pairs:
        for i in (ref, *others):
            T = min(len(r["cover_height"]) for r in exps[i].records)
            heights[i] = np.stack([np.asarray(r["cover_height"][:T], np.float64)
                                   for r in exps[i].records])
    d = pair_defects(protocols, heights, pairs)
    keep = np.flatnonzero(d < threshold)
    refs = {ref for ref, _ in pairs}
    info = dict(threshold=float(threshold),
                screening=[exps[i].label or f"ringdown{i}" for i in sorted(refs)],
                defect=d.tolist(), passed=keep.tolist())
    if keep.size < 2:
        raise P.ParameterError(f"the screen passed {keep.size} of the target's {d.size} packings "
                               f"(defects {np.round(d, 3).tolist()}, threshold {threshold}); "
                               "an error bar needs 2")
    screened = dataclasses.replace(target, experiments=[
        dataclasses.replace(e, records=[e.records[j] for j in keep])
        for i, e in enumerate(exps) if i not in refs])
    return screened, info


def choose_members(defects, seeds, n: int, threshold: float = THRESHOLD):
    """``(chosen, passed)``: the first ``n`` of ``seeds`` whose ``defects``
    are below ``threshold`` (all that pass where fewer do), and the mask of
    those that pass. ParameterError where fewer than 2 pass."""
    d = np.asarray(defects, np.float64)
    passed = d < threshold
    chosen = [s for s, ok in zip(seeds, passed) if ok][:n]
    if len(chosen) < 2:
        raise P.ParameterError(f"the screen passed {len(chosen)} of the members' {len(d)} "
                               f"packings (defects {np.round(d, 3).tolist()}, threshold "
                               f"{threshold}); give more with screen_pool")
    return chosen, passed
