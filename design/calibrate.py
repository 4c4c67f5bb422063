"""Calibration of one scalar model parameter to one measured target, generic.

Two pieces, for the two kinds of response a simulator offers:

* :func:`newton` -- a smooth response y(x) with its derivative (``jax.grad`` through whatever
  computes it): safeguarded Newton on r(u) = y(x(u)) - target in u = log x (``log=True``: a
  positive scale parameter, whose responses are closer to linear in log x), kept inside a
  bracket [lo, hi] on which r changes sign; a Newton step that leaves the bracket is replaced
  by bisection (Press et al., Numerical Recipes, 3rd ed., section 9.4, ``rtsafe``). Converged
  when |r| <= ``tol``. Every iterate is recorded.
* :func:`secant_step` -- a hard (noisy, piecewise-constant) response known only as means with
  standard errors at a few values of x: the secant through the two levels whose means bracket
  (or are nearest to) the target gives the next x, and the target's standard error carried
  through the secant's slope gives that x's standard error (delta method, the slope's own
  error neglected). The stated stopping rule: stop when the step is within one standard error
  of x -- a further run could not tell the two values apart.

A calibration that cannot converge raises :class:`CalibrationError` carrying the last iterate
and the history, never a silent best guess.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.errors import ConfigError


class Iterate(NamedTuple):
    """One calibration iterate: parameter ``x``, response ``value``, its derivative ``slope``
    (dy/dx), the ``step`` taken from it and how (``method``: 'newton', 'bisection', 'secant')."""

    iteration: int
    x: float
    value: float
    slope: float
    step: float
    method: str


class CalibrationError(RuntimeError):
    """The calibration did not converge (or the target is outside the response's range); ``last``
    is the last iterate, ``history`` all of them."""

    def __init__(self, message: str, last: Iterate | None, history: Sequence[Iterate]):
        super().__init__(f"{message}; last iterate: {last}")
        self.last = last
        self.history = list(history)


class Calibration(NamedTuple):
    """Result: ``x`` with standard error ``se`` (None where not estimated), the response there,
    every iterate, and whether the stopping rule was met."""

    x: float
    se: float | None
    value: float
    history: list
    converged: bool


def _check_bracket(lo: float, hi: float, log: bool):
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ConfigError(f"bracket: need finite lo < hi, got ({lo}, {hi})")
    if log and lo <= 0:
        raise ConfigError(f"bracket: a log-scale parameter needs lo > 0, got {lo}")


def newton(response: Callable, target: float, bracket: tuple[float, float], *, x0: float | None = None,
           tol: float = 1e-6, max_iterations: int = 50, log: bool = True) -> Calibration:
    """Solve y(x) = ``target`` for a smooth scalar ``response`` (jax-differentiable: x -> y) on
    ``bracket`` (r = y - target must change sign on it). See the module docstring.

    Raises ConfigError for a bad bracket, CalibrationError when the target is not bracketed or
    ``max_iterations`` pass without |y - target| <= ``tol``."""
    lo, hi = float(bracket[0]), float(bracket[1])
    _check_bracket(lo, hi, log)
    if not tol > 0 or int(max_iterations) < 1:
        raise ConfigError(f"tol, max_iterations: need tol > 0 and max_iterations >= 1, got {tol}, {max_iterations}")
    to_u = (lambda x: math.log(x)) if log else (lambda x: x)
    to_x = (lambda u: math.exp(u)) if log else (lambda u: u)
    value_and_slope = jax.value_and_grad(lambda x: jnp.asarray(response(x), jnp.result_type(float)))

    def evaluate(x):
        v, g = value_and_slope(jnp.asarray(x, jnp.result_type(float)))
        return float(v), float(g)

    history: list[Iterate] = []
    r_lo, r_hi = evaluate(lo)[0] - target, evaluate(hi)[0] - target
    if not (math.isfinite(r_lo) and math.isfinite(r_hi)) or r_lo * r_hi > 0:
        raise CalibrationError(f"target {target} not bracketed: y({lo}) = {r_lo + target}, y({hi}) = {r_hi + target}",
                               None, history)
    u_lo, u_hi = to_u(lo), to_u(hi)
    if r_lo > 0:  # keep r(u_lo) < 0 < r(u_hi)
        u_lo, u_hi = u_hi, u_lo
    u = to_u(x0) if x0 is not None else 0.5 * (u_lo + u_hi)
    for i in range(int(max_iterations)):
        x = to_x(u)
        v, g = evaluate(x)
        r = v - target
        if not (math.isfinite(r) and math.isfinite(g)):
            raise CalibrationError(f"non-finite response or slope at x = {x}", Iterate(i, x, v, g, 0.0, "newton"),
                                   history)
        if abs(r) <= tol:
            history.append(Iterate(i, x, v, g, 0.0, "converged"))
            return Calibration(x=x, se=None, value=v, history=history, converged=True)
        if r < 0:
            u_lo = u
        else:
            u_hi = u
        dr_du = g * x if log else g  # chain rule: dy/du = dy/dx dx/du
        u_new = u - r / dr_du if dr_du != 0 else math.inf
        method = "newton"
        if not (min(u_lo, u_hi) < u_new < max(u_lo, u_hi)):
            u_new, method = 0.5 * (u_lo + u_hi), "bisection"
        history.append(Iterate(i, x, v, g, to_x(u_new) - x, method))
        u = u_new
    raise CalibrationError(f"no convergence to |y - {target}| <= {tol} in {max_iterations} iterations",
                           history[-1] if history else None, history)


class Level(NamedTuple):
    """A hard response measured at parameter ``x``: ``mean`` over ``n`` replicates with standard
    error ``se`` (sd / sqrt(n); None for one replicate)."""

    x: float
    mean: float
    se: float | None
    n: int


def level(x: float, values: Sequence[float]) -> Level:
    v = np.asarray(values, float)
    if v.size == 0 or not np.all(np.isfinite(v)):
        raise ConfigError(f"values: need finite replicates at x = {x}, got {list(values)}")
    se = float(np.std(v, ddof=1) / math.sqrt(v.size)) if v.size > 1 else None
    return Level(float(x), float(v.mean()), se, int(v.size))


def secant_step(levels: Sequence[Level], target: float, start: int = 0, min_replicates: int = 3) -> Calibration:
    """One secant step towards ``target`` from the measured ``levels`` of a hard response.

    The two levels used: the one whose mean is nearest the target (the current iterate) and,
    of the others, the nearest to it in x. x_new = x_a + (target - y_a) (x_a - x_b) / (y_a - y_b).
    Standard error of x (delta method): se(y_a) |dx/dy| -- the scatter of the current level's
    mean carried through the secant slope. ``converged`` (the stopping rule): |x_new - x_a| <=
    se(x), with at least ``min_replicates`` replicates at x_a (a standard error from two is
    itself too uncertain to stop on). ``history`` holds the secant as one Iterate numbered from
    ``start``.

    ConfigError for fewer than two distinct x; CalibrationError for a flat secant."""
    lv = sorted(levels, key=lambda L: abs(L.mean - target))
    if len({L.x for L in lv}) < 2:
        raise ConfigError(f"levels: need at least two distinct x, got {[L.x for L in lv]}")
    a = lv[0]
    b = min((L for L in lv[1:] if L.x != a.x), key=lambda L: abs(L.x - a.x))
    slope = (a.mean - b.mean) / (a.x - b.x)  # dy/dx
    if slope == 0 or not math.isfinite(slope):
        raise CalibrationError(f"flat secant between x = {b.x} and {a.x}", None, [])
    x_new = a.x + (target - a.mean) / slope
    se = None if a.se is None else abs(a.se / slope)
    it = Iterate(int(start), a.x, a.mean, slope, x_new - a.x, "secant")
    converged = se is not None and a.n >= int(min_replicates) and abs(x_new - a.x) <= se
    return Calibration(x=x_new, se=se, value=a.mean, history=[it], converged=converged)
