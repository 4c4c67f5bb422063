"""Neighbour-list width: rigid bodies' own members are masked out of the list, and the device's
sizing lattice does not fold onto itself in a periodic slice.

Both change only which slots exist, never which pairs interact: the forces and torques of one
evaluation agree with the unmasked list to 1e-9 relative in float64, and every pair of different
bodies within cutoff + skin is listed.
"""
import dataclasses
import math

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem import engine
from jaxdem.contact import hertz_mindlin
from jaxdem.device import separator as sep_mod
from jaxdem.neighbours import half_rows, half_width, remap_history, search_positions
from jaxdem.pytree import replace

F64 = jnp.float64


def _clumpy_packing(seed=5, n_bodies=40, members=5, n_free=60, r=1.5e-3):
    """Bodies of ``members`` overlapping spheres (centres 1.2 r apart in a row, random
    orientation) and free spheres, scattered in a 30 mm box with overlaps between pieces."""
    rng = np.random.default_rng(seed)
    pos, body, rad = [], [], []
    for b in range(n_bodies):
        c = rng.uniform(0.0, 0.03, 3)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        for k in range(members):
            pos.append(c + (k - (members - 1) / 2) * 1.2 * r * d)
            body.append(b)
            rad.append(r * rng.uniform(0.9, 1.1))
    for _ in range(n_free):
        pos.append(rng.uniform(0.0, 0.03, 3))
        body.append(-1)
        rad.append(r * rng.uniform(0.8, 1.2))
    mats = jaxdem.paper_materials(dtype=F64)
    v = rng.normal(size=(len(pos), 3)) * 0.3
    w = rng.normal(size=(len(pos), 3)) * 20.0
    p = jaxdem.make_particles(np.asarray(pos), np.asarray(rad), "flesh", mats, vel=v, angvel=w,
                              body=np.asarray(body), dtype=F64)
    return p, mats


def _build(p, mats, mask):
    return engine.build(p, mats, 1e-7, pair_law=hertz_mindlin(), gravity=(0.0, 0.0, 0.0), check_dt=False,
                        mask_bodies=mask)


def test_own_body_members_are_masked_and_every_other_pair_is_listed():
    p, mats = _clumpy_packing()
    (s1, st1), (s0, st0) = _build(p, mats, True), _build(p, mats, False)
    body = np.asarray(p.body)
    n = p.capacity
    idx1, idx0 = np.asarray(st1.nbrs.idx), np.asarray(st0.nbrs.idx)
    real = idx1 < n
    rows = np.broadcast_to(np.arange(n)[:, None], idx1.shape)
    assert not np.any(real & (body[rows] >= 0) & (body[np.where(real, idx1, 0)] == body[rows]))
    # every pair of different pieces within cutoff + skin is in both lists
    x = np.asarray(p.pos)
    reach = s1.neighbour.cutoff + s1.neighbour.skin
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    want = (d < reach) & ~np.eye(n, dtype=bool) & ~((body[:, None] == body[None]) & (body[:, None] >= 0))
    for idx in (idx1, idx0):
        have = np.zeros((n, n), bool)
        r_, c_ = np.nonzero(idx < n)
        have[r_, idx[r_, c_]] = True
        have |= have.T  # a half list holds each pair in one of its two rows
        assert np.array_equal(have & want, want)
    assert idx1.shape[1] < idx0.shape[1]  # the point: a narrower list


def test_masked_list_gives_the_same_forces_and_torques():
    p, mats = _clumpy_packing(seed=11)
    (s1, st1), (s0, st0) = _build(p, mats, True), _build(p, mats, False)
    assert int(st1.n_contacts) == int(st0.n_contacts) > 20
    for a, b in ((st1.force, st0.force), (st1.torque, st0.torque)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(b))


@pytest.mark.slow  # 55 s
def test_sizing_lattice_never_folds_in_a_periodic_slice():
    """On a simple cubic lattice of spacing s, a point sees the lattice vectors v != 0 with
    |v| s < cutoff + skin (18 for the production 3.5 mm: the 6 faces and 12 edges); jax-md sizes
    the width to int(count x multiplier). A lattice longer than the period folds onto itself and
    would double that."""
    cfg = sep_mod.SLICE
    sep = sep_mod.build_separator(cfg, 110.0, 3.0, 5.0, plan=0)
    spec = sep.system.neighbour
    s = cfg.neighbour_spacing
    reach = spec.cutoff + spec.skin
    v = np.stack(np.meshgrid(*[np.arange(-3, 4)] * 3, indexing="ij"), -1).reshape(-1, 3)
    r = s * np.linalg.norm(v, axis=1)
    assert 3 * s > reach  # the vectors counted cover the reach
    count = int(np.sum((r > 0) & (r < reach)))
    assert count == 18
    g = sep_mod.sizing_lattice(sep.state.particles.capacity, s, spec.box, spec.period)
    assert g[:, 0].max() - g[:, 0].min() <= spec.period - s + 1e-12
    # jax-md's full rows are int(count x multiplier) wide; the engine's half list half_width of that
    full = dataclasses.replace(spec, half=False).allocator()(jnp.asarray(g, sep.system.lo.dtype))
    assert full.idx.shape[1] == int(count * spec.capacity_multiplier)
    owned = int(np.max(np.sum(half_rows(np.asarray(full.idx)) < g.shape[0], axis=1)))
    assert sep.state.nbrs.idx.shape[1] == half_width(full.idx.shape[1], owned)


def test_cell_list_capacity_changes_no_force():
    """A reallocation may size the cell list differently (``neighbours`` grows it by a quarter
    of the list's extra): the candidates' order changes, the forces do not (1e-9, float64)."""
    p, mats = _clumpy_packing(seed=13)
    system, state = _build(p, mats, True)
    q = search_positions(p.pos, p.active, system.lo, system.park)
    small, big = system.allocate(q), system.allocate(q, extra_capacity=40)
    assert big.cell_list_capacity > small.cell_list_capacity
    outs = []
    for nb in (small, big):
        st = replace(state, nbrs=nb, pair_hist=remap_history(state.nbrs.idx, nb.idx, state.pair_hist))
        outs.append(engine.initial_forces(system, st))
    for a, b in ((outs[0].force, outs[1].force), (outs[0].torque, outs[1].torque)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(b))


@pytest.mark.parametrize("argv,name", [(["--design", "110,3"], "--design"), (["--design", "200,3,5"], "--design"),
                                       (["--time", "-1"], "--time")])
def test_occupancy_probe_names_a_bad_option(argv, name):
    from experiments import neighbour_occupancy
    from jaxdem.errors import ConfigError
    with pytest.raises(ConfigError, match=name):
        neighbour_occupancy.main(argv)
