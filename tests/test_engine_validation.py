"""Bad input raises ConfigError naming the field; a run that goes non-finite raises
SimulationError naming the step and the particle."""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem import ConfigError, SimulationError
from jaxdem.pytree import replace

F64 = jnp.float64


@pytest.fixture(scope="module")
def mats():
    return jaxdem.paper_materials(dtype=F64)


def two_seeds(mats, **kw):
    return jaxdem.make_particles([[0, 0, 0], [0, 0, 0.02]], 0.004, "seed", mats, dtype=F64, **kw)


def test_dt_above_rayleigh_limit(mats):
    p = two_seeds(mats)
    dt_max = jaxdem.max_time_step(p, mats)
    r, rho = 0.004, float(mats.density[0])
    G, nu = float(mats.shear[0]), float(mats.poisson[0])
    assert dt_max == pytest.approx(0.4 * np.pi * r * np.sqrt(rho / G) / (0.1631 * nu + 0.8766), rel=1e-12)
    jaxdem.build(p, mats, 0.99 * dt_max)  # just inside: accepted
    with pytest.raises(ConfigError, match=r"^dt:.*Rayleigh"):
        jaxdem.build(p, mats, 1.01 * dt_max)
    for bad in (0.0, -1e-6, float("nan")):
        with pytest.raises(ConfigError, match=r"^dt:"):
            jaxdem.build(p, mats, bad)


@pytest.mark.parametrize("kwargs, field", [
    (dict(radius=[-0.004, 0.004]), "radius"),
    (dict(radius=[0.0, 0.004]), "radius"),
    (dict(radius=[np.inf, 0.004]), "radius"),
    (dict(material=["seed", "granite"]), "material"),
    (dict(material=[0, 7]), "material"),
    (dict(pos=[[0, 0, np.nan], [0, 0, 0.02]]), "pos"),
    (dict(vel=[[0, 0, 0], [np.inf, 0, 0]]), "vel"),
    (dict(angvel=[[0, np.nan, 0], [0, 0, 0]]), "angvel"),
    (dict(capacity=1), "capacity"),
])
def test_bad_particles(mats, kwargs, field):
    args = dict(pos=[[0, 0, 0], [0, 0, 0.02]], radius=0.004, material="seed")
    args.update(kwargs)
    with pytest.raises(ConfigError, match=rf"^{field}:"):
        jaxdem.make_particles(args.pop("pos"), args.pop("radius"), args.pop("material"), mats, dtype=F64, **args)


@pytest.mark.parametrize("materials, pairs, field", [
    ({"a": {"youngs": -1.0, "poisson": 0.3, "density": 1000.0}}, {}, "youngs"),
    ({"a": {"youngs": 1e7, "poisson": 0.6, "density": 1000.0}}, {}, "poisson"),
    ({"a": {"youngs": 1e7, "poisson": 0.3, "density": np.nan}}, {}, "density"),
    ({"a": {"youngs": 1e7, "poisson": 0.3, "density": 1000.0}}, {("a", "a"): {"restitution": 1.5}}, "restitution"),
    ({"a": {"youngs": 1e7, "poisson": 0.3, "density": 1000.0}}, {("a", "a"): {"restitution": 0.0}}, "restitution"),
    ({"a": {"youngs": 1e7, "poisson": 0.3, "density": 1000.0}}, {("a", "a"): {"friction": -0.1}}, "friction"),
    ({"a": {"youngs": 1e7, "poisson": 0.3, "density": 1000.0}}, {("a", "b"): {"friction": 0.1}}, "unknown material"),
])
def test_bad_materials(materials, pairs, field):
    with pytest.raises(ConfigError, match=field):
        jaxdem.make_material_table(materials, pairs, dtype=F64)


def test_unknown_material_name(mats):
    with pytest.raises(ConfigError, match=r"^material: unknown material 'granite'"):
        mats.index("granite")


def test_bad_build_fields(mats):
    p = two_seeds(mats)
    dt = 0.5 * jaxdem.max_time_step(p, mats)
    with pytest.raises(ConfigError, match=r"^gravity:"):
        jaxdem.build(p, mats, dt, gravity=(0, np.nan, -9.81))
    with pytest.raises(ConfigError, match=r"^domain:"):
        jaxdem.build(p, mats, dt, domain=((0, 0, 0), (1, -1, 1)))
    with pytest.raises(ConfigError, match=r"^pos: particle 1"):
        jaxdem.build(p, mats, dt, domain=((-1, -1, -1), (1, 1, 0.01)))


def test_nan_during_run_names_step_and_particle(mats):
    """A value that turns non-finite inside a jitted segment stops the driver at that step."""
    p = jaxdem.make_particles([[0, 0, 0], [0, 0, 0.02], [0, 0.02, 0]], 0.004, "seed", mats, dtype=F64)
    dt = 0.5 * jaxdem.max_time_step(p, mats)
    system, state = jaxdem.build(p, mats, dt)
    bad_step, bad_particle = 37, 2

    def poisoned_step(system, s):
        s = jaxdem.step(system, s)
        # a fault injected at one step (as a diverging model extension would produce)
        hit = (s.step == bad_step + 1) & (jnp.arange(3) == bad_particle)
        vel = jnp.where(hit[:, None], jnp.nan, s.particles.vel)
        return replace(s, particles=replace(s.particles, vel=vel))

    # the error bits are set by the step after the poisoned one (its error stage sees the NaN)
    with pytest.raises(SimulationError, match=rf"non-finite.*step {bad_step + 1}, particle {bad_particle}"):
        jaxdem.run(system, state, 100, segment=50, hooks=jaxdem.Hooks(poisoned_step))


def test_blow_up_stops_the_run(mats):
    """dt far above the limit (check disabled) with overlapping spheres: the run stops with an error."""
    p = jaxdem.make_particles([[0, 0, 0], [0, 0, 0.006]], 0.004, "seed", mats, dtype=F64)
    dt = 50 * jaxdem.max_time_step(p, mats)
    system, state = jaxdem.build(p, mats, dt, check_dt=False, gravity=(0, 0, 0))
    with pytest.raises(SimulationError, match=r"(non-finite|escaped).*step \d+, particle [01]"):
        jaxdem.run(system, state, 200, segment=100)
