"""An emulator posterior: a Gaussian process per statistic over every
evaluation of a protocol fit, and NUTS on it (issue 31, item 3).

The emulator. For each statistic ``j`` the training data are the members'
mean ``y_i = log s_j(theta_i)`` at every point a fit evaluated (its
common-random-number difference runs included), ``x_i = log theta_i``:

.. math::

    y_i = f(x_i) + e_i, \\quad f \\sim GP(0,\\; c^2 (1 + x^T x') +
          a^2 \\exp(-|x - x'|^2_\\ell / 2)), \\quad e_i \\sim N(0, \\alpha v_i)

The linear kernel (``c`` wide, fixed) carries the power law the statistics
follow (docs/calibration.md 12), the squared-exponential one what departs
from it; ``v_i = (se_i / s_i)^2`` is the members' squared standard error of
``log s`` at that point, so the noise varies over the box, and ``alpha``
is fitted: where every evaluation runs the same packings (a fit with
``prepare="fixed"``) their error is largely frozen into ``f`` (``alpha``
-> 0), not averaged away; where each is settled anew at its own constants
(``"candidate"``, the default) it is closer to independent, though the
seeds are shared. ``a``, ``ell`` and ``alpha`` maximise the marginal
likelihood (Rasmussen and Williams 2006, eq. 2.30; optax Adam in log
space), in float64.

The posterior. ``log theta`` uniform over the box; the target's mean of
each statistic, ``t_j = log s_target`` with ``tau_j = se / s``:

.. math::

    t_j \\sim N(\\mu_j(x),\\; \\tau_j^2 + \\sigma_j^2(x) + \\bar v_j)

with ``mu``, ``sigma^2`` the GP's predictive mean and variance and
``bar v_j`` the members' own packing error (the median over the
evaluations: the offset the evaluations share, in full, which errs on the
wide side where they do not share it), sampled with NUTS (numpyro; Hoffman and Gelman 2014).
A direction the data do not pin shows as a wide or one-sided posterior.
Shapes: ``X [n, d]``, ``y [n]``, ``v [n]``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.calibration.protocol_bootstrap import last_round

__all__ = ["GP", "fit_gp", "posterior_samples", "emulator_posterior", "truth_inside"]

LINEAR_SCALE = 10.0        # c: the power law's coefficients are O(1) in log units
JITTER = 1e-6              # on the standardised scale


@dataclasses.dataclass(frozen=True)
class GP:
    """A fitted GP (module docstring); ``predict(x) -> (mean, var)``, jax,
    differentiable in ``x [d]``."""
    X: np.ndarray
    y_mean: float
    y_scale: float
    amp: float
    ell: np.ndarray
    alpha: float
    weights: np.ndarray       # K^-1 (y - y_mean) / y_scale
    chol: np.ndarray          # cholesky(K)

    def _k(self, A, B):
        return _kernel(A, B, self.amp, self.ell, (LINEAR_SCALE / self.y_scale) ** 2)

    def predict(self, x):
        x = jnp.atleast_2d(x)
        ks = self._k(x, jnp.asarray(self.X))
        mean = ks @ jnp.asarray(self.weights)
        v = jax.scipy.linalg.solve_triangular(jnp.asarray(self.chol), ks.T, lower=True)
        var = jnp.diag(self._k(x, x)) - jnp.sum(v * v, 0)
        return (self.y_mean + self.y_scale * mean[0],
                self.y_scale ** 2 * jnp.maximum(var[0], 0.0))


def _kernel(A, B, amp, ell, lin2):
    """The kernel of the module docstring between ``A [n, d]`` and ``B [m, d]``
    (``lin2``: the linear kernel's c^2 on the standardised scale)."""
    d = (A[:, None, :] - B[None, :, :]) / ell
    return lin2 * (1.0 + A @ B.T) + amp ** 2 * jnp.exp(-0.5 * jnp.sum(d * d, -1))


def _train_cov(theta, X, lin2, vz):
    """The training points' covariance at the hyperparameters ``theta`` (log
    amp, log ell, log alpha): :func:`_kernel` plus the noise alpha v."""
    return (_kernel(X, X, jnp.exp(theta[0]), jnp.exp(theta[1:-1]), lin2)
            + jnp.diag(jnp.exp(theta[-1]) * vz + JITTER))


def fit_gp(X, y, v, *, steps: int = 600, learning_rate: float = 0.05) -> GP:
    """The GP of the module docstring on ``X [n, d]``, ``y [n]``, ``v [n]``
    (the noise variance per point, before the fitted factor alpha)."""
    import optax
    with jax.enable_x64(True):
        X = jnp.asarray(X, jnp.float64)
        y = jnp.asarray(y, jnp.float64)
        y_mean = float(jnp.mean(y))
        y_scale = float(jnp.std(y)) or 1.0
        z = (y - y_mean) / y_scale
        vz = jnp.asarray(v, jnp.float64) / y_scale ** 2
        lin2 = (LINEAR_SCALE / y_scale) ** 2
        n, d = X.shape

        def nll(theta):
            K = _train_cov(theta, X, lin2, vz)
            L = jnp.linalg.cholesky(K)
            w = jax.scipy.linalg.cho_solve((L, True), z)
            return 0.5 * z @ w + jnp.sum(jnp.log(jnp.diag(L)))

        theta = jnp.concatenate([jnp.zeros(1), jnp.zeros(d), jnp.zeros(1)])
        opt = optax.adam(learning_rate)
        state = opt.init(theta)

        @jax.jit
        def update(theta, state):
            g = jax.grad(nll)(theta)
            upd, state = opt.update(g, state)
            # Bounds keep the kernel positive-definite and alpha finite.
            return jnp.clip(optax.apply_updates(theta, upd), -8.0, 5.0), state
        for _ in range(steps):
            theta, state = update(theta, state)
        K = _train_cov(theta, X, lin2, vz)
        L = jnp.linalg.cholesky(K)
        return GP(X=np.asarray(X), y_mean=y_mean, y_scale=y_scale,
                  amp=float(jnp.exp(theta[0])), ell=np.asarray(jnp.exp(theta[1:-1])),
                  alpha=float(jnp.exp(theta[-1])),
                  weights=np.asarray(jax.scipy.linalg.cho_solve((L, True), z)),
                  chol=np.asarray(L))


def posterior_samples(gps, t, tau2, lo, hi, *, member_var=None, num_warmup: int = 500,
                      num_samples: int = 2000, seed: int = 0) -> dict:
    """NUTS samples of ``x = log theta`` (module docstring): ``gps`` one per
    statistic, ``t [R]`` the target's log statistics with variances
    ``tau2 [R]``, ``member_var [R]`` the members' own (default 0), ``lo,
    hi [d]`` the box. Returns ``{"x": [S, d], "r_hat": [d], "n_eff": [d]}``."""
    import numpyro
    import numpyro.distributions as dist
    from numpyro.diagnostics import effective_sample_size, split_gelman_rubin
    from numpyro.infer import MCMC, NUTS
    with jax.enable_x64(True):
        t = jnp.asarray(t, jnp.float64)
        extra = jnp.asarray(tau2, jnp.float64) + (0.0 if member_var is None else
                                                  jnp.asarray(member_var, jnp.float64))
        lo, hi = jnp.asarray(lo, jnp.float64), jnp.asarray(hi, jnp.float64)

        def model():
            x = numpyro.sample("x", dist.Uniform(lo, hi).to_event(1))
            for j, gp in enumerate(gps):
                m, var = gp.predict(x)
                numpyro.sample(f"t{j}", dist.Normal(m, jnp.sqrt(var + extra[j])), obs=t[j])
        chains = 2
        mcmc = MCMC(NUTS(model), num_warmup=num_warmup, num_samples=num_samples,
                    num_chains=chains, chain_method="sequential", progress_bar=False)
        mcmc.run(jax.random.PRNGKey(seed))
        x = np.asarray(mcmc.get_samples(group_by_chain=True)["x"])    # [C, S, d]
        return dict(x=x.reshape(-1, x.shape[-1]), r_hat=np.asarray(split_gelman_rubin(x)),
                    n_eff=np.asarray(effective_sample_size(x)))


def emulator_posterior(fit, box: dict, *, num_warmup: int = 500, num_samples: int = 2000,
                       seed: int = 0) -> dict:
    """The emulator posterior of a :class:`~jaxgran.calibration.protocol_fit.ProtocolFit`
    over ``box`` (``{name: (lo, hi)}``, the fit's): every evaluation of the
    last ``round`` of ``fit.evaluations`` trains the GP of each of its rows. Returns, per
    parameter, the posterior median and the 2.5/16/84/97.5 % quantiles, the
    samples' ``r_hat`` and ``n_eff``, and per row the GP's ``amp``, ``ell``
    and ``alpha``."""
    names = list(fit.estimate)
    rows = fit.rows
    # Other rounds' members differ from the estimate's by their packings.
    last = last_round(fit.evaluations)
    gps, t, tau2, mvar = [], [], [], []
    tm = np.asarray(fit.statistics["target_mean"])
    ts = np.asarray(fit.statistics["target_se"])
    for j, row in enumerate(rows):
        X, y, v = [], [], []
        for e in last:
            if row not in e["rows"]:
                continue
            per = np.asarray(e["member_stats"][e["rows"].index(row)], np.float64)
            m = per.mean()
            X.append([math.log(e["values"][k]) for k in names])
            y.append(math.log(abs(m)))
            v.append((per.std(ddof=1) / math.sqrt(len(per)) / abs(m)) ** 2)
        gps.append(fit_gp(np.asarray(X), np.asarray(y), np.asarray(v)))
        t.append(math.log(abs(tm[j])))
        tau2.append((ts[j] / tm[j]) ** 2)
        mvar.append(float(np.median(v)))
    lo = np.log([box[k][0] for k in names])
    hi = np.log([box[k][1] for k in names])
    s = posterior_samples(gps, np.asarray(t), np.asarray(tau2), lo, hi,
                          member_var=np.asarray(mvar), num_warmup=num_warmup,
                          num_samples=num_samples, seed=seed)
    qs = {"q02.5": 2.5, "q16": 16.0, "q50": 50.0, "q84": 84.0, "q97.5": 97.5}
    return dict(
        method="emulator: GP per statistic over every evaluation, NUTS (numpyro)",
        quantiles={k: {q: float(np.exp(np.percentile(s["x"][:, i], p))) for q, p in qs.items()}
                   for i, k in enumerate(names)},
        r_hat={k: float(s["r_hat"][i]) for i, k in enumerate(names)},
        n_eff={k: float(s["n_eff"][i]) for i, k in enumerate(names)},
        emulators={row: dict(amp=g.amp, ell=g.ell.tolist(), alpha=g.alpha, n=len(g.X))
                   for row, g in zip(rows, gps)},
        estimators=fit.estimators)


def truth_inside(quantiles: dict, truth: dict) -> dict:
    """Whether each ``truth[name]`` lies in the central 68 % and 95 %
    intervals of ``quantiles[name]`` (keys q16, q84, q02.5, q97.5):
    ``{"truth_inside_68": {name: bool}, "truth_inside_95": {...}}``."""
    return dict(truth_inside_68={k: bool(quantiles[k]["q16"] <= v <= quantiles[k]["q84"])
                                 for k, v in truth.items()},
                truth_inside_95={k: bool(quantiles[k]["q02.5"] <= v <= quantiles[k]["q97.5"])
                                 for k, v in truth.items()})
