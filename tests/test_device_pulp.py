"""Crushed flesh as pulp: the material table entry (a copy of flesh with its JKR surface
energies scaled) and the device stage that turns a flesh sphere whose bonds have all broken into
pulp, once, while bonded fragments, seeds and clump members stay what they are."""
import jax

jax.config.update("jax_enable_x64", True)

import dataclasses  # noqa: E402
import math  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jaxdem  # noqa: E402
from jaxdem.bonds import make_bonds  # noqa: E402
from jaxdem.device.separator import REDUCED, SLICE_CLOSED, build_custom, device_params_of, is_flesh, pulp_stage  # noqa: E402
from jaxdem.errors import ConfigError  # noqa: E402
from jaxdem.materials import paper_materials, with_pulp  # noqa: E402

F64 = jnp.float64


@pytest.mark.parametrize("k", [0.0, 0.1, 1.0])
def test_pulp_is_flesh_with_scaled_surface_energies(k):
    m = paper_materials(dtype=F64)
    q = with_pulp(m, k)
    f, s, st, pu = (q.index(n) for n in ("flesh", "seed", "steel", "pulp"))
    assert q.names == m.names + ("pulp",) and q.count == m.count + 1
    for name in ("youngs", "poisson", "density", "shear"):
        assert float(getattr(q, name)[pu]) == float(getattr(m, name)[f])
    for name in ("restitution", "friction", "rolling_friction"):
        a = np.asarray(getattr(q, name))
        np.testing.assert_array_equal(a[pu, :m.count], np.asarray(getattr(m, name))[f])
        assert a[pu, pu] == a[f, f] and np.array_equal(a, a.T)
    g, g0 = np.asarray(q.surface_energy), np.asarray(m.surface_energy)
    assert g[pu, pu] == k * g0[f, f] and g[pu, f] == k * g0[f, f] and g[pu, s] == k * g0[f, s]
    assert g[pu, st] == 0.0 and np.array_equal(g, g.T)
    np.testing.assert_array_equal(g[:m.count, :m.count], g0)  # the other pairs untouched


def test_with_pulp_rejects_bad_input():
    m = paper_materials(dtype=F64)
    with pytest.raises(ConfigError, match="^cohesion: "):
        with_pulp(m, -0.1)
    with pytest.raises(ConfigError, match="^name: "):
        with_pulp(with_pulp(m, 0.5), 0.5)
    with pytest.raises(ConfigError, match="config.pulp_cohesion"):
        dataclasses.replace(SLICE_CLOSED, pulp_cohesion=float("nan")).validate()


def test_a_flesh_sphere_alone_becomes_pulp_and_bonded_or_seed_spheres_do_not():
    mats = with_pulp(paper_materials(dtype=F64), 0.0)
    fl, sd, pu = mats.index("flesh"), mats.index("seed"), mats.index("pulp")
    # mid-drum, well apart: a bonded flesh pair (0, 1), a lone flesh sphere (2), a lone seed sphere (3)
    pos = np.array([[0.04, 0.0, 0.0], [0.04, 0.0, 0.0039], [0.04, 0.05, 0.0], [0.04, -0.05, 0.0]])
    parts = jaxdem.make_particles(pos, np.full(4, 2e-3), np.array([fl, fl, fl, sd]), mats, dtype=F64)
    bonds = make_bonds(np.array([0]), np.array([1]), np.array([1e-3]), np.array([1e6]), np.array([1e6]),
                       np.array([5e3]), np.array([5e3]), 4, dtype=F64)
    sep = build_custom(dataclasses.replace(REDUCED, name="pulp-test"), parts, mats, bonds=bonds, dt=2e-5)
    dp = device_params_of(sep.system)
    assert dp.pulp_material == pu
    mat = np.asarray(sep.state.particles.material)
    np.testing.assert_array_equal(mat, [fl, fl, pu, sd])
    assert np.array_equal(np.asarray(is_flesh(dp, sep.state.particles.material)), [True, True, True, False])
    # without a pulp material the stage leaves every material as it was
    plain = dataclasses.replace(dp, pulp_material=-1)
    group = jnp.array([0, 0, 2, 3], jnp.int32)
    np.testing.assert_array_equal(np.asarray(pulp_stage(plain, parts, group)), [fl, fl, fl, sd])
    np.testing.assert_array_equal(np.asarray(pulp_stage(dp, parts, group)), [fl, fl, pu, sd])


def test_pulp_drains_through_the_layer_on_the_screen_flesh_does_not():
    """A sphere 2 mm off the screen, its centre over a hole: pulp with a 3.56 mm drain depth
    passes, intact flesh there does not, and without a drain depth neither does."""
    import math

    from jaxdem.device.separator import sieve_stage
    from jaxdem.pytree import replace

    mats = with_pulp(paper_materials(dtype=F64), 1.0)
    fl, pu = mats.index("flesh"), mats.index("pulp")
    dims = REDUCED.dims
    rs, r, inset = dims.screen_radius, 2e-3, 2e-3
    x, theta = 0.5 * dims.row_pitch, 0.0  # row 0's hole at arc length 0
    at = [x, (rs - r - inset) * math.cos(theta), (rs - r - inset) * math.sin(theta)]
    far = [0.5 * dims.row_pitch, 0.0, -(rs - r - 5e-3)]  # 5 mm off, at the bottom
    pos = np.array([at, at, far])
    parts = jaxdem.make_particles(pos, np.full(3, r), np.array([pu, fl, pu]), mats, dtype=F64)
    cfg = dataclasses.replace(REDUCED, name="drain-test", pulp_cohesion=1.0, pulp_drain=3.56e-3)
    from jaxdem.device.separator import device_params
    from jaxdem.device.geometry import device_walls, make_design
    design = make_design(110.0, 3.0, 5.0, dims, F64)
    dp = device_params(design, dims, mats, device_walls(design, dims, mats, dtype=F64), cfg, F64)
    assert dp.pulp_material == pu and float(dp.pulp_drain) == 3.56e-3
    group = jnp.arange(3, dtype=jnp.int32)
    np.testing.assert_array_equal(np.asarray(sieve_stage(dp, parts, group)), [True, False, False])
    none = replace(dp, pulp_drain=None)
    np.testing.assert_array_equal(np.asarray(sieve_stage(none, parts, group)), [False, False, False])
    with pytest.raises(ConfigError, match="config.pulp_drain"):
        dataclasses.replace(SLICE_CLOSED, pulp_drain=3.56e-3).validate()  # needs pulp_cohesion


def _drain_params(speed, beta, drain=10.68e-3):
    from jaxdem.device.geometry import device_walls, make_design
    from jaxdem.device.separator import device_params
    mats = with_pulp(paper_materials(dtype=F64), 0.0)
    dims = REDUCED.dims
    cfg = dataclasses.replace(REDUCED, name="drain-test", pulp_cohesion=0.0, pulp_drain=drain,
                              pulp_drain_exponent=beta).validate()
    design = make_design(speed, 3.0, 5.0, dims, F64)
    return device_params(design, dims, mats, device_walls(design, dims, mats, dtype=F64), cfg, F64)


@pytest.mark.parametrize("beta", [0.0, 0.5, 1.0, 2.7])
def test_drain_depth_is_the_calibrated_depth_at_the_reference_speed_whatever_beta(beta):
    """The calibration at the centre stays valid bit for bit: D(omega_c) = D_c for every beta."""
    from jaxdem.device.separator import drain_depth
    assert float(drain_depth(_drain_params(110.0, beta))) == 10.68e-3


@pytest.mark.parametrize("speed", [70.0, 150.0])
def test_drain_depth_grows_with_the_beds_normal_acceleration(speed):
    """D = D_c [(g + w^2 R_s) / (g + w_c^2 R_s)]^beta against the formula evaluated by hand
    (R_s = 0.15 m, w = 2 pi A / 60), and beta = 0 is the fixed depth at any speed."""
    from jaxdem.device.separator import GRAVITY, drain_depth
    rs = REDUCED.dims.screen_radius
    a = lambda rpm: GRAVITY + (2 * math.pi * rpm / 60) ** 2 * rs
    for beta in (0.0, 1.0, 2.0):
        want = 10.68e-3 * (a(speed) / a(110.0)) ** beta
        np.testing.assert_allclose(float(drain_depth(_drain_params(speed, beta))), want, rtol=1e-13)
    assert float(drain_depth(_drain_params(speed, 0.0))) == 10.68e-3
    # Darcy (beta 1) at the paper's ends: 6.42 mm at 70 r/min, 16.83 mm at 150
    np.testing.assert_allclose(float(drain_depth(_drain_params(speed, 1.0))),
                               {70.0: 6.4230e-3, 150.0: 16.8289e-3}[speed], rtol=1e-4)


def test_drain_depth_has_its_analytic_derivative_in_speed_and_beta():
    """grad reaches the design's speed and beta through the drain depth: dD/dA = D beta 2 w R_s
    (dw/dA) / a and dD/dbeta = D ln(a / a_c), to 1e-10."""
    from jaxdem.device.separator import GRAVITY, drain_depth
    from jaxdem.pytree import replace
    dp = _drain_params(150.0, 1.3)
    rs = REDUCED.dims.screen_radius

    def d_of(speed, beta):
        return drain_depth(replace(dp, design=replace(dp.design, speed=speed), pulp_drain_exponent=beta))

    gA, gb = jax.grad(d_of, argnums=(0, 1))(jnp.asarray(150.0, F64), jnp.asarray(1.3, F64))
    w, dw = 2 * math.pi * 150 / 60, 2 * math.pi / 60
    a, ac = GRAVITY + w * w * rs, GRAVITY + (2 * math.pi * 110 / 60) ** 2 * rs
    D = 10.68e-3 * (a / ac) ** 1.3
    np.testing.assert_allclose(float(gA), D * 1.3 * 2 * w * dw * rs / a, rtol=1e-10)
    np.testing.assert_allclose(float(gb), D * math.log(a / ac), rtol=1e-10)


@pytest.mark.parametrize("field,value,match", [
    ("pulp_drain_exponent", -0.1, r"pulp_drain_exponent: must be in \[0, 4"),
    ("pulp_drain_exponent", 4.5, r"pulp_drain_exponent: must be in \[0, 4"),
    ("pulp_drain_speed", 0.0, r"pulp_drain_speed: must be in \(0, 600"),
])
def test_drain_exponent_options_are_checked(field, value, match):
    cfg = dataclasses.replace(REDUCED, pulp_cohesion=0.0, pulp_drain=0.01, **{field: value})
    with pytest.raises(ConfigError, match=match):
        cfg.validate()
    with pytest.raises(ConfigError, match="needs pulp_drain"):
        dataclasses.replace(REDUCED, pulp_cohesion=0.0, pulp_drain_exponent=1.0).validate()
