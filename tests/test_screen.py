"""The superposition screen (jaxgran/calibration/screen.py) and its place in
the protocol fit: exact damped oscillations, whose displacement per unit
kick is one curve, pass; a kick that also sinks the bed fails; the fit
drops the failing target packings from every experiment, fits without the
screening kick, takes its members from the packings that pass, and screens
them again at its estimate. No simulation: the members' groups and
heights are stand-ins (the programs themselves are tested in
tests/test_protocol_fit.py)."""

import math

import numpy as np
import pytest

from jaxgran.calibration import protocol_fit as PF
from jaxgran.calibration import screen as SC
from jaxgran.calibration.protocol_targets import Experiment, ProtocolTarget
from jaxgran.engine import protocols as PR
from jaxgran.model import params as P

DT, T = 1e-4, 1000
SIGMA, WD = 8.0, 2 * np.pi * 90.0
_t = np.arange(T) * DT
MODE = np.exp(-SIGMA * _t) * np.sin(WD * _t) / WD
BETA = 2 * SIGMA / WD ** 2          # the mode fit's beta of MODE (tests/test_studies.py)


def heights(kick, n, sink=()):
    """``[n, T]``: packing j rings as (1 + 0.3 j) kick MODE; those in
    ``sink`` also sink by twice the mode's amplitude over the record."""
    h = 0.2 + np.stack([(1 + 0.3 * j) * kick * MODE for j in range(n)])
    for j in sink:
        h[j] -= 2 * (1 + 0.3 * j) * kick / WD * (1 - np.exp(-_t / 0.01))
    return h


def target(n=4, sink_at_large=(1,)):
    """Ringdowns at 0.003 and 0.01 cm/s (one load) and a steady shear, on
    ``n`` packings aligned by record index."""
    small, large = (PR.Ringdown(kick_cm_s=k, lag_s=3e-3, record_s=T * DT) for k in (0.003, 0.01))
    exps = []
    for label, p, h in (("small", small, heights(0.003, n)),
                        ("large", large, heights(0.01, n, sink_at_large))):
        exps.append(Experiment(p, [dict(time=_t + DT, cover_height=row) for row in h], label))
    steady = PR.SteadyShear(velocity_mm_s=4.0, warmup_s=0.01, record_s=0.01)
    exps.append(Experiment(steady, [dict(time=_t[:10] + DT, cover_force_x=np.full(10, -1.0 - j),
                                         cover_force_y=np.full(10, 2.0),
                                         cover_height=np.full(10, 0.2))
                                    for j in range(n)], "shear"))
    return ProtocolTarget(exps, preset="small")


def test_displacement_per_kick_is_one_curve_for_a_linear_mode():
    d = SC.defect(SC.displacement(heights(0.01, 3), 0.01), SC.displacement(heights(0.003, 3),
                                                                           0.003))
    np.testing.assert_allclose(d, 0.0, atol=1e-9)
    d = SC.defect(SC.displacement(heights(0.01, 3, sink=(2,)), 0.01),
                  SC.displacement(heights(0.003, 3), 0.003))
    assert d[0] < 1e-9 and d[1] < 1e-9 and d[2] > 1.0


def test_pairs_are_ringdowns_that_differ_only_in_the_kick():
    r = PR.Ringdown
    ps = [r(kick_cm_s=0.01), r(kick_cm_s=0.003), r(kick_cm_s=0.01, load_dyn=5.0),
          PR.SteadyShear(velocity_mm_s=4.0), r(kick_cm_s=0.001, load_dyn=5.0),
          r(kick_cm_s=0.003, load_dyn=5.0), r(kick_cm_s=0.01, relax_s=0.01)]
    assert SC.screen_pairs(ps) == [(1, [0]), (4, [5, 2])]


def test_screen_target_drops_failing_packings_from_every_experiment():
    screened, info = SC.screen_target(target(), 0.1)
    assert [e.label for e in screened.experiments] == ["large", "shear"]
    assert info["passed"] == [0, 2, 3] and info["screening"] == ["small"]
    assert info["defect"][1] > 1.0 and max(info["defect"][j] for j in (0, 2, 3)) < 1e-9
    kept = [float(r["cover_force_x"][0]) for r in screened.experiments[1].records]
    assert kept == [-1.0, -3.0, -4.0]
    np.testing.assert_array_equal(screened.experiments[0].records[1]["cover_height"],
                                  heights(0.01, 4)[2])


def test_screen_target_refuses_what_it_cannot_screen():
    t = target()
    with pytest.raises(P.ParameterError, match="differ only in their kick"):
        SC.screen_target(ProtocolTarget(t.experiments[1:], "small"))
    short = ProtocolTarget([t.experiments[0], t.experiments[1],
                            Experiment(t.experiments[2].protocol, t.experiments[2].records[:3])])
    with pytest.raises(P.ParameterError, match="record counts differ"):
        SC.screen_target(short)
    with pytest.raises(P.ParameterError, match="passed 1 of the target's 4"):
        SC.screen_target(target(sink_at_large=(0, 1, 2)))
    with pytest.raises(P.ParameterError, match="threshold must be > 0"):
        SC.screen_target(t, 0.0)


def test_choose_members_takes_the_first_that_pass():
    chosen, passed = SC.choose_members([0.01, 0.5, 0.02, 0.03, 0.0], [0, 1, 2, 3, 4], 3)
    assert chosen == [0, 2, 3] and passed.tolist() == [True, False, True, True, True]
    assert SC.choose_members([0.01, 0.5, 0.02], [0, 1, 2], 3)[0] == [0, 2]
    with pytest.raises(P.ParameterError, match="passed 1 of the members' 3"):
        SC.choose_members([0.01, 0.5, 0.2], [0, 1, 2], 2)


class _Beta:
    """A stand-in for a ringdown group: members' beta = BETA gamma / 100,
    each packing off by a fixed share, derivative exact."""
    estimator = "jacfwd"

    def __init__(self, experiments, seeds):
        self.labels = [label for label, _ in experiments]
        self.n = len(seeds)
        self.off = 1 + 0.01 * (np.arange(self.n) - (self.n - 1) / 2)

    def rows(self):
        return [f"{lab}:beta" for lab in self.labels]

    def evaluate(self, logx, **kw):
        x = np.asarray(logx, np.float64)
        per = (BETA * np.exp(x[0]) / 100 * self.off)[None]
        overlap = np.zeros(self.n)
        mean, se = per.mean(-1), per.std(-1, ddof=1) / math.sqrt(self.n)
        return mean, se, mean[:, None] * np.ones((1, 1)), [(x, per, overlap)], overlap


def _swap_fit(monkeypatch, sink_at_estimate, group=None, *, seen=None, **kw):
    """fit_protocols(screen=0.1) of target()'s two ringdowns on stand-in
    groups (``group``, default _Beta) and heights: packings 1 and 4 fail
    at init, ``sink_at_estimate`` elsewhere. ``seen`` (a dict) gets the
    fitted target's labels and record counts and each round's seeds."""
    seen = {} if seen is None else seen
    seen.setdefault("seeds", [])

    def groups(target, stats, names, *, init_logx, seeds, **k):
        seen["labels"] = [e.label for e in target.experiments]
        seen["records"] = [len(e.records) for e in target.experiments]
        seen["seeds"].append(list(seeds))
        ring = [(e.label, e) for e in target.experiments if e.protocol.kind == "ringdown"]
        return [(group or _Beta)(ring, seeds)]

    def member_heights(protocol, seeds, logx, **k):
        at_init = abs(float(logx[0]) - math.log(60.0)) < 1e-9
        sink = [j for j, s in enumerate(seeds) if s in ((1, 4) if at_init else sink_at_estimate)]
        return heights(protocol.kick_cm_s, len(seeds),
                       sink if protocol.kick_cm_s == 0.01 else ())
    monkeypatch.setattr(PF, "_groups", groups)
    monkeypatch.setattr(PF, "_member_heights", member_heights)
    t = target()
    t.experiments = t.experiments[:2]
    kw = dict(dict(names=("gamma",), init={"gamma": 60.0}, box={"gamma": (30, 200)}), **kw)
    kw.setdefault("bootstrap", 0)
    res = PF.fit_protocols(t, seeds=range(3), iterations=6, screen=0.1, **kw)
    return res, seen["seeds"]


def test_the_fit_screens_its_target_and_members(monkeypatch):
    """fit_protocols(screen=0.1): the failing target packing leaves every
    experiment, the smallest kick is not a row, the members are the first
    len(seeds) of the pool that pass at init. A member that fails at the
    estimate is replaced by the next pool packing that passes there, and
    the fit goes on from the estimate with the new members (a second
    round); with screen_swaps=0 it is a warning. The members' beta is BETA
    at gamma = 100, so that is where the fit ends."""
    seen = {}
    res, _ = _swap_fit(monkeypatch, (1, 2, 4), seen=seen)
    assert seen == dict(labels=["large"], records=[3], seeds=[[0, 2, 3], [0, 3, 5]])
    assert res.rows == ["large:beta"]
    np.testing.assert_allclose(res.estimate["gamma"], 100.0, rtol=1e-3)
    m = res.screen["members"]
    assert m["pool"] == [0, 1, 2, 3, 4, 5] and m["chosen"] == [0, 2, 3]
    assert m["defect_init"][1] > 1 and m["defect_init"][4] > 1 and m["defect_init"][2] < 1e-9
    assert [r["members"] for r in m["rounds"]] == [[0, 2, 3], [0, 3, 5]]
    assert [r["failing_at_estimate"] for r in m["rounds"]] == [[2], []]
    assert m["members"] == [0, 3, 5] and m["failing_at_estimate"] == []
    assert not any("fails member" in w for w in res.warnings), res.warnings
    assert res.identifiable == {"gamma": True}
    rounds = [h["round"] for h in res.history]
    assert rounds[0] == 0 and rounds[-1] == 1 and rounds == sorted(rounds)
    first = next(h for h in res.history if h["round"] == 1)
    assert first["values"] == m["rounds"][0]["estimate"]      # round 1 starts at the estimate
    assert {e["round"] for e in res.evaluations} == {0, 1}
    assert res.screen["target"]["passed"] == [0, 2, 3]
    res0, seeds0 = _swap_fit(monkeypatch, (1, 2, 4), screen_swaps=0)
    assert seeds0 == [[0, 2, 3]] and res0.screen["members"]["failing_at_estimate"] == [2]
    assert any("fails member packing(s) [2] at the estimate after 0 swap(s)" in w
               for w in res0.warnings), res0.warnings
    with pytest.raises(P.ParameterError, match="screen_swaps must be a whole number"):
        _swap_fit(monkeypatch, (1, 2, 4), screen_swaps=-1)
    with pytest.raises(P.ParameterError, match="screen_pool must be >="):
        _swap_fit(monkeypatch, (1, 2, 4), screen_pool=2)


def test_a_swap_short_of_passing_packings_keeps_the_member_count(monkeypatch):
    """Members 0 and 2 fail at the estimate and only packing 5 of the pool
    passes there unused: the swap takes it and keeps failing member 0 (the
    count stays 3), the next round has no spare left, and the warning
    names member 0 and the pool's shortage."""
    res, seen = _swap_fit(monkeypatch, (0, 1, 2, 4), screen_swaps=3)
    assert seen == [[0, 2, 3], [3, 5, 0]]
    m = res.screen["members"]
    assert [r["failing_at_estimate"] for r in m["rounds"]] == [[0, 2], [0]]
    assert m["members"] == [3, 5, 0] and m["failing_at_estimate"] == [0]
    assert any("fails member packing(s) [0] at the estimate after 1 swap(s)" in w
               and "too few pool packings pass there" in w for w in res.warnings), res.warnings


class _Unrunnable(_Beta):
    """A ringdown stand-in whose members cannot run when packing 5 is one."""

    def __init__(self, experiments, seeds):
        super().__init__(experiments, seeds)
        self.bad = 5 in list(seeds)

    def evaluate(self, logx, **kw):
        from jaxgran.engine.runner import SimulationError
        if self.bad:
            raise SimulationError("stand-in: packing 5 does not settle")
        return super().evaluate(logx, **kw)


def test_a_swap_whose_members_cannot_run_keeps_the_last_round(monkeypatch):
    """The swap's new members cannot be run at the estimate: the first
    round's estimate, members and statistics stand, and the warning says
    why the failing member is still one."""
    res, seen = _swap_fit(monkeypatch, (1, 2, 4), group=_Unrunnable)
    assert seen == [[0, 2, 3], [0, 3, 5]]
    m = res.screen["members"]
    assert m["members"] == [0, 2, 3] and m["failing_at_estimate"] == [2]
    assert "could not be run" in m["rounds"][-1]["swap_failed"]
    np.testing.assert_allclose(res.estimate["gamma"], 100.0, rtol=1e-3)
    assert {h["round"] for h in res.history} == {0}
    assert any("fails member packing(s) [2]" in w and "could not be run" in w
               for w in res.warnings), res.warnings
    assert res.failures and "packing 5 does not settle" in res.failures[0]["error"]


class _Flat(_Beta):
    """A ringdown stand-in whose beta does not move with gamma and sits
    away from the target's: no step can lower |r|."""

    def evaluate(self, logx, **kw):
        mean, se, J, points, overlap = super().evaluate(np.zeros_like(np.asarray(logx)), **kw)
        return 2 * mean, se, 0 * J, points, overlap


def test_a_fit_that_never_leaves_its_start_says_so(monkeypatch):
    res, _ = _swap_fit(monkeypatch, (1, 4), group=_Flat)
    assert res.estimate["gamma"] == pytest.approx(60.0)
    assert any("no step from the start lowered |r|" in w for w in res.warnings), res.warnings


class _BetaOfGamma(_Beta):
    """The ringdown stand-in fitted for gamma and mu: its beta does not
    move with mu (an exact zero column of J)."""

    def evaluate(self, logx, **kw):
        mean, se, J, points, overlap = super().evaluate(logx, **kw)
        return mean, se, np.concatenate([J, np.zeros_like(J)], 1), points, overlap


@pytest.mark.parametrize("bootstrap", [0, 20])
def test_a_parameter_the_statistics_do_not_move_is_not_pinned(monkeypatch, bootstrap):
    """gamma is pinned by beta, mu (which beta does not see) is not: the
    linearised sd along J's null direction is the box's width (its prior,
    least_squares.linearised_cov), not the pseudo-inverse's confident 0,
    and the warning names mu; so also with a bootstrap, whose refits never
    move mu (sd 0), and the interval is the wider one."""
    res, _ = _swap_fit(monkeypatch, (1, 4), group=_BetaOfGamma, names=("gamma", "mu"),
                       init={"gamma": 60.0, "mu": 0.3},
                       box={"gamma": (30, 200), "mu": (0.05, 0.8)}, bootstrap=bootstrap)
    np.testing.assert_allclose(res.estimate["gamma"], 100.0, rtol=1e-3)
    assert res.estimate["mu"] == pytest.approx(0.3)
    assert res.identifiable == {"gamma": True, "mu": False}
    span = math.log(0.8 / 0.05)
    assert res.linearised_sd_log["mu"] == pytest.approx(span, rel=1e-9)
    assert res.linearised_sd_log["gamma"] < 0.01 and res.sd_log["mu"] == pytest.approx(span)
    np.testing.assert_allclose(res.interval_95["mu"], 0.3 * np.exp([-1.96 * span, 1.96 * span]))
    assert [w for w in res.warnings if "not pinned down" in w][0].startswith("mu is not pinned")
    assert not any(w.startswith("gamma is not pinned") for w in res.warnings), res.warnings


@pytest.mark.parametrize("sd, est, pinned", [
    (0.2, 1.0, True),                       # inside, narrow
    (0.25, 1.0, False),                     # at the threshold: not below it
    (0.2, 0.35, False),                     # 0.35 exp(-0.392) = 0.237 < lo (exp(-0.2): 0.287)
    (0.2, 3.0, False),                      # 3 exp(0.392) = 4.44 > hi = 4
    (float("inf"), 1.0, False)])
def test_pinned_needs_a_narrow_interval_inside_the_box(sd, est, pinned):
    assert PF.pinned(sd, est, 0.25, 4.0) is pinned
