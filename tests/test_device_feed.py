"""The feed inside a closed drum: cells in an annulus, a due body taking the next clear cell
(moved by whole cells, never into a sphere or a wall), and the closed production slice keeping
to its planned mass rate."""
import jax

jax.config.update("jax_enable_x64", True)

import dataclasses  # noqa: E402
import math  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jaxdem  # noqa: E402
from jaxdem import factory  # noqa: E402
from jaxdem.device import separator as sep_mod  # noqa: E402
from jaxdem.device.geometry import device_walls, in_chute, make_design, screen_shape  # noqa: E402
from jaxdem.errors import ConfigError  # noqa: E402
from jaxdem.geometry import CylinderInside, Plane, RigidMotion, Wall  # noqa: E402
from jaxdem.pytree import replace  # noqa: E402

F64 = jnp.float64
MATS = jaxdem.paper_materials(dtype=F64)
CLOSED = sep_mod.SLICE_CLOSED


def _mix(**kw):
    args = dict(total_mass=0.01, seed_fraction=0.5, region=((0, 0, 0), (0.08, 0.02, 0.02)), rate=1.0, plan=2,
                free_cells=True, extra_capacity=1, dtype=F64)
    args.update(kw)
    return factory.mixture(MATS, **args)


def test_cells_about_the_axis_lie_wholly_inside_the_annulus():
    r_in, r_out = 0.03, 0.09
    mix = factory.mixture(MATS, 0.01, 0.5, ((0, -r_out, -r_out), (0.03, r_out, r_out)), rate=1.0, plan=0,
                          about_axis=(r_in, r_out), free_cells=True, dtype=F64)
    cells, edge = np.asarray(mix.insert.cells), mix.cell
    half_diag = 0.5 * math.hypot(edge[1], edge[2])
    rho = np.hypot(cells[:, 1], cells[:, 2])
    assert len(cells) == mix.n_cells > 0
    assert rho.min() - half_diag >= r_in - 1e-12 and rho.max() + half_diag <= r_out + 1e-12
    # every body's spheres lie inside the annulus when placed in its own cell
    pos = np.asarray(mix.insert.pos0)[mix.piece >= 0]
    r = np.asarray(mix.particles.radius)[mix.piece >= 0]
    rho_s = np.hypot(pos[:, 1], pos[:, 2])
    assert (rho_s - r).min() >= r_in - 1e-12 and (rho_s + r).max() <= r_out + 1e-12
    with pytest.raises(ConfigError, match="about_axis"):
        factory.mixture(MATS, 0.01, 0.5, ((0, -r_out, -r_out), (0.03, r_out, r_out)), about_axis=(0.05, 0.04))


def test_a_due_body_takes_the_next_clear_cell_moved_by_whole_cells():
    mix = _mix()
    ip, ist, p = mix.insert, mix.insert_state, mix.particles
    cells = np.asarray(ip.cells)
    assert ip.free_cells and len(cells) >= 3 and int(ip.cell_of[0]) == 0
    # a parked sphere (the spare slot) at the centre of body 0's own cell blocks it
    spare = p.capacity - 1
    p = replace(p, active=p.active.at[spare].set(True), pos=p.pos.at[spare].set(jnp.asarray(cells[0])))
    p1, ist1, cs1, new = factory.insert(ip, ist, p, 0.0, mix.clumps, mix.clump_state)
    assert int(ist1.next) == 1 and np.array_equal(np.asarray(new)[:spare], mix.piece[:spare] == 0)
    shift = cells[1] - cells[0]
    slots = np.flatnonzero(mix.piece == 0)
    np.testing.assert_array_equal(np.asarray(p1.pos)[slots], np.asarray(ip.pos0)[slots] + shift)
    if mix.piece_kind[0] == factory.SEED:  # the clump's body moved with its members
        b = int(ip.clump[0])
        np.testing.assert_allclose(np.asarray(cs1.pos)[b], np.asarray(mix.clump_state.pos)[b] + shift, atol=1e-15)
    # nothing inserted overlaps: the blocker is at least the cell clearance from every new sphere
    gap = np.linalg.norm(np.asarray(p1.pos)[slots] - cells[0], axis=1) - np.asarray(p1.radius)[slots]
    assert gap.min() > 0


def test_a_wall_in_every_cell_holds_the_feed_and_a_clear_cell_releases_it():
    mix = _mix()
    ip, ist, p = mix.insert, mix.insert_state, mix.particles
    cells = np.asarray(ip.cells)
    fixed = RigidMotion.fixed(F64)
    # a plane whose free side is x > x0: a cell is clear only if its centre is cell_clearance inside
    def plane_at(x0):
        return Wall(Plane(jnp.array([x0, 0.0, 0.0], F64), jnp.array([1.0, 0.0, 0.0], F64)), fixed, 0, "plane")
    cc = float(ip.cell_clearance)
    blocked = plane_at(float(cells[:, 0].max()) - cc + 1e-4)  # every cell too close (or behind)
    _, ist1, _, new = factory.insert(ip, ist, p, 1.0, walls=(blocked,))
    assert int(ist1.next) == 0 and not bool(jnp.any(new))
    last = int(np.argmax(cells[:, 0]))
    release = plane_at(float(cells[last, 0]) - cc - 1e-4)  # only the cells at the largest x are clear
    p2, ist2, _, new2 = factory.insert(ip, ist, p, 1.0, walls=(release,))
    clear = cells[:, 0] - (float(cells[last, 0]) - cc - 1e-4) >= cc
    assert int(ist2.next) == min(ip.candidates, int(clear.sum()))
    assert bool(jnp.all(p2.pos[new2][:, 0] - p2.radius[new2] > float(cells[last, 0]) - cc - 1e-4))


def test_periodic_images_block_a_cell_across_the_seam():
    mix = _mix(region=((0, 0, 0), (0.04, 0.02, 0.02)))
    ip, ist, p = mix.insert, mix.insert_state, mix.particles
    cells = np.asarray(ip.cells)
    period, spare, slots = 0.04, p.capacity - 1, mix.piece == 0
    # a sphere one period beyond cell 0's centre: far away in free space, on it through the seam
    image = cells[0] + np.array([period, 0.0, 0.0])
    p = replace(p, active=p.active.at[spare].set(True), pos=p.pos.at[spare].set(jnp.asarray(image)))
    p_free = factory.insert(ip, ist, p, 0.0)[0]
    np.testing.assert_array_equal(np.asarray(p_free.pos)[slots], np.asarray(ip.pos0)[slots])
    p_per = factory.insert(ip, ist, p, 0.0, period=period)[0]
    np.testing.assert_allclose(np.asarray(p_per.pos)[slots], np.asarray(ip.pos0)[slots] + cells[1] - cells[0],
                               atol=1e-15)


def test_closed_slice_has_a_whole_screen_and_feeds_inside_the_drum():
    dims = CLOSED.dims
    assert not dims.inlet_opening and dims.periodic
    assert sep_mod.perforated_area(dims) == pytest.approx(2 * math.pi * dims.screen_radius * dims.length, rel=1e-15)
    x = jnp.asarray(np.random.default_rng(0).uniform(-0.2, 0.2, (100, 3)))
    assert not bool(jnp.any(in_chute(x, dims)))
    shape = screen_shape(dims, F64)
    assert isinstance(shape, CylinderInside)
    top = jnp.array([0.01, 0.0, dims.screen_radius - 0.01])
    assert float(shape.distance(top)) == pytest.approx(0.01, abs=1e-12)  # no opening at the top
    (lo, hi), about = sep_mod.feed_region(dims, CLOSED.feed_radius)
    assert about == (dims.shaft_radius + 2e-3, CLOSED.feed_radius)
    with pytest.raises(ConfigError, match="config.feed_radius"):
        dataclasses.replace(CLOSED, feed_radius=0.2).validate()
    with pytest.raises(ConfigError, match="config.feed_candidates"):
        dataclasses.replace(CLOSED, feed_candidates=0).validate()


def test_closed_drum3_is_the_closed_slice_three_times_long_with_an_end_wall_and_an_outlet():
    d3 = sep_mod.VALIDATION_CLOSED
    assert not d3.dims.inlet_opening and not d3.dims.periodic
    assert d3.dims.length == pytest.approx(3 * CLOSED.dims.length, rel=1e-15)
    # the same load per metre of drum, the same protocol and feed as the production slice
    assert d3.feed_mass / d3.dims.length == pytest.approx(CLOSED.feed_mass / CLOSED.dims.length, rel=1e-14)
    for f in ("feed_speed", "free_cells", "feed_radius", "machine_time", "g1_basis", "seed_fraction"):
        assert getattr(d3, f) == getattr(CLOSED, f), f
    assert sep_mod.perforated_area(d3.dims) == pytest.approx(3 * sep_mod.perforated_area(CLOSED.dims), rel=1e-12)
    d3.validate()
    sealed = sep_mod.VALIDATION_SEALED                  # the same drum with an end wall for its outlet
    assert sealed.dims == dataclasses.replace(d3.dims, outlet_wall=True) and sealed.feed_mass == d3.feed_mass
    sealed.validate()


def test_closed_slice_bodies_start_clear_of_the_blades():
    dims = CLOSED.dims
    region, about = sep_mod.feed_region(dims, CLOSED.feed_radius)
    mix = factory.mixture(MATS, CLOSED.feed_mass, CLOSED.seed_fraction, region, rate=CLOSED.feed_rate, plan=0,
                          about_axis=about, free_cells=True, dtype=F64)
    ip = mix.insert
    walls = device_walls(make_design(110.0, 3.0, 5.0, dims, F64), dims, MATS, dtype=F64)
    dist = jax.vmap(lambda c: jnp.min(jnp.stack([w.distance(c, 0.0) for w in walls])))
    d = np.asarray(dist(ip.cells))
    assert (d >= float(ip.cell_clearance)).sum() >= 0.5 * len(d)  # the blades block a minority at t = 0
    assert len(d) >= 100


@pytest.fixture(scope="module")
def fed_closed():
    """The closed slice over its whole feed time (0.3 s), float32: about 5 min here."""
    sep = sep_mod.build_separator(CLOSED, 110.0, 3.0, 5.0, plan=0, dtype=jnp.float32)
    state, series = jaxdem.run(sep.system, sep.state, sep.steps(CLOSED.feed_time + 0.01, 226), 226, sep.hooks)
    return sep, state, series


@pytest.mark.slow
def test_closed_slice_feed_keeps_to_its_plan_within_two_percent(fed_closed):
    from jaxdem.device.runner import feed_record
    sep, state, series = fed_closed
    rec = feed_record(CLOSED, series)
    assert rec["max_lag_fraction"] <= 0.02, rec
    assert rec["max_lead_fraction"] <= 1.0e-3 / CLOSED.feed_mass + 1e-6, rec  # never a body ahead
    assert rec["fed_fraction_at_feed_time"] >= 0.98, rec
    assert np.array_equal(series["fed_n"], series["inside_n"] + series["juice_n"] + series["out_n"])
