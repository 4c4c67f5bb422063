"""EDEM type-A rolling friction through the engine (a sphere on a plane wall).

Statics: on an incline of angle theta the friction force F_t = m g sin(theta) that holds the
sphere has a moment F_t R about its centre, which the rolling torque mu_r N R (N = m g cos(theta))
must balance, so the sphere rests iff tan(theta) <= mu_r (with mu_s large enough not to slide).
Dynamics: rolling without slip with a constant resisting torque mu_r N R gives
    (m + I/R^2) a = m g sin(theta) - mu_r N  ->  a = 5/7 g (sin(theta) - mu_r cos(theta)),
and on a level plane a deceleration of 5/7 mu_r g (Ai, Chen, Rotter & Ooi 2011, model A).
"""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem.geometry import Plane, RigidMotion, Wall

F64 = jnp.float64
R, RHO, E, NU, G = 0.005, 1000.0, 1e7, 0.3, 9.81
MU_STICK, MU_ROLL = 0.125, 0.075
TAN_THETA = 0.1
DT = 1e-4


def materials():
    ball = {"youngs": E, "poisson": NU, "density": RHO}
    pairs = {("stick", "steel"): {"restitution": 0.5, "friction": 0.5, "rolling_friction": MU_STICK},
             ("roll", "steel"): {"restitution": 0.5, "friction": 0.5, "rolling_friction": MU_ROLL}}
    return jaxdem.make_material_table({"stick": ball, "roll": ball, "steel": {"youngs": 2e11, "poisson": 0.3,
                                                                             "density": 7800.0}},
                                      pairs, dtype=F64)


def build(gravity, vel=None, angvel=None, dt=DT):
    """Two spheres 10 R apart on the plane z = 0, at their static Hertz overlap."""
    mats = materials()
    g_n = abs(gravity[2])
    m = RHO * 4 / 3 * np.pi * R ** 3
    e_eff = 1.0 / ((1 - NU ** 2) / E + (1 - 0.3 ** 2) / 2e11)
    delta0 = (m * g_n / (4 / 3 * e_eff * np.sqrt(R))) ** (2 / 3)
    pos = [[0.0, 0.0, R - delta0], [0.0, 10 * R, R - delta0]]
    p = jaxdem.make_particles(pos, R, ["stick", "roll"], mats, vel=vel, angvel=angvel, dtype=F64)
    floor = Wall(shape=Plane(jnp.zeros(3, F64), jnp.array([0.0, 0.0, 1.0], F64)), motion=RigidMotion.fixed(F64),
                 material=mats.index("steel"), name="floor")
    return jaxdem.build(p, mats, dt, walls=(floor,), gravity=gravity,
                        domain=((-0.2, -0.1, -0.05), (0.2, 0.1, 0.05)))


def incline_run(dt, t_settle=0.1, t_measure=0.3):
    """The plane tilted by theta (seen in its own frame); displacements and start velocity over t_measure."""
    cos = 1 / np.sqrt(1 + TAN_THETA ** 2)
    system, state = build((G * TAN_THETA * cos, 0.0, -G * cos), dt=dt)
    n1, n2 = int(round(t_settle / dt)), int(round(t_measure / dt))
    s1, _ = jaxdem.run(system, state, n1, segment=n1)
    s2, _ = jaxdem.run(system, s1, n2, segment=n1)
    dx = np.asarray(s2.particles.pos[:, 0] - s1.particles.pos[:, 0])
    return dx, np.asarray(s1.particles.vel[:, 0]), s2


def test_incline_rest_threshold_and_rolling_acceleration():
    cos = 1 / np.sqrt(1 + TAN_THETA ** 2)
    sin = TAN_THETA * cos
    t = 0.3
    dx, v1, s2 = incline_run(DT, t_measure=t)
    # tan(theta) > mu_r = 0.075: it rolls down at 5/7 g (sin - mu_r cos)
    a_theory = 5 / 7 * G * (sin - MU_ROLL * cos)
    a = 2 * (dx[1] - v1[1] * t) / t ** 2
    assert a == pytest.approx(a_theory, rel=1e-2)
    # rolling without slip: v = w R
    assert float(s2.particles.angvel[1, 1]) * R == pytest.approx(float(s2.particles.vel[1, 0]), rel=1e-2)
    # tan(theta) = 0.1 < mu_r = 0.125: the sphere rests. Type A's torque direction w/|w| flips
    # sign every few steps at w ~ 0, so w chatters by dt (mu_r + tan) N R / I per step and the
    # sphere creeps at a speed below that bound: an O(dt) artefact that vanishes as dt -> 0.
    chatter = lambda dt: dt * (MU_STICK + TAN_THETA) * G * cos * R / (0.4 * R ** 2) * R
    creep = abs(dx[0]) / t
    assert creep < chatter(DT)
    assert abs(dx[0]) < 1e-2 * dx[1]
    dx_fine, _, _ = incline_run(DT / 4, t_measure=t)
    creep_fine = abs(dx_fine[0]) / t
    assert creep_fine < chatter(DT / 4) and creep_fine < 0.5 * creep
    assert dx_fine[1] == pytest.approx(dx[1], rel=1e-2)


def test_level_rolling_deceleration():
    v0 = 0.5
    vel = [[v0, 0, 0], [v0, 0, 0]]
    angvel = [[0, v0 / R, 0], [0, v0 / R, 0]]  # rolling in +x: w_y = v/R
    system, state = build((0.0, 0.0, -G), vel=vel, angvel=angvel)
    s1, _ = jaxdem.run(system, state, 1000, segment=1000)
    s2, _ = jaxdem.run(system, s1, 3000, segment=1000)
    a = (np.asarray(s2.particles.vel[:, 0]) - np.asarray(s1.particles.vel[:, 0])) / (3000 * DT)
    np.testing.assert_allclose(-a, 5 / 7 * G * np.array([MU_STICK, MU_ROLL]), rtol=1e-2)
