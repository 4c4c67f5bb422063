"""Parallel bonds against closed-form results: a chain in tension and torsion, a cantilever,
the breakage rule, contact take-over after breakage, momentum conservation, smooth damage."""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jaxdem  # noqa: E402
from jaxdem import bonds, mixture, modules  # noqa: E402
from jaxdem.contact import hertz_mindlin  # noqa: E402
from jaxdem.engine import rollout  # noqa: E402
from jaxdem.errors import ConfigError  # noqa: E402
from jaxdem.pytree import replace  # noqa: E402

F64 = jnp.float64
N_BONDS = 10
R = 2e-3
SPACING = 3.96e-3  # 1 % overlap: bonded spheres would touch without the exclusion
KN = 1e9  # Pa/m
KS = 4e8
RB = R  # lambda = 1
AREA = np.pi * RB ** 2
I_B = np.pi * RB ** 4 / 4
J_B = np.pi * RB ** 4 / 2
N_STEPS = 12000


def _load(ld, state, p, ctx):
    """External end loads ramped over ``ramp`` seconds (capped at ``smax``) and a mass-proportional
    damping to ground (for quasi-static tests)."""
    s = jnp.clip(ctx.state.time / ld["ramp"], 0.0, ld["smax"])
    f = ld["force"] * s - ld["gamma"] * p.mass[:, None] * p.vel
    t = ld["torque"] * s - ld["gamma"] * p.inertia[:, None] * p.angvel
    on = p.active[:, None]
    return jnp.where(on, f, 0.0), jnp.where(on, t, 0.0), state


#: the loads as a module of the composed step (parameters: the dict ``ld`` of ``chain``)
LOAD = modules.module(update=_load)
STEP = mixture.mixture_step


@jax.jit
def _roll(system, state):
    obs = lambda s: (s.particles.angvel, mixture.bonds_state(system, s).n_broken)
    return rollout(system, state, N_STEPS, segment=1, checkpoint=False, observe=obs, step_fn=STEP)


def chain(force=None, torque=None, ramp=None, smax=1.0, gamma=0.0, sigma_c=np.inf, tau_c=np.inf, zeta=1.0,
          heavy_base=False, dt=None, smooth=0.0):
    n = N_BONDS + 1
    pos = np.zeros((n, 3))
    pos[:, 0] = np.arange(n) * SPACING
    mats = jaxdem.paper_materials(dtype=F64)
    p = jaxdem.make_particles(pos, R, "flesh", mats, dtype=F64)
    if heavy_base:  # a clamp: the base sphere is 1e10 times heavier
        p = replace(p, mass=p.mass.at[0].multiply(1e10), inertia=p.inertia.at[0].multiply(1e10))
    i = np.arange(N_BONDS)
    bp, bs, width = bonds.make_bonds(i, i + 1, RB, KN, KS, sigma_c, tau_c, n, damping=zeta, smooth=smooth, dtype=F64)
    dt_max = bonds.critical_time_step(bp, p)
    dt = 0.5 * dt_max if dt is None else dt
    ramp = N_STEPS * dt if ramp is None else ramp  # default: a linear ramp over the whole run
    z = jnp.zeros((n, 3), F64)
    ld = {"force": z if force is None else jnp.asarray(force, F64), "torque": z if torque is None else
          jnp.asarray(torque, F64), "ramp": jnp.asarray(ramp, F64), "smax": jnp.asarray(smax, F64),
          "gamma": jnp.asarray(gamma, F64)}
    system, state = mixture.build_parts(p, mats, dt, bonds=(bp, bs, width), gravity=(0.0, 0.0, 0.0),
                                        pair_law=hertz_mindlin(), wall_law=hertz_mindlin(),
                                        domain=((-0.05, -0.05, -0.05), (0.1, 0.05, 0.05)),
                                        modules=((LOAD, ld),))
    return system, state


def test_axial_extension_matches_series_springs():
    F = 0.05  # N: strain 4e-4 per bond
    f = np.zeros((N_BONDS + 1, 3))
    f[0, 0], f[-1, 0] = -F, F
    system, state = chain(force=f, ramp=2e-3, zeta=1.0)
    out, _ = _roll(system, state)
    x = np.asarray(out.particles.pos[:, 0])
    ext = (x[-1] - x[0]) - N_BONDS * SPACING
    expected = N_BONDS * F / (KN * AREA)
    assert abs(ext / expected - 1) < 0.02, (ext, expected)
    # every bond carries the end load in tension (Fn < 0 is tensile)
    fn = np.asarray(mixture.bonds_state(system, out).fn)
    np.testing.assert_allclose(fn, -F, rtol=0.02)
    # linear momentum is conserved by the bond forces (loads are equal and opposite)
    p = out.particles
    assert abs(float(jnp.sum(p.mass * p.vel[:, 0]))) < 1e-9


def test_chain_breaks_at_tensile_strength():
    sigma_c = 1e4  # Pa
    f_break = sigma_c * AREA
    f = np.zeros((N_BONDS + 1, 3))
    f[0, 0], f[-1, 0] = -1.0, 1.0
    # linear ramp F(t) = 2 F_break t / T over the whole run
    system, state = chain(force=f * 2 * f_break, sigma_c=sigma_c, zeta=1.0)
    out, (_, nb) = _roll(system, state)
    nb = np.asarray(nb)
    assert nb[-1] >= 1, "the chain never broke"
    k = int(np.argmax(nb > 0))  # first step with a broken bond
    f_at_break = 2 * f_break * (k + 1) / N_STEPS
    assert abs(f_at_break / f_break - 1) < 0.02, (f_at_break, f_break)
    # broken bonds stay broken, intact ones still hold the load
    st = mixture.bonds_state(system, out)
    assert int(st.n_broken) == int(jnp.sum(~st.intact))
    assert np.all(np.diff(nb) >= 0)


def test_torsion_twist_matches_series_springs():
    T = 2e-6  # N m
    t = np.zeros((N_BONDS + 1, 3))
    t[0, 0], t[-1, 0] = -T, T
    system, state = chain(torque=t, ramp=2e-3, zeta=1.0)
    out, (w, _) = _roll(system, state)
    w = np.asarray(w)
    dt = float(system.dt)
    twist = np.sum(w[:, -1, 0] - w[:, 0, 0]) * dt
    expected = N_BONDS * T / (KS * J_B)
    assert abs(twist / expected - 1) < 0.02, (twist, expected)
    # moment on sphere k of bond (k, k+1) about n = -e_x (from k+1 to k): mn n = +T e_x
    np.testing.assert_allclose(-np.asarray(mixture.bonds_state(system, out).mn), T, rtol=0.02)


def test_cantilever_tip_deflection_beam_theory():
    P = 1e-3  # N
    f = np.zeros((N_BONDS + 1, 3))
    f[-1, 2] = -P
    lb = SPACING
    length = N_BONDS * lb
    E = KN * lb
    EI = E * I_B
    mu = float(995.8 * 4 / 3 * np.pi * R ** 3) / lb
    omega1 = 1.875 ** 2 * np.sqrt(EI / (mu * length ** 4))
    # ground damping critical for the first bending mode; the run lasts >= 10 / omega1
    system, _ = chain(heavy_base=True)
    dt = min(float(system.dt), 12.0 / (omega1 * N_STEPS))
    assert N_STEPS * dt * omega1 >= 10.0
    system, state = chain(force=f, ramp=1.0 / omega1, gamma=2.0 * omega1, zeta=0.3, heavy_base=True, dt=dt)
    out, _ = _roll(system, state)
    z = np.asarray(out.particles.pos[:, 2])
    tip = z[0] - z[-1]
    beam = P * length ** 3 / (3 * EI)
    assert abs(tip / beam - 1) < 0.10, (tip, beam)
    # the deflection grows monotonically along the beam (no kinks)
    assert np.all(np.diff(-z) > 0)


def test_broken_bond_hands_over_to_contact():
    system, state = chain()
    bs = mixture.bonds_state(system, state)
    # intact: the bonded, overlapping neighbours exert no contact force
    step = jax.jit(STEP)
    s1 = step(system, state)
    assert float(jnp.abs(s1.force).max()) < 1e-12
    # break bond 0 by hand: its spheres now repel with the Hertz force of their 1 % overlap
    bs = replace(bs, health=bs.health.at[0].set(0.0))
    state = modules.with_state(system, state, bonds.MODULE, bs)
    s1 = step(system, state)
    mats = jaxdem.paper_materials(dtype=F64)
    E, nu = float(mats.youngs[1]), float(mats.poisson[1])
    e_star = 1 / (2 * (1 - nu ** 2) / E)
    delta = 2 * R - float(s1.particles.pos[1, 0] - s1.particles.pos[0, 0])
    hertz = 4 / 3 * e_star * np.sqrt(R / 2) * delta ** 1.5
    assert float(s1.force[1, 0]) == pytest.approx(hertz, rel=0.02)
    assert float(s1.force[0, 0]) == pytest.approx(-hertz, rel=0.02)
    assert int(jnp.sum(s1.exclude[0] < state.particles.capacity)) == 0


def test_bond_loads_conserve_momentum_and_rotate_with_the_pair():
    """A bonded pair spinning rigidly keeps unloaded bonds; a deformed pair conserves linear and
    angular momentum (bond forces and couples are equal and opposite)."""
    mats = jaxdem.paper_materials(dtype=F64)
    pos = np.array([[0.0, 0, 0], [SPACING, 0, 0]])
    w = np.array([0.0, 0.0, 50.0])
    c = pos.mean(0)
    vel = np.cross(w, pos - c)
    p = jaxdem.make_particles(pos, R, "flesh", mats, vel=vel, angvel=np.tile(w, (2, 1)), dtype=F64)
    bp, bs, _ = bonds.make_bonds([0], [1], RB, KN, KS, np.inf, np.inf, 2, damping=0.2, dtype=F64)
    dt = 0.2 * bonds.critical_time_step(bp, p)
    upd = jax.jit(lambda p, bs: bonds.bond_forces(bp, bs, p, dt))
    x, v = pos.copy(), vel.copy()
    for _ in range(200):  # exact rigid rotation of the pair about z
        f, t, bs = upd(p, bs)
        x = c + (x - c) @ np.array([[np.cos(50 * dt), np.sin(50 * dt), 0], [-np.sin(50 * dt), np.cos(50 * dt), 0],
                                    [0, 0, 1]])
        v = np.cross(w, x - c)
        p = replace(p, pos=jnp.asarray(x), vel=jnp.asarray(v))
    scale = KN * AREA * SPACING
    assert float(jnp.abs(bs.fn).max()) < 1e-6 * scale
    assert float(jnp.linalg.norm(bs.fs, axis=1).max()) < 1e-6 * scale
    # deform arbitrarily: net force zero, net torque about the origin zero
    p = replace(p, vel=jnp.asarray([[0.1, -0.2, 0.3], [-0.3, 0.1, 0.2]]), angvel=jnp.asarray([[5.0, -3, 2], [-1, 4, 7]]))
    f, t, bs = upd(p, bs)
    f, t, bs = upd(p, bs)
    L = jnp.sum(jnp.cross(p.pos, f), 0) + jnp.sum(t, 0)
    assert float(jnp.abs(jnp.sum(f, 0)).max()) < 1e-12 * float(jnp.abs(f).max())
    assert float(jnp.abs(L).max()) < 1e-12 * float(jnp.abs(f).max()) * SPACING


def test_smooth_damage_is_differentiable_and_tends_to_hard_rule():
    mats = jaxdem.paper_materials(dtype=F64)
    pos = np.array([[0.0, 0, 0], [SPACING, 0, 0]])
    p = jaxdem.make_particles(pos, R, "flesh", mats, vel=[[-0.5, 0, 0], [0.5, 0, 0]], dtype=F64)

    def health_after(sigma_c, smooth):
        bp, bs, _ = bonds.make_bonds([0], [1], RB, KN, KS, 1.0, np.inf, 2, smooth=smooth, dtype=F64)
        bp = bonds.with_values(bp, sigma_c=sigma_c)
        _, _, bs = bonds.bond_forces(bp, bs, p, 1e-6)
        return bs.health[0], bs
    # one step stretches the bond by 1 um: Fn = -kn A 1e-6, sigma = kn 1e-6 = 1000 Pa
    sigma = KN * 1e-6
    h_hard_lo, _ = health_after(0.99 * sigma, 0.0)
    h_hard_hi, _ = health_after(1.01 * sigma, 0.0)
    assert float(h_hard_lo) == 0.0 and float(h_hard_hi) == 1.0
    h, _ = health_after(sigma, 0.05)
    assert float(h) == pytest.approx(0.5, abs=1e-9)  # sigmoid(0)
    g = jax.grad(lambda s: health_after(s, 0.05)[0])(jnp.asarray(sigma, F64))
    fd = (health_after(sigma * 1.001, 0.05)[0] - health_after(sigma * 0.999, 0.05)[0]) / (0.002 * sigma)
    assert float(g) > 0 and float(g) == pytest.approx(float(fd), rel=1e-4)


def test_bad_bond_input_raises_config_error():
    with pytest.raises(ConfigError, match="j: bond 0 joins sphere 1 to itself"):
        bonds.make_bonds([1], [1], RB, KN, KS, 1.0, 1.0, 3)
    with pytest.raises(ConfigError, match="kn"):
        bonds.make_bonds([0], [1], RB, -1.0, KS, 1.0, 1.0, 3)
    with pytest.raises(ConfigError, match="i: bond 0 has sphere 5"):
        bonds.make_bonds([5], [1], RB, KN, KS, 1.0, 1.0, 3)
    with pytest.raises(ConfigError, match="bonded twice"):
        bonds.make_bonds([0, 1], [1, 0], RB, KN, KS, 1.0, 1.0, 3)
    system, state = chain()
    with pytest.raises(ConfigError, match="dt: .* bonds' stability limit"):
        chain(dt=10 * float(system.dt))


def test_intact_bond_count_and_exclusions():
    system, state = chain()
    bp, bs = mixture.bonds_params(system), mixture.bonds_state(system, state)
    n = state.particles.capacity
    cnt = np.asarray(bonds.intact_bond_count(bp, bs, n))
    np.testing.assert_array_equal(cnt, [1] + [2] * (N_BONDS - 1) + [1])
    bs = replace(bs, health=bs.health.at[3].set(0.0))
    cnt = np.asarray(bonds.intact_bond_count(bp, bs, n))
    assert cnt[3] == 1 and cnt[4] == 1
    ex = np.asarray(bonds.exclusions(bp, bs, n, state.exclude.shape[1]))
    assert 4 not in ex[3] and 3 not in ex[4] and 2 in ex[3] and 5 in ex[4]


# ---------------------------------------------------------------- the stability limit

def _free_cube_energy(dt_factor, zeta):
    """Largest kinetic energy over the initial one of a free flesh cube (random small velocities,
    no gravity, unbreakable bonds of damping ratio ``zeta``) run at dt_factor x the exact limit."""
    from jaxdem import factory
    from jaxdem.bodies import FleshBonds
    mats = jaxdem.paper_materials(dtype=F64)
    mix = factory.mixture(mats, 995.8e-6, 0.0, ((-0.01, -0.01, -0.01), (0.01, 0.01, 0.01)), plan=3, dtype=F64,
                          flesh_options={"bonds": FleshBonds(sigma_c=np.inf, tau_c=np.inf, damping=zeta)})
    rng = np.random.default_rng(0)
    p = mix.particles
    p = replace(p, active=jnp.ones_like(p.active), vel=jnp.asarray(1e-3 * rng.standard_normal(p.pos.shape)),
                angvel=jnp.asarray(0.5 * rng.standard_normal(p.pos.shape)))
    bp, bs = mix.bonds, bonds.initial_bond_state(mix.bonds.count, F64)
    exact = bonds.critical_time_step(bp, p)
    width = int(np.max(np.bincount(np.concatenate([np.asarray(bp.i), np.asarray(bp.j)]))))
    system, state = mixture.build_parts(p, mats, dt_factor * exact, bonds=(bp, bs, width), gravity=(0.0, 0.0, 0.0),
                                        domain=((-0.05, -0.05, -0.05), (0.05, 0.05, 0.05)), check_dt=False)
    ke = lambda s: jnp.sum(0.5 * s.particles.mass * jnp.sum(s.particles.vel ** 2, 1)
                           + 0.5 * s.particles.inertia * jnp.sum(s.particles.angvel ** 2, 1))
    _, obs = jax.jit(lambda sy, st: rollout(sy, st, 3000, segment=100, checkpoint=False, observe=ke,
                                            step_fn=mixture.mixture_step))(system, state)
    return float(np.max(np.asarray(obs)) / ke(state)), exact, bonds.critical_time_step(bp, p, method="gershgorin")


@pytest.mark.parametrize("zeta", [0.0, pytest.param(0.59, marks=pytest.mark.slow)])  # 33 s each
def test_exact_bond_time_step_brackets_the_instability(zeta):
    """The eigenvalue limit is the real one: at 0.95 x it the cube's energy never grows (the
    undamped cube conserves it to 1 %); at 1.15 x it grows by orders of magnitude. Undamped,
    Gershgorin's bound lies below it; damped, the textbook factor 2 (sqrt(1 + zeta^2) - zeta)
    on it lies above it (the shear dashpots over-damp the rotations): not a safe limit."""
    stable, exact, gersh = _free_cube_energy(0.95, zeta)
    unstable, _, _ = _free_cube_energy(1.15, zeta)
    assert (gersh < exact) if zeta == 0.0 else (gersh > exact)
    assert stable < 1.01
    assert unstable > 100.0
