"""The seed paper's outcomes of a device run, hard and smooth.

G1, melon-seed impurity rate (paper Eq. 1): G1 = 100 M1 / Mt1, with Mt1 the mass of everything
that left by the seed outlet (``out``) and M1 the flesh among it.

G2, melon-seed scratch rate (paper Eq. 2): G2 = 100 M2 / Mt2, with Mt2 the mass of the seeds in
the sample (those that left by the seed outlet) and M2 the scratched ones. ``G2_fed`` is the same
over every seed fed (the sample of a short run can be small).

"Scratched" (not defined in the paper; defined here physically): Weibull weakest-link damage
over a seed's loading events on steel (``damage``): P_b = 1 - exp(-sum_k (F_k / F0)^m), F0 the
one scalar to calibrate (``SeparatorConfig.scratch_scale``, an array leaf of the system), m = 4.
The hard rule scratches seed b iff u_b < P_b with u_b the plan's uniform draw per seed
(``DeviceParams.scratch_u``), so the smooth G2 (the mass-weighted mean of P_b over the sample)
is exactly the expected value of the hard G2.

Smooth surrogates (for gradients with respect to A, B, C):
* a soft count of arrival at the seed outlet: a sphere that left by it counts 1, a sphere in the
  juice 0, a sphere still inside sigmoid((x - x_out) / w_x) (``soft_width`` w_x = 5 mm): its
  distance past the outlet plane, negative inside;
* the scratch probability P_b in place of the hard draw;
G1~ and G2~ are the same ratios with the soft counts and probabilities. Their gradients are finite
(sigmoids and the peak force are differentiable almost everywhere); hard and smooth values are
both reported.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import mixture as mixture_mod
from ..errors import ConfigError
from . import damage as damage_mod
from .separator import OUT_EXIT, DeviceParams, DeviceState, device_params_of, device_state

SOFT_WIDTH = 5e-3  # m


def seed_scratch(system, state):
    """(N,) per sphere: its seed's scratch probability P_b and hard scratch (u_b < P_b); flesh 0."""
    dp: DeviceParams = device_params_of(system)
    ds: DeviceState = device_state(system, state)
    p = state.particles
    cp = mixture_mod.clumps_params(system)
    if cp is None or cp.count == 0:
        z = jnp.zeros(p.capacity, p.pos.dtype)
        return z, z > 0
    nb = cp.count
    prob = damage_mod.seed_scratch_probability(dp.damage, ds.damage, state.wall_hist.max_overlap,
                                               dp.steel_estar[p.material], p.radius, cp.body, nb)
    hard = damage_mod.hard_scratched(prob, dp.scratch_u[:nb])
    member = cp.body < nb
    b = jnp.where(member, cp.body, 0)
    return jnp.where(member, prob[b], 0.0), member & hard[b]


def _ratio(num, den):
    return 100.0 * num / jnp.where(den > 0, den, 1.0) + jnp.where(den > 0, 0.0, jnp.nan)


def outcomes(system, state, soft_width=SOFT_WIDTH, g1_basis: str = "outlet") -> dict:
    """Hard and smooth G1, G2 (in %) and the masses behind them; jittable and differentiable
    (the smooth values) with respect to the design leaves. NaN where a denominator is empty.

    Two bases (``separator.G1_BASES``), both returned: ``*_outlet`` over what crossed the seed
    outlet (paper Eq. 1 counted at the outlet) and ``*_product`` over everything not sieved by
    the end of the run (what would reach the seed outlet: the seeds and the flesh left with
    them). ``G1``/``G2`` (and their smooth values) are those of ``g1_basis``. On the product
    basis the smooth G1 is the hard one (no soft arrival: every unsieved piece counts)."""
    dp: DeviceParams = device_params_of(system)
    ds: DeviceState = device_state(system, state)
    p = state.particles
    m = p.mass
    seed = p.material == dp.seed_material
    flesh = ~seed
    out = ds.exit == OUT_EXIT
    inside = p.active
    fed = (ds.exit > 0) | inside
    # hard
    soft_scr, scratched = seed_scratch(system, state)
    mt1 = jnp.sum(jnp.where(out, m, 0.0))
    m1 = jnp.sum(jnp.where(out & flesh, m, 0.0))
    mt2 = jnp.sum(jnp.where(out & seed, m, 0.0))
    m2 = jnp.sum(jnp.where(out & seed & scratched, m, 0.0))
    mf2 = jnp.sum(jnp.where(fed & seed, m, 0.0))
    mf2s = jnp.sum(jnp.where(fed & seed & scratched, m, 0.0))
    # smooth
    arrive = jnp.where(out, 1.0, jnp.where(inside, jax.nn.sigmoid((p.pos[:, 0] - dp.outlet_x) / soft_width), 0.0))
    st1 = jnp.sum(m * arrive)
    s1 = jnp.sum(jnp.where(flesh, m * arrive, 0.0))
    st2 = jnp.sum(jnp.where(seed, m * arrive, 0.0))
    s2 = jnp.sum(jnp.where(seed, m * arrive * soft_scr, 0.0))
    sf2 = jnp.sum(jnp.where(fed & seed, m * soft_scr, 0.0))
    prod = out | inside
    mp = jnp.sum(jnp.where(prod, m, 0.0))
    mp1 = jnp.sum(jnp.where(prod & flesh, m, 0.0))
    res = {"G1_outlet": _ratio(m1, mt1), "G2_outlet": _ratio(m2, mt2), "G1_outlet_smooth": _ratio(s1, st1),
           "G2_outlet_smooth": _ratio(s2, st2), "G1_product": _ratio(mp1, mp), "G2_product": _ratio(mf2s, mf2),
           "G1_product_smooth": _ratio(mp1, mp), "G2_product_smooth": _ratio(sf2, mf2)}
    if g1_basis not in ("outlet", "product"):
        raise ValueError(f"g1_basis: 'outlet' or 'product', got {g1_basis!r}")
    for k in ("G1", "G2"):
        res[k] = res[f"{k}_{g1_basis}"]
        res[f"{k}_smooth"] = res[f"{k}_{g1_basis}_smooth"]
    return {**res, "G2_fed": _ratio(mf2s, mf2), "G2_fed_smooth": _ratio(sf2, mf2),
            "product_mass": mp, "product_flesh_mass": mp1,
            "seed_outlet_mass": mt1, "seed_outlet_flesh_mass": m1, "seed_outlet_seed_mass": mt2,
            "scratched_seed_mass": m2, "fed_seed_mass": mf2,
            "fed_mass": jnp.sum(ds.fed_m), "juice_mass": jnp.sum(ds.juice_m), "inside_mass": jnp.sum(ds.inside_m)}


def seed_loads(system, state) -> dict:
    """Per seed clump b (B,): the measures of ``damage.MEASURES`` -- ``load_sum`` sum over its
    members' steel events of F_k^m (N^m, open events at their peak so far), ``impact`` and
    ``abrasion``, ``blade_abrasion`` and ``pinch_abrasion`` (J) --, ``mass``, ``fed`` (entered the device), ``outlet`` (left by the
    seed outlet) and the plan's draw ``u``. With these G2 follows for any scale F0 without
    re-running (``g2_at_scale``): the loads do not depend on F0, which only scores them.
    Empty arrays without seed clumps."""
    dp: DeviceParams = device_params_of(system)
    ds: DeviceState = device_state(system, state)
    p = state.particles
    cp = mixture_mod.clumps_params(system)
    if cp is None or cp.count == 0:
        z = jnp.zeros((0,), p.pos.dtype)
        return {**{m.key: z for m in damage_mod.MEASURES}, "mass": z, "fed": z > 0, "outlet": z > 0, "u": z}
    nb = cp.count
    member = cp.body < nb
    b = jnp.where(member, cp.body, nb)
    load = damage_mod.sphere_load_sum(dp.damage, ds.damage, state.wall_hist.max_overlap,
                                      dp.steel_estar[p.material], p.radius)
    seg = lambda v: jax.ops.segment_sum(jnp.where(member, v, 0), b, nb + 1)[:nb]
    fed = seg(((ds.exit > 0) | p.active).astype(jnp.int32)) > 0
    out = seg((ds.exit == OUT_EXIT).astype(jnp.int32)) > 0
    energies = {m.key: seg(getattr(ds.damage, m.key)) for m in damage_mod.MEASURES if m is not damage_mod.PEAK_FORCE}
    return {"load_sum": seg(load), **energies, "mass": seg(p.mass), "fed": fed, "outlet": out, "u": dp.scratch_u[:nb]}


def scratch_probability(load_sum, scale, modulus=damage_mod.WEIBULL_MODULUS):
    """P_b = 1 - exp(-S_b / F0^m) of seeds with Weibull load sums S_b (N^m) at scale F0 (N)."""
    return -jnp.expm1(-load_sum * jnp.exp(-modulus * jnp.log(jnp.asarray(scale, load_sum.dtype))))


def g2_at_scale(loads: dict, scale, modulus=damage_mod.WEIBULL_MODULUS, basis: str = "product",
                measure: damage_mod.ScratchMeasure = damage_mod.PEAK_FORCE) -> dict:
    """G2 (hard and smooth, %) of the seeds in ``loads`` (``seed_loads``, arrays or lists) scored
    at Weibull scale ``scale`` (N) and ``modulus``: P_b = 1 - exp(-S_b / F0^m) over the sample of
    ``basis`` ('product': the seeds fed, as ``G2_product``; 'outlet': those at the seed outlet, as
    ``G2_outlet``). Hard G2 equals the run's at that scale on both bases, smooth G2 on the product
    basis (the run's smooth outlet G2 also weighs seeds still inside by their soft arrival; here
    the outlet sample is hard). Differentiable in ``scale`` (jnp); NaN for an empty sample.

    ``measure`` (``damage.MEASURES``) picks the load measure L_b = ``loads[measure.key]`` and the
    power of the scale, P_b = 1 - exp(-L_b / s^k): for ``PEAK_FORCE`` k = ``modulus``, for the
    energies (``IMPACT``, ``ABRASION``) k = 1 and ``scale`` is in J."""
    if basis not in ("outlet", "product"):
        raise ConfigError(f"basis: 'outlet' or 'product', got {basis!r}")
    s = jnp.asarray(loads[measure.key])
    prob = scratch_probability(s, scale, modulus if measure is damage_mod.PEAK_FORCE else measure.exponent)
    sample = jnp.asarray(loads["fed" if basis == "product" else "outlet"], bool)
    mass = jnp.asarray(loads["mass"], s.dtype)
    return {"G2": damage_mod.scratch_rate(prob, mass, sample, jnp.asarray(loads["u"], s.dtype)),
            "G2_smooth": damage_mod.scratch_rate(prob, mass, sample)}


def g2_concentration(loads: dict, scale, top: int = 10, modulus=damage_mod.WEIBULL_MODULUS,
                     measure: damage_mod.ScratchMeasure = damage_mod.PEAK_FORCE) -> float | None:
    """The share of the smooth product-basis G2 (``g2_at_scale``) carried by the ``top`` seeds
    with the largest m_b P_b: how few loading events decide a run's G2 (1: all of it). None
    where no fed seed has P_b > 0. ``measure`` and ``scale`` as in ``g2_at_scale``."""
    k = modulus if measure is damage_mod.PEAK_FORCE else measure.exponent
    prob = np.asarray(scratch_probability(jnp.asarray(loads[measure.key]), scale, k), float)
    w = np.where(np.asarray(loads["fed"], bool), np.asarray(loads["mass"], float), 0.0) * prob
    tot = float(w.sum())
    return float(np.sort(w)[::-1][:int(top)].sum() / tot) if tot > 0 else None


def outcomes_numpy(system, state, **kw) -> dict:
    """``outcomes`` as plain floats, plus the exact per-kind counts of the balance."""
    res = {k: float(v) for k, v in outcomes(system, state, **kw).items()}
    ds = device_state(system, state)
    for name in ("fed", "inside", "juice", "out"):
        n = np.asarray(getattr(ds, f"{name}_n"))
        mm = np.asarray(getattr(ds, f"{name}_m"))
        res[f"{name}_spheres"] = {"seed": int(n[0]), "flesh": int(n[1])}
        res[f"{name}_kg"] = {"seed": float(mm[0]), "flesh": float(mm[1])}
    return res
