"""The oracle check: calibration by gradient descent through short windows
restarted from a target's own stored states.

This is not a calibration against data (no experiment has states): it
checks the optimiser and the window gradients, with the loss exactly 0 at
the truth. Calibration from measured signals is :mod:`jaxgran.calibration.signals`
(docs/calibration.md, Part B).

The contract, in three pieces (docs/calibration.md has the measurements
behind each choice):

* **Windows** (:func:`steady_windows`): a batch of ``R x W`` short windows,
  ``W`` states of the steady regime at each of ``R`` cover velocities, one
  member each of one vmapped batch (rate-major: member ``r W + w``).
  Differentiating a long trajectory of this chaotic, contact-rich system
  is useless (gradients grow by orders of magnitude over a few thousand
  steps); a window of a few hundred steps started from a steady state is
  smooth in the parameters, and its statistics are estimates of the steady
  statistics.
* **Statistics** (:func:`window_statistics`): per rate, the average over
  its ``W`` windows of window statistics of the cover force, the cover
  height and the disks' granular temperature (``OBSERVABLES``). Counts
  (contacts, bonds) are left out on purpose: they are piecewise constant,
  their gradient is zero almost everywhere.
* **Loss and optimiser** (:func:`calibrate`): the parameters are optimised
  in log space, ``theta = log(value)``; residuals ``(S_o,r(theta) -
  S*_o,r) / sigma_o,r`` over observables ``o`` and rates ``r``; loss = mean
  squared residual. ``method="gauss-newton"`` (default): Levenberg-Marquardt
  steps from the forward-mode Jacobian of the residuals (two tangents for
  two parameters), passed through an optax chain that clips the step in
  log space; ``method="adam"``: reverse-mode gradient (``jax.checkpoint``
  per rebuild block, so memory grows with blocks, not steps), optax
  ``clip_by_global_norm`` then ``adam`` with a cosine-decayed rate.

A :class:`Target` holds the target statistics at each rate and the window
states themselves (:func:`make_target`): the calibrator differentiates
windows started from exactly those states. That is the ORACLE check of the
optimiser: no experiment has those states. Targets of measured signals go
to :mod:`jaxgran.calibration.signals` (the windows that this module would shear
itself from a target without states measure the transient, not the
stationary response, and stalled: docs/calibration.md, section 3).

Shapes: ``R`` rates, ``W`` windows per rate, ``T`` records per window.
"""

from __future__ import annotations

import dataclasses as _dc
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxgran.model import params as P
from jaxgran.engine import system as S
from jaxgran.io.progress import Progress
from jaxgran.engine.runner import Runner, grow_capacity, pad_slots
from jaxgran.model.health import NON_FINITE, OVERLAP, SKIN, problems
from jaxgran.model.neighbors import GROWABLE, NeighborBuilder, error_code, until_it_fits
from jaxgran.model.advance import Differentiable, Forward, Policy, records_multiple
from jaxgran.model.state import state_from_arrays
from jaxgran.engine import packing
from jaxgran.engine.windows import make_window
from jaxgran.calibration.history import CalibrationError, read_history, write_history

__all__ = ["OBSERVABLES", "DEFAULT_OBSERVABLES", "CALIBRATABLE", "CalibrationError", "Target",
           "check_allowed",
           "Windows", "steady_windows", "window_statistics", "make_target",
           "load_target", "calibrate", "CalibrationResult", "gradient_check", "loss_grid"]

# name: (unit, what it is). Window statistics: mean / std over the T records
# of one window, then averaged over the W windows of a rate.
OBSERVABLES = {
    "force_x_mean": ("dyn", "mean horizontal force on the cover"),
    "force_x_std": ("dyn", "standard deviation of the horizontal cover force within a window"),
    "force_y_mean": ("dyn", "mean vertical force of the disks on the cover"),
    "height_mean": ("cm", "mean cover height (dilation)"),
    "temperature_y": ("cm^2/s^2", "granular temperature: mass-weighted mean of v_y^2 of the disks"),
    "kinetic_energy": ("erg", "mean kinetic energy of disks and cover"),
}
DEFAULT_OBSERVABLES = ("force_x_mean", "force_x_std", "force_y_mean", "temperature_y")
# Parameters the calibrator may fit (all strictly positive: fitted in log space).
CALIBRATABLE = ("K", "gamma", "mu", "kt_ratio", "Y", "cover_mass")


@_dc.dataclass
class Windows:
    """The differentiated windows: a padded batch of ``R x W`` members."""
    system: S.System
    velocities: np.ndarray          # [R] cm/s
    n_windows: int

    @property
    def n_rates(self) -> int:
        return len(self.velocities)


def check_allowed(names, allowed, what):
    """Refuse the first of ``names`` that is not in ``allowed``, in one line
    that starts with ``what`` (the argument: "parameter", "--init:")."""
    bad = [n for n in names if n not in allowed]
    if bad:
        raise P.ParameterError(f"{what} {bad[0]!r} is not one of: {', '.join(allowed)}")


def _rate_specs(preset, velocities_mm_s, overrides):
    for v in velocities_mm_s:
        if not (v > 0):
            raise P.ParameterError(f"velocities must be > 0 mm/s, got {v}")
    if not len(velocities_mm_s):
        raise P.ParameterError("at least one velocity is needed")
    # One dt for the batch, fixed: the preset's automatic dt depends on
    # gamma, which the calibration changes.
    dt0 = S.make_spec(preset, list(overrides or []) +
                      [("cover_velocity", float(velocities_mm_s[0]) / 10.0)])["dt"]
    return [S.make_spec(preset, list(overrides or []) + [("cover_velocity", float(v) / 10.0),
                                                         ("dt", dt0)])
            for v in velocities_mm_s]


def _stack_members(trees, n_windows):
    """[W] list of [R, ...] pytrees -> one [R * W, ...] pytree (rate-major)."""
    return jax.tree_util.tree_map(
        lambda *x: jnp.stack(x, 1).reshape((-1,) + x[0].shape[1:]), *trees)


def _repeat_members(tree, n_windows):
    return jax.tree_util.tree_map(lambda x: jnp.repeat(x, n_windows, axis=0), tree)


def steady_windows(preset: str = "small", velocities_mm_s=(4.0, 12.0, 24.0), *, overrides=(),
                   n_windows: int = 2, warmup_records: int = 200, spacing_records: int = 20,
                   seed: int = 0, verbose: bool = False, progress: bool = False) -> Windows:
    """``W`` steady states at each velocity: shear each rate's system for
    ``warmup_records`` records, then keep its state every ``spacing_records``.

    Rate ``r`` uses packing seed ``seed + r``. ``overrides`` (NAME=VALUE or
    pairs) set the parameters, e.g. the true K and gamma of a synthetic target.
    """
    if n_windows < 1:
        raise P.ParameterError(f"n_windows must be >= 1, got {n_windows}")
    if warmup_records < 0 or spacing_records < 1:
        raise P.ParameterError("warmup_records must be >= 0 and spacing_records >= 1, got "
                               f"{warmup_records}, {spacing_records}")
    specs = _rate_specs(preset, velocities_mm_s, overrides)
    R = len(specs)
    system = packing.build_from_specs(specs, [seed + r for r in range(R)], batched=True, verbose=verbose)
    runner = Runner(system, verbose=verbose)
    mult = runner.records_multiple
    up = lambda k: -(-k // mult) * mult
    bar = Progress(up(warmup_records) + n_windows * up(spacing_records), "steady states",
                   enabled=progress)
    if warmup_records:
        runner.chunk(up(warmup_records))
    bar.update(up(warmup_records))
    states = []
    for w in range(n_windows):
        runner.chunk(up(spacing_records))
        states.append(system.state)
        bar.update(up(warmup_records) + (w + 1) * up(spacing_records))
    bar.close()
    # The runner may have grown the list after the first states were kept.
    states = [pad_slots(s, system.builder.capacity, system.config.n) for s in states]
    batch = S.System(
        specs=[sp for sp in specs for _ in range(n_windows)],
        seeds=[seed + r for r in range(R) for _ in range(n_windows)],
        params=_repeat_members(system.params, n_windows),
        config=system.config, state=_stack_members(states, n_windows),
        builder=system.builder, batched=True,
        cover_y0=[c for c in system.cover_y0 for _ in range(n_windows)])
    return Windows(system=batch, velocities=np.array([sp["cover_velocity"] for sp in specs]),
                   n_windows=n_windows)


def window_statistics(windows: Windows, n_records: int, observables=DEFAULT_OBSERVABLES, *,
                      policy: Policy = Differentiable()):
    """``f(values) -> (stats, health)``, pure and differentiable.

    ``values``: ``{name: scalar}`` substituted into every member's parameters.
    ``stats[o]``: ``[R]``, the observable ``o`` averaged over each rate's
    windows. ``health``: per-member neighbour error code, skin ratio
    (> 1: the list may have missed a pair), largest overlap / d.
    Every window runs ``n_records`` records from its stored state.
    ``policy``: how the advance lays its steps out (``advance.make_advance``):
    ``Differentiable()`` (the default, with remat) for ``jax.grad``;
    ``Forward()``, the faster while-loop form, for forward runs and
    ``jax.jacfwd``.
    """
    check_allowed(observables, tuple(OBSERVABLES), "observable")
    sysm = windows.system
    mult = records_multiple(sysm.config)
    if n_records < 1 or n_records % mult:
        raise P.ParameterError(f"n_records must be a positive multiple of {mult}, got {n_records}")
    R, W = windows.n_rates, windows.n_windows
    p0 = sysm.params

    def temperature_y(s):
        # The mass-weighted <v_y^2> of the disks, after every records_multiple records.
        w = jnp.where(s.mask, s.mass, 0.0)
        return dict(temperature_y=jnp.sum(w * s.vel[:, 1] ** 2) / jnp.sum(w))

    def reduce(p, o):
        fx = o["cover_force_x"]
        per = dict(force_x_mean=fx.mean(), force_x_std=jnp.std(fx),
                   force_y_mean=o["cover_force_y"].mean(), height_mean=o["cover_height"].mean(),
                   temperature_y=o["temperature_y"].mean(),
                   kinetic_energy=o["kinetic_energy"].mean())
        return {k: per[k] for k in observables}

    window = make_window(sysm, reduce, policy=policy, sample=temperature_y)

    def f(values):
        _, per, health = window(P.substitute(p0, values), sysm.state, 0, n_records)
        return {k: v.reshape(R, W).mean(1) for k, v in per.items()}, health
    f.n_records = n_records
    f.observables = tuple(observables)
    return f


def check_health(health, values) -> int:
    """Host check of the windows' health; returns the neighbour error code
    (growable overflow), raises CalibrationError on anything else."""
    code = error_code(health["nbr_error"])
    where = ", ".join(f"{k} = {float(v):.6g}" for k, v in values.items())
    if code and not code & GROWABLE:
        raise CalibrationError(f"neighbour list error {code} at {where}: cells smaller than the "
                               "cutoff, or more disks within reach of a wall than its bound "
                               "(an exploding packing)")
    disp = float(np.max(np.asarray(health["disp_ratio"])))
    ov = float(np.max(np.asarray(health["overlap"])))
    # Each bound on its own, so that the order of the messages stays: a
    # NaN, then the skin (unless the list overflowed: the windows run again
    # on a larger one), then the overlap.
    ov_problem, skin_problem = problems(ov, 0.0)[()], problems(0.0, disp)[()]
    if NON_FINITE in (ov_problem, skin_problem):
        raise CalibrationError(f"NaN in a window at {where}: the parameters left the range where "
                               "the contact law is stable")
    if skin_problem == SKIN and not code:
        raise CalibrationError(f"a disk moved more than skin/2 between rebuilds in a window at "
                               f"{where} (2 max|dr| / skin = {disp:.3g}): raise skin")
    if ov_problem == OVERLAP:
        raise CalibrationError(f"overlap of {ov:.3g} d in a window at {where}: contacts too soft "
                               "for these parameters")
    return code


# ---------------------------------------------------------------------------
# Targets
# ---------------------------------------------------------------------------

@_dc.dataclass
class Target:
    """Target statistics ``stats[o]`` ``[R]`` at cover velocities ``velocities`` (cm/s).

    ``sigma[o]`` ``[R]``: the scale of each residual (an experiment's error
    bar); default: the RMS of the target over the rates, i.e. relative
    errors. ``specs``: the window batch's parameter sets (rate-major, ``R x
    W``) -- everything but the calibrated parameters comes from them.
    ``states``: the window states (host arrays of every State field,
    ``[R W, ...]``), when the target was made by jaxgran.
    """
    velocities: np.ndarray
    stats: dict
    n_records: int
    n_windows: int
    specs: list
    sigma: dict | None = None
    states: dict | None = None
    true: dict | None = None
    capacity: tuple | None = None
    source: str = ""

    @property
    def observables(self):
        return tuple(self.stats)

    def scales(self) -> dict:
        """Per statistic, the scale its residual is divided by in the loss: ``sigma`` if
        the target has one, else the statistic's root mean square over the
        velocities (1 where that is 0)."""
        if self.sigma is not None:
            return {k: np.asarray(self.sigma[k], np.float64) for k in self.stats}
        out = {}
        for k, v in self.stats.items():
            rms = float(np.sqrt(np.mean(np.asarray(v, np.float64) ** 2)))
            out[k] = np.full(len(v), rms if rms > 0 else 1.0)
        return out

    def save(self, path, *, overwrite: bool = False):
        """Write the target (statistics, velocities, specs, its meta) to an HDF5
        file; refuses an existing one unless ``overwrite``."""
        import h5py
        path = Path(path)
        if path.exists() and not overwrite:
            from jaxgran.io.hdf5 import OutputExistsError
            raise OutputExistsError(f"{path} exists; pass overwrite=True (--overwrite)")
        with h5py.File(path, "w") as f:
            g = f.create_group("calibration_target")
            g.attrs["meta_json"] = json.dumps(dict(
                n_records=self.n_records, n_windows=self.n_windows, true=self.true,
                capacity=list(self.capacity) if self.capacity else None, source=self.source),
                default=float)
            g.attrs["spec_json"] = json.dumps(self.specs, default=str)
            g["velocities"] = np.asarray(self.velocities, np.float64)
            for k, v in self.stats.items():
                g[f"stats/{k}"] = np.asarray(v, np.float64)
            if self.sigma is not None:
                for k, v in self.sigma.items():
                    g[f"sigma/{k}"] = np.asarray(v, np.float64)
            if self.states is not None:
                for k, v in self.states.items():
                    g[f"states/{k}"] = np.asarray(v)


def load_target(path) -> Target:
    """A target written by :meth:`Target.save` (``jaxgran calibrate --make-target``)."""
    from jaxgran.io.hdf5 import open_hdf5
    path = Path(path)
    with open_hdf5(path) as f:
        if "calibration_target" not in f:
            raise P.ParameterError(
                f"{path} holds no /calibration_target group: make one with "
                "`jaxgran calibrate --make-target FILE.h5` or jaxgran.calibration.oracle.make_target")
        g = f["calibration_target"]
        meta = json.loads(g.attrs["meta_json"])
        specs = json.loads(g.attrs["spec_json"])
        stats = {k: g["stats"][k][()] for k in g["stats"]}
        sigma = {k: g["sigma"][k][()] for k in g["sigma"]} if "sigma" in g else None
        states = {k: g["states"][k][()] for k in g["states"]} if "states" in g else None
        vel = g["velocities"][()]
    return Target(velocities=vel, stats=stats, n_records=int(meta["n_records"]),
                  n_windows=int(meta["n_windows"]), specs=specs, sigma=sigma, states=states,
                  true=meta.get("true"), capacity=tuple(meta["capacity"]) if meta.get("capacity")
                  else None, source=str(path))


def make_target(preset: str = "small", velocities_mm_s=(4.0, 12.0, 24.0), *, true: dict,
                overrides=(), n_windows: int = 2, n_records: int = 10, warmup_records: int = 200,
                spacing_records: int = 20, seed: int = 0, observables=DEFAULT_OBSERVABLES,
                verbose: bool = False, progress: bool = False) -> Target:
    """A synthetic target: jaxgran's own windows at the true values ``true``."""
    check_allowed(true, CALIBRATABLE, "parameter")
    ov = list(overrides or []) + [(k, float(v)) for k, v in true.items()]
    win = steady_windows(preset, velocities_mm_s, overrides=ov, n_windows=n_windows,
                         warmup_records=warmup_records, spacing_records=spacing_records,
                         seed=seed, verbose=verbose, progress=progress)
    make = lambda: jax.jit(window_statistics(win, n_records, observables, policy=Forward()))
    f = make()

    def rebuild():
        nonlocal f
        f = make()
    stats, _ = _grow_until_fits(win, lambda: f({k: float(v) for k, v in true.items()}),
                                rebuild, true)
    sysm = win.system
    return Target(velocities=win.velocities, stats={k: np.asarray(v) for k, v in stats.items()},
                  n_records=n_records, n_windows=n_windows, specs=sysm.specs,
                  states={k: np.asarray(v) for k, v in sysm.state.__dict__.items()},
                  true={k: float(v) for k, v in true.items()},
                  capacity=(sysm.builder.capacity, sysm.builder.template.cell_list_capacity),
                  source="make_target")


def windows_from_target(target: Target) -> Windows:
    """Rebuild the window batch of a target that carries its states, exactly
    (every State field as stored, so the true values reproduce the target)."""
    if target.states is None:
        # Window gradients are the sensitivity at a fixed microstate: from
        # windows the calibrator shears itself they stalled at 2.12 K*
        # (docs/calibration.md, section 3). Signals go to calibration.signals.
        raise CalibrationError("this target carries no window states: the window-gradient "
                               "calibrator is the oracle check only; calibrate from signals "
                               "with jaxgran.calibration.signals.fit (jaxgran calibrate --target FILE)")
    specs = target.specs
    # The dtype first: it turns on x64 for a float64 target in a fresh
    # process, before any array is made (else they would come out float32).
    dtype = S._dtype(specs[0]["dtype"])
    st = state_from_arrays(target.states)
    rc = max(P.list_cutoff(sp) for sp in specs)
    boxes = np.stack([np.full(len(specs), [sp["L"] for sp in specs]),
                      np.asarray(st.ybox, np.float64)], axis=1)
    cap = int(st.nbr_idx.shape[-1])
    builder = NeighborBuilder(rc, boxes, np.asarray(st.pos), cell_list=specs[0]["cell_list"],
                              capacity=cap)
    if target.capacity and target.capacity[1] and builder.template.cell_list_capacity:
        builder.template = _dc.replace(builder.template,
                                       cell_list_capacity=int(target.capacity[1]))
    cfg = _dc.replace(P.split(specs[0])[1], n=int(st.pos.shape[1]), capacity=cap)
    plist = [P.params_array(P.split(sp)[0], dtype) for sp in specs]
    params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *plist)
    system = S.System(specs=list(specs), seeds=[0] * len(specs), params=params, config=cfg,
                      state=st, builder=builder, batched=True)
    return Windows(system=system, velocities=np.asarray(target.velocities),
                   n_windows=target.n_windows)


# ---------------------------------------------------------------------------
# The calibrator
# ---------------------------------------------------------------------------

@_dc.dataclass
class CalibrationResult:
    names: tuple
    initial: dict
    recovered: dict
    true: dict | None
    iterations: int
    converged: bool
    loss: float
    history: dict
    seconds: float
    method: str
    failures: list = _dc.field(default_factory=list)
    stalled: bool = False

    def errors(self) -> dict | None:
        """Relative error of each recovered value against the truth (synthetic targets)."""
        if not self.true:
            return None
        return {k: self.recovered[k] / self.true[k] - 1.0 for k in self.names if k in self.true}

    def as_json(self) -> dict:
        """The result as a JSON-ready dict (the CLI's ``--json`` and the history file's
        attribute)."""
        out = dict(true=self.true, initial=self.initial, recovered=self.recovered,
                   iterations=self.iterations, converged=self.converged, loss=self.loss,
                   seconds=round(self.seconds, 2), method=self.method,
                   rejected_unstable=len(self.failures), stalled=self.stalled)
        if self.true:
            out["relative_error"] = self.errors()
        return out


def residual_fn(stat_fn, target: Target, names):
    """``residuals(theta) -> (r, health)``: the scaled residuals ``r [R O]``
    of ``stat_fn`` (a :func:`window_statistics` function) against
    ``target``, at log parameters ``theta [len(names)]``; pure and
    differentiable (the calibrators' Jacobian and experiments' maps)."""
    tgt = {k: jnp.asarray(v) for k, v in target.stats.items()}
    scale = {k: jnp.asarray(v) for k, v in target.scales().items()}

    def residuals(theta):
        values = {k: jnp.exp(theta[i]) for i, k in enumerate(names)}
        stats, health = stat_fn(values)
        r = jnp.concatenate([(stats[k] - tgt[k]) / scale[k] for k in target.observables])
        return r, health
    return residuals


def _lm_direction(J, r, lam, free=None):
    """Levenberg-Marquardt step: (J^T J + lam diag(J^T J)) delta = -J^T r,
    over the ``free`` parameters only (the others get delta = 0)."""
    if free is not None:
        J = J * free[None, :]
    A = J.T @ J
    g = J.T @ r
    D = jnp.diag(jnp.diag(A)) + 1e-12 * jnp.trace(A) * jnp.eye(A.shape[0])
    if free is not None:
        A = A + jnp.diag(1.0 - free)
    return -jnp.linalg.solve(A + lam * D, g)


def scale_by_levenberg_marquardt() -> optax.GradientTransformationExtraArgs:
    """optax piece: turn the gradient into a Levenberg-Marquardt step.

    ``update(grads, state, params, *, jacobian, residuals, damping)``: the
    gradient itself is replaced by the step ``-(J^T J + damping diag) ^-1
    J^T r`` of the least-squares loss ``mean(r^2)``; chain it with
    ``optax.clip_by_global_norm`` (a trust region in log space).
    """
    def init_fn(params):
        return optax.EmptyState()

    def update_fn(updates, state, params=None, *, jacobian, residuals, damping, free=None, **_):
        return _lm_direction(jacobian, residuals, damping, free), state
    return optax.GradientTransformationExtraArgs(init_fn, update_fn)


def _optimizer(method, *, lr, clip, max_step, steps):
    if method == "gauss-newton":
        # The LM step is a descent step in its own units: no learning rate;
        # the clip bounds it in log space (a factor e^max_step per iteration).
        return optax.chain(scale_by_levenberg_marquardt(), optax.clip_by_global_norm(max_step))
    if method == "adam":
        sched = optax.cosine_decay_schedule(lr, max(steps, 1), alpha=0.05)
        return optax.chain(optax.clip_by_global_norm(clip), optax.scale_by_adam(),
                           optax.scale_by_schedule(sched), optax.scale(-1.0))
    raise P.ParameterError(f"method must be 'gauss-newton' or 'adam', got {method!r}")


def _grow_until_fits(windows: Windows, call, rebuild, values):
    """``call()`` (its last output: the windows' health) until the neighbour
    list fits: on an overflow grow the windows' capacity, ``rebuild()`` the
    compiled functions and call again."""
    def attempt():
        out = call()
        # check_health raises on anything but a growable overflow.
        return out, check_health(out[-1], values), True

    def grow(code):
        grow_capacity(windows.system, code)
        rebuild()
    return until_it_fits(attempt, grow, lambda code: CalibrationError(
        "neighbour list of the windows kept overflowing"))[0]


def _loss_fn(windows: Windows, target: Target, names):
    """Jitted ``theta -> (loss, health)`` (loss: mean squared residual)."""
    stat = window_statistics(windows, target.n_records, target.observables)
    res = residual_fn(stat, target, tuple(names))

    def loss(theta):
        r, health = res(theta)
        return jnp.mean(r ** 2), health
    return jax.jit(loss)


class _Evaluator:
    """Compiled residuals (+ Jacobian or gradient) on a window batch, with
    neighbour-list overflow recovery (grow, recompile, redo)."""

    def __init__(self, windows, target, names, method):
        self.windows, self.target, self.names, self.method = windows, target, names, method
        self._compile()

    def _compile(self):
        # Gauss-Newton differentiates forward only: the while-loop form.
        gn = self.method == "gauss-newton"
        stat = window_statistics(self.windows, self.target.n_records, self.target.observables,
                                 policy=Forward() if gn else Differentiable(remat=True))
        res = residual_fn(stat, self.target, self.names)
        if gn:
            # Forward mode: one tangent per parameter, no tape to store; the
            # residuals themselves come out as the aux of the same pass.
            def with_aux(t):
                r, health = res(t)
                return r, (r, health)

            def both(theta):
                J, (r, health) = jax.jacfwd(with_aux, has_aux=True)(theta)
                return r, J, health
        else:
            def both(theta):
                def loss(t):
                    r, health = res(t)
                    return jnp.mean(r ** 2), (r, health)
                (_, (r, health)), g = jax.value_and_grad(loss, has_aux=True)(theta)
                return r, g, health
        self._both = jax.jit(both)
        self._res = jax.jit(res)

    def _retry(self, name, theta):
        values = {k: float(np.exp(theta[i])) for i, k in enumerate(self.names)}
        # Looked up on every call: _compile replaces it after a regrowth.
        return _grow_until_fits(self.windows, lambda: getattr(self, name)(theta),
                                self._compile, values)

    def evaluate(self, theta):
        """(residuals, jacobian-or-gradient) at theta."""
        r, d, _ = self._retry("_both", theta)
        if not (bool(jnp.all(jnp.isfinite(r))) and bool(jnp.all(jnp.isfinite(d)))):
            raise CalibrationError("non-finite residuals or derivatives at " + ", ".join(
                f"{k} = {float(np.exp(theta[i])):.6g}" for i, k in enumerate(self.names)))
        return r, d

    def residuals_only(self, theta):
        r, _ = self._retry("_res", theta)
        return r


def calibrate(target: Target, *, params=("K", "gamma"), init: dict, steps: int = 200,
              method: str = "gauss-newton", lr: float = 0.1, clip: float = 1.0,
              max_step: float = 0.5, damping: float = 1.0, tol: float = 1e-4, staged: bool = True,
              windows: Windows | None = None, progress: bool = True,
              out=None, overwrite: bool = False, verbose: bool = False) -> CalibrationResult:
    """Fit ``params`` (log space) to ``target`` from ``init``.

    Stops after ``steps`` iterations, or (Gauss-Newton) when the undamped
    Gauss-Newton step from the best point moves no log-parameter by more
    than ``tol`` (``tol = 1e-4``: 0.01 %), or when the damping saturates
    (``stalled``). Each iteration evaluates every rate and
    window as one vmapped batch. ``out``: HDF5 file for the history (loss,
    parameters, gradient of the loss w.r.t. log parameters, per iteration).

    Gauss-Newton iterations are Levenberg-Marquardt: a step that raises the
    loss is rejected (the parameters stay, the damping grows ten-fold) and
    counts as an iteration. A trial point outside the stable range (dt
    check, exploding or overflowing window) is rejected the same way; with
    Adam it sends the parameters back to the last good point and halves the
    step size. Adam runs all ``steps`` iterations (its steps do not shrink
    to ``tol``). ``staged``: fit the most sensitive parameter alone first
    (until its step is below 1e-2, or 40 iterations; Adam: 40 iterations).
    """
    names = tuple(params)
    if method not in ("gauss-newton", "adam"):
        raise P.ParameterError(f"method must be 'gauss-newton' or 'adam', got {method!r}")
    check_allowed(names, CALIBRATABLE, "parameter")
    if len(set(names)) != len(names):
        raise P.ParameterError(f"parameters must be distinct, got {', '.join(names)}")
    missing = [k for k in names if k not in init]
    if missing:
        raise P.ParameterError(f"--init has no value for {missing[0]} (give NAME=VALUE)")
    for k in names:
        if not (float(init[k]) > 0 and math.isfinite(float(init[k]))):
            raise P.ParameterError(f"initial {k} must be a finite number > 0, got {init[k]}")
    if steps < 1:
        raise P.ParameterError(f"steps must be >= 1, got {steps}")
    for name, v in (("max_step", max_step), ("lr", lr), ("clip", clip)):
        if not v > 0:
            raise P.ParameterError(f"{name} must be > 0, got {v}")
    # Parameters other than the fitted ones: from the target's specs; the
    # initial values must give a valid (stable) model too.
    P.validate({**target.specs[0], **{k: float(init[k]) for k in names}})
    if out is not None:
        out = Path(out)
        if out.exists() and not overwrite:
            from jaxgran.io.hdf5 import OutputExistsError
            raise OutputExistsError(f"{out} exists; pass --overwrite to replace it")
    t0 = time.time()
    if windows is None:
        windows = windows_from_target(target)
    ev = _Evaluator(windows, target, names, method)
    opt = _optimizer(method, lr=lr, clip=clip, max_step=max_step, steps=steps)
    theta = jnp.log(jnp.asarray([float(init[k]) for k in names], jnp.float64
                                if jax.config.jax_enable_x64 else jnp.float32))
    opt_state = opt.init(theta)
    hist = {k: [] for k in ("loss", "accepted", "damping", "seconds")}
    hist["failures"] = []
    for k in names:
        hist[k] = []
        hist[f"grad_{k}"] = []
    bar = Progress(steps, f"calibrate ({method})", enabled=progress)
    lam = damping
    free, stage, stage_start, last_step = None, 2, 0, float("inf")
    stage1_max, stage1_tol = 40, 1e-2
    lr_scale = 1.0
    hist["stage"] = []
    best = None          # (loss, theta, r, d) of the last accepted point
    converged = stalled = False
    it = 0
    for it in range(1, steps + 1):
        values = {k: float(np.exp(theta[i])) for i, k in enumerate(names)}
        try:
            if best is not None:
                # A trial point outside the model's stable range is a
                # rejected step, not the end of the calibration.
                P.validate({**target.specs[0], **values})
            r, d = ev.evaluate(theta)
            loss = float(jnp.mean(r ** 2))
            failure = ""
        except (CalibrationError, P.ParameterError) as e:
            if best is None:
                raise
            r, d, loss, failure = best[2], best[3], float("inf"), str(e)
            if verbose:
                print(f"\n  rejected trial point: {e}", flush=True)
        n = r.shape[0]
        grad = 2.0 * (d.T @ r) / n if method == "gauss-newton" else d
        if free is None:
            free = jnp.ones_like(theta)
            if staged and len(names) > 1:
                # Stage 1: the parameter the residuals are most sensitive to,
                # alone (K here: its column is 35x gamma's); stage 2: all.
                # Fitting both at once from a point where K is off lets the
                # weakly identified one run along a valley (docs/calibration.md).
                col = np.asarray(jnp.linalg.norm(d, axis=0) if method == "gauss-newton"
                                 else jnp.abs(d))
                free = jnp.zeros_like(theta).at[int(np.argmax(col))].set(1.0)
                stage, stage_start = 1, it
        hist["stage"].append(stage)
        accepted = best is None or loss <= best[0] or (method == "adam" and not failure)
        if failure:
            hist["failures"].append(f"iteration {it}: {failure}")
        if method == "gauss-newton":
            if accepted:
                if best is not None:
                    lam = max(lam / 3.0, 1e-9)
                best = (loss, theta, r, d)
            else:
                lam = min(lam * 10.0, 1e6)
            _, th_b, r_b, J_b = best
            if stage == 1 and (it - stage_start >= stage1_max or (accepted and last_step < stage1_tol)):
                stage, free, lam = 2, jnp.ones_like(th_b), damping
            upd, opt_state = opt.update(jnp.zeros_like(th_b), opt_state, th_b,
                                        jacobian=J_b, residuals=r_b, damping=lam, free=free)
            new_theta = optax.apply_updates(th_b, upd)
        elif failure:
            # Adam: halfway back towards the last good point, and half the
            # step size from now on (the moments are not fed this point).
            lr_scale *= 0.5
            new_theta = best[1] + 0.5 * (theta - best[1])
        else:
            best = (loss, theta, r, d)
            if stage == 1 and it - stage_start >= stage1_max:
                stage, free = 2, jnp.ones_like(theta)
            upd, opt_state = opt.update(grad * free, opt_state, theta)
            new_theta = optax.apply_updates(theta, lr_scale * upd)
        cur = best[1]
        hist["loss"].append(loss)
        hist["accepted"].append(bool(accepted))
        hist["damping"].append(lam if method == "gauss-newton" else float("nan"))
        hist["seconds"].append(time.time() - t0)
        for i, k in enumerate(names):
            hist[k].append(float(np.exp(theta[i])))
            hist[f"grad_{k}"].append(float("nan") if failure else float(grad[i]))
        step_size = float(jnp.max(jnp.abs(new_theta - cur)))
        if accepted:
            last_step = step_size
        theta = new_theta
        shown = " ".join(f"{k} {float(np.exp(cur[i])):.5g}" for i, k in enumerate(names))
        bar.update(it, f"loss {best[0]:.3e} {shown}")
        if method == "gauss-newton" and stage == 2:
            # Converged when the undamped Gauss-Newton step from the best
            # point is below tol (the damped one can be shorter than the
            # remaining error); stalled when the damping saturates.
            gn = _lm_direction(best[3], best[2], 0.0)
            if float(jnp.max(jnp.abs(gn))) < tol:
                converged = True
                break
            if lam >= 1e6:
                stalled = True
                break
    bar.close()
    n_done = len(hist["loss"])
    for k in hist:
        if k != "failures":
            hist[k] = hist[k][:n_done]
    it = n_done
    final = best[1]
    recovered = {k: float(np.exp(final[i])) for i, k in enumerate(names)}
    result = CalibrationResult(names=names, initial={k: float(init[k]) for k in names},
                               recovered=recovered, true=target.true and
                               {k: target.true[k] for k in names if k in target.true},
                               iterations=it, converged=converged, loss=float(best[0]),
                               history={k: np.asarray(v) for k, v in hist.items()
                                        if k != "failures"},
                               failures=hist["failures"], stalled=stalled,
                               seconds=time.time() - t0, method=method)
    if out is not None:
        save_history(out, result, target)
    return result


def save_history(path, result: CalibrationResult, target: Target):
    """A calibration's history arrays and its result (JSON), with the target's
    source, observables and velocities, to an HDF5 file (history.write_history)."""
    write_history(path, result.history, result.as_json(), target=target.source,
                  observables=json.dumps(list(target.observables)),
                  velocities_cm_s=np.asarray(target.velocities))


def load_history(path) -> dict:
    """What ``save_history`` wrote: the history arrays and ``result`` (the result's dict)."""
    history, result, _ = read_history(path)
    return {**history, "result": result}


# ---------------------------------------------------------------------------
# Checks and maps
# ---------------------------------------------------------------------------

def gradient_check(target: Target, values: dict, *, rel_steps=None,
                   windows: Windows | None = None) -> dict:
    """``jax.grad`` of the loss (reverse mode, log parameters) against central
    finite differences at ``values``; relative error per parameter and step.

    Steps of 1e-4 and more straddle the loss's small jumps (contact, bond
    and Coulomb events) on the windows of the recovery study; 1e-5 and 1e-6
    measure the derivative (docs/calibration.md, section 1)."""
    names = tuple(values)
    check_allowed(names, CALIBRATABLE, "parameter")
    if rel_steps is None:
        # float32 resolves log K ~ 14 only to ~1e-6: no derivative to check there.
        if target.specs[0]["dtype"] != "float64":
            raise P.ParameterError("gradient_check needs a float64 target (dtype=float64): in "
                                   "float32 a central difference below 1e-4 is rounding noise")
        rel_steps = (1e-5, 1e-6)
    windows = windows or windows_from_target(target)
    loss_health = _loss_fn(windows, target, names)
    theta = jnp.log(jnp.asarray([float(values[k]) for k in names]))
    loss0, health = loss_health(theta)
    if check_health(health, values):
        raise CalibrationError("the neighbour list overflows at the check point: no gradient check")
    loss = lambda t: loss_health(t)[0]
    g = np.asarray(jax.jit(jax.grad(loss))(theta))
    gf = np.asarray(jax.jit(jax.jacfwd(loss))(theta))
    out = dict(names=names, grad=g.tolist(), grad_forward=gf.tolist(), loss=float(loss0),
               fd={}, rel_error={})
    for h in rel_steps:
        fd = []
        for i in range(len(names)):
            e = jnp.zeros_like(theta).at[i].set(h)
            fd.append((float(loss(theta + e)) - float(loss(theta - e))) / (2 * h))
        fd = np.array(fd)
        out["fd"][h] = fd.tolist()
        out["rel_error"][h] = (np.abs(g - fd) / np.maximum(np.abs(fd), 1e-300)).tolist()
    return out


def loss_grid(target: Target, names, grid: dict, *, windows: Windows | None = None) -> np.ndarray:
    """The loss over a grid of values ``grid[name]`` (1-D arrays), shape
    ``[len(grid[names[0]]), len(grid[names[1]])]`` for two parameters."""
    windows = windows or windows_from_target(target)
    loss = _loss_fn(windows, target, names)
    axes = [np.asarray(grid[k], np.float64) for k in names]
    mesh = np.meshgrid(*axes, indexing="ij")
    out = np.empty(mesh[0].shape)
    for idx in np.ndindex(out.shape):
        theta = jnp.log(jnp.asarray([m[idx] for m in mesh]))
        out[idx] = float(loss(theta)[0])
    return out
