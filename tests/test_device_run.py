"""Device runs: mass balance at every step with feeding, breaking and passing; a lost particle
stops the run naming it; a short run gives G1, G2 in [0, 100] with finite gradients of the
smooth surrogates; the sign of dG1/dB agrees with finite differences over several seeds."""
import jax

jax.config.update("jax_enable_x64", True)

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem import factory
from jaxdem.bodies import FleshBonds
from jaxdem.device.geometry import Design
from jaxdem.device.outcomes import outcomes
from jaxdem import mixture
from jaxdem.device.separator import (REDUCED, build_custom, build_from_mixture, check_balance, device_state,
                                     device_update, set_design)
from jaxdem.device.geometry import device_walls, make_design
from jaxdem.engine import check, run
from jaxdem.errors import SimulationError
from jaxdem.pytree import replace

F64 = jnp.float64
CFG = dataclasses.replace(REDUCED, name="run-test")
DIMS = CFG.dims


@pytest.fixture(scope="module")
def fed_run():
    """Weak flesh and seeds fed at a rate near the bottom of the drum, thrown down at the screen
    and towards the seed outlet: bodies are fed, cubes break, free spheres pass, some reach the
    outlet."""
    mats = jaxdem.paper_materials(dtype=F64)
    region = ((0.035, -0.035, -0.125), (0.075, 0.035, -0.085))
    mix = factory.mixture(mats, 0.03, 0.2, region, rate=0.03 / 0.006, plan=3, velocity=(1.5, 0.0, -2.5),
                          flesh_options={"bonds": FleshBonds(sigma_c=2e4, tau_c=2e4)}, dtype=F64)
    design = make_design(70.0, 3.0, 5.0, DIMS, F64)
    walls = device_walls(design, DIMS, mats, dtype=F64)
    sep = build_from_mixture(CFG, design, mix, mats, walls, F64)
    state, series = run(sep.system, sep.state, sep.steps(0.02, 200), 200, sep.hooks)
    return sep, state, series


def test_mass_balance_every_step(fed_run):
    sep, state, s = fed_run
    fed, ins, ju, out = s["fed_n"], s["inside_n"], s["juice_n"], s["out_n"]
    assert np.array_equal(fed, ins + ju + out)  # exact, per kind, at every step
    assert np.allclose(s["fed_m"], s["inside_m"] + s["juice_m"] + s["out_m"], rtol=1e-12, atol=1e-15)
    # every kind of event happened, so the balance was tested on all of them
    assert len(np.unique(fed.sum(1))) > 2, "feeding over several steps"
    assert s["broken_bonds"][-1] > 0
    assert ju[-1, 1] > 0 and ju[-1, 0] == 0, "flesh (only) passed the screen"
    assert out[-1].sum() > 0, "something reached the seed outlet"
    # the count of slots ever activated equals what the factory inserted (its own bookkeeping)
    mix = sep.mixture
    n_in = int(mixture.factory_state(sep.system, state).next)
    slots = np.isin(mix.piece, np.arange(n_in))
    assert fed[-1].sum() == slots.sum()
    assert s["fed_m"][-1].sum() == pytest.approx(float(mixture.factory_state(sep.system, state).mass), rel=1e-12)
    check_balance(sep.system, state)
    # a seed leaves as a whole clump
    seeds = np.asarray(state.particles.material) == mats_index("seed")
    ext = np.asarray(device_state(sep.system, state).exit)
    body = np.asarray(mixture.clumps_params(sep.system).body)
    for b in np.unique(body[seeds & (ext == 2)]):
        assert (ext[body == b] == 2).all()


def test_cached_fragment_labels_are_the_fresh_labels_at_every_step(fed_run):
    """The device step reuses the last step's fragment labels while no bond broke and no sphere
    came or went (``separator.fragment_labels_cached``). Over the fed run (bodies fed, cubes
    breaking, flesh sieved, pieces at the outlet), at every step the labels it kept are the labels
    ``bonds.fragment_labels`` gives afresh for the spheres they were computed for, and both the
    reused and the recomputed path were taken."""
    from jaxdem.bonds import fragment_labels
    from jaxdem.device.separator import FRAGMENT_ITERATIONS
    from jaxdem.engine import Hooks
    sep = fed_run[0]
    n = sep.state.particles.capacity

    def observe(system, st):
        ds = device_state(system, st)
        fresh = fragment_labels(mixture.bonds_params(system), mixture.bonds_state(system, st), ds.labels_active, n,
                                FRAGMENT_ITERATIONS)
        return {"same": jnp.all(fresh == ds.labels), "broken": ds.labels_broken, "active": ds.labels_active}

    _, s = run(sep.system, sep.state, sep.steps(0.02, 200), 200, Hooks(sep.step, observe, None))
    assert bool(np.all(s["same"]))
    act, broken = np.asarray(s["active"]), np.asarray(s["broken"])
    kept = (broken[1:] == broken[:-1]) & np.all(act[1:] == act[:-1], axis=1)
    assert 0 < kept.sum() < len(kept)
    assert broken[-1] > 0


def mats_index(name):
    return jaxdem.paper_materials().index(name)


def test_lost_particle_stops_the_run_naming_it(fed_run):
    sep, state, _ = fed_run
    k = int(np.flatnonzero(np.asarray(state.particles.active))[0])
    p = state.particles
    bad = replace(p, pos=p.pos.at[k].set(jnp.array([0.05, 0.0, -DIMS.screen_radius - 0.01], F64)))
    st = jax.jit(device_update)(sep.system, replace(state, particles=bad))
    with pytest.raises(SimulationError, match=f"particle {k}"):
        check(st)


# ---------------------------------------------------------------- outcomes and gradients

def patch_particles(seed):
    """Seeds (r = 1.78 mm) and unsieveable flesh fragments (r = 3.2 mm) resting on the bottom of the
    screen near the seed outlet, 25 deg ahead of a blade (random jitter from ``seed``)."""
    rng = np.random.default_rng(seed)
    mats = jaxdem.paper_materials(dtype=F64)
    pos, rad, mat = [], [], []
    R = DIMS.screen_radius
    for i, x in enumerate(np.arange(0.060, 0.078, 0.0072)):
        for j, th in enumerate(np.deg2rad(np.arange(-103.0, -84.0, 3.2))):
            r = 1.78e-3 if (i + j) % 2 else 3.2e-3
            x_j = x + rng.uniform(-1e-3, 1e-3)
            th_j = th + rng.uniform(-0.004, 0.004)
            rho = R - r - 1e-4
            pos.append([x_j, rho * math.cos(th_j), rho * math.sin(th_j)])
            rad.append(r)
            mat.append("seed" if r < 2e-3 else "flesh")
    vel = np.column_stack([rng.uniform(0.05, 0.25, len(rad)), np.zeros(len(rad)), np.zeros(len(rad))])
    return jaxdem.make_particles(np.array(pos), np.array(rad), mat, mats, vel=vel, dtype=F64), mats


N_STEPS = 500


@pytest.fixture(scope="module")
def patch():
    parts, mats = patch_particles(0)
    sep = build_custom(CFG, parts, mats, 110.0, 3.0, 5.0, dt=5e-5)

    def smooth_outcomes(speed, gap, angle, state0):
        system = set_design(sep.system, Design(speed=speed, gap=gap, angle=angle))
        st, _ = jaxdem.rollout(system, state0, N_STEPS, segment=100, step_fn=sep.step)
        o = outcomes(system, st)
        return jnp.stack([o["G1_smooth"], o["G2_fed_smooth"]]), o

    f = jax.jit(smooth_outcomes)
    return sep, f, mats


def states_for(sep, mats, seed):
    parts, _ = patch_particles(seed)
    return build_custom(CFG, parts, mats, 110.0, 3.0, 5.0, dt=5e-5).state


@pytest.mark.slow  # 210 s; the window tests cover smooth-outcome gradients
def test_short_run_outcomes_and_finite_gradients(patch):
    sep, f, mats = patch
    a = [jnp.asarray(v, F64) for v in (110.0, 3.0, 5.0)]
    vals, o = f(*a, sep.state)
    # G1 on both bases, recomputed independently from the exits and masses (paper Eq. 1)
    st, _ = jaxdem.rollout(sep.system, sep.state, N_STEPS, segment=100, step_fn=sep.step)
    ext = np.asarray(device_state(sep.system, st).exit)
    m = np.asarray(st.particles.mass)
    flesh = np.asarray(st.particles.material) == mats.index("flesh")
    act = np.asarray(st.particles.active)
    out = ext == 2
    o1, o2 = outcomes(sep.system, st), outcomes(sep.system, st, g1_basis="product")
    assert out.any() and (act & flesh).any()  # something reached the outlet; flesh is left in the product
    assert float(o1["G1"]) == pytest.approx(100 * m[out & flesh].sum() / m[out].sum(), rel=1e-12)
    assert float(o["G1"]) == pytest.approx(float(o1["G1"]), rel=1e-9)  # the jitted, design-set path
    prod = out | act
    assert float(o2["G1"]) == pytest.approx(100 * m[prod & flesh].sum() / m[prod].sum(), rel=1e-12)
    assert float(o2["G1_outlet"]) == float(o1["G1"])
    jac = jax.jit(jax.jacfwd(lambda s, g, c: f(s, g, c, sep.state)[0], argnums=(0, 1, 2)))(*a)
    jac = np.array([np.asarray(j) for j in jac])  # (3 params, 2 outcomes)
    assert np.isfinite(jac).all()
    assert np.abs(jac[1]).max() > 0, "the gap reaches the outcomes"


@pytest.mark.slow
def test_sign_of_dG1_dB_matches_finite_differences(patch):
    """Mean over 3 random patches of dG1~/dB (forward mode) against the mean central difference
    of G1~ with dB = +-0.25 mm: same sign, both non-zero, and within a factor 2 of each other.
    (Measured: AD 1.9e-4, -7.8e-5, 6.9e-6 vs FD 2.2e-4, -6.0e-5, -4.5e-7 %/mm; the per-seed
    values agree where the effect is not dwarfed by contact noise, the means to 25 %.)"""
    sep, f, mats = patch
    a = [jnp.asarray(v, F64) for v in (110.0, 3.0, 5.0)]
    h = 0.25
    g_ad, g_fd = [], []
    for seed in (0, 1, 2):
        s0 = sep.state if seed == 0 else states_for(sep, mats, seed)
        _, tan = jax.jvp(lambda g: f(a[0], g, a[2], s0)[0], (a[1],), (jnp.ones((), F64),))
        g_ad.append(float(tan[0]))
        up = float(f(a[0], a[1] + h, a[2], s0)[0][0])
        dn = float(f(a[0], a[1] - h, a[2], s0)[0][0])
        g_fd.append((up - dn) / (2 * h))
    ad, fd = np.mean(g_ad), np.mean(g_fd)
    print("dG1~/dB AD", g_ad, "FD", g_fd)
    assert abs(fd) > 1e-6 and abs(ad) > 1e-6
    assert np.sign(ad) == np.sign(fd)
    assert 0.5 < ad / fd < 2.0


def test_g2_rescored_from_seed_loads_equals_the_run_at_that_scale(fed_run):
    """The per-seed load sums a record carries give the run's own G2 at any scale F0. The seeds of
    this short run have not touched steel yet, so every sphere is given closed events (random
    sums of F^m, 0-2 N^m per sphere); rescored at F0 = 2 N (some seeds scratched, not all) they
    equal ``outcomes`` of a system whose scale is 2 N: hard on both bases and smooth to 1e-12
    (float64) on the product basis (the outlet's smooth G2 also weighs seeds still inside by
    their soft arrival, which a record of final loads does not carry)."""
    from jaxdem import modules
    from jaxdem.device import separator as sep_mod
    from jaxdem.device.outcomes import g2_at_scale, seed_loads
    sep, state, _ = fed_run
    ds = sep_mod.device_state(sep.system, state)
    closed = jnp.asarray(np.random.default_rng(5).uniform(0.0, 2.0, ds.damage.closed.shape), F64)
    state = modules.with_state(sep.system, state, sep_mod.MODULE,
                               replace(ds, damage=replace(ds.damage, closed=closed)))
    loads = seed_loads(sep.system, state)
    assert bool(jnp.any(loads["fed"])) and bool(jnp.any(loads["outlet"]))
    dp = sep_mod.device_params_of(sep.system)
    scale = 2.0
    system = modules.with_params(sep.system, sep_mod.MODULE,
                                 replace(dp, damage=replace(dp.damage, scale=jnp.asarray(scale, F64))))
    ref = outcomes(system, state)
    for basis in ("product", "outlet"):
        got = g2_at_scale(loads, scale, basis=basis)
        want_hard, want_smooth = float(ref[f"G2_{basis}"]), float(ref[f"G2_{basis}_smooth"])
        if math.isnan(want_hard):
            assert math.isnan(float(got["G2"]))
            continue
        assert float(got["G2"]) == pytest.approx(want_hard, rel=1e-14)  # the same seeds: only the sums differ in order
        if basis == "product":
            assert float(got["G2_smooth"]) == pytest.approx(want_smooth, rel=1e-12, abs=1e-12)
    g = g2_at_scale(loads, scale)
    assert 10.0 < float(g["G2"]) < 90.0, "the check needs a scale that scratches some seeds, not all"
    # the smooth G2 falls as F0 rises (a stronger coat) -- the sign the calibration relies on
    d = jax.grad(lambda f: g2_at_scale(loads, f)["G2_smooth"])(scale)
    assert float(d) < 0
    with pytest.raises(jaxdem.errors.ConfigError, match="basis"):
        g2_at_scale(loads, scale, basis="juice")
