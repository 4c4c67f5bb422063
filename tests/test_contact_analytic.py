"""Two-body impacts against closed-form contact mechanics.

* Hertz head-on impact (Hertz 1882; Johnson, Contact Mechanics, 1985, sec. 11.1):
      delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5),  F_max = 4/3 E* sqrt(R*) delta_max^(3/2),
      t_c = 2.868 (m*^2 / (R* E*^2 v))^(1/5)  (v: relative approach speed).
  Benchmarks: Chung & Ooi (2011), Granular Matter 13:643, tests 1 and 2.
* EDEM/LIGGGHTS viscous damping with beta(e) gives back the input restitution when the contact
  ends at zero overlap and the force is not clamped (Tsuji et al. 1992 / Antypov & Elliott 2011).
* Oblique impact, gross sliding (Maw, Barber & Fawcett 1976; Thornton et al. 2011): with
  x = 3.5 mu (1 + e) v_n / v_t <= 1 and no initial spin,
      v_t'/v_t = 1 - x / 3.5,   |w'| = 2.5 mu (1 + e) v_n / R.
"""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem.contact import hertz_mindlin
from jaxdem.impact import ImpactCase, hertz_contact_time, simulate_impact

F64 = jnp.float64


def make_case(radius, density, youngs, poisson, restitution=1.0, friction=0.0, rolling_friction=0.0,
              speed=1.0, angle=0.0, spin=0.0, surface_energy=0.0):
    arrays = np.broadcast_arrays(*map(np.asarray, (radius, density, youngs, poisson, restitution, friction,
                                                   rolling_friction, surface_energy, speed, angle, spin)))
    return ImpactCase(*(jnp.asarray(a, F64) for a in arrays))


def hertz_theory(m_eff, r_eff, e_eff, v):
    d = (15.0 * m_eff * v ** 2 / (16.0 * e_eff * np.sqrt(r_eff))) ** 0.4
    f = 4.0 / 3.0 * e_eff * np.sqrt(r_eff) * d ** 1.5
    t = 2.868 * (m_eff ** 2 / (r_eff * e_eff ** 2 * v)) ** 0.2
    return d, f, t


GLASS = dict(radius=0.01, density=2800.0, youngs=48e9, poisson=0.20)  # Chung & Ooi test 1
ALUMINIUM = dict(radius=0.1, density=2699.0, youngs=70e9, poisson=0.30)  # Chung & Ooi test 2


def test_hertz_pair_chung_ooi_test1():
    case = make_case(**GLASS, speed=10.0)
    tc = float(hertz_contact_time(case, True))
    dt = tc / 1000
    out = jax.jit(lambda c: simulate_impact(hertz_mindlin(), c, dt, 1500, "pair"))(case)
    m = 2800.0 * 4.0 / 3.0 * np.pi * 0.01 ** 3
    d, f, t = hertz_theory(m / 2, 0.005, 48e9 / (2 * (1 - 0.2 ** 2)), 20.0)
    # the published values (rounded), then the closed forms at 1 %
    assert d == pytest.approx(274.1e-6, rel=1e-3) and f == pytest.approx(10.70e3, rel=1e-3)
    assert t == pytest.approx(40.3e-6, rel=2e-3)
    assert float(out["max_overlap"]) == pytest.approx(d, rel=1e-2)
    assert float(out["max_force"]) == pytest.approx(f, rel=1e-2)
    assert float(out["contact_time"]) == pytest.approx(t, rel=1e-2)
    assert float(out["normal_restitution"]) == pytest.approx(1.0, abs=1e-6)


def test_hertz_wall_chung_ooi_test2():
    case = make_case(**ALUMINIUM, speed=0.2)
    tc = float(hertz_contact_time(case, False))
    out = jax.jit(lambda c: simulate_impact(hertz_mindlin(), c, tc / 1000, 1500, "wall"))(case)
    m = 2699.0 * 4.0 / 3.0 * np.pi * 0.1 ** 3
    d, f, t = hertz_theory(m, 0.1, 70e9 / (1 - 0.3 ** 2), 0.2)
    assert d == pytest.approx(49.7e-6, rel=2e-3) and f == pytest.approx(11.37e3, rel=1e-3)
    assert float(out["max_overlap"]) == pytest.approx(d, rel=1e-2)
    assert float(out["max_force"]) == pytest.approx(f, rel=1e-2)
    assert float(out["contact_time"]) == pytest.approx(t, rel=1e-2)


def test_engine_matches_simulate_impact_chung_ooi_test1():
    """The engine (neighbour list, build/run) and simulate_impact integrate the same impact."""
    mats = jaxdem.make_material_table({"glass": {"youngs": 48e9, "poisson": 0.2, "density": 2800.0}},
                                      {("glass", "glass"): {"restitution": 1.0, "friction": 0.0}}, dtype=F64)
    R, v = 0.01, 10.0
    case = make_case(**GLASS, speed=v)
    dt = float(hertz_contact_time(case, True)) / 400
    n = 600
    gap = 1e-3 * v * dt  # simulate_impact's starting gap
    p = jaxdem.make_particles([[0, 0, R + gap], [0, 0, -R - gap]], R, "glass", mats,
                              vel=[[0, 0, -v], [0, 0, v]], dtype=F64)
    system, state = jaxdem.build(p, mats, dt, gravity=(0, 0, 0))

    def step_recording(system, s):
        # the engine's step, plus the running maxima of overlap and normal force in State.extra
        s = jaxdem.step(system, s)
        pos = s.particles.pos
        overlap = 2 * R - (pos[0, 2] - pos[1, 2])
        return jaxdem.pytree.replace(s, extra=jnp.maximum(s.extra, jnp.stack([overlap, s.force[0, 2]])))

    state = jaxdem.pytree.replace(state, extra=jnp.zeros(2, F64))
    state, _ = jaxdem.run(system, state, n, segment=n // 2, hooks=jaxdem.Hooks(step_recording))
    max_overlap, max_force = (float(x) for x in state.extra)
    ref = simulate_impact(hertz_mindlin(), case, dt, n, "pair")
    assert max_overlap == pytest.approx(float(ref["max_overlap"]), rel=1e-9)
    assert max_force == pytest.approx(float(ref["max_force"]), rel=1e-9)
    e_engine = float(state.particles.vel[0, 2]) / v
    assert e_engine == pytest.approx(float(ref["normal_restitution"]), rel=1e-9)
    d, f, _ = hertz_theory(2800.0 * 4 / 3 * np.pi * R ** 3 / 2, R / 2, 48e9 / (2 * 0.96), 2 * v)
    assert max_overlap == pytest.approx(d, rel=1e-2)


SOFT = dict(radius=0.005, density=1000.0, youngs=1e7, poisson=0.3)


def test_restitution_recovered():
    """Normal restitution = input e within 1 % for e in 0.1..0.9 at 1 and 10 m/s (one vmapped run)."""
    es, vs = np.meshgrid([0.1, 0.3, 0.5, 0.7, 0.9], [1.0, 10.0])
    cases = make_case(**SOFT, restitution=es.ravel(), speed=vs.ravel())
    # contact time is longest for the slowest impact; e = 0.1 stretches the contact (~2.4 t_c(Hertz))
    tc_fast = float(hertz_contact_time(make_case(**SOFT, speed=10.0), False))
    tc_slow = float(hertz_contact_time(make_case(**SOFT, speed=1.0), False))
    dt = tc_fast / 300
    n = int(3.0 * tc_slow / dt)
    out = jax.jit(jax.vmap(lambda c: simulate_impact(hertz_mindlin(), c, dt, n, "wall")))(cases)
    assert not np.asarray(out["stuck"]).any()
    np.testing.assert_allclose(np.asarray(out["normal_restitution"]), es.ravel(), rtol=1e-2)


def test_oblique_gross_sliding():
    """Gross-sliding oblique impact on a wall: v_t'/v_t = 1 - x/3.5 and |w'| = 2.5 mu (1+e) v_n / R."""
    mu, e, R = 0.3, 0.5, GLASS["radius"]
    angles = np.array([60.0, 70.0, 80.0, 85.0])
    th = np.deg2rad(angles)
    x = 3.5 * mu * (1 + e) * np.cos(th) / np.sin(th)
    assert (x <= 1).all()
    cases = make_case(**GLASS, restitution=e, friction=mu, speed=1.0, angle=angles)
    dt = float(hertz_contact_time(make_case(**GLASS, speed=1.0), False)) / 500
    law = hertz_mindlin(rolling=False)
    out = jax.jit(jax.vmap(lambda c: simulate_impact(law, c, dt, 2000, "wall")))(cases)
    np.testing.assert_allclose(np.asarray(out["tangential_restitution"]), 1 - x / 3.5, rtol=1e-2)
    # the sphere moves in +x, friction acts in -x at the bottom: it spins about +y
    np.testing.assert_allclose(np.asarray(out["final_angular_velocity"]), 2.5 * mu * (1 + e) * np.cos(th) / R,
                               rtol=1e-2)
    np.testing.assert_allclose(np.asarray(out["normal_restitution"]), e, rtol=1e-2)
