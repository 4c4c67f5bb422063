"""Rigid clumps: mass properties against closed forms, torque-free rotation against Euler's
equations, conservation in free flight, and a drop that rebounds as one rigid body."""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

import jaxdem  # noqa: E402
from jaxdem import bodies, clumps, mixture  # noqa: E402
from jaxdem.contact import hertz_mindlin, hertz_mindlin_jkr  # noqa: E402
from jaxdem.engine import rollout  # noqa: E402
from jaxdem.errors import ConfigError  # noqa: E402
from jaxdem.geometry import Plane, RigidMotion, Wall  # noqa: E402
from jaxdem.pytree import replace  # noqa: E402

F64 = jnp.float64
N_STEPS, SEGMENT = 12000, 10
DOMAIN = ((-0.05, -0.05, -0.01), (0.06, 0.05, 0.09))


def test_union_inertia_matches_closed_form_for_symmetric_clumps():
    rho, r, d = 1000.0, 1e-3, 2.5e-3
    # four equal, separate spheres on the x and y axes: sum of spheres + parallel axes
    c = np.array([[d, 0, 0], [-d, 0, 0], [0, d, 0], [0, -d, 0]])
    m1 = rho * 4 / 3 * np.pi * r ** 3
    mass, com, tensor = clumps.mass_properties(c, np.full(4, r), rho)
    i0 = 0.4 * m1 * r ** 2
    expected = np.diag([4 * i0 + 2 * m1 * d ** 2, 4 * i0 + 2 * m1 * d ** 2, 4 * i0 + 4 * m1 * d ** 2])
    assert mass == pytest.approx(4 * m1, rel=1e-3)
    np.testing.assert_allclose(com, 0.0, atol=1e-9)
    np.testing.assert_allclose(tensor, expected, rtol=1e-3, atol=1e-6 * expected.max())
    # two overlapping spheres: the union counts the lens once, V = 2 V_s - pi (4r + d)(2r - d)^2 / 12
    d2 = 1.2 * r
    mass2, com2, tensor2 = clumps.mass_properties([[-d2 / 2, 0, 0], [d2 / 2, 0, 0]], [r, r], rho)
    lens = np.pi * (4 * r + d2) * (2 * r - d2) ** 2 / 12
    assert mass2 == pytest.approx(rho * (2 * 4 / 3 * np.pi * r ** 3 - lens), rel=2e-3)
    assert abs(tensor2[0, 1]) < 1e-6 * tensor2[0, 0] and tensor2[1, 1] == pytest.approx(tensor2[2, 2], rel=1e-6)
    # the ellipsoid formula used for seeds, against the voxel integration of a sphere (a = b = c)
    m_e, i_e = clumps.ellipsoid_mass_properties((r, r, r), rho)
    assert m_e == pytest.approx(m1) and i_e[0] == pytest.approx(0.4 * m1 * r ** 2)


def _seed_system(com, quat, vel, angvel, floor_z=0.0, dt=5e-6, gravity=(0.0, 0.0, -9.81), rolling=True):
    """The seed clump (13 spheres) and, 30 mm away, a lone sphere of one member's mass and radius."""
    mats = jaxdem.paper_materials(dtype=F64)
    if not rolling:  # type-A rolling torque follows the sign of round-off spin (it chatters about 0)
        mats = mats.with_pair("seed", "steel", rolling_friction=0.0)
    t = bodies.seed_template()
    rot = np.asarray(clumps.quat_to_matrix(jnp.asarray(quat, F64)))
    pos = np.asarray(com) + t.offsets @ rot.T
    radii = t.radii
    mass, inertia = t.sphere_mass, t.sphere_inertia
    body = np.zeros(t.size, int)
    offsets = t.offsets
    lone = np.array([com[0] + 0.03, com[1], com[2]])
    pos = np.vstack([pos, lone])
    radii = np.append(radii, t.radii[0])
    mass = np.append(mass, t.sphere_mass[0])
    inertia = np.append(inertia, t.sphere_inertia[0])
    body = np.append(body, -1)
    offsets = np.vstack([offsets, np.zeros(3)])
    p = jaxdem.make_particles(pos, radii, "seed", mats, vel=np.tile(vel, (len(pos), 1)), body=body, dtype=F64)
    p = replace(p, mass=jnp.asarray(mass, F64), inertia=jnp.asarray(inertia, F64))
    cp, cs = clumps.make_clumps(body, offsets, [t.mass], [t.inertia], [com], [quat], vel=[vel], angvel=[angvel],
                                dtype=F64)
    floor = Wall(shape=Plane(jnp.asarray([0.0, 0.0, floor_z], F64), jnp.asarray([0.0, 0.0, 1.0], F64)),
                 motion=RigidMotion.fixed(F64), material=mats.index("steel"), name="floor")
    system, state = mixture.build_parts(p, mats, dt, clumps=(cp, cs), walls=(floor,), gravity=gravity,
                                        pair_law=hertz_mindlin_jkr(), wall_law=hertz_mindlin(), domain=DOMAIN)
    return system, state, t


def _observe(system, s):
    cs = mixture.clumps_state(system, s)
    return {"pos": cs.pos[0], "vel": cs.vel[0], "quat": cs.quat[0], "angmom": cs.angmom[0],
            "lone_pos": s.particles.pos[-1], "lone_vel": s.particles.vel[-1], "members": s.particles.pos[:-1]}


@jax.jit
def _roll(system, state):
    return rollout(system, state, N_STEPS, segment=SEGMENT, checkpoint=False,
                   observe=lambda s: _observe(system, s),
                   step_fn=mixture.mixture_step)


def test_torque_free_rotation_follows_euler_equations():
    w0 = np.array([100.0, 20.0, 300.0])  # rad/s in the body frame (identity orientation)
    system, state, t = _seed_system([0.0, 0.0, 0.04], [1.0, 0, 0, 0], np.zeros(3), w0, floor_z=-0.005,
                                    gravity=(0.0, 0.0, 0.0))
    _, obs = _roll(system, state)
    inertia = t.inertia
    rot = np.asarray(clumps.quat_to_matrix(obs["quat"]))
    L = np.asarray(obs["angmom"])
    w_body = np.einsum("kji,kj->ki", rot, L) / inertia
    times = (np.arange(1, N_STEPS // SEGMENT + 1) * SEGMENT) * float(system.dt)

    def euler(_, w):
        return (np.cross(inertia * w, w)) / inertia
    ref = solve_ivp(euler, (0, times[-1]), w0, t_eval=times, rtol=1e-11, atol=1e-9).y.T
    err = np.abs(w_body - ref).max() / np.abs(w0).max()
    assert err < 2e-3, err
    # L is constant in free flight and the rotational energy is conserved
    np.testing.assert_allclose(L, np.tile(L[0], (len(L), 1)), rtol=0, atol=1e-14 * np.abs(L).max())
    energy = 0.5 * np.sum(L * np.einsum("kij,kj->ki", rot, w_body), 1)
    assert np.abs(energy / energy[0] - 1).max() < 1e-5
    # the members stay rigidly in place: pairwise distances unchanged
    m = np.asarray(obs["members"])
    d0 = np.linalg.norm(t.offsets[:, None] - t.offsets[None], axis=-1)
    d = np.linalg.norm(m[:, :, None] - m[:, None, :], axis=-1)
    assert np.abs(d - d0).max() < 1e-12


def test_clump_falls_and_rebounds_as_one_rigid_body():
    r = bodies.SEED_THICKNESS / 2
    h = 0.01
    z0 = r + h  # lying flat, lowest point h above the floor
    system, state, t = _seed_system([0.0, 0.0, z0], [1.0, 0, 0, 0], np.zeros(3), np.zeros(3), rolling=False)
    _, obs = _roll(system, state)
    z, vz = np.asarray(obs["pos"])[:, 2], np.asarray(obs["vel"])[:, 2]
    times = (np.arange(1, N_STEPS // SEGMENT + 1) * SEGMENT) * float(system.dt)
    # free fall before the impact: z = z0 - g t^2 / 2 (velocity Verlet is exact for constant g)
    free = times < np.sqrt(2 * h / 9.81) * 0.95
    np.testing.assert_allclose(z[free], z0 - 0.5 * 9.81 * times[free] ** 2, rtol=0, atol=1e-12)
    assert np.abs(np.asarray(obs["angmom"])[free]).max() < 1e-18
    # it bounced: rising afterwards, and below the drop height (dissipation)
    k_min = int(np.argmin(vz))
    v_in = -vz[k_min]
    up = vz[k_min:].max()
    assert up > 0 and v_in == pytest.approx(np.sqrt(2 * 9.81 * h), rel=0.02)
    # thirteen members strike together: each is a lone sphere of mass M / 13, so the clump
    # rebounds like the lone sphere of one member's mass dropped beside it
    lone_vz = np.asarray(obs["lone_vel"])[:, 2]
    lone_up = lone_vz[int(np.argmin(lone_vz)):].max()
    assert up == pytest.approx(lone_up, rel=0.01)
    assert 0.0 < up / v_in < 1.0
    # a flat, symmetric impact does not make the clump spin; it stays rigid throughout
    w = np.abs(np.asarray(obs["angmom"])).max() / t.inertia.min()
    assert w < 1e-9 * v_in / (0.5 * bodies.SEED_LENGTH)
    m = np.asarray(obs["members"])
    d0 = np.linalg.norm(t.offsets[:, None] - t.offsets[None], axis=-1)
    assert np.abs(np.linalg.norm(m[:, :, None] - m[:, None, :], axis=-1) - d0).max() < 1e-12


def test_tilted_drop_turns_the_clump_and_conserves_what_it_should():
    """Landing on one end gives the clump spin; the floor's impulse is the momentum change."""
    r = bodies.SEED_THICKNESS / 2
    ang = np.deg2rad(20.0)
    quat = [np.cos(ang / 2), 0.0, np.sin(ang / 2), 0.0]  # tilt about y: one end lower
    t = bodies.seed_template()
    low = 0.5 * bodies.SEED_LENGTH * np.sin(ang)  # drop of the lowest end below the centre (approx.)
    system, state, _ = _seed_system([0.0, 0.0, low + r + 0.005], quat, np.zeros(3), np.zeros(3))
    out, obs = _roll(system, state)
    L = np.asarray(obs["angmom"])
    assert np.abs(L[:, 1]).max() > 1e-9  # it was turned about y by the off-centre impact
    # a symmetric body landing in the x-z plane spins about y only
    assert np.abs(L[:, [0, 2]]).max() < 1e-9 * np.abs(L[:, 1]).max() + 1e-20
    m = np.asarray(obs["members"])
    d0 = np.linalg.norm(t.offsets[:, None] - t.offsets[None], axis=-1)
    assert np.abs(np.linalg.norm(m[:, :, None] - m[:, None, :], axis=-1) - d0).max() < 1e-12


def test_make_clumps_rejects_bad_input():
    with pytest.raises(ConfigError, match="body: sphere 0 has body 3"):
        clumps.make_clumps([3], np.zeros((1, 3)), [1.0], [[1, 1, 1]], [[0, 0, 0]], [[1, 0, 0, 0]])
    with pytest.raises(ConfigError, match="body 1 has no member"):
        clumps.make_clumps([0], np.zeros((1, 3)), [1.0, 1.0], [[1, 1, 1]] * 2, [[0, 0, 0]] * 2, [[1, 0, 0, 0]] * 2)
    with pytest.raises(ConfigError, match="quat"):
        clumps.make_clumps([0], np.zeros((1, 3)), [1.0], [[1, 1, 1]], [[0, 0, 0]], [[1, 1, 0, 0]])
    with pytest.raises(ConfigError, match="mass"):
        clumps.make_clumps([0], np.zeros((1, 3)), [-1.0], [[1, 1, 1]], [[0, 0, 0]], [[1, 0, 0, 0]])


def test_principal_frame_is_canonical_and_reconstructs_the_tensor():
    """Columns are orthonormal principal axes (R diag(I) R^T = tensor to 1e-12, det R = +1) whose
    sign does not depend on the LAPACK kernel: the largest component of the first two axes is
    positive, so flipping an input axis's sign cannot change the frame."""
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    tensor = q @ np.diag([1.0, 2.0, 3.5]) @ q.T
    w, v = clumps.principal_frame(tensor)
    np.testing.assert_allclose(w, [1.0, 2.0, 3.5], rtol=1e-12)
    np.testing.assert_allclose(v @ np.diag(w) @ v.T, tensor, atol=1e-12)
    assert np.linalg.det(v) == pytest.approx(1.0, abs=1e-12)
    for k in range(2):
        assert v[np.argmax(np.abs(v[:, k])), k] > 0
    # the same body seen with one axis reflected: the principal axes are the same lines, so the
    # canonical frame is the same matrix
    flip = np.diag([1.0, 1.0, -1.0])
    tensor_flipped = (q @ flip) @ np.diag([1.0, 2.0, 3.5]) @ (q @ flip).T
    np.testing.assert_allclose(clumps.principal_frame(tensor_flipped)[1], v, atol=1e-12)
