"""Conservation laws through the engine (float64).

* Energy: elastic (e = 1 -> beta = 0), frictionless spheres in a box of plane walls, no gravity:
  kinetic energy + Hertz elastic energy 8/15 E* sqrt(R*) delta^(5/2) per contact is constant; velocity
  Verlet keeps it within 1e-4 relative over 10^4 steps.
* Momentum: a free cluster (no walls, no gravity) colliding with damping, friction and rolling
  friction conserves linear momentum and angular momentum sum(m x cross v + I w) to round-off:
  the pair forces are equal and opposite and, since both bodies' contact points coincide
  (|x_i - x_j| = a_i + a_j), their moments about any point cancel (equal radii also cancel the
  type-A rolling torques). Velocity Verlet preserves both exactly when each evaluation does.
"""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem.geometry import Plane, RigidMotion, Wall

F64 = jnp.float64
R, RHO, E, NU = 5e-3, 1000.0, 1e7, 0.3


def hertz_energy(e_eff, r_eff, delta):
    d = jnp.maximum(delta, 0.0)
    return 8.0 / 15.0 * e_eff * jnp.sqrt(r_eff) * d ** 2.5


def test_energy_conservation_elastic_box():
    mats = jaxdem.make_material_table({"ball": {"youngs": E, "poisson": NU, "density": RHO}},
                                      {("ball", "ball"): {"restitution": 1.0, "friction": 0.0,
                                                          "rolling_friction": 0.0}}, dtype=F64)
    half = 0.02
    g = np.linspace(-half + 1.5 * R, half - 1.5 * R, 3)
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(0)
    vel = rng.normal(0.0, 1.0, pos.shape)
    p = jaxdem.make_particles(pos, R, "ball", mats, vel=vel, dtype=F64)
    walls = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3); n[axis] = sign
            walls.append(Wall(shape=Plane(jnp.asarray(-half * n, F64),
                                          jnp.asarray(n, F64)), motion=RigidMotion.fixed(F64), material=0,
                              name=f"wall{axis}{'+' if sign > 0 else '-'}"))
    dt = 5e-6  # ~ t_c / 100 at these speeds (0.05 x the Rayleigh limit): Verlet's energy error ~ dt^2
    system, state = jaxdem.build(p, mats, dt, walls=tuple(walls), gravity=(0, 0, 0),
                                 domain=((-2 * half,) * 3, (2 * half,) * 3))
    e_pair = E / (2 * (1 - NU ** 2))
    e_wall = E / (2 * (1 - NU ** 2))  # the walls are of the same material

    def energy(s):
        x = s.particles.pos
        d = jnp.linalg.norm(x[:, None, :] - x[None, :, :] + jnp.eye(len(x))[..., None], axis=-1)
        iu = jnp.triu_indices(len(x), 1)
        pair = jnp.sum(hertz_energy(e_pair, R / 2, 2 * R - d[iu]))
        wall = sum(jnp.sum(hertz_energy(e_wall, R, R - jax.vmap(w.shape.distance)(x))) for w in walls)
        return jaxdem.kinetic_energy(s) + pair + wall, s.n_contacts

    # the driver (not a bare rollout): the neighbour list grows as the gas mixes
    energy = jax.jit(energy)
    record = []
    final, _ = jaxdem.run(system, state, 10_000, segment=500, callback=lambda s, _: record.append(energy(s)))
    e, nc = (np.asarray(a) for a in zip(*record))
    e0 = float(energy(state)[0])
    rel = np.abs(np.asarray(e) - e0) / e0
    assert rel.max() < 1e-4
    # collisions happened: pair contacts seen and the velocities got mixed
    assert np.asarray(nc).sum() > 0
    v0, v1 = np.asarray(state.particles.vel), np.asarray(final.particles.vel)
    assert np.abs(v1 - v0).max() > 0.5
    assert int(final.error) == 0


def test_momentum_conservation_free_cluster():
    mats = jaxdem.make_material_table({"ball": {"youngs": E, "poisson": NU, "density": RHO}},
                                      {("ball", "ball"): {"restitution": 0.4, "friction": 0.5,
                                                          "rolling_friction": 0.1}}, dtype=F64)
    rng = np.random.default_rng(1)
    g = np.array([-1.0, 1.0]) * 1.3 * R
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + rng.normal(0, 0.1 * R, (8, 3))
    vel = -2.0 * pos / R * 0.2 + rng.normal(0, 0.1, (8, 3))  # converging, off-centre
    angvel = rng.normal(0, 50.0, (8, 3))
    p = jaxdem.make_particles(pos, R, "ball", mats, vel=vel, angvel=angvel, dtype=F64)
    system, state = jaxdem.build(p, mats, 2e-5, gravity=(0, 0, 0))

    def momenta(s):
        q = s.particles
        lin = jnp.sum(q.mass[:, None] * q.vel, 0)
        ang = jnp.sum(jnp.cross(q.pos, q.mass[:, None] * q.vel) + q.inertia[:, None] * q.angvel, 0)
        return lin, ang, s.n_contacts

    momenta = jax.jit(momenta)
    record = []
    final, _ = jaxdem.run(system, state, 2000, segment=100, callback=lambda s, _: record.append(momenta(s)))
    lin, ang, nc = (np.asarray(a) for a in zip(*record))
    lin0, ang0, _ = momenta(state)
    m = float(jnp.sum(state.particles.mass))
    p_scale = m * np.abs(vel).max()
    l_scale = p_scale * 4 * R
    ke0, ke1 = float(jaxdem.kinetic_energy(state)), float(jaxdem.kinetic_energy(final))
    assert ke1 < 0.9 * ke0  # and dissipated
    np.testing.assert_allclose(np.asarray(lin), np.broadcast_to(np.asarray(lin0), lin.shape), rtol=0,
                               atol=1e-12 * p_scale)
    np.testing.assert_allclose(np.asarray(ang), np.broadcast_to(np.asarray(ang0), ang.shape), rtol=0,
                               atol=1e-12 * l_scale)
