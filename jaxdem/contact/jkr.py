"""JKR adhesive normal force in EDEM's form ("Hertz-Mindlin with JKR cohesion").

    F(a)     = 4 E* a^3 / (3 R*) - 4 sqrt(pi gamma E*) a^(3/2)        (positive = repulsive)
    delta(a) = a^2 / R* - sqrt(4 pi gamma a / E*)
Source: Johnson, Kendall & Roberts (1971); EDEM Theory Reference Guide (JKR cohesion).

Convention: gamma is the SURFACE ENERGY of one surface (J/m^2), as EDEM's "surface energy"
parameter; the work of adhesion is w = 2 gamma. With it the classic JKR results read
    zero-force contact radius  a0^3 = 9 pi gamma R*^2 / E*,
    minimum (pull-off) force   F_min = -3 pi gamma R*  (= -3/2 pi w R*) at a^3 = a0^3 / 4,
    break separation           delta_c = a_c^2/R* - sqrt(4 pi gamma a_c / E*),  a_c^3 = pi gamma R*^2 / (4 E*)
(a_c is where d delta/da = 0: beyond it no equilibrium contact exists under displacement control).
Hysteresis: a contact forms when the surfaces touch (delta >= 0, the force jumps to F(a(0)) < 0)
and, once formed, stays attractive while delta > delta_c (negative, i.e. a gap); then it breaks.
The engine's neighbour cutoff must include |delta_c| (``jkr_break_separation``).

Given delta, a is found from x = sqrt(a): f(x) = x^4/R* - c x - delta = 0, c = sqrt(4 pi gamma / E*),
by Newton iterations started at x0 = (R* delta+)^(1/4) + (c R*)^(1/3), which is right of the root
on the convex branch x >= x_c, so the iteration decreases monotonically to the root (fixed count,
differentiable). gamma = 0 reduces exactly to Hertz.
"""
from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from ..pytree import pytree_dataclass, static_field
from .base import NORMAL, Accum, ContactHistory, ContactInput, safe_sqrt
from .hertz_mindlin import touch_history

NEWTON_ITERATIONS = 30


def jkr_break_separation(gamma, r_eff, e_eff):
    """delta_c (<= 0): the overlap at which a JKR contact breaks."""
    a_c = (jnp.pi * gamma * r_eff ** 2 / (4.0 * e_eff)) ** (1.0 / 3.0)
    return a_c ** 2 / r_eff - jnp.sqrt(4.0 * jnp.pi * gamma * a_c / e_eff)


def jkr_contact_radius(delta, gamma, r_eff, e_eff):
    """Contact radius a(delta) on the stable branch (delta >= delta_c)."""
    c = safe_sqrt(4.0 * jnp.pi * gamma / e_eff)
    x_c = (c * r_eff / 4.0) ** (1.0 / 3.0)
    # The iterations run on constants; one final Newton step from the converged root carries the
    # derivative (implicit-function theorem), so gradients cost one step, not NEWTON_ITERATIONS.
    # nested safe_sqrt: (R* max(delta, 0))^(1/4) has an infinite slope at 0 (nan gradients).
    cs, ds, rs, xcs = (lax.stop_gradient(v) for v in (c, delta, r_eff, x_c))
    x = safe_sqrt(safe_sqrt(rs * ds)) + (cs * rs) ** (1.0 / 3.0)

    def newton(_, x):
        f = x ** 4 / rs - cs * x - ds
        fp = 4.0 * x ** 3 / rs - cs
        return x - f / jnp.where(fp > 0, fp, 1.0) * (fp > 0)

    # A loop, not 30 unrolled copies: XLA:CPU took ~10 s to compile the unrolled chain inside the
    # pair law (the device's contact stage), ~0.1 s per copy.
    x = lax.fori_loop(0, NEWTON_ITERATIONS, newton, x)
    x = jnp.maximum(x, xcs)
    f = x ** 4 / r_eff - c * x - delta
    fp = 4.0 * x ** 3 / r_eff - c
    x = x - f / jnp.where(fp > 0, fp, 1.0) * (fp > 0)
    x = jnp.maximum(x, x_c)
    return x * x


def jkr_force(a, gamma, r_eff, e_eff):
    """F(a) = 4E*a^3/(3R*) - 4 sqrt(pi gamma E*) a^1.5."""
    return 4.0 * e_eff * a ** 3 / (3.0 * r_eff) - 4.0 * safe_sqrt(jnp.pi * gamma * e_eff) * a ** 1.5


@pytree_dataclass
class JKRNormal:
    """JKR normal term (replaces ``HertzNormal``); uses the pair's ``surface_energy``."""

    stage: int = static_field(default=NORMAL)

    def __call__(self, ci: ContactInput, acc: Accum, history: ContactHistory):
        gamma, R, E = ci.surface_energy, ci.r_eff, ci.e_eff
        delta = ci.overlap
        delta_c = jkr_break_separation(gamma, R, E)
        was = history.touching > 0
        active = ((delta >= 0) | (was & (delta > delta_c))).astype(delta.dtype)
        a = jkr_contact_radius(jnp.maximum(delta, delta_c), gamma, R, E)
        fn = jkr_force(a, gamma, R, E)
        sn = 2.0 * E * a
        pull_off = 3.0 * jnp.pi * gamma * R
        history = touch_history(ci, active, history, delta)
        return acc._replace(active=active, fn=acc.fn + fn, sn=sn, pull_off=pull_off,
                            load=jnp.abs(acc.fn + fn + 2.0 * pull_off)), history


def hertz_mindlin_jkr(rolling: bool = True, smooth_rolling: float = 0.0):
    """EDEM's Hertz-Mindlin with JKR cohesion: JKR normal + damping + Mindlin + type-A rolling."""
    from .base import ContactLaw
    from .hertz_mindlin import MindlinTangential, ViscousDamping
    from .rolling import RollingTypeA
    terms = [JKRNormal(), ViscousDamping(), MindlinTangential()]
    if rolling:
        terms.append(RollingTypeA(smooth=smooth_rolling))
    return ContactLaw(terms=tuple(terms))
