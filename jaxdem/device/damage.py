"""Seed scratching as Weibull weakest-link damage per loading event on steel.

Rule
----
Each contact of a seed sphere with a steel wall (screen, shaft, scrapers, pads, end wall) is a
loading event k. Its load is the peak elastic normal force of the contact,
    F_k = 4/3 E* sqrt(r) delta_k^(3/2),
delta_k the largest overlap of the event (``ContactHistory.max_overlap`` of the sphere's wall
slot, the Hertz sphere-plane force of ``separator.hertz_force``). With Weibull weakest-link
statistics, as used for the breakage of particles and seeds under repeated loading, a seed
(clump b, members i) survives all its events with probability
    P_survive,b = exp(-H_b),   H_b = sum_{i in b} sum_{k of i} (F_k / F0)^m,
and is scratched with P_b = 1 - exp(-H_b). F0 (``DamageParams.scale``, N) is the one scalar to
calibrate (against the prototype's scratch rate); the Weibull modulus m is fixed.

Weibull modulus m = 4 (``WEIBULL_MODULUS``). Literature: the scatter of seed fracture is
Weibull with m from 1.3 (dry) to 16.2 (wet) for pea seeds ("Fracture toughness of pea: Weibull
analysis", Journal of Food Engineering 83(3), 436-443, 2007). From the fracture forces of seed
coats and nut shells in compression (PLoS ONE 9(8): e102913, 2014, Table 1: peanut 76 +- 20 N,
pecan 323 +- 114, walnut 378 +- 165, hazelnut 431 +- 127, almond 895 +- 181, macadamia seed
2364 +- 645 N) the coefficient of variation of a Weibull strength,
CV^2 = Gamma(1 + 2/m) / Gamma(1 + 1/m)^2 - 1, gives m = 4.3, 3.1, 2.5, 3.8, 5.7, 4.1: median
3.96. We take m = 4 for the melon-seed coat; no Weibull modulus of melon seeds themselves was
found (an assumption, like F0, to revisit when seeds are tested).

Scale F0: default ``DEFAULT_SCALE`` = 5 N, a starting value for the calibration only (it was
the old threshold); with m = 4 a seed resting on steel for 0.05 s (member loads <= 5e-4 N) has
H = 1.2e-15 and a seed pinched to a 2 mm gap (0.78 mm overlap on both faces of all 13 members,
6.35 N per contact) has H = 67.6, P = 1 - 4e-30 (tests/test_device_damage.py).

Events (``update``, once per step): a slot's event is open while its max_overlap is > 0; it
closes when max_overlap returns to 0 (the contact ended: the engine resets the history, also
when the sphere is deactivated), and its F_k^m is added to the sphere's ``closed`` sum. Only the
steel walls' slots count. The sum is kept in N^m (F_k^m, not (F_k / F0)^m), so F0 can be changed
after a run without re-running it. At evaluation (``seed_scratch_probability``) the open events
count with their peak so far.

Expectation: with u_b a uniform draw per seed from the run's random plan, the hard rule
"scratched iff u_b < P_b" (``hard_scratched``) has E[1{u_b < P_b}] = P_b, so the smooth
G2 = sum m_b P_b / sum m_b (mass-weighted mean probability over the seeds in the sample) is
exactly the expected value of the hard G2 = sum m_b 1{u_b < P_b} / sum m_b -- not a tail that is
non-zero for any load (``scratch_rate``). P_b is differentiable in F0, m, and the loads.

Four more load measures (``MEASURES``), recorded in every run beside the peak-force sum so that
a scratch rule can be chosen and tested on the same runs (``calibration.scratch_measures``):
``impact`` (J), the normal impact energy 1/2 m v_n^2 of each steel event at its first touch
(``ContactHistory.impact_speed``), added when the event opens; ``abrasion`` (J), Archard's
sliding work on the perforated screen over the friction coefficient, the integral of
F_n |v_t| dt (``separator.screen_abrasion_power``); ``blade_abrasion`` (J), the same integral on
the steel scrapers with v_t the slip against the moving blade, and ``pinch_abrasion`` (J), the
screen's plus the blades' sliding work while a sphere touches both at once
(``separator.blade_abrasion_power``). Each scores P_b = 1 - exp(-L_b / s) with one scale s in J
(``outcomes.g2_at_scale``). None acts back on the motion.

Shapes: N sphere slots, W walls, B seed bodies (clumps). Pure and jittable; optax-like pieces
``init``/``update`` (``WEIBULL``).
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..contact.base import safe_sqrt
from ..errors import ConfigError
from ..pytree import pytree_dataclass, static_field

#: Weibull modulus of seed damage (module docstring).
WEIBULL_MODULUS = 4.0
#: Starting value of the scale F0 (N), to be calibrated.
DEFAULT_SCALE = 5.0


@pytree_dataclass
class DamageParams:
    """Weibull damage constants (array leaves, so ``jax.grad`` reaches them)."""

    scale: jnp.ndarray  # () s: F0 in N for the peak-force measure (the load at which one event scratches
    #                     with probability 1 - 1/e), J for the energies (``MEASURES``)
    modulus: jnp.ndarray  # () m, the Weibull modulus (fixed at WEIBULL_MODULUS by default)
    measure: str = static_field(default="load_sum")  # key of the scoring measure in MEASURES

    def validate(self) -> "DamageParams":
        """Host check: ConfigError naming the field unless F0 and m are finite and > 0 and the
        measure is one of ``MEASURES``."""
        for name in ("scale", "modulus"):
            v = float(np.asarray(getattr(self, name)))
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"damage.{name}: must be finite and > 0 (allowed range (0, inf)), got {v}")
        measure_named(self.measure)
        return self


@pytree_dataclass
class DamageState:
    """Per-sphere event bookkeeping."""

    closed: jnp.ndarray  # (N,) sum over closed steel events of F_k^m (N^m)
    last: jnp.ndarray  # (N, W) max_overlap at the last update on steel slots (0 elsewhere), m
    impact: jnp.ndarray  # (N,) J, sum over steel events of the normal impact energy 1/2 m v_n^2 at first touch
    abrasion: jnp.ndarray  # (N,) J, Archard sliding work on the screen, integral of F_n |v_t| dt (friction omitted)
    blade_abrasion: jnp.ndarray  # (N,) J, the same on the steel scrapers, slip against the moving blade
    pinch_abrasion: jnp.ndarray  # (N,) J, screen plus blade sliding work while the sphere touches both at once


def damage_params(scale=DEFAULT_SCALE, modulus=WEIBULL_MODULUS, dtype=jnp.float32, measure: str = "load_sum") -> DamageParams:
    """Validated ``DamageParams`` (ConfigError naming ``scale``, ``modulus`` or the measure)."""
    return DamageParams(scale=jnp.asarray(scale, dtype), modulus=jnp.asarray(modulus, dtype), measure=measure).validate()


def hertz_force(estar, radius, overlap):
    """Elastic Hertz force of a sphere on a plane, 4/3 E* sqrt(r) delta^(3/2) (delta <= 0: 0);
    the same as ``separator.hertz_force`` (kept here so the device step can import this module)."""
    d = jnp.maximum(overlap, 0.0)
    return (4.0 / 3.0) * estar * jnp.sqrt(radius) * d * safe_sqrt(d)


def _power(force, modulus):
    """F^m for F >= 0, with 0 (and finite gradients in F and m) at F = 0 (double where)."""
    pos = force > 0
    return jnp.where(pos, jnp.exp(modulus * jnp.log(jnp.where(pos, force, 1.0))), 0.0)


def _steel_mask(steel_walls, n_walls: int):
    """(W,) bool from a tuple of wall indices (static) or a (W,) bool array."""
    if isinstance(steel_walls, (tuple, list)):
        idx = [int(k) for k in steel_walls]
        bad = [k for k in idx if not 0 <= k < n_walls]
        if bad:
            raise ConfigError(f"steel_walls: wall index {bad[0]} outside 0..{n_walls - 1}")
        mask = np.zeros(n_walls, bool)
        mask[idx] = True
        return jnp.asarray(mask)
    mask = jnp.asarray(steel_walls, bool)
    if mask.shape != (n_walls,):
        raise ConfigError(f"steel_walls: need a tuple of wall indices or a ({n_walls},) bool mask, got shape "
                          f"{mask.shape}")
    return mask


def init(params: DamageParams, n: int, n_walls: int, dtype=jnp.float32) -> DamageState:
    """No events yet: ``closed`` (N,) and ``last`` (N, W) zero."""
    del params
    z = jnp.zeros((n,), dtype)
    return DamageState(closed=z, last=jnp.zeros((n, n_walls), dtype), impact=z, abrasion=z, blade_abrasion=z,
                       pinch_abrasion=z)


def update(params: DamageParams, state: DamageState, max_overlap_now, estar, radius, steel_walls,
           active, impact_speed_now=None, mass=None, abrasion_power=None, dt=None, blade_power=None,
           pinch_power=None) -> DamageState:
    """One step of event bookkeeping.

    ``max_overlap_now`` (N, W): ``State.wall_hist.max_overlap`` after the step; ``estar`` (N,)
    E* of each sphere against steel; ``radius`` (N,); ``steel_walls`` a tuple of wall indices
    or a (W,) bool mask; ``active`` (N,) bool -- pass the spheres active during the step (before
    the device step deactivates those that leave), so the last contact of a leaving sphere is
    recorded; an inactive sphere's events close (its overlap reads as 0).
    Closing events (last > 0, now 0) add F(last)^m to ``closed``.

    The other two measures of ``MEASURES`` (optional; without them they stay 0): an opening event
    (last 0, now > 0) adds 1/2 m v_n^2 to ``impact``, with ``impact_speed_now`` (N, W) the
    contact history's approach speed at first touch (``State.wall_hist.impact_speed``) and
    ``mass`` (N,) the sphere's (the wall law's effective mass); ``abrasion_power`` (N,) W, the
    sphere's F_n |v_t| on the screen this step (``separator.screen_abrasion_power``), adds
    ``abrasion_power * dt`` for active spheres; ``blade_power`` and ``pinch_power`` (N,) W, the
    same on the scrapers and while pinched (``separator.blade_abrasion_power``), add theirs."""
    steel = _steel_mask(steel_walls, max_overlap_now.shape[1])
    now = jnp.where(active[:, None] & steel[None, :], max_overlap_now, 0.0).astype(state.last.dtype)
    ended = (state.last > 0) & (now <= 0)
    load = _power(hertz_force(estar[:, None], radius[:, None], state.last), params.modulus)
    closed = state.closed + jnp.sum(jnp.where(ended, load, 0.0), axis=1)
    impact = state.impact
    if impact_speed_now is not None:
        opened = (state.last <= 0) & (now > 0)
        energy = 0.5 * mass[:, None] * jnp.asarray(impact_speed_now, now.dtype) ** 2
        impact = impact + jnp.sum(jnp.where(opened, energy, 0.0), axis=1)
    def work(total, power):
        return total if power is None else total + jnp.where(active, power * dt, 0.0).astype(total.dtype)

    return DamageState(closed=closed, last=now, impact=impact, abrasion=work(state.abrasion, abrasion_power),
                       blade_abrasion=work(state.blade_abrasion, blade_power),
                       pinch_abrasion=work(state.pinch_abrasion, pinch_power))


def sphere_load_sum(params: DamageParams, state: DamageState, max_overlap_now, estar, radius):
    """(N,) sum over each sphere's events (closed, and open ones at their peak so far) of F_k^m
    (N^m). An open event is a steel slot with last > 0; its peak is max(last, max_overlap_now)
    (the overlap may have grown since the last update; if the contact has ended since, now is 0
    and the peak is last)."""
    peak = jnp.where(state.last > 0, jnp.maximum(state.last, max_overlap_now), 0.0)
    open_load = jnp.sum(_power(hertz_force(estar[:, None], radius[:, None], peak), params.modulus), axis=1)
    return state.closed + open_load


def sphere_hazard(params: DamageParams, state: DamageState, max_overlap_now, estar, radius):
    """(N,) H_i of each sphere on the params' measure: sum_k (F_k / F0)^m (peak force), or
    L_i / s for the energies (every other entry of ``MEASURES``: its ``DamageState`` field)."""
    if params.measure != PEAK_FORCE.key:
        return getattr(state, measure_named(params.measure).key) / params.scale
    return sphere_load_sum(params, state, max_overlap_now, estar, radius) * jnp.exp(
        -params.modulus * jnp.log(params.scale))


def seed_scratch_probability(params: DamageParams, state: DamageState, max_overlap_now, estar, radius, body,
                             n_bodies: int):
    """(B,) P_b = 1 - exp(-H_b), H_b the members' hazards added up per clump.

    ``body`` (N,) int: clump index of each sphere, ``n_bodies`` (B, static) for spheres not in
    a clump (``ClumpParams.body`` uses that sentinel); those are dropped."""
    h = sphere_hazard(params, state, max_overlap_now, estar, radius)
    hb = jax.ops.segment_sum(h, jnp.where((body >= 0) & (body < n_bodies), body, n_bodies), n_bodies + 1)[:n_bodies]
    return -jnp.expm1(-hb)


def scratch_draws(key, n_bodies: int, dtype=jnp.float32):
    """(B,) uniform draws u_b in [0, 1), one per seed, from a JAX key of the run's plan."""
    return jax.random.uniform(key, (n_bodies,), dtype)


def hard_scratched(prob, u):
    """(B,) bool: seed b is scratched iff u_b < P_b (so P(scratched) = P_b exactly)."""
    return u < prob


def scratch_rate(prob, mass, sample, u=None):
    """G2 in percent over the seeds in ``sample`` (B,) bool with masses ``mass`` (B,):
    smooth (``u`` None) 100 sum m P / sum m, else hard 100 sum m 1{u < P} / sum m. An empty
    sample gives NaN (the caller reports null)."""
    w = jnp.where(sample, mass, 0.0)
    hit = prob if u is None else hard_scratched(prob, u).astype(mass.dtype)
    den = jnp.sum(w)
    return 100.0 * jnp.sum(w * hit) / jnp.where(den > 0, den, 1.0) + jnp.where(den > 0, 0.0, jnp.nan)


class ScratchMeasure(NamedTuple):
    """A load measure L_b of seed b (added over its members) and its hazard H_b = L_b / s^k, with
    P_b = 1 - exp(-H_b) and s the one scale to calibrate (``outcomes.g2_at_scale``). Every run
    records all of ``MEASURES`` per seed (``outcomes.seed_loads``), so each can be calibrated and
    tested on the same runs."""

    key: str  # its array in ``outcomes.seed_loads``
    record_key: str  # its list in a run record's ``seed_loads``
    exponent: float  # k: the scale enters as s^k
    unit: str  # of s
    label: str  # in reports
    bracket: tuple  # (lo, hi) of s for its calibration (``calibration.scratch_scale``)
    description: str = ""  # what L_b adds up, in reports


#: Weibull weakest link over the peak Hertz force of each steel event (module docstring): L = sum F_k^m.
PEAK_FORCE = ScratchMeasure("load_sum", "load_sum_N_m", WEIBULL_MODULUS, "N", "peak force (Weibull m = 4)", (0.05, 50.0),
                            "the peak-force Weibull sum (sum over steel events of F_k^4)")
#: Cumulative normal impact energy on steel, L = sum_k 1/2 m_i v_n,k^2 (v_n at first touch): damage by
#: repeated impacts as a hazard linear in the energy delivered (cumulative-energy criterion, cf. the
#: maize-kernel impact damage model of Chen, Wassgren & Ambrose, Biosystems Eng. 224, 2022).
IMPACT = ScratchMeasure("impact", "impact_J", 1.0, "J", "impact energy", (1e-12, 1.0),
                        "the normal impact energy on steel (sum of 1/2 m v_n^2 at first touch)")
#: Archard abrasion on the perforated screen, L = integral of F_n |v_t| dt over the members' screen
#: contacts (the sliding work divided by the friction coefficient): the coat is scratched by the hole
#: edges it is dragged over; Archard's law makes the worn volume proportional to load times sliding
#: distance, and a hazard linear in it is a Poisson process of scratches per unit of that work.
ABRASION = ScratchMeasure("abrasion", "abrasion_J", 1.0, "J", "screen abrasion (Archard)", (1e-9, 10.0),
                          "Archard abrasion on the perforated screen (integral of F_n |v_t| dt)")
#: Archard abrasion on the steel scrapers, L = integral of F_n |v_t| dt over the members' blade contacts,
#: v_t the slip against the moving blade: the coat is scraped by the blade tip that drags or rides over
#: it, a load the gap B sets directly (the screen measure sees B only through the bed).
BLADE_ABRASION = ScratchMeasure("blade_abrasion", "blade_abrasion_J", 1.0, "J", "blade abrasion (Archard)",
                                (1e-9, 10.0), "Archard abrasion on the steel scrapers (v_t the slip against the "
                                "moving blade)")
#: Archard abrasion while pinched: the screen's and the blades' sliding work of a member while it touches
#: both at once, the seed caught in the gap between a scraper tip and the screen, which the paper names
#: as the cause of scratching at small gaps.
PINCH_ABRASION = ScratchMeasure("pinch_abrasion", "pinch_abrasion_J", 1.0, "J", "pinch abrasion (Archard)",
                                (1e-12, 10.0), "the screen's plus the blades' sliding work while a seed sphere "
                                "touches both at once (pinched in the gap)")
MEASURES = (PEAK_FORCE, IMPACT, ABRASION, BLADE_ABRASION, PINCH_ABRASION)


def measure_named(key: str) -> ScratchMeasure:
    """The measure of ``MEASURES`` with this ``key`` (ConfigError naming the allowed keys)."""
    for m in MEASURES:
        if m.key == key:
            return m
    raise ConfigError(f"scratch_measure: one of {[m.key for m in MEASURES]}, got {key!r}")


class DamageRule(NamedTuple):
    """optax-like: ``init(params, n, n_walls, dtype)``, ``update(params, state, ...)``,
    ``probability(params, state, ...)``."""

    init: Callable
    update: Callable
    probability: Callable


WEIBULL = DamageRule(init=init, update=update, probability=seed_scratch_probability)
