"""Projected gradient optimisation of a design in a box, with a noisy objective, and an SPSA baseline.

The design is x = (A, B, C) in *coded* units, x_i = (X_i - centre_i) / half_range_i
(:mod:`design.doe`), over the paper's ranges A 70-150 r/min, B 1-5 mm, C 0-10 deg (``RANGES``),
so the box is [-1, 1]^3.  Everything below is generic: a box, an objective with its gradient and
a noise model.  A device window (``jaxdem.device.window``) provides the objective through the
:class:`DesignObjective` protocol.

Objective (what the RSM's desirability answers: minimise G1 and G2)
---------------------------------------------------------------------
Responses y = (G1, G2) are smooth surrogates of the design.  The scalar to minimise is

* **Derringer desirability** (:func:`desirability_scalarisation`), with the same goals and
  formula as :mod:`design.desirability` (Derringer & Suich 1980):
  ``f(y) = 1 - D(y) + penalty * sum_i p_i(y_i)``, D = (prod d_i^r_i)^(1/sum r_i), d_i the
  individual desirability; p_i = max(0, (y_i - high_i)/(high_i - low_i)) for a minimised
  response (max(0, (low_i - y_i)/(...)) maximised, both sides for a target) is zero wherever
  every response is inside its acceptable range, so there f = 1 - D exactly; outside, it gives
  the gradient that the flat d_i = 0 plateau lacks.  Default goals: both minimised with the
  bounds the reference RSM uses (:func:`reference_goals`): for the committed reference, jaxdem's
  own RSM on its device runs, the observed ranges of those runs (``models.*.goal`` in
  ``rsm_optimum.json``); for the paper's RSM (the fallback, and the synthetic test problem), the
  observed ranges of Table 8 (G1 2.63-12.20 %, G2 1.28-7.05 %, Eq. 5; :func:`table8_goals`).
* **weighted sum** (:func:`weighted_sum_scalarisation`): f(y) = sum_i w_i s_i(y_i) / sum_i w_i,
  s_i = (y_i - low_i)/(high_i - low_i) for a minimised response ((high_i - y_i)/(...)
  maximised, |y_i - T_i|/(...) target).

Noise model (:func:`responses_objective`)
-----------------------------------------
One sample k (a mixture plan, a snapshot) gives y_k(x) = mu(x) + e_k(x), the e_k independent,
mean zero, covariance Sigma(x).  One evaluation with key ``key`` draws K samples from
``jax.random.split(key, K)`` and returns f(ybar), ybar = mean_k y_k, its gradient, and the
standard errors se(ybar_i) = std_k(y_ik)/sqrt(K) (ddof 1) and, by the delta method,
se(f) = sqrt(grad_y f . Cov_k(y) . grad_y f / K).  f(ybar) has a bias O(1/K) from the curvature
of f.  **Common random numbers**: the same key gives the same K samples, so differences between
designs (SPSA's two points, finite differences, successive iterates under ``crn="fixed"``)
carry no sampling noise of their own.  With ``crn="fixed"`` the optimiser minimises the
sample-average objective of one set of K samples (sample-average approximation); with
``crn="fresh"`` iteration i uses ``jax.random.fold_in(key, i)`` (stochastic approximation).

Optimiser (:func:`minimise`)
----------------------------
optax Adam (``optax.chain(scale_by_adam, scale_by_learning_rate(schedule))``) on the
projected gradient, then projection onto the box after each update:
x_{i+1} = P(x_i + adam(Pg_i)), P(x) = clip(x, lo, hi).  The projected gradient Pg zeroes the
components that push outward at an active bound (g_j > 0 at x_j = lo_j, g_j < 0 at x_j = hi_j,
for minimisation); those components are reported separately (``outward``), so at the paper's
optimum (B and C at their upper bounds) one sees how hard the objective pushes on the bounds.
Step-size schedule: cosine decay from ``learning_rate`` to ``final_lr_fraction`` of it over
``max_iterations`` (or exponential/constant).  After each move ``rewarm(x)`` is called.

Stopping rule (first to hold, evaluated after the evaluation of iterate i):
``"gtol"`` ||Pg_i||_2 < gtol (coded units) on ``patience`` consecutive iterates;
``"stall"`` the best value of the last ``stall_iterations`` iterates is not lower than the
best before them by more than ``ftol``; ``"max_iterations"`` i = max_iterations (so at most
max_iterations updates and max_iterations + 1 evaluations).  The final design is the last
iterate (it has been evaluated).  A non-finite value or gradient raises
:class:`jaxdem.SimulationError` naming the iteration and the window (``aux["window"]``).

SPSA baseline (:func:`spsa`)
----------------------------
Spall (1998), "Implementation of the simultaneous perturbation algorithm for stochastic
optimization", IEEE Trans. Aerosp. Electron. Syst. 34(3): Delta_k Rademacher,
x_pm = P(x_k +- c_k Delta_k), g_hat_j = (f(x_+) - f(x_-)) / (x_+j - x_-j) (the two points
with the same key: common random numbers), x_{k+1} = P(x_k - a_k g_hat),
a_k = a / (k + 1 + S)^0.602, c_k = c / (k + 1)^0.101, S = 0.1 * iterations.  ``a`` is set so
that the first step's size is ``step0`` from the mean |g_hat| of ``calibration`` estimates at
x_0, and the design returned is the mean of the last ``average`` fraction of the iterates
(iterate averaging, Polyak & Juditsky 1992; it stays in the box, which is convex).  No other
stopping rule: SPSA spends its budget.  Note that at an active bound the outward component of
the gradient enters every other component's estimate as noise (g_hat_j = g_j + sum_{l != j}
g_l (x_+l - x_-l) / (x_+j - x_-j)), so a free coordinate next to pushed bounds converges slowly.
Budget: counted in objective evaluations; a value costs 1, a value and gradient costs
``objective.grad_cost``; the calibration, every iteration (2 values) and the final value at the
returned design are charged.  :func:`equal_budget` gives the budget of a gradient run.

Protocol (:class:`DesignObjective`, what a device window provides)
------------------------------------------------------------------
``value_and_grad(x_coded (3,), key) -> (value (), grad (3,) d value / d x_coded, aux dict)``;
optional ``value(x_coded, key) -> (value, aux)`` (cheaper, used by SPSA and finite
differences), ``rewarm(x_coded) -> dict | None`` (called after each design move, e.g. to
re-warm snapshots), ``full_run_steps`` (time steps of one full 1 s production run, to count
costs in full-run equivalents) and ``grad_cost`` (cost of one ``value_and_grad`` in values).
``aux`` keys read here, all optional: ``responses`` {name: K-mean value}, ``responses_se``,
``desirability``, ``value_se``, ``forward_steps`` (time steps of one system that the call ran,
summed over samples), ``window`` (names the window in error messages).  ``rewarm``'s dict may
carry ``forward_steps`` too.

CLI (the contract other tools call)::

    python -m design.optimise --start A,B,C [--iterations N] [--horizon H] [--plans K] [--seed S]
        [--objective device|test] [--method adam|spsa] [--reference PATH] [--float32] --json

prints ``{"trajectory": [{"A","B","C","objective","grad":[dA,dB,dC]}, ...],
"final": {"A","B","C","G1","G2","desirability"}, "reference": {"A","B","C"},
"reference_source": str, "goals": {"G1": {"kind","low","high"}, "G2": ...}, "goals_source": str,
"cost": {"forward_steps","full_run_equivalents","wall_s"}}``; A, B, C in
natural units, ``grad`` the objective's gradient per natural unit (per r/min, mm, deg),
``final`` the surrogate responses at the final design.  ``reference`` is the RSM optimum it
is checked against, from ``experiments/results/device/rsm_optimum.json`` (``{"A","B","C"}``
at the top level or under ``"optimum"``); when that default file is missing, the paper RSM's
optimum computed by :mod:`design.rsm` from the packaged Table 8 (full quadratic models, G2
on the 1/sqrt scale, desirability with Table 8's observed bounds).  ``--objective device``
imports ``jaxdem.device.window.make_objective(start=(A, B, C), horizon=H, plans=K, seed=S)``,
which returns a :class:`DesignObjective`; ``--objective test`` is :func:`synthetic_objective`
(the horizon does not enter it).  ``--method spsa`` runs the SPSA baseline with the budget of
an Adam run of N iterations (:func:`equal_budget`); its trajectory's ``objective`` is then the
mean of the two perturbed values, its ``grad`` the SPSA estimate, and the last entry (the
averaged design, where no estimate is made) has ``grad`` null.  ``forward_steps`` sums the
objective's ``aux["forward_steps"]``, the re-warming's and the objective's ``setup_steps`` (a
window's warm-up and snapshots; also given alone as ``setup_steps``); ``full_run_equivalents`` is
forward_steps / ``full_run_steps`` (0 when nothing was simulated, null when the objective does
not state ``full_run_steps``); ``work_full_run_equivalents`` also charges each gradient window
``grad_cost`` windows' worth of steps (``gradient_steps``: the steps of the windows whose
gradient was taken); ``stop`` is the stopping rule that ended the run; ``wall_s`` includes
building the objective and compiling.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxdem.errors import ConfigError, SimulationError

from .desirability import Goal
from .doe import coded_to_natural, natural_to_coded

__all__ = [
    "RANGES", "FACTORS", "DEFAULT_HORIZON", "DEFAULT_PLANS", "DEFAULT_ITERATIONS", "REFERENCE_PATH",
    "Box", "coded_box", "project", "ProjectedGradient", "projected_gradient",
    "Scalarisation", "desirability_scalarisation", "weighted_sum_scalarisation", "jax_desirability",
    "jax_overall", "table8_goals", "reference_goals",
    "DesignObjective", "responses_objective", "SyntheticProblem", "synthetic_objective",
    "OptimiserConfig", "ProjectedOptimizer", "projected_adam", "make_schedule", "minimise",
    "SPSAConfig", "spsa", "equal_budget", "OptimiseResult",
    "load_reference", "paper_rsm_optimum", "parse_design", "build_objective", "run", "run_args", "main",
]

FACTORS = ("A", "B", "C")
RANGES = {"A": (70.0, 150.0), "B": (1.0, 5.0), "C": (0.0, 10.0)}
UNITS = {"A": "r/min", "B": "mm", "C": "deg"}
DEFAULT_HORIZON = 50           # window length H in time steps (also gradcheck's default): the largest H whose
                               # device-window AD agrees with FD within 10 % (jaxdem.device.window, measured)
DEFAULT_PLANS = 3              # samples K per evaluation (mixture plans), >= 3 as the RSM runs
DEFAULT_ITERATIONS = 40
ROOT = Path(__file__).resolve().parents[1]
REFERENCE_PATH = ROOT / "experiments" / "results" / "device" / "rsm_optimum.json"
_HALF = np.array([(hi - lo) / 2 for lo, hi in RANGES.values()])


# ================================================================ box
class Box(NamedTuple):
    """Axis-aligned box lo <= x <= hi; lo, hi of shape (d,)."""
    lo: jax.Array
    hi: jax.Array


def coded_box(d: int = 3) -> Box:
    """The coded box [-1, 1]^d."""
    return Box(-jnp.ones(d), jnp.ones(d))


def project(box: Box, x):
    """Euclidean projection onto the box, P(x) = clip(x, lo, hi) (exact at the bounds)."""
    return jnp.clip(x, box.lo, box.hi)


class ProjectedGradient(NamedTuple):
    """pg: the projected gradient; outward: g - pg, the components pushing outward at active
    bounds; at_lower/at_upper: active-bound masks; norm: ||pg||_2."""
    pg: jax.Array
    outward: jax.Array
    at_lower: jax.Array
    at_upper: jax.Array
    norm: jax.Array


def projected_gradient(box: Box, x, g, tol: float = 1e-12) -> ProjectedGradient:
    """For minimisation: component j is zeroed when x_j <= lo_j + tol*(hi_j - lo_j) and g_j > 0
    (descent would leave through lo) or x_j >= hi_j - tol*(hi_j - lo_j) and g_j < 0.  Then
    x - t*pg stays in the box for small t > 0, and pg = 0 is the KKT condition of the box."""
    x, g = jnp.asarray(x), jnp.asarray(g)
    width = box.hi - box.lo
    at_lo = x <= box.lo + tol * width
    at_hi = x >= box.hi - tol * width
    out = (at_lo & (g > 0)) | (at_hi & (g < 0))
    pg = jnp.where(out, 0.0, g)
    return ProjectedGradient(pg, g - pg, at_lo, at_hi, jnp.sqrt(jnp.sum(pg * pg)))


# ================================================================ objective
def table8_goals() -> dict[str, Goal]:
    """Both responses minimised with the bounds the paper's RSM uses: the observed ranges of
    the packaged Table 8 (G1 2.63-12.20 %, G2 1.28-7.05 %, Eq. 5)."""
    g1, g2 = _table8()[1:]
    return {"G1": Goal("min", float(g1.min()), float(g1.max())),
            "G2": Goal("min", float(g2.min()), float(g2.max()))}


def jax_desirability(y, goal: Goal):
    """Individual desirability d(y) of :func:`design.desirability.desirability`, in jax.numpy
    and gradient-safe: u^w is taken through a double ``where`` so that u = 0 with w < 1 has a
    zero (not NaN) gradient."""
    lo, hi = goal.low, goal.high

    def power(u, w):
        pos = u > 0
        return jnp.where(pos, jnp.where(pos, u, 1.0) ** w, 0.0)

    if goal.kind == "min":
        return power((hi - jnp.clip(y, lo, hi)) / (hi - lo), goal.weight)
    if goal.kind == "max":
        return power((jnp.clip(y, lo, hi) - lo) / (hi - lo), goal.weight)
    t = goal.target
    d = jnp.where(y <= t, power((jnp.clip(y, lo, t) - lo) / (t - lo), goal.weight),
                  power((hi - jnp.clip(y, t, hi)) / (hi - t), goal.weight2))
    return jnp.where((y < lo) | (y > hi), 0.0, d)


def jax_overall(ds, importances):
    """D = (prod d_i^r_i)^(1/sum r_i) of :func:`design.desirability.overall`; ds: (m,) array.
    Any d_i = 0 gives D = 0; log d_i is taken through a double ``where``."""
    r = jnp.asarray(importances, dtype=ds.dtype)
    pos = ds > 0
    logd = jnp.log(jnp.where(pos, ds, 1.0))
    return jnp.where(jnp.all(pos), jnp.exp(jnp.sum(r * logd) / jnp.sum(r)), 0.0)


class Scalarisation(NamedTuple):
    """names: response order of y; value(y (m,)) -> scalar to minimise; desirability(y) -> D."""
    names: tuple
    value: Callable
    desirability: Callable


def _check_goals(goals: Mapping[str, Goal]) -> tuple:
    if not goals:
        raise ConfigError("goals: need at least one response goal")
    for name, g in goals.items():
        if not isinstance(g, Goal):
            raise ConfigError(f"goals[{name!r}]: expected a design.desirability.Goal, got {type(g).__name__}")
    return tuple(goals)


def desirability_scalarisation(goals: Mapping[str, Goal] | None = None, penalty: float = 1.0) -> Scalarisation:
    """f(y) = 1 - D(y) + penalty * sum_i p_i(y_i) (module docstring); goals default to
    :func:`reference_goals` (the bounds of the RSM the optimiser is checked against).
    penalty >= 0 (0 gives plain 1 - D)."""
    goals = reference_goals()[0] if goals is None else dict(goals)
    names = _check_goals(goals)
    if not (np.isfinite(penalty) and penalty >= 0):
        raise ConfigError(f"penalty: must be finite and >= 0, got {penalty}")
    gl = [goals[n] for n in names]
    imp = [g.importance for g in gl]

    def D(y):
        return jax_overall(jnp.stack([jax_desirability(y[i], g) for i, g in enumerate(gl)]), imp)

    def outside(y):
        tot = 0.0
        for i, g in enumerate(gl):
            span = g.high - g.low
            over, under = jax.nn.relu((y[i] - g.high) / span), jax.nn.relu((g.low - y[i]) / span)
            tot = tot + (over if g.kind == "min" else under if g.kind == "max" else over + under)
        return tot

    return Scalarisation(names, lambda y: 1.0 - D(y) + penalty * outside(y), D)


def weighted_sum_scalarisation(goals: Mapping[str, Goal] | None = None,
                               weights: Mapping[str, float] | None = None) -> Scalarisation:
    """f(y) = sum_i w_i s_i(y_i) / sum_i w_i (module docstring); weights default to 1 each.
    ``desirability`` still reports Derringer's D with the same goals."""
    goals = reference_goals()[0] if goals is None else dict(goals)
    names = _check_goals(goals)
    weights = {n: 1.0 for n in names} if weights is None else dict(weights)
    extra = set(weights) - set(names)
    if extra:
        raise ConfigError(f"weights: unknown response(s) {sorted(extra)}; responses are {list(names)}")
    w = np.array([float(weights.get(n, 0.0)) for n in names])
    if not (np.all(np.isfinite(w)) and np.all(w >= 0) and w.sum() > 0):
        raise ConfigError(f"weights: must be finite, >= 0 and not all 0, got {dict(zip(names, w))}")
    gl = [goals[n] for n in names]
    D = desirability_scalarisation(goals).desirability

    def value(y):
        s = []
        for i, g in enumerate(gl):
            span = g.high - g.low
            s.append((y[i] - g.low) / span if g.kind == "min" else (g.high - y[i]) / span if g.kind == "max"
                     else jnp.abs(y[i] - g.target) / span)
        return jnp.dot(jnp.asarray(w / w.sum()), jnp.stack(s))

    return Scalarisation(names, value, D)


# ================================================================ protocol
class DesignObjective(NamedTuple):
    """A design objective, optax-style: a tuple of functions (module docstring, "Protocol").

    value_and_grad(x_coded (d,), key) -> (value (), grad (d,), aux dict)
    value(x_coded, key) -> (value, aux) or None (then value_and_grad's value is used)
    rewarm(x_coded) -> dict | None, or None: called after each design move
    full_run_steps: time steps of one full 1 s production run (cost unit), or None
    grad_cost: cost of one value_and_grad in value evaluations (SPSA's budget); 4 by default,
        the forward-mode count (a primal and 3 tangents); a window states its measured ratio.
    setup_steps: time steps simulated to build the objective (a window's warm-up run and
        snapshots), charged once to every optimisation that builds it.
    """
    value_and_grad: Callable
    value: Callable | None = None
    rewarm: Callable | None = None
    full_run_steps: int | None = None
    grad_cost: float = 4.0
    setup_steps: int = 0


def _host(tree):
    """aux with jax/numpy scalars -> Python floats/lists (strict-JSON friendly)."""
    if isinstance(tree, Mapping):
        return {k: _host(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [_host(v) for v in tree]
    if isinstance(tree, (jax.Array, np.ndarray, np.generic)):
        a = np.asarray(tree)
        if a.ndim == 0:
            return a.item()
        return a.tolist()
    return tree


def responses_objective(responses: Callable, scalarisation: Scalarisation, plans: int, *, mode: str = "forward",
                        steps_per_sample: int = 0, full_run_steps: int | None = None,
                        grad_cost: float | None = None, rewarm: Callable | None = None,
                        window: str | None = None) -> DesignObjective:
    """Build a :class:`DesignObjective` from one sample's responses (noise model: module docstring).

    responses(x_coded (d,), key) -> y (m,), pure JAX, in ``scalarisation.names`` order; one
    sample (one plan/snapshot).  K = ``plans`` samples are drawn from ``jax.random.split(key, K)``
    and ``vmap``-ed.  mode "forward": ``jax.jacfwd`` of ybar (d tangents, nothing stored for a
    backward pass), then grad = grad_y f(ybar) . J; "reverse": ``jax.value_and_grad``.  Both
    functions are jitted once (static shapes).  aux: responses, responses_se, desirability,
    value_se (None for K = 1), forward_steps = K * steps_per_sample, window.
    """
    if not (isinstance(plans, (int, np.integer)) and plans >= 1):
        raise ConfigError(f"plans: must be a positive integer, got {plans!r}")
    if mode not in ("forward", "reverse"):
        raise ConfigError(f"mode: must be 'forward' or 'reverse', got {mode!r}")
    K, names, f = int(plans), scalarisation.names, scalarisation.value

    def samples(x, key):
        return jax.vmap(lambda k: responses(x, k))(jax.random.split(key, K))      # (K, m)

    def stats(ys, v):
        ybar = ys.mean(axis=0)
        if K == 1:
            return jnp.full_like(ybar, jnp.nan), jnp.nan
        dev = ys - ybar
        cov = dev.T @ dev / (K - 1)
        gy = jax.grad(f)(jax.lax.stop_gradient(ybar))
        var_f = jnp.maximum(gy @ cov @ gy, 0.0) / K
        return jnp.sqrt(jnp.diagonal(cov) / K), jnp.sqrt(var_f)

    def _vg(x, key):
        if mode == "reverse":
            def total(x):
                ys = samples(x, key)
                return f(ys.mean(axis=0)), ys
            (v, ys), g = jax.value_and_grad(total, has_aux=True)(x)
        else:
            def mean_y(x):
                ys = samples(x, key)
                return ys.mean(axis=0), ys
            J, ys = jax.jacfwd(mean_y, has_aux=True)(x)                                 # (m, d)
            ybar = ys.mean(axis=0)
            v, gy = jax.value_and_grad(f)(ybar)
            g = gy @ J
        ys = jax.lax.stop_gradient(ys)
        se_y, se_v = stats(ys, v)
        return v, g, ys.mean(axis=0), se_y, se_v, scalarisation.desirability(ys.mean(axis=0))

    def _v(x, key):
        ys = samples(x, key)
        ybar = ys.mean(axis=0)
        v = f(ybar)
        se_y, se_v = stats(ys, v)
        return v, ybar, se_y, se_v, scalarisation.desirability(ybar)

    jvg, jv = jax.jit(_vg), jax.jit(_v)

    def aux(ybar, se_y, se_v, D):
        ybar, se_y = np.asarray(ybar), np.asarray(se_y)
        se = float(se_v)
        return {"responses": {n: float(ybar[i]) for i, n in enumerate(names)},
                "responses_se": {n: (float(se_y[i]) if K > 1 else None) for i, n in enumerate(names)},
                "desirability": float(D), "value_se": se if K > 1 else None,
                "forward_steps": K * int(steps_per_sample), "window": window}

    def value_and_grad(x, key):
        v, g, ybar, se_y, se_v, D = jvg(x, key)
        return v, g, aux(ybar, se_y, se_v, D)

    def value(x, key):
        v, ybar, se_y, se_v, D = jv(x, key)
        return v, aux(ybar, se_y, se_v, D)

    return DesignObjective(value_and_grad, value, rewarm, full_run_steps,
                           float(4.0 if grad_cost is None else grad_cost))


# ================================================================ synthetic problem
@dataclasses.dataclass(frozen=True)
class SyntheticProblem:
    """Linear responses with per-sample linear noise, desirability with active bounds.

    y_i(x) = level_i + slope_i . x + sigma_level z_i0 + sigma_slope z_i . x, z ~ N(0, 1) per
    sample (key).  Defaults: G1 = 5.5 - 2.2 xA - 0.6 xB - 0.3 xC, G2 = 3.5 + 1.2 xA - 0.8 xB
    - 0.2 xC (G1 falls and G2 rises with speed as in the paper; both fall with B and C).
    With min goals, D = sqrt(d1 d2) rises with xB and xC, so the optimum has B and C at their
    upper bounds, and in A it maximises log(u1 + beta xA) + log(u2 - gamma xA), u_i =
    high_i - level_i - slope_iB - slope_iC, beta = -slope_1A, gamma = slope_2A:
    xA* = (beta u2 - gamma u1) / (2 beta gamma) (:meth:`optimum`; 0.1686 with Table 8's goals).
    """
    level: tuple = (5.5, 3.5)
    slope: tuple = ((-2.2, -0.6, -0.3), (1.2, -0.8, -0.2))
    sigma_level: float = 0.15
    sigma_slope: float = 0.05

    def draw(self, key):
        """(z0 (m,), Z (m, d)) of one sample."""
        m, d = np.shape(self.slope)
        z = jax.random.normal(key, (m, d + 1))
        return z[:, 0], z[:, 1:]

    def responses(self, x, key):
        z0, Z = self.draw(key)
        a, S = jnp.asarray(self.level), jnp.asarray(self.slope)
        return a + S @ x + self.sigma_level * z0 + self.sigma_slope * (Z @ x)

    def mean_coefficients(self, key=None, plans: int = 1):
        """(level (m,), slope (m, d)) of the K-sample mean for ``key`` (None: noise-free)."""
        a, S = np.asarray(self.level, float), np.asarray(self.slope, float)
        if key is None:
            return a, S
        z0, Z = jax.vmap(self.draw)(jax.random.split(key, plans))
        return a + self.sigma_level * np.asarray(z0).mean(0), S + self.sigma_slope * np.asarray(Z).mean(0)

    def optimum(self, goals: Mapping[str, Goal] | None = None, key=None, plans: int = 1) -> np.ndarray:
        """Coded optimum of 1 - D for two minimised responses (class docstring); raises
        ValueError where the closed form's premises (B, C slopes negative, responses inside
        their ranges at the optimum) do not hold."""
        goals = table8_goals() if goals is None else goals
        (g1, g2) = [goals[n] for n in ("G1", "G2")]
        a, S = self.mean_coefficients(key, plans)
        if not (np.all(S[:, 1:] < 0) and S[0, 0] < 0 < S[1, 0]):
            raise ValueError(f"closed form needs slopes dB, dC < 0 and dG1/dA < 0 < dG2/dA, got {S}")
        u1, u2 = g1.high - a[0] - S[0, 1:].sum(), g2.high - a[1] - S[1, 1:].sum()
        beta, gamma = -S[0, 0], S[1, 0]
        xa = float(np.clip((beta * u2 - gamma * u1) / (2 * beta * gamma), -1, 1))
        x = np.array([xa, 1.0, 1.0])
        y = a + S @ x
        if not (g1.low < y[0] < g1.high and g2.low < y[1] < g2.high):
            raise ValueError(f"closed form needs both responses inside their ranges at the optimum, got {y}")
        return x


def synthetic_objective(plans: int = DEFAULT_PLANS, problem: SyntheticProblem | None = None,
                        scalarisation: Scalarisation | None = None, mode: str = "forward") -> DesignObjective:
    """The cheap test objective: :class:`SyntheticProblem` with desirability on Table 8's bounds
    (the problem is built around the paper's ranges; :meth:`SyntheticProblem.optimum` uses the
    same goals).  It runs no simulation (forward_steps 0); grad_cost 4 as for a 3-tangent
    forward window."""
    problem = SyntheticProblem() if problem is None else problem
    scal = desirability_scalarisation(table8_goals()) if scalarisation is None else scalarisation
    return responses_objective(problem.responses, scal, plans, mode=mode, window="synthetic")


# ================================================================ optimiser
def make_schedule(kind: str, learning_rate: float, steps: int, final_fraction: float):
    """optax schedule: "cosine" lr -> final_fraction*lr over ``steps``; "exponential" the same
    end points geometrically; "constant"."""
    if kind == "cosine":
        return optax.cosine_decay_schedule(learning_rate, max(int(steps), 1), alpha=final_fraction)
    if kind == "exponential":
        return optax.exponential_decay(learning_rate, max(int(steps), 1), final_fraction)
    if kind == "constant":
        return optax.constant_schedule(learning_rate)
    raise ConfigError(f"schedule: must be cosine, exponential or constant, got {kind!r}")


@dataclasses.dataclass(frozen=True)
class OptimiserConfig:
    """Adam + schedule + stopping rule (module docstring); lengths in coded units."""
    learning_rate: float = 0.2
    schedule: str = "cosine"
    final_lr_fraction: float = 0.02
    b1: float = 0.5             # less momentum than Adam's 0.9: less overshoot past an optimum near a bound
    b2: float = 0.9
    max_iterations: int = DEFAULT_ITERATIONS
    gtol: float = 1e-5
    patience: int = 3
    stall_iterations: int = 20
    ftol: float = 1e-10
    crn: str = "fixed"

    def check(self) -> None:
        pos = {"learning_rate": self.learning_rate, "gtol": self.gtol}
        for k, v in pos.items():
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"{k}: must be finite and > 0, got {v}")
        for k in ("final_lr_fraction", "b1", "b2"):
            v = getattr(self, k)
            if not (0 <= v < 1 or (k == "final_lr_fraction" and v == 1)):
                raise ConfigError(f"{k}: must lie in [0, 1), got {v}")
        for k, lo in (("max_iterations", 0), ("patience", 1), ("stall_iterations", 2)):
            v = getattr(self, k)
            if not (isinstance(v, (int, np.integer)) and v >= lo):
                raise ConfigError(f"{k}: must be an integer >= {lo}, got {v!r}")
        if not (np.isfinite(self.ftol) and self.ftol >= 0):
            raise ConfigError(f"ftol: must be finite and >= 0, got {self.ftol}")
        if self.crn not in ("fixed", "fresh"):
            raise ConfigError(f"crn: must be 'fixed' or 'fresh', got {self.crn!r}")
        make_schedule(self.schedule, 1.0, 1, 0.0)


class ProjectedOptimizer(NamedTuple):
    """optax-style pair: init(x) -> state; step(x, g, state) -> (x_new, state), jitted.
    ``traces()`` is how many times ``step`` has been traced (1 when nothing recompiles)."""
    init: Callable
    step: Callable
    traces: Callable


def projected_adam(box: Box, schedule, b1: float = 0.9, b2: float = 0.99) -> ProjectedOptimizer:
    """x_new = P(x + adam_update(Pg(x, g))) with P the box projection (module docstring).
    Feeding Pg rather than g keeps Adam's moments from building up against an active bound."""
    tx = optax.chain(optax.scale_by_adam(b1=b1, b2=b2), optax.scale_by_learning_rate(schedule))
    count = [0]

    def _step(x, g, state):
        count[0] += 1                       # runs only while tracing
        pg = projected_gradient(box, x, g).pg
        updates, state = tx.update(pg, state, x)
        return project(box, optax.apply_updates(x, updates)), state

    return ProjectedOptimizer(tx.init, jax.jit(_step), lambda: count[0])


@dataclasses.dataclass
class OptimiseResult:
    """Host-side record.  trajectory: one dict per evaluated iterate with iteration, x (coded),
    value, value_se, grad, pg, outward, at_lower, at_upper, lr, aux.  cost: value_calls,
    grad_calls, evaluations (values charged, grad = grad_cost), forward_steps, wall_s."""
    x: np.ndarray
    trajectory: list
    stop_reason: str
    cost: dict
    final_aux: dict
    step_traces: int = 0
    method: str = "adam"


def _check_start(box: Box, x0) -> jax.Array:
    x = jnp.asarray(np.asarray(x0, dtype=float), dtype=jnp.result_type(float))
    lo, hi = np.asarray(box.lo), np.asarray(box.hi)
    if x.shape != lo.shape:
        raise ConfigError(f"start: expected {lo.size} coordinates, got shape {x.shape}")
    xn = np.asarray(x)
    if not np.all(np.isfinite(xn)) or np.any(xn < lo) or np.any(xn > hi):
        raise ConfigError(f"start: {xn.tolist()} (coded) outside the box [{lo.tolist()}, {hi.tolist()}]")
    return x


def _finite_or_raise(i, v, g, aux: dict, method: str) -> None:
    bad = not np.isfinite(v) or (g is not None and not np.all(np.isfinite(g)))
    if bad:
        what = "value" if not np.isfinite(v) else "gradient"
        raise SimulationError(f"{method}: non-finite {what} at iteration {i} (window {aux.get('window')!r}): "
                              f"value {v}, gradient {None if g is None else np.asarray(g).tolist()}")


def _record(box, i, x, v, g, aux, lr):
    pg = projected_gradient(box, x, g)
    return {"iteration": i, "x": np.asarray(x, float).tolist(), "value": float(v),
            "value_se": aux.get("value_se"), "grad": np.asarray(g, float).tolist(),
            "pg": np.asarray(pg.pg, float).tolist(), "outward": np.asarray(pg.outward, float).tolist(),
            "pg_norm": float(pg.norm), "at_lower": np.asarray(pg.at_lower).tolist(),
            "at_upper": np.asarray(pg.at_upper).tolist(), "lr": lr, "aux": aux}


def _rewarm(objective, x, cost):
    if objective.rewarm is not None:
        out = objective.rewarm(x)
        if isinstance(out, Mapping):
            cost["forward_steps"] += int(out.get("forward_steps", 0) or 0)


def minimise(objective: DesignObjective, x0, *, box: Box | None = None,
             config: OptimiserConfig = OptimiserConfig(), key=None) -> OptimiseResult:
    """Projected Adam with the stated stopping rule (module docstring); x0 coded, in the box."""
    config.check()
    box = coded_box(np.size(x0)) if box is None else box
    x = _check_start(box, x0)
    key = jax.random.PRNGKey(0) if key is None else key
    sched = make_schedule(config.schedule, config.learning_rate, config.max_iterations, config.final_lr_fraction)
    opt = projected_adam(box, sched, config.b1, config.b2)
    state = opt.init(x)
    cost = {"value_calls": 0, "grad_calls": 0, "evaluations": 0.0, "forward_steps": 0, "gradient_steps": 0}
    traj, values, small, reason = [], [], 0, "max_iterations"
    t0 = time.perf_counter()
    for i in range(config.max_iterations + 1):
        k_i = key if config.crn == "fixed" else jax.random.fold_in(key, i)
        v, g, aux = objective.value_and_grad(x, k_i)
        aux = _host(aux or {})
        v, g = float(v), np.asarray(g, dtype=float)
        cost["grad_calls"] += 1
        cost["evaluations"] += objective.grad_cost
        cost["forward_steps"] += int(aux.get("forward_steps", 0) or 0)
        cost["gradient_steps"] += int(aux.get("forward_steps", 0) or 0)
        _finite_or_raise(i, v, g, aux, "minimise")
        rec = _record(box, i, x, v, g, aux, float(sched(i)))
        traj.append(rec)
        values.append(v)
        small = small + 1 if rec["pg_norm"] < config.gtol else 0
        if small >= config.patience:
            reason = "gtol"
            break
        s = config.stall_iterations
        if len(values) > s and min(values[:-s]) - min(values[-s:]) <= config.ftol:
            reason = "stall"
            break
        if i == config.max_iterations:
            break
        x, state = opt.step(x, jnp.asarray(g, dtype=x.dtype), state)
        _rewarm(objective, x, cost)
    cost["wall_s"] = time.perf_counter() - t0
    return OptimiseResult(np.asarray(x, float), traj, reason, cost, traj[-1]["aux"], opt.traces(), "adam")


# ================================================================ SPSA
@dataclasses.dataclass(frozen=True)
class SPSAConfig:
    """Spall's gains (module docstring); step0 and c in coded units."""
    step0: float = 0.5
    c: float = 0.1
    alpha: float = 0.602
    gamma: float = 0.101
    stability: float = 0.1
    calibration: int = 4
    average: float = 0.5
    crn: str = "fixed"

    def check(self, box: Box) -> None:
        width = float(np.min(np.asarray(box.hi) - np.asarray(box.lo)))
        if not (np.isfinite(self.step0) and self.step0 > 0):
            raise ConfigError(f"step0: must be finite and > 0, got {self.step0}")
        if not (0 < self.c <= 0.5 * width):
            raise ConfigError(f"c: must lie in (0, {0.5 * width:g}] (half the narrowest box side), got {self.c}")
        if not (0 < self.alpha <= 1 and 0 < self.gamma < self.alpha and self.stability >= 0):
            raise ConfigError(f"alpha, gamma, stability: need 0 < gamma < alpha <= 1 and stability >= 0, "
                              f"got {self.alpha}, {self.gamma}, {self.stability}")
        if not (isinstance(self.calibration, (int, np.integer)) and self.calibration >= 1):
            raise ConfigError(f"calibration: must be an integer >= 1, got {self.calibration!r}")
        if not 0 <= self.average < 1:
            raise ConfigError(f"average: fraction of iterates averaged must lie in [0, 1), got {self.average}")
        if self.crn not in ("fixed", "fresh"):
            raise ConfigError(f"crn: must be 'fixed' or 'fresh', got {self.crn!r}")


def equal_budget(objective: DesignObjective, max_iterations: int) -> float:
    """Evaluations charged to a gradient run of ``max_iterations`` updates (max_iterations + 1
    value-and-gradient calls of cost ``grad_cost``)."""
    return (max_iterations + 1) * objective.grad_cost


def spsa(objective: DesignObjective, x0, budget: float, *, box: Box | None = None,
         config: SPSAConfig = SPSAConfig(), key=None) -> OptimiseResult:
    """SPSA with projection at a budget in objective evaluations (module docstring)."""
    box = coded_box(np.size(x0)) if box is None else box
    config.check(box)
    x = _check_start(box, x0)
    key = jax.random.PRNGKey(0) if key is None else key
    noise_key, pert_key = jax.random.split(key)
    use_value = objective.value is not None
    vcost = 1.0 if use_value else objective.grad_cost
    iters = int((budget - vcost * (1 + 2 * config.calibration)) // (2 * vcost))
    if not (np.isfinite(budget) and iters >= 1):
        raise ConfigError(f"budget: {budget} evaluations leave no SPSA iteration "
                          f"(need >= {vcost * (3 + 2 * config.calibration):g})")
    cost = {"value_calls": 0, "grad_calls": 0, "evaluations": 0.0, "forward_steps": 0, "gradient_steps": 0}
    lo, hi = np.asarray(box.lo, float), np.asarray(box.hi, float)

    def f(xv, k):
        if use_value:
            v, aux = objective.value(jnp.asarray(xv, dtype=x.dtype), k)
        else:
            v, _, aux = objective.value_and_grad(jnp.asarray(xv, dtype=x.dtype), k)
        aux = _host(aux or {})
        cost["value_calls"] += 1
        cost["evaluations"] += vcost
        cost["forward_steps"] += int(aux.get("forward_steps", 0) or 0)
        if not use_value:
            cost["gradient_steps"] += int(aux.get("forward_steps", 0) or 0)
        return float(v), aux

    def estimate(xv, k, c, pkey, it):
        delta = np.asarray(jax.random.rademacher(pkey, xv.shape), float)
        xp, xm = np.clip(xv + c * delta, lo, hi), np.clip(xv - c * delta, lo, hi)
        fp, ap = f(xp, k)                   # the same key at both points: common random numbers
        fm, am = f(xm, k)
        for a, vv in ((ap, fp), (am, fm)):
            _finite_or_raise(it, vv, None, a, "spsa")
        return (fp - fm) / (xp - xm), 0.5 * (fp + fm), am

    t0 = time.perf_counter()
    xv = np.asarray(x, float)
    S = config.stability * iters
    cal_key, pert_key = jax.random.split(pert_key)
    mags = [np.mean(np.abs(estimate(xv, noise_key, config.c, jax.random.fold_in(cal_key, j), f"calibration {j}")[0]))
            for j in range(config.calibration)]
    gmag = float(np.mean(mags))
    a = config.step0 * (S + 1) ** config.alpha / gmag if gmag > 0 else config.step0
    traj, tail = [], []
    n_avg = int(round(config.average * iters))
    for k in range(iters):
        k_i = noise_key if config.crn == "fixed" else jax.random.fold_in(noise_key, k)
        c_k = config.c / (k + 1) ** config.gamma
        a_k = a / (k + 1 + S) ** config.alpha
        ghat, fbar, aux = estimate(xv, k_i, c_k, jax.random.fold_in(pert_key, k), k)
        traj.append(_record(box, k, xv, fbar, ghat, aux, a_k))
        xv = np.clip(xv - a_k * ghat, lo, hi)
        if k >= iters - n_avg:
            tail.append(xv)
        if k < iters - 1 or n_avg == 0:
            _rewarm(objective, jnp.asarray(xv, dtype=x.dtype), cost)
    if n_avg:
        xv = np.mean(tail, axis=0)          # iterate average: inside the box, which is convex
        _rewarm(objective, jnp.asarray(xv, dtype=x.dtype), cost)
    k_f = noise_key if config.crn == "fixed" else jax.random.fold_in(noise_key, iters)
    vf, auxf = f(xv, k_f)
    _finite_or_raise(iters, vf, None, auxf, "spsa")
    last = _record(box, iters, xv, vf, np.zeros_like(xv), auxf, None)
    last["grad"] = last["pg"] = last["outward"] = None      # no gradient estimate at the final design
    traj.append(last)
    cost["wall_s"] = time.perf_counter() - t0
    return OptimiseResult(xv, traj, "budget", cost, auxf, 0, "spsa")


# ================================================================ reference
def _table8():
    import csv
    import jaxdem
    path = Path(jaxdem.__file__).resolve().parent / "data" / "table8_box_behnken.csv"
    rows = list(csv.DictReader(open(path)))
    x = np.array([[float(r[c]) for c in FACTORS] for r in rows])
    return (x, np.array([float(r["G1_impurity_pct"]) for r in rows]),
            np.array([float(r["G2_scratch_pct"]) for r in rows]))


def paper_rsm_optimum() -> dict:
    """The paper RSM's desirability optimum from the packaged Table 8, as
    ``experiments/reproduce_rsm.py`` computes it: full quadratic models, G1 raw, G2 on the
    1/sqrt scale, both minimised with the observed bounds (A 117.5 r/min, B 5 mm, C 10 deg)."""
    from .desirability import optimize
    from .rsm import fit_rsm
    x, g1, g2 = _table8()
    models = {"G1": fit_rsm(x, g1, FACTORS), "G2": fit_rsm(x, g2, FACTORS, transform="inv_sqrt")}
    rng = list(RANGES.values())
    preds = {r: (lambda m: (lambda xn: m.predict(natural_to_coded(xn, rng))))(m) for r, m in models.items()}
    opt = optimize(preds, table8_goals(), rng, names=list(FACTORS))
    return {f: opt[f] for f in FACTORS}


def reference_goals(path: str | Path | None = None) -> tuple[dict[str, Goal], str]:
    """({"G1": Goal, "G2": Goal}, source): the desirability goals of the RSM the optimiser is
    checked against, so that both answer the same question (issue 12, section 1).  Read from the
    reference file's ``models.<response>.goal`` {"low", "high"} (both minimised, as
    ``jaxdem.device.report.rsm_section`` writes them: jaxdem's own observed ranges).  ``path``
    None: the committed ``REFERENCE_PATH``; when that default file is missing, the reference is
    the paper's RSM optimum (:func:`load_reference`), so the goals are the paper's,
    :func:`table8_goals`.  An explicit path that is missing, or a file without finite
    low < high for both responses, raises ConfigError naming ``reference``."""
    explicit = path is not None
    p = Path(REFERENCE_PATH if path is None else path)
    if not p.exists() and not explicit:
        return table8_goals(), f"Table 8's observed ranges (the paper's RSM); {_rel(p)} is missing"
    try:
        models = json.loads(p.read_text())["models"]
        goals = {}
        for name in ("G1", "G2"):
            g = models[name]["goal"]
            lo, hi = float(g["low"]), float(g["high"])
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"{name}: need finite low < high, got low {lo}, high {hi}")
            goals[name] = Goal("min", lo, hi)
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as exc:
        raise ConfigError(f"reference: cannot read the desirability goals models.G1.goal / models.G2.goal "
                          f"{{low, high}} from {p}: {type(exc).__name__}: {exc}") from None
    return goals, f"{_rel(p)} models.*.goal"


def load_reference(path: str | Path | None = None) -> tuple[dict, str]:
    """({"A","B","C"} natural, source).  ``path`` None: the committed ``REFERENCE_PATH``, falling
    back to :func:`paper_rsm_optimum` when that file is missing.  An explicit path that is
    missing, or any file that is not JSON with finite A, B, C inside ``RANGES`` (top level or
    under "optimum"), raises ConfigError naming ``reference``."""
    explicit = path is not None
    p = Path(REFERENCE_PATH if path is None else path)
    if not p.exists() and not explicit:
        return paper_rsm_optimum(), ("paper RSM optimum from the packaged Table 8 (design.rsm); "
                                     f"{_rel(p)} is missing")
    try:
        data = json.loads(p.read_text())
        src = data.get("optimum", data) if isinstance(data, dict) else None
        ref = {f: float(src[f]) for f in FACTORS}
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as exc:
        raise ConfigError(f"reference: cannot read an RSM optimum {{A, B, C}} from {p}: "
                          f"{type(exc).__name__}: {exc}") from None
    for f, (lo, hi) in RANGES.items():
        if not (np.isfinite(ref[f]) and lo <= ref[f] <= hi):
            raise ConfigError(f"reference: {f} = {ref[f]} in {p} is outside [{lo:g}, {hi:g}] {UNITS[f]}")
    return ref, _rel(p)


def _rel(p: Path) -> str:
    try:
        return str(p.resolve().relative_to(ROOT))
    except ValueError:
        return str(p)


# ================================================================ CLI
def parse_design(text: str, field: str) -> np.ndarray:
    """'A,B,C' in natural units -> coded (3,); ConfigError naming ``field`` when malformed or
    outside RANGES."""
    try:
        vals = [float(s) for s in str(text).split(",")]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{field}: expected three finite numbers A,B,C, got {text!r}")
    for (f, (lo, hi)), v in zip(RANGES.items(), vals):
        if not lo <= v <= hi:
            raise ConfigError(f"{field}: {f} = {v:g} is outside [{lo:g}, {hi:g}] {UNITS[f]}")
    return natural_to_coded(vals, list(RANGES.values()))


def check_positive(name: str, v) -> int:
    if not (isinstance(v, (int, np.integer)) and v >= 1):
        raise ConfigError(f"{name}: must be a positive integer, got {v!r}")
    return int(v)


def build_objective(kind: str, start_natural, horizon: int, plans: int, seed: int,
                    goals: Mapping[str, Goal] | None = None) -> DesignObjective:
    """'test' -> :func:`synthetic_objective` (Table 8's goals, which its problem is built on);
    'device' -> jaxdem.device.window.make_objective with Derringer desirability on ``goals``
    (default :func:`reference_goals`)."""
    if kind == "test":
        return synthetic_objective(plans)
    if kind == "device":
        try:
            from jaxdem.device.window import make_objective
        except ImportError as exc:
            raise ConfigError("objective: 'device' needs jaxdem.device.window.make_objective(start=(A, B, C), "
                              f"horizon=H, plans=K, seed=S), which is not available ({exc})") from None
        scal = desirability_scalarisation(reference_goals()[0] if goals is None else goals)
        obj = make_objective(start=tuple(float(v) for v in start_natural), horizon=horizon, plans=plans, seed=seed,
                             scalarisation=scal)
        if not callable(getattr(obj, "value_and_grad", None)):
            raise ConfigError("objective: jaxdem.device.window.make_objective did not return a "
                              "design.optimise.DesignObjective")
        return obj
    raise ConfigError(f"objective: must be 'device' or 'test', got {kind!r}")


def to_natural(xc) -> dict:
    xn = coded_to_natural(np.asarray(xc, float), list(RANGES.values()))
    return {f: float(v) for f, v in zip(FACTORS, xn)}


def grad_natural(g):
    """d f/d X = (d f/d x_coded) / half_range."""
    return None if g is None else (np.asarray(g, float) / _HALF).tolist()


def _final_responses(aux: dict) -> dict:
    resp = aux.get("responses") or {}
    missing = [n for n in ("G1", "G2") if n not in resp] + ([] if "desirability" in aux else ["desirability"])
    if missing:
        raise ValueError(f"the objective's aux lacks {missing} (needed for 'final'; see DesignObjective)")
    return {"G1": float(resp["G1"]), "G2": float(resp["G2"]), "desirability": float(aux["desirability"])}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m design.optimise", description=__doc__.split("\n")[0])
    p.add_argument("--start", required=True, help="A,B,C in natural units (r/min, mm, deg)")
    p.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS, help="maximum number of design updates")
    window_arguments(p)
    p.add_argument("--method", default="adam", choices=["adam", "spsa"],
                   help="adam: projected Adam; spsa: the zeroth-order baseline at the same budget")
    p.add_argument("--learning-rate", type=float, default=None,
                   help=f"initial step size in coded units (default {OptimiserConfig.learning_rate}); "
                        f"SPSA: size of the first step (default {SPSAConfig.step0})")
    p.add_argument("--reference", default=None, help=f"RSM optimum JSON (default {_rel(REFERENCE_PATH)})")
    output_arguments(p)
    return p


def window_arguments(p: argparse.ArgumentParser) -> None:
    """The options both design CLIs share for the objective: horizon, plans, seed, objective."""
    p.add_argument("--horizon", type=int, default=DEFAULT_HORIZON, help="window length H in time steps")
    p.add_argument("--plans", type=int, default=DEFAULT_PLANS, help="samples (mixture plans) K per evaluation")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--objective", default="device", choices=["device", "test"])


def output_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--float32", action="store_true", help="compute in float32 (default float64)")
    p.add_argument("--json", action="store_true", help="print the result as strict JSON")


def window_values(args: argparse.Namespace) -> tuple:
    """Precision set from ``--float32``; (H, K) checked (ConfigError naming the field)."""
    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    return check_positive("horizon", args.horizon), check_positive("plans", args.plans)


def run(argv: Sequence[str] | None = None) -> dict:
    """Parse ``argv``, validate (ConfigError naming the field), optimise; the contract's dict."""
    return run_args(build_parser().parse_args(argv))


def run_args(args: argparse.Namespace) -> dict:
    """:func:`run` on parsed arguments."""
    H, K = window_values(args)
    x0 = parse_design(args.start, "start")
    iters = args.iterations
    if not (isinstance(iters, int) and iters >= 0):
        raise ConfigError(f"iterations: must be an integer >= 0, got {iters!r}")
    ref, ref_src = load_reference(args.reference)
    goals, goals_src = (table8_goals(), "Table 8's observed ranges (the synthetic problem's)") \
        if args.objective == "test" else reference_goals(args.reference)
    t0 = time.perf_counter()
    obj = build_objective(args.objective, coded_to_natural(x0, list(RANGES.values())), H, K, args.seed, goals)
    key = jax.random.PRNGKey(args.seed)
    lr = {} if args.learning_rate is None else {"learning_rate": args.learning_rate}
    if args.method == "adam":
        res = minimise(obj, x0, config=OptimiserConfig(max_iterations=iters, **lr), key=key)
    else:
        step0 = {} if args.learning_rate is None else {"step0": args.learning_rate}
        res = spsa(obj, x0, equal_budget(obj, iters), config=SPSAConfig(**step0), key=key)
    wall = time.perf_counter() - t0
    setup = int(obj.setup_steps)
    steps = int(res.cost["forward_steps"]) + setup
    # the work of a gradient window is grad_cost windows' worth of steps: (grad_cost - 1) more
    work = steps + (float(obj.grad_cost) - 1.0) * int(res.cost["gradient_steps"])
    per_run = (lambda n: 0.0 if n == 0 else (n / obj.full_run_steps if obj.full_run_steps else None))
    fre, wfre = per_run(steps), per_run(work)
    return {
        "trajectory": [{**to_natural(r["x"]), "objective": r["value"], "grad": grad_natural(r["grad"])}
                       for r in res.trajectory],
        "final": {**to_natural(res.x), **_final_responses(res.final_aux)},
        "reference": ref, "reference_source": ref_src,
        "goals": {n: {"kind": g.kind, "low": g.low, "high": g.high} for n, g in goals.items()},
        "goals_source": goals_src,
        "cost": {"forward_steps": steps, "full_run_equivalents": fre, "wall_s": wall, "setup_steps": setup,
                 "gradient_steps": int(res.cost["gradient_steps"]), "grad_cost": float(obj.grad_cost),
                 "work_full_run_equivalents": wfre, "stop": res.stop_reason},
    }


def dumps_strict(obj) -> str:
    """Strict JSON: a non-finite float raises rather than printing NaN/Infinity."""
    return json.dumps(obj, allow_nan=False)


def cli_main(parser: argparse.ArgumentParser, run_args, show, argv: Sequence[str] | None = None) -> int:
    """Both design CLIs: parse, run (a ConfigError -> its message and exit 2), print strict JSON
    with ``--json`` or ``show(out)``'s text."""
    args = parser.parse_args(argv)
    try:
        out = run_args(args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(dumps_strict(out))
    else:
        show(out)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return cli_main(build_parser(), run_args, _show, argv)


def _show(out) -> None:
    f = out["final"]
    print(f"final: A={f['A']:.3f} r/min  B={f['B']:.4f} mm  C={f['C']:.4f} deg  G1={f['G1']:.4g}  "
          f"G2={f['G2']:.4g}  D={f['desirability']:.4f}  ({len(out['trajectory'])} iterates)")
    r = out["reference"]
    print(f"reference: A={r['A']:.3f} B={r['B']:.4f} C={r['C']:.4f}  [{out['reference_source']}]")
    print(f"cost: {out['cost']}")


if __name__ == "__main__":
    sys.exit(main())
