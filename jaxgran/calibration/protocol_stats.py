"""The statistics of each protocol, per member, as differentiable functions
of the constants (issue 31, items 1-2).

* ringdown: ``frequency_hz`` and ``damping_ratio`` of the cover's mode
  (analysis.ringdown.mode_fit) and ``beta = 2 sigma / omega^2``, the
  stiffness-proportional damping of the mode. For the linear contact law
  of equal disks c_n / k_n = gamma m_eff / (Y r_eff^2) is one number for
  every pair (and half of it for every wall contact), so the damping matrix
  is nearly ``beta K`` and every mode has ``sigma = beta omega^2 / 2``:
  beta carries gamma / Y with the packing's geometry divided out, where
  zeta and f each vary by 20-30 % between packings
  (docs/calibration.md section 12);
* steady shear: ``force_x_mean`` (``-<F_x>``, the shear force on the
  cover, > 0), ``force_y_mean`` and ``height_mean`` over the record;
* velocity step: the shear force before the step, at the new rate (the
  step's second half) and after the return (the last half), their
  difference ``rate_contrast``, and ``transient_up``, the mean over the
  first 5 ms after the step up minus the new rate's.

Which derivative serves which statistic: a ringdown of a settled packing
is close to linear and contracting, so ``jax.jacfwd`` through it is the
derivative of the statistic of each packing, and its mean over packings
is that of the ensemble mean (``ESTIMATORS``); sheared statistics are
chaotic and use common-random-number differences over the batch.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxgran.analysis.ringdown import mode_fit
from jaxgran.engine.protocols import make_protocol
from jaxgran.model.advance import Forward
from jaxgran.model import params as P

ESTIMATORS = {"ringdown": "jacfwd", "steady": "crn-difference",
              "velocity_step": "crn-difference"}
STATISTICS = {"ringdown": ("frequency_hz", "damping_ratio", "beta"),
              "steady": ("force_x_mean", "force_y_mean", "height_mean"),
              "velocity_step": ("force_before", "force_stepped", "force_after", "rate_contrast",
                                "transient_up")}


def protocol_statistics(protocol, sig: dict, record_dt: float) -> dict:
    """``{name: [B]}``, the statistics of ``protocol`` (module docstring)
    from its program's signals (``[B, T]`` each)."""
    lag = protocol.lag_samples(record_dt) if protocol.kind == "ringdown" else 0
    # One compiled program per protocol and shape: run op by op, the
    # statistics compiled each operation anew for every new shape and
    # tracer, about 6 s per ringdown fit (a --quick fit spent a fifth of
    # its time here).
    return _statistics(protocol, lag, sig, record_dt)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _statistics(protocol, lag, sig, record_dt):
    if protocol.kind == "ringdown":
        fit = mode_fit(sig["cover_height"], record_dt, lag)
        w = 2 * jnp.pi * fit["frequency_hz"]
        return dict(frequency_hz=fit["frequency_hz"], damping_ratio=fit["damping_ratio"],
                    beta=2 * fit["decay_rate"] / w ** 2)
    fx = -sig["cover_force_x"]
    if protocol.kind == "steady":
        return dict(force_x_mean=fx.mean(-1), force_y_mean=sig["cover_force_y"].mean(-1),
                    height_mean=sig["cover_height"].mean(-1))
    t = sig["time"][0]
    t_up = protocol.warmup_s + protocol.before_s
    t_dn = t_up + protocol.step_s

    def seg(a0, a1):
        keep = ((t > a0) & (t <= a1)).astype(fx.dtype)
        return (fx * keep).sum(-1) / keep.sum()
    out = dict(force_before=seg(protocol.warmup_s, t_up),
               force_stepped=seg(t_up + 0.5 * protocol.step_s, t_dn),
               force_after=seg(t_dn + 0.5 * protocol.after_s, t_dn + protocol.after_s))
    out["rate_contrast"] = out["force_stepped"] - out["force_before"]
    out["transient_up"] = seg(t_up, t_up + 0.005) - out["force_stepped"]
    return out


def statistics_fn(system, protocol, *, policy=None):
    """``f(values, state=None) -> (stats, health)``: ``values`` (``{name:
    scalar}``, or ``[B]`` per member) substituted into every member of
    ``system``, the protocol run from its states (or from ``state``, other
    settled states of the same shapes), and its statistics ``{name: [B]}``;
    pure, so ``jax.jacfwd`` goes through it in ``values`` (``policy``:
    ``advance.Forward()`` by default; ``Differentiable()`` for
    ``jax.grad``)."""
    run = make_protocol(system, protocol, policy=Forward() if policy is None else policy)
    p0 = system.params

    def f(values, state=None):
        sig, health = run(P.substitute(p0, values), state)
        return protocol_statistics(protocol, sig, run.record_dt), health
    f.run = run
    return f
