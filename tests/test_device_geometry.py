"""Device geometry: distances and normals of screen, chute, shaft and scrapers at hand-computed
points; the tip sits exactly B from the screen at every rotation angle; tip speed = omega R;
gradients of the SDFs reach the design; bad design input raises ConfigError naming it."""
import jax

jax.config.update("jax_enable_x64", True)

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem.device.geometry import Dimensions, device_walls, make_design, scraper_twist, with_design
from jaxdem.errors import ConfigError
from jaxdem.geometry import wall_contact_frame

F64 = jnp.float64
DIMS = Dimensions()
MATS = jaxdem.paper_materials(dtype=F64)


def walls(speed=110.0, gap=3.0, angle=5.0, **kw):
    d = make_design(speed, gap, angle, DIMS, F64)
    return d, {w.name: w for w in device_walls(d, DIMS, MATS, dtype=F64, **kw)}


def frame(wall, x, t=0.0):
    d, n, v = wall_contact_frame(wall, jnp.asarray(x, F64), jnp.asarray(t, F64))
    return float(d), np.asarray(n), np.asarray(v)


def blade_angle(design, x, t, k=0):
    """World angle of blade k's mid-surface at axial position x and time t."""
    return float(design.omega) * t + float(scraper_twist(design, DIMS)) * x + 2 * math.pi * k / 3


def test_screen_and_chute():
    _, w = walls()
    d, n, v = frame(w["screen"], (0.5, 0.1, 0.0))
    assert d == pytest.approx(0.05, abs=1e-12) and np.allclose(n, [0, -1, 0], atol=1e-12) and np.allclose(v, 0)
    th = 2.0
    d, n, _ = frame(w["screen"], (0.7, 0.14 * math.cos(th), 0.14 * math.sin(th)))
    assert d == pytest.approx(0.01, abs=1e-12) and np.allclose(n, [0, -math.cos(th), -math.sin(th)], atol=1e-12)
    # inside the chute (above the screen): distance to the nearest chute face (y = +-60 mm)
    d, n, _ = frame(w["screen"], (0.075, 0.0, 0.2))
    assert d == pytest.approx(0.06, abs=1e-12) and abs(abs(n[1]) - 1) < 1e-12
    # outside the screen and outside the chute: inside the solid
    assert frame(w["screen"], (0.6, 0.0, -0.16))[0] == pytest.approx(-0.01, abs=1e-12)
    d, n, _ = frame(w["inlet_wall"], (0.03, 0.05, -0.1))
    assert d == pytest.approx(0.03) and np.allclose(n, [1, 0, 0])


def test_shaft_distance_normal_and_surface_speed():
    des, w = walls(speed=90.0)
    x = (0.4, 0.0, 0.05)
    d, n, v = frame(w["shaft"], x, t=0.3)
    assert d == pytest.approx(0.05 - DIMS.shaft_radius, abs=1e-12) and np.allclose(n, [0, 0, 1], atol=1e-12)
    # surface point (0, 0, R_shaft) moves at omega R_shaft along -y for rotation about +x
    omega = 2 * math.pi * 90.0 / 60.0
    assert np.allclose(v, [0, -omega * DIMS.shaft_radius, 0], atol=1e-12)


@pytest.mark.parametrize("gap, angle", [(1.0, 0.0), (3.0, 5.0), (5.0, 10.0)])
def test_tip_exactly_gap_from_screen_at_any_angle(gap, angle):
    """At every time and axial position, the point of the screen facing a blade's tip is exactly
    B from the scraper (SDF), and the scraper is at distance < B from nowhere on the screen."""
    des, w = walls(110.0, gap, angle)
    rng = np.random.default_rng(0)
    R = DIMS.screen_radius
    for _ in range(6):
        t, x, k = rng.uniform(0, 1.0), rng.uniform(0.01, 1.1), int(rng.integers(3))
        th = blade_angle(des, x, t, k)
        d, n, _ = frame(w["scrapers"], (x, R * math.cos(th), R * math.sin(th)), t)
        assert d == pytest.approx(gap * 1e-3, abs=1e-12)
        assert np.allclose(n, [0, math.cos(th), math.sin(th)], atol=1e-9)  # radial at the tip face
    # a ring of screen points: the scraper's distance never goes below B
    t, x = 0.37, 0.5
    ths = np.linspace(-math.pi, math.pi, 3601)
    pts = np.stack([np.full_like(ths, x), R * np.cos(ths), R * np.sin(ths)], 1)
    ds = jax.vmap(lambda p: w["scrapers"].distance(p, t))(jnp.asarray(pts))
    assert float(ds.min()) == pytest.approx(gap * 1e-3, abs=1e-9)


def test_blade_faces_thickness_and_helix():
    des, w = walls(110.0, 3.0, 10.0)
    t = 0.0
    x = 0.6
    th = blade_angle(des, x, t)
    kappa = float(scraper_twist(des, DIMS))
    assert kappa == pytest.approx(-math.tan(math.radians(10)) / (DIMS.screen_radius - 3e-3))
    rho = 0.09  # on the steel blade, below the pad
    e_r = np.array([0, math.cos(th), math.sin(th)])
    e_t = np.array([0, -math.sin(th), math.cos(th)])
    cos_psi = 1 / math.sqrt(1 + (kappa * rho) ** 2)
    for s in (+1, -1):
        # a point 2 mm from the mid-surface along the tangent (measured along the helix normal)
        gap = 2e-3
        u = 0.5 * DIMS.blade_thickness + gap
        p = rho * e_r + s * (u / cos_psi) * e_t
        d, n, _ = frame(w["scrapers"], (x, p[1], p[2]), t)
        assert d == pytest.approx(gap, rel=2e-3)
        # the normal is the helicoid's: tangential, tilted axially by psi towards -s kappa
        assert n @ (s * e_t) == pytest.approx(cos_psi, rel=1e-3)
        assert np.sign(n[0]) == -s * np.sign(kappa) and abs(n[0]) == pytest.approx(abs(kappa) * rho * cos_psi, rel=1e-2)
    # the pad is thicker than the blade: at the pad's radius the face is 5 mm from the mid-surface
    rho_p = DIMS.screen_radius - 3e-3 - 0.5 * DIMS.pad_height
    p = rho_p * e_r + ((0.5 * DIMS.pad_thickness + 1e-3) / (1 / math.sqrt(1 + (kappa * rho_p) ** 2))) * e_t
    assert frame(w["scrapers"], (x, p[1], p[2]), t)[0] == pytest.approx(1e-3, rel=2e-3)


def test_leading_face_conveys_towards_the_seed_outlet():
    """The leading face's normal has a +x component for C > 0 (and none for C = 0): the blade
    pushes the mixture towards the outlet at x = L."""
    for angle, sign in ((5.0, 1.0), (0.0, 0.0)):
        des, w = walls(110.0, 3.0, angle)
        x, rho = 0.5, 0.1
        th = blade_angle(des, x, 0.0) + 0.1  # just ahead of blade 0 (rotation is towards +theta)
        d, n, v = frame(w["scrapers"], (x, rho * math.cos(th), rho * math.sin(th)))
        assert np.sign(round(n[0], 12)) == sign


def test_tip_speed_is_omega_R():
    for speed, gap in ((70.0, 1.0), (150.0, 5.0)):
        des, w = walls(speed, gap, 5.0)
        t, x = 0.21, 0.3
        th = blade_angle(des, x, t, 1)
        R_tip = DIMS.screen_radius - gap * 1e-3
        q = R_tip + 1e-3
        d, n, v = frame(w["scrapers"], (x, q * math.cos(th), q * math.sin(th)), t)
        assert d == pytest.approx(1e-3, abs=1e-12)
        omega = 2 * math.pi * speed / 60
        assert np.linalg.norm(v) == pytest.approx(omega * R_tip, rel=1e-12)
        assert np.allclose(v / np.linalg.norm(v), [0, -math.sin(th), math.cos(th)], atol=1e-12)


def test_sdf_gradients_reach_the_design():
    """d(distance)/dB = 1e-3 m/mm at the screen point facing the tip; d(distance)/dC and dA are
    finite and match central finite differences."""
    des0, w0 = walls()
    R = DIMS.screen_radius
    x, t = 0.4, 0.05

    def dist(speed, gap, angle, pt):
        d = make_design.__wrapped__(speed, gap, angle) if hasattr(make_design, "__wrapped__") else None
        from jaxdem.device.geometry import Design
        des = Design(speed=speed, gap=gap, angle=angle)
        ws = with_design(tuple(w0.values()), des, DIMS)
        return {w.name: w for w in ws}["scrapers"].distance(pt, t)

    th = blade_angle(des0, x, t)
    pt = jnp.array([x, R * math.cos(th), R * math.sin(th)], F64)
    g = jax.grad(dist, argnums=(0, 1, 2))(jnp.asarray(110.0, F64), jnp.asarray(3.0, F64), jnp.asarray(5.0, F64), pt)
    assert float(g[1]) == pytest.approx(1e-3, rel=1e-9)
    # off the mid-surface the distance depends on angle and speed (the blade moves with both)
    pt2 = jnp.array([x, 0.12 * math.cos(th + 0.1), 0.12 * math.sin(th + 0.1)], F64)
    g2 = jax.grad(dist, argnums=(0, 1, 2))(jnp.asarray(110.0, F64), jnp.asarray(3.0, F64), jnp.asarray(5.0, F64), pt2)
    for k, h in enumerate((1e-3, 1e-4, 1e-4)):
        args = [jnp.asarray(v, F64) for v in (110.0, 3.0, 5.0)]
        up = list(args); up[k] = up[k] + h
        dn = list(args); dn[k] = dn[k] - h
        fd = (float(dist(*up, pt2)) - float(dist(*dn, pt2))) / (2 * h)
        assert np.isfinite(float(g2[k])) and float(g2[k]) == pytest.approx(fd, rel=1e-5, abs=1e-12)
    assert abs(float(g2[0])) > 0 and abs(float(g2[2])) > 0


@pytest.mark.parametrize("kw, name", [
    (dict(gap=-1.0), "gap"), (dict(gap=0.0), "gap"), (dict(gap=DIMS.gap_clearance_mm + 1), "gap"),
    (dict(speed=0.0), "speed"), (dict(speed=-10.0), "speed"), (dict(speed=1e4), "speed"),
    (dict(angle=60.0), "angle"), (dict(angle=float("nan")), "angle"),
])
def test_bad_design_names_the_parameter(kw, name):
    args = dict(speed=110.0, gap=3.0, angle=5.0)
    args.update(kw)
    with pytest.raises(ConfigError, match=name):
        make_design(dims=DIMS, **args)


def test_outlet_wall_closes_a_drum_at_its_far_end():
    dims = Dimensions(length=0.09, inlet_length=0.085, outlet_wall=True).validate()
    d = make_design(110.0, 3.0, 5.0, dims, F64)
    ws = {w.name: w for w in device_walls(d, dims, MATS, dtype=F64)}
    assert "outlet_wall" not in {w.name for w in device_walls(d, Dimensions(length=0.09, inlet_length=0.085), MATS,
                                                              dtype=F64)}
    dist, n, v = frame(ws["outlet_wall"], (0.08, 0.05, -0.1))
    assert dist == pytest.approx(0.01, abs=1e-15) and np.allclose(n, [-1, 0, 0]) and np.allclose(v, 0)
    assert frame(ws["outlet_wall"], (0.095, 0.0, 0.0))[0] == pytest.approx(-0.005, abs=1e-15)    # past it: inside
    assert ws["outlet_wall"].material == MATS.index("steel")
    with pytest.raises(ConfigError, match="dimensions.outlet_wall"):
        Dimensions(length=DIMS.axial_period, periodic=True, outlet_wall=True).validate()


def test_bad_dimensions_name_the_field():
    with pytest.raises(ConfigError, match="hole_diameter"):
        Dimensions(hole_diameter=0.01).validate()
    with pytest.raises(ConfigError, match="shaft_radius"):
        Dimensions(shaft_radius=0.14).validate()
    with pytest.raises(ConfigError, match="length"):
        Dimensions(length=-1.0).validate()


def _wall_forces_all_lanes(law, walls_, p, materials, hist, time, dt):
    """The wall stage written out wall by wall over every sphere (no compaction): the reference."""
    from jaxdem.contact import ContactInput
    from jaxdem.materials import effective_shear, effective_youngs
    E, nu = materials.youngs, materials.poisson
    force, torque, hists, on_wall = 0.0, 0.0, [], []
    for k, wall in enumerate(walls_):
        d, n, vw = jax.vmap(lambda x: wall_contact_frame(wall, x, time))(p.pos)
        overlap = p.radius - d
        arm = p.radius - overlap
        mi, mw = p.material, wall.material
        ci = ContactInput(normal=n, overlap=overlap, velocity=p.vel + jnp.cross(p.angvel, -arm[:, None] * n) - vw,
                          omega_rel=p.angvel - wall.motion.omega * wall.motion.axis, arm_i=arm,
                          arm_j=jnp.zeros_like(d), radius_i=p.radius, radius_j=jnp.full_like(d, jnp.inf),
                          r_eff=p.radius, m_eff=p.mass, e_eff=effective_youngs(E[mi], nu[mi], E[mw], nu[mw]),
                          g_eff=effective_shear(E[mi], nu[mi], E[mw], nu[mw]),
                          restitution=materials.restitution[mi, mw], friction=materials.friction[mi, mw],
                          rolling_friction=materials.rolling_friction[mi, mw],
                          surface_energy=materials.surface_energy[mi, mw], dt=jnp.full_like(d, dt))
        out = jax.vmap(law)(ci, jax.tree_util.tree_map(lambda a: a[:, k], hist))
        act = p.active[:, None]
        f, t = jnp.where(act, out.force, 0.0), jnp.where(act, out.torque[:, 0], 0.0)
        force, torque = force + f, torque + t
        hists.append(jax.tree_util.tree_map(
            lambda a: jnp.where(p.active.reshape((-1,) + (1,) * (a.ndim - 1)), a, 0.0), out.history))
        on_wall.append(-jnp.sum(f, axis=0))
    return force, torque, jax.tree_util.tree_map(lambda *a: jnp.stack(a, 1), *hists), jnp.stack(on_wall)


def _spheres_at_walls(seed: int, n: int, inactive_every: int, touching_share: float):
    """(walls by name, particles, wall history, rng): n seeds between shaft and screen, a third each
    within 0.3 mm of reach of the screen and of the shaft, moving and spinning, every
    ``inactive_every``-th inactive, ``touching_share`` of the lanes carrying a tangential spring
    from the last step (float64)."""
    from jaxdem.contact import ContactHistory
    design, ws = walls()
    wl = tuple(ws.values())
    rng = np.random.default_rng(seed)
    r = rng.uniform(1.5e-3, 2.5e-3, n)
    rho = rng.uniform(DIMS.shaft_radius, DIMS.screen_radius, n)
    near = rng.integers(0, 3, n)
    rho = np.where(near == 0, DIMS.screen_radius - r + rng.uniform(-0.3e-3, 0.3e-3, n), rho)
    rho = np.where(near == 1, DIMS.shaft_radius + r + rng.uniform(-0.3e-3, 0.3e-3, n), rho)
    th = rng.uniform(0, 2 * np.pi, n)
    pos = np.stack([rng.uniform(0, 0.03, n), rho * np.cos(th), rho * np.sin(th)], 1)
    p = jaxdem.make_particles(pos, r, ["seed"] * n, MATS, vel=0.3 * rng.standard_normal((n, 3)),
                              angvel=30.0 * rng.standard_normal((n, 3)), dtype=F64)
    p = jaxdem.pytree.replace(p, active=p.active.at[::inactive_every].set(False))
    hist = ContactHistory.zeros((n, len(wl)), F64)
    touching = rng.random((n, len(wl))) < touching_share
    hist = hist._replace(touching=jnp.asarray(touching, F64),
                         shear=jnp.asarray(np.where(touching[..., None], 1e-5 * rng.standard_normal((n, len(wl), 3)), 0.0)))
    return ws, p, hist, rng


def test_stacked_wall_stage_is_the_wall_by_wall_evaluation():
    """The wall stage stacks every wall's frames and runs the law once over (W, N) lanes: forces,
    torques, history and the load on each wall equal a wall-by-wall evaluation written here to
    1e-12 relative (float64), on 7 000 spheres of which a third sit within reach of the screen,
    shaft or blades, some carrying a tangential spring from the last step, a seventh inactive."""
    from jaxdem.contact import hertz_mindlin
    from jaxdem.forces import wall_forces
    ws, p, hist, rng = _spheres_at_walls(seed=5, n=7000, inactive_every=7, touching_share=0.05)
    wl, n = tuple(ws.values()), p.capacity
    law, t, dt = hertz_mindlin(smoothing=0.0), jnp.asarray(0.013, F64), 2.6e-5
    want = _wall_forces_all_lanes(law, wl, p, MATS, hist, t, dt)
    got = jax.jit(lambda p, h: wall_forces(law, wl, p, MATS, h, t, dt))(p, hist)
    assert int(np.sum(np.abs(np.asarray(want[0])).sum(1) > 0)) > n // 4  # many spheres are loaded
    for a, b in zip(jax.tree_util.tree_leaves(want), jax.tree_util.tree_leaves(got)):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * max(np.abs(a).max(), 1e-300))


def test_wall_lane_buffers_agree_with_the_full_evaluation():
    """The wall stage evaluates the frames and the law on a compacted buffer of the lanes within
    reach; a buffer with room to spare, one exactly full, one too small (all lanes instead) and
    the evaluation over all W N lanes give the same forces, torques, history and wall loads, and
    the same tangents (jvp in the spheres' velocities and the screen's speed), to 1e-12 of each
    output's largest value (round-off: the buffer's frames are the same formulas in another
    fusion), and the same contacts exactly, and the same cotangents (grad), on 3 000 spheres near
    the screen and shaft (float64)."""
    from jaxdem.contact import hertz_mindlin
    from jaxdem.forces import wall_candidates, wall_forces
    ws, p, hist, rng = _spheres_at_walls(seed=6, n=3000, inactive_every=9, touching_share=0.02)
    wl, n = tuple(ws.values()), p.capacity
    law, t, dt = hertz_mindlin(smoothing=0.0), jnp.asarray(0.013, F64), 2.6e-5
    frames = jaxdem.forces.wall_frames(wl, p.pos, t)
    count = int(jnp.sum(wall_candidates(law, p, hist, frames[0])))
    assert n // 4 < count < n  # fewer candidates than lanes, but many
    screen = [k for k, w in enumerate(wl) if w is ws["screen"]][0]

    def run(levels, dv, domega):
        def stage(vel, omega):
            ww = tuple(jaxdem.pytree.replace(w, motion=jaxdem.pytree.replace(w.motion, omega=omega))
                       if k == screen else w for k, w in enumerate(wl))
            return wall_forces(law, ww, jaxdem.pytree.replace(p, vel=vel), MATS, hist, t, dt, levels=levels)
        return jax.jit(lambda v, o: jax.jvp(stage, (v, o), (dv, domega)))(p.vel, wl[screen].motion.omega)

    dv, dom = jnp.asarray(rng.standard_normal((n, 3))), jnp.asarray(1.0, F64)
    ref = run((), dv, dom)                                     # no level below W N: all lanes
    for levels in [(2.0,), (count / n,), (0.5 * count / n,)]:  # roomy, exactly full, too small
        got = run(levels, dv, dom)
        for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(got)):
            a, b = np.asarray(a), np.asarray(b)
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * max(np.abs(a).max(), 1e-300))
        np.testing.assert_array_equal(np.asarray(got[0][2].touching), np.asarray(ref[0][2].touching))
    assert float(np.abs(np.asarray(ref[1][3])).max()) > 0  # the tangents are not all zero

    # reverse mode: the buffer transposes to the same cotangents as every lane
    c = jnp.asarray(rng.standard_normal((n, 3)))

    def loss(levels):
        def f(vel, omega):
            ww = tuple(jaxdem.pytree.replace(w, motion=jaxdem.pytree.replace(w.motion, omega=omega))
                       if k == screen else w for k, w in enumerate(wl))
            out = wall_forces(law, ww, jaxdem.pytree.replace(p, vel=vel), MATS, hist, t, dt, levels=levels)
            return jnp.sum(c * out[0]) + jnp.sum(out[3])
        return jax.jit(jax.grad(f, argnums=(0, 1)))(p.vel, wl[screen].motion.omega)

    want = loss(())
    for a, b in zip(want, loss((2.0,))):
        a, b = np.asarray(a), np.asarray(b)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * max(np.abs(a).max(), 1e-300))
    assert float(np.abs(np.asarray(want[1]))) > 0
