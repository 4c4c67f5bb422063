"""The module protocol (``jaxdem.modules``): a module written here, in this file only -- a constant
body force F on every active sphere, with the impulse it gave as its state -- plugs into the
composed step. Velocity Verlet is exact for a constant force, so a free sphere follows
x(t) = x0 + v0 t + a t^2 / 2, a = g + F / m, to rounding (1e-12 in float64); a free rigid clump
of k members follows the same law with a = g + k F / M (the module's loads reach the body before
the clumps sum them); the gradient reaches the module's parameter; and a bonds + clumps mixture
run with the module at F = 0 is bit-identical to the run without it."""
import jax

jax.config.update("jax_enable_x64", True)

from typing import NamedTuple  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jaxdem  # noqa: E402
from jaxdem import bonds, clumps, factory, mixture, modules  # noqa: E402
from jaxdem.contact import hertz_mindlin  # noqa: E402
from jaxdem.errors import ConfigError  # noqa: E402
from jaxdem.geometry import Plane, RigidMotion, Wall  # noqa: E402

F64 = jnp.float64
G = np.array([0.3, -0.2, -9.81])
DT = 1e-5
N_STEPS = 1000
DOMAIN = ((-0.5, -0.5, -0.5), (0.5, 0.5, 0.5))


class BodyForce(NamedTuple):
    """Parameters: the force on every active sphere."""

    force: jnp.ndarray  # (3,) N


def _init(params, particles):
    return jnp.zeros(3, particles.pos.dtype)  # impulse given so far (N s)


def _update(params, impulse, p, ctx):
    f = jnp.where(p.active[:, None], params.force, 0.0)
    if ctx.advance:  # the initial evaluation gives no impulse: no time passes
        impulse = impulse + params.force * ctx.dt
    return f, jnp.zeros_like(f), impulse


BODY_FORCE = modules.module(init=_init, update=_update)


def free_sphere(force, x0=(0.01, -0.02, 0.03), v0=(0.2, 0.1, 0.5)):
    mats = jaxdem.paper_materials(dtype=F64)
    p = jaxdem.make_particles(np.array([x0]), 2e-3, "seed", mats, vel=np.array([v0]), dtype=F64)
    return mixture.build_parts(p, mats, DT, gravity=tuple(G), domain=DOMAIN,
                               modules=((BODY_FORCE, BodyForce(jnp.asarray(force, F64))),))


@jax.jit
def _final(system, state):
    return jaxdem.rollout(system, state, N_STEPS, segment=100, checkpoint=False, step_fn=mixture.mixture_step)[0]


def test_free_sphere_follows_the_constant_force_law():
    F = np.array([2e-4, 5e-4, 1e-3])
    system, state = free_sphere(F)
    m = float(state.particles.mass[0])
    out = _final(system, state)
    t = N_STEPS * DT
    assert float(out.time) == pytest.approx(t, rel=1e-12)
    a = G + F / m
    x0, v0 = np.asarray(state.particles.pos[0]), np.asarray(state.particles.vel[0])
    np.testing.assert_allclose(np.asarray(out.particles.pos[0]), x0 + v0 * t + 0.5 * a * t * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(out.particles.vel[0]), v0 + a * t, rtol=0, atol=1e-12)
    # the module's state went through every step: impulse F t
    impulse = modules.state_of(system, out, BODY_FORCE)
    np.testing.assert_allclose(np.asarray(impulse), F * t, rtol=1e-12, atol=0)
    # the force is really the module's: without it the sphere falls under g alone
    off = _final(*free_sphere(np.zeros(3)))
    np.testing.assert_allclose(np.asarray(off.particles.pos[0]), x0 + v0 * t + 0.5 * G * t * t, rtol=0, atol=1e-12)


def test_gradient_reaches_the_module_parameter():
    """d x(t) / d F = t^2 / (2 m) on the diagonal, 0 off it (the initial loads re-evaluated with
    the new parameters: the first half kick takes F too)."""
    system, state = free_sphere(np.zeros(3))
    m = float(state.particles.mass[0])

    def x_final(force):
        sys_f = modules.with_params(system, BODY_FORCE, BodyForce(force))
        return _final(sys_f, mixture.initial_loads(sys_f, state)).particles.pos[0]

    jac = np.asarray(jax.jacfwd(x_final)(jnp.zeros(3, F64)))
    t = N_STEPS * DT
    np.testing.assert_allclose(jac, np.eye(3) * t * t / (2 * m), rtol=1e-9, atol=1e-12 * t * t / m)


def test_clump_body_follows_the_summed_module_force():
    """Two members at +-d along x: the forces on them add up to 2 F on the body, with no torque."""
    mats = jaxdem.paper_materials(dtype=F64)
    d, com, vel = 3e-3, np.array([0.0, 0.01, -0.02]), np.array([0.1, 0.0, 0.3])
    off = np.array([[-d, 0.0, 0.0], [d, 0.0, 0.0]])
    p = jaxdem.make_particles(com + off, 1.5e-3, "seed", mats, vel=np.tile(vel, (2, 1)), body=[0, 0], dtype=F64)
    M = float(jnp.sum(p.mass))
    cp, cs = clumps.make_clumps([0, 0], off, [M], [[1e-9, 2e-9, 2e-9]], [com], [[1.0, 0.0, 0.0, 0.0]], vel=[vel],
                                dtype=F64)
    F = np.array([-1e-3, 4e-4, 2e-3])
    system, state = mixture.build_parts(p, mats, DT, clumps=(cp, cs), gravity=tuple(G), domain=DOMAIN,
                                        modules=((BODY_FORCE, BodyForce(jnp.asarray(F, F64))),))
    assert system.extra.modules == (BODY_FORCE, clumps.MODULE)  # the clumps come last
    out = _final(system, state)
    t = N_STEPS * DT
    a = G + 2 * F / M
    body = mixture.clumps_state(system, out)
    np.testing.assert_allclose(np.asarray(body.pos[0]), com + vel * t + 0.5 * a * t * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(body.vel[0]), vel + a * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(body.angmom[0]), 0.0, atol=1e-20)
    np.testing.assert_allclose(np.asarray(out.particles.pos), com + off + vel * t + 0.5 * a * t * t, rtol=0,
                               atol=1e-12)


def _mixture_run(extra_modules):
    """A dropped heap of bonded flesh cubes and seed clumps on a steel floor, 400 steps."""
    mats = jaxdem.paper_materials(dtype=F64)
    mix = factory.mixture(mats, 4e-3, 0.4, ((-0.02, -0.02, 0.0), (0.02, 0.02, 0.04)), plan=2,
                          velocity=(0.0, 0.0, -1.0), dtype=F64)
    floor = Wall(shape=Plane(jnp.asarray([0.0, 0.0, -2e-3], F64), jnp.asarray([0.0, 0.0, 1.0], F64)),
                 motion=RigidMotion.fixed(F64), material=mats.index("steel"), name="floor")
    system, state = mixture.build(mix, mats, 1e-5, walls=(floor,), wall_law=hertz_mindlin(),
                                  domain=((-0.1, -0.1, -0.05), (0.1, 0.1, 0.1)), modules=extra_modules)
    assert mixture.bonds_params(system) is not None and mixture.clumps_params(system).count > 0
    out = jaxdem.rollout(system, state, 400, segment=100, checkpoint=False, step_fn=mixture.mixture_step)[0]
    return system, out


@pytest.mark.slow  # 84 s
def test_bonds_and_clumps_run_is_unchanged_by_a_zero_force_module():
    s0, a = _mixture_run(())
    s1, b = _mixture_run(((BODY_FORCE, BodyForce(jnp.zeros(3, F64))),))
    assert s0.extra.modules == (bonds.MODULE, clumps.MODULE)
    assert s1.extra.modules == (bonds.MODULE, BODY_FORCE, clumps.MODULE)
    assert float(jnp.abs(a.wall_force).max()) > 0  # the heap reached the floor: contacts and bonds loaded
    for name in ("particles", "force", "torque", "pair_hist", "wall_hist", "wall_force", "n_contacts", "error"):
        la, lb = jax.tree_util.tree_leaves(getattr(a, name)), jax.tree_util.tree_leaves(getattr(b, name))
        for x, y in zip(la, lb):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)
    for x, y in zip(jax.tree_util.tree_leaves(a.extra), jax.tree_util.tree_leaves(b.extra[:1] + b.extra[2:])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_bad_module_entries_name_the_field():
    mats = jaxdem.paper_materials(dtype=F64)
    p = jaxdem.make_particles(np.zeros((1, 3)), 2e-3, "seed", mats, dtype=F64)
    with pytest.raises(ConfigError, match="modules"):
        mixture.build_parts(p, mats, DT, domain=DOMAIN, modules=((_update, None),))
    with pytest.raises(ConfigError, match="twice"):
        mixture.build_parts(p, mats, DT, domain=DOMAIN, modules=((BODY_FORCE, None), (BODY_FORCE, None)))
    with pytest.raises(ConfigError, match="clumps="):
        mixture.build_parts(p, mats, DT, domain=DOMAIN, modules=((clumps.MODULE, None, None),))
