"""The scratch measures recorded beside the peak-force Weibull sum (``damage.MEASURES``):
normal impact energy on steel, Archard abrasion on the screen, on the scrapers and while pinched
between both. Each against its formula on
constructed contacts, its bookkeeping over a constructed event sequence, and the device step's
integral of the abrasion power; G2 scored on each measure (``outcomes.g2_at_scale``)."""
import jax

jax.config.update("jax_enable_x64", True)

import dataclasses  # noqa: E402
import math  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jaxdem  # noqa: E402
from jaxdem.device import damage  # noqa: E402
from jaxdem.device.geometry import screen_shape  # noqa: E402
from jaxdem.device.outcomes import g2_at_scale  # noqa: E402
from jaxdem.device.separator import (REDUCED, build_custom, device_params_of, device_state,  # noqa: E402
                                     blade_abrasion_power, screen_abrasion_power, screen_contact)
from jaxdem.engine import run  # noqa: E402
from jaxdem.errors import ConfigError  # noqa: E402
from jaxdem.geometry import RigidMotion, Wall  # noqa: E402
from jaxdem.geometry.sdf import Plane  # noqa: E402
from jaxdem.pytree import replace  # noqa: E402

F64 = jnp.float64
DIMS = REDUCED.dims
CFG = dataclasses.replace(REDUCED, name="measure-test")


def hertz_np(estar, r, d):
    return 4.0 / 3.0 * estar * math.sqrt(r) * max(d, 0.0) ** 1.5


def test_impact_energy_counts_each_steel_event_once_at_its_first_touch_speed():
    """Sphere 0: an event on steel wall 0 opening at 0.8 m/s and lasting three steps (counted
    once), a second at 0.3 m/s, one on the non-steel wall 1 (ignored); sphere 1 inactive while
    touching (ignored). impact = sum 1/2 m v^2 to 1e-12; the peak-force sums are unchanged."""
    params = damage.damage_params(5.0, damage.WEIBULL_MODULUS, F64)
    mm = 1e-3
    seq = np.zeros((8, 2, 2))
    speed = np.zeros((8, 2, 2))
    seq[1:4, 0, 0] = [0.1 * mm, 0.3 * mm, 0.2 * mm]
    speed[1:4, 0, 0] = 0.8  # the history keeps the first-touch speed while the contact lasts
    seq[5:7, 0, 0] = 0.2 * mm
    speed[5:7, 0, 0] = 0.3
    seq[2:5, 0, 1] = 0.5 * mm
    speed[2:5, 0, 1] = 2.0
    seq[2:4, 1, 0] = 0.4 * mm
    speed[2:4, 1, 0] = 1.5
    mass = jnp.array([4e-5, 3e-5])
    e, r = jnp.array([5e6, 5e6]), jnp.array([1.5e-3, 1.5e-3])
    st = damage.init(params, 2, 2, F64)
    ref = damage.init(params, 2, 2, F64)
    for k in range(8):
        act = jnp.array([True, False])
        st = damage.update(params, st, jnp.asarray(seq[k]), e, r, (0,), act, impact_speed_now=jnp.asarray(speed[k]),
                           mass=mass)
        ref = damage.update(params, ref, jnp.asarray(seq[k]), e, r, (0,), act)
    np.testing.assert_allclose(np.asarray(st.impact), [0.5 * 4e-5 * (0.8 ** 2 + 0.3 ** 2), 0.0], rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(st.closed), np.asarray(ref.closed))
    assert float(jnp.max(jnp.abs(ref.impact))) == 0.0 and float(jnp.max(jnp.abs(st.abrasion))) == 0.0


def make(pos, vel, angvel=None):
    mats = jaxdem.paper_materials(dtype=F64)
    parts = jaxdem.make_particles(np.array(pos), np.full(len(pos), 1.5e-3), "seed", mats, vel=np.array(vel), dtype=F64)
    if angvel is not None:
        parts = replace(parts, angvel=jnp.asarray(angvel, F64))
    walls = (Wall(screen_shape(DIMS, F64), RigidMotion.fixed(F64), mats.index("steel"), "screen"),)
    return build_custom(CFG, parts, mats, walls=walls, dt=2e-5)


def test_abrasion_power_is_hertz_force_times_sliding_speed_on_the_screen():
    """Sphere 0 pressed 0.1 mm into the screen at angle 0.7, moving axially 0.2 m/s, round the
    axis 0.5 m/s and outward 0.3 m/s: P = F_hertz(0.1 mm) |v_t| with v_t the axial and
    circumferential parts only (the radial one is the normal approach). Sphere 1 only spins about
    the axis at 40 rad/s: its contact point slides at 40 (r - delta). Sphere 2 is 1 mm off the
    screen: 0. Float64 to 1e-12."""
    r, d, rs = 1.5e-3, 1e-4, DIMS.screen_radius
    th = 0.7
    radial = np.array([0.0, math.cos(th), math.sin(th)])
    circ = np.array([0.0, -math.sin(th), math.cos(th)])
    x = 0.05
    pos = [np.array([x, 0, 0]) + (rs - r + d) * radial, np.array([x + 0.01, 0, 0]) + (rs - r + d) * radial,
           np.array([x + 0.02, 0, 0]) + (rs - r - 1e-3) * radial]
    vel = [np.array([0.2, 0, 0]) + 0.5 * circ + 0.3 * radial, np.zeros(3), 0.4 * circ]
    spin = [np.zeros(3), np.array([40.0, 0, 0]), np.zeros(3)]
    sep = make(pos, vel, spin)
    dp = device_params_of(sep.system)
    p = sep.state.particles
    power = np.asarray(screen_abrasion_power(p, screen_contact(dp, p)))
    est = float(dp.steel_estar[p.material[0]])
    f = hertz_np(est, r, d)
    np.testing.assert_allclose(power[:3], [f * math.hypot(0.2, 0.5), f * 40.0 * (r - d), 0.0], rtol=1e-12, atol=1e-15)


def make_blade(pos, vel, omega, h):
    """Spheres, the screen and a steel "scrapers" wall: the plane z = h (free side +z) turning about
    the x axis at ``omega`` rad/s, so its surface at (x, y, h) moves at omega (0, -h, y)."""
    mats = jaxdem.paper_materials(dtype=F64)
    parts = jaxdem.make_particles(np.array(pos), np.full(len(pos), 1.5e-3), "seed", mats, vel=np.array(vel), dtype=F64)
    steel = mats.index("steel")
    blade = Wall(Plane(jnp.array([0.0, 0.0, h], F64), jnp.array([0.0, 0.0, 1.0], F64)),
                 RigidMotion.rotation(jnp.zeros(3, F64), [1.0, 0.0, 0.0], omega, F64), steel, "scrapers")
    walls = (Wall(screen_shape(DIMS, F64), RigidMotion.fixed(F64), steel, "screen"), blade)
    return build_custom(CFG, parts, mats, walls=walls, dt=2e-5)


def test_blade_abrasion_is_hertz_force_times_slip_against_the_moving_blade_and_pinch_needs_both():
    """A blade plane z = h = 0.12 m turning at 12 rad/s (its surface at (x, y, h) moves at
    12 (0, -h, y)). Sphere 0 lies on it 0.1 mm deep at y = 0.02 moving (0.3, 0.1, 0): slip
    v - v_w = (0.3, 0.1 + 12 h, *) with the normal part projected out, P_b = F_hertz(0.1 mm) |v_t|.
    Sphere 1 touches the blade 0.05 mm deep and the screen 0.1 mm deep at once (y placed on the
    screen circle, free of spin): pinch = its screen power + its blade power. Sphere 2 is 1 mm off
    the blade: 0 on both. Float64 to 1e-12."""
    r, h, om = 1.5e-3, 0.12, 12.0
    rs = DIMS.screen_radius
    z1 = h + r - 5e-5
    y1 = math.sqrt((rs - r + 1e-4) ** 2 - z1 ** 2)
    pos = [[0.05, 0.02, h + r - 1e-4], [0.07, y1, z1], [0.09, 0.0, h + r + 1e-3]]
    vel = [[0.3, 0.1, 0.0], [0.2, 0.0, 0.0], [0.0, 0.5, 0.0]]
    sep = make_blade(pos, vel, om, h)
    dp = device_params_of(sep.system)
    p = sep.state.particles
    screen = screen_contact(dp, p)
    blade, pinch = (np.asarray(a) for a in blade_abrasion_power(dp, sep.system.walls, p, 0.0, screen))
    est = float(dp.steel_estar[p.material[0]])
    f0, f1 = hertz_np(est, r, 1e-4), hertz_np(est, r, 5e-5)
    want0 = f0 * math.hypot(0.3, 0.1 + om * h)
    want1 = f1 * math.hypot(0.2, om * h)
    np.testing.assert_allclose(blade, [want0, want1, 0.0], rtol=1e-12, atol=1e-15)
    screen1 = float(screen_abrasion_power(p, screen)[1])
    assert float(screen.force[0]) == 0.0 and screen1 > 0
    np.testing.assert_allclose(pinch, [0.0, screen1 + want1, 0.0], rtol=1e-12, atol=1e-15)
    # the device step integrates both powers of the state after the step (blade at its time)
    s1, _ = run(sep.system, sep.state, 1, 1, sep.hooks)
    p1 = s1.particles
    b1, q1 = blade_abrasion_power(dp, sep.system.walls, p1, s1.time, screen_contact(dp, p1))
    dmg = device_state(sep.system, s1).damage
    dt = float(sep.system.dt)
    assert float(b1[0]) > 0 and float(q1[1]) > 0
    np.testing.assert_allclose(np.asarray(dmg.blade_abrasion), np.asarray(b1) * dt, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(np.asarray(dmg.pinch_abrasion), np.asarray(q1) * dt, rtol=1e-12, atol=1e-18)


def test_blade_power_from_the_wall_stage_frames_is_the_power_from_every_frame():
    """The composed step hands the scraper wear the wall stage's frames, exact on the lanes within
    reach only (``forces.wall_forces(with_frames=True)``). On 1 200 spheres, a third pressed into the
    turning blade plane, a third into the screen, a third free, with the stage on a compacted lane
    buffer, exactly full, and on all lanes: those frames equal ``wall_frames`` on the candidate
    lanes and give the blade and pinch powers of every sphere's own frames, to 1e-12 (float64)."""
    from jaxdem.forces import wall_candidates, wall_forces, wall_frames
    rng = np.random.default_rng(11)
    n, r, h, om, rs = 1200, 1.5e-3, 0.12, 12.0, DIMS.screen_radius
    kind = np.arange(n) % 3
    x, y = rng.uniform(0.0, 0.1, n), rng.uniform(-0.04, 0.04, n)
    z = np.where(kind == 0, h + r - rng.uniform(0.0, 1e-4, n), rng.uniform(-0.08, 0.08, n))
    th = rng.uniform(-0.5, 0.5, n)
    on_screen = (rs - r + rng.uniform(0.0, 1e-4, n))[:, None] * np.stack([np.sin(th), -np.cos(th)], 1)
    yz = np.where((kind == 1)[:, None], on_screen, np.stack([y, z], 1))
    pos = np.concatenate([x[:, None], yz], 1)
    sep = make_blade(pos, 0.3 * rng.standard_normal((n, 3)), om, h)
    dp = device_params_of(sep.system)
    system, state = sep.system, sep.state
    p = replace(state.particles, angvel=30.0 * jnp.asarray(rng.standard_normal((n, 3))))
    walls_, t = system.walls, jnp.asarray(0.013, F64)
    every = wall_frames(walls_, p.pos, t)
    cand = np.asarray(wall_candidates(system.wall_law, p, state.wall_hist, every[0]))
    count = int(cand.sum())
    assert n // 2 < count < 2 * n  # the blade's and the screen's spheres
    screen = screen_contact(dp, p)
    want = blade_abrasion_power(dp, walls_, p, t, screen)
    assert int(np.sum(np.asarray(want[0]) > 0)) > n // 4 and int(np.sum(np.asarray(want[1]) > 0)) > 0
    for levels in [(2.0,), (count / n,), ()]:  # roomy, exactly full, all lanes
        *_, frames = jax.jit(lambda p: wall_forces(system.wall_law, walls_, p, system.materials, state.wall_hist,
                                                     t, system.dt, levels=levels, with_frames=True))(p)
        for a, b in zip(every, frames):
            a, b = np.asarray(a), np.asarray(b)
            on = cand.reshape(cand.shape + (1,) * (a.ndim - 2))
            np.testing.assert_allclose(np.where(on, b, 0.0), np.where(on, a, 0.0), rtol=0, atol=1e-12 * np.abs(a).max())
        np.testing.assert_allclose(np.asarray(frames[0]), np.asarray(every[0]), rtol=1e-12, atol=1e-15)
        got = blade_abrasion_power(dp, walls_, p, t, screen, frames)
        for a, b in zip(want, got):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=0, atol=1e-12 * float(np.abs(a).max()))


def test_device_step_integrates_the_abrasion_power():
    """A sphere sliding round the screen while pressed into it: after one device step the
    recorded abrasion is the power of the state after the step times dt (float64, 1e-12); after
    200 steps it is positive and the peak-force sum is what the Weibull bookkeeping alone gives."""
    r, d, rs, th = 1.5e-3, 1e-4, DIMS.screen_radius, 0.3
    radial = np.array([0.0, math.cos(th), math.sin(th)])
    circ = np.array([0.0, -math.sin(th), math.cos(th)])
    sep = make([np.array([0.05, 0, 0]) + (rs - r + d) * radial], [0.6 * circ])
    dp = device_params_of(sep.system)
    dt = float(sep.system.dt)
    s1, _ = run(sep.system, sep.state, 1, 1, sep.hooks)
    got = float(device_state(sep.system, s1).damage.abrasion[0])
    want = float(screen_abrasion_power(s1.particles, screen_contact(dp, s1.particles))[0]) * dt
    assert want > 0 and got == pytest.approx(want, rel=1e-12)
    s2, _ = run(sep.system, s1, 199, 199, sep.hooks)
    d2 = device_state(sep.system, s2).damage
    assert float(d2.abrasion[0]) > got
    # no scrapers: no blade or pinch work
    assert float(d2.blade_abrasion[0]) == 0.0 and float(d2.pinch_abrasion[0]) == 0.0


def test_g2_on_each_measure_follows_its_hazard_and_a_bad_key_is_named():
    """P = 1 - exp(-L / s^k): k = 4 on the peak-force sum, k = 1 on the energies; the smooth G2 is
    the mass-weighted mean over the fed seeds, float64 to 1e-12. An unknown measure key is a
    ConfigError naming the allowed keys."""
    loads = {"load_sum": jnp.array([2.0, 40.0, 0.0]), "impact": jnp.array([1e-4, 3e-4, 0.0]),
             "abrasion": jnp.array([2e-3, 0.0, 5e-3]), "mass": jnp.array([1.0, 2.0, 1.0]),
             "fed": jnp.array([True, True, False]), "outlet": jnp.array([False, True, False]),
             "u": jnp.array([0.5, 0.5, 0.5])}
    w = np.array([1.0, 2.0])
    for m, s, k in [(damage.PEAK_FORCE, 2.0, 4.0), (damage.IMPACT, 2e-4, 1.0), (damage.ABRASION, 1e-3, 1.0)]:
        L = np.asarray(loads[m.key])[:2]
        p = -np.expm1(-L / s ** k)
        got = g2_at_scale(loads, s, measure=m)
        assert float(got["G2_smooth"]) == pytest.approx(100 * np.sum(w * p) / w.sum(), rel=1e-12)
        assert float(got["G2"]) == pytest.approx(100 * np.sum(w * (0.5 < p)) / w.sum(), rel=1e-12)
    assert damage.measure_named("abrasion") is damage.ABRASION
    with pytest.raises(ConfigError, match="scratch_measure.*load_sum"):
        damage.measure_named("energy")


def test_the_rule_scores_the_measure_its_params_name():
    """DamageParams.measure picks the hazard: abrasion / s, impact / s, blade and pinch abrasion / s per sphere, added per clump
    (P = 1 - exp(-H_b)), float64 to 1e-12; the peak-force default is unchanged; a bad measure is a
    ConfigError in the params and in the device config naming ``config.scratch_measure``."""
    st = damage.DamageState(closed=jnp.array([16.0, 0.0, 1.0]), last=jnp.zeros((3, 1)),
                            impact=jnp.array([1e-4, 2e-4, 5e-4]), abrasion=jnp.array([1e-3, 3e-3, 0.0]),
                            blade_abrasion=jnp.array([2e-3, 0.0, 6e-3]), pinch_abrasion=jnp.array([0.0, 1e-3, 4e-3]))
    body = jnp.array([0, 0, 1])
    args = (jnp.zeros((3, 1)), jnp.full(3, 5e6), jnp.full(3, 1.5e-3), body, 2)
    for key, s, want in [("abrasion", 2e-3, [4e-3 / 2e-3, 0.0]), ("impact", 1e-4, [3.0, 5.0]),
                         ("load_sum", 2.0, [16.0 / 16.0, 1.0 / 16.0]), ("blade_abrasion", 1e-3, [2.0, 6.0]),
                         ("pinch_abrasion", 1e-3, [1.0, 4.0])]:
        prm = damage.damage_params(s, damage.WEIBULL_MODULUS, F64, measure=key)
        got = np.asarray(damage.seed_scratch_probability(prm, st, *args))
        np.testing.assert_allclose(got, -np.expm1(-np.array(want)), rtol=1e-12)
    with pytest.raises(ConfigError, match="scratch_measure"):
        damage.damage_params(1.0, measure="energy")
    with pytest.raises(ConfigError, match="config.scratch_measure"):
        dataclasses.replace(CFG, scratch_measure="energy").validate()


def test_cli_needs_a_scale_in_the_new_unit_when_the_measure_changes(capsys):
    """--scratch-measure naming another measure than the adopted model's, without --scratch-scale,
    would score it with the model's scale in another unit or meaning: a ConfigError naming
    --scratch-scale (exit 2, before anything is built)."""
    from experiments import separator as cli
    from jaxdem.device.calibration import calibrated_model
    other = next(m.key for m in damage.MEASURES if m.key != calibrated_model().scratch_measure)
    assert cli.main(["--config", "slice-closed", "--scratch-measure", other, "--time", "0.01"]) == 2
    assert "--scratch-scale" in capsys.readouterr().err
