"""Half neighbour lists (``NeighbourSpec.half``, the engine's default) change no physics.

Issue 13's rule: forces, torques and histories with the half list and with jax-md's full rows
agree to 1e-9 relative in float64 on a random polydisperse packing; so do the engine's rebuild
and jax-md's own update on full rows. The case: 800 overlapping,
moving and spinning spheres of two materials in a turning drum with an end cap, a skin so small
that the list is rebuilt (and the history remapped) several times in the 60 steps compared.
"""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem import engine
from jaxdem.geometry import CylinderInside, Plane
from jaxdem.geometry.walls import RigidMotion, Wall
from jaxdem.neighbours import HALF_SHARE, owns
from jaxdem.pytree import replace

F64 = jnp.float64
N = 800


def _case(half: bool):
    rng = np.random.default_rng(11)
    r = rng.uniform(1.2e-3, 2.8e-3, N)
    rho, th = 0.02 * np.sqrt(rng.random(N)), rng.uniform(0, 2 * np.pi, N)
    pos = np.stack([rng.uniform(-0.02, 0.02, N), rho * np.cos(th), rho * np.sin(th)], 1)
    mats = jaxdem.paper_materials(dtype=F64)
    kinds = np.where(rng.random(N) < 0.5, "seed", "flesh")
    p = jaxdem.make_particles(pos, r, list(kinds), mats, vel=0.2 * rng.standard_normal((N, 3)),
                              angvel=20.0 * rng.standard_normal((N, 3)), dtype=F64)
    turn = RigidMotion.rotation((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 9.0, dtype=F64)
    walls = (Wall(CylinderInside(jnp.zeros(3), jnp.array([1.0, 0, 0]), jnp.asarray(0.021)), turn, 0, "shell"),
             Wall(Plane(jnp.array([-0.02, 0, 0]), jnp.array([1.0, 0, 0])), turn, 0, "cap"))
    return jaxdem.build(p, mats, 1e-6, walls=walls, domain=((-0.03,) * 3, (0.03,) * 3), skin=2e-5,
                        half_list=half)


def _pair_table(state, key):
    """(N, N, ...) dense table of a pair-history leaf, entry (i, j) from row i's slot of partner j
    (owned slots only); and the largest |value| in the slots that are not owned."""
    idx = np.asarray(state.nbrs.idx)
    leaf = np.asarray(getattr(state.pair_hist, key))
    i = np.broadcast_to(np.arange(N)[:, None], idx.shape)
    valid = idx < N
    own = valid & np.asarray(owns(jnp.asarray(i), jnp.asarray(idx)))
    table = np.zeros((N, N) + leaf.shape[2:])
    table[i[own], idx[own]] = leaf[own]
    rest = np.abs(leaf[~own]).max(initial=0.0)
    return table, rest


@pytest.fixture(scope="module")
def runs():
    out = {}
    for half in (True, False):
        system, state = _case(half)
        width = int(state.nbrs.idx.shape[1])
        rebuilds = 0
        ref = np.asarray(state.nbrs.reference_position)
        for _ in range(6):
            state, _ = jaxdem.run(system, state, 10, segment=10)
            now = np.asarray(state.nbrs.reference_position)
            rebuilds += int(np.any(now != ref))
            ref = now
        out[half] = (state, width, rebuilds)
    return out


def test_half_list_is_about_half_as_wide_and_rebuilt(runs):
    (_, w_half, rb_half), (_, w_full, rb_full) = runs[True], runs[False]
    assert w_half <= int(np.ceil(HALF_SHARE * w_full)) + 1
    assert rb_half == rb_full >= 3  # the remap ran on both lists, as often


def test_forces_and_histories_agree_to_1e_9(runs):
    a, b = runs[True][0], runs[False][0]
    assert int(a.n_contacts) == int(b.n_contacts) > 500
    for name in ("force", "torque", "wall_force"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * np.abs(y).max(), err_msg=name)
    for key in ("shear", "touching", "impact_speed", "max_overlap"):
        x, y = np.asarray(getattr(a.wall_hist, key)), np.asarray(getattr(b.wall_hist, key))
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * max(np.abs(y).max(), 1e-300), err_msg="wall " + key)
        (ta, rest_a), (tb, rest_b) = _pair_table(a, key), _pair_table(b, key)
        assert rest_a == rest_b == 0.0  # nothing outside the owner slots (the full list's mirrors)
        np.testing.assert_allclose(ta, tb, rtol=0, atol=1e-9 * max(np.abs(tb).max(), 1e-300), err_msg="pair " + key)
    np.testing.assert_allclose(np.asarray(a.particles.pos), np.asarray(b.particles.pos), rtol=0, atol=1e-12)


def test_column_rebuild_changes_no_physics_against_jaxmds_own_update():
    """The engine's rebuild (``neighbours.rebuild_dense``: jax-md's partners, read from columns of
    three cells, in another order within a row) against jax-md's own update (its rebuild, its
    order), full rows of the same case, 60 steps with rebuilds and remaps: forces, torques, wall
    loads and both histories agree to 1e-9 relative (float64), positions to 1e-12 m."""
    out = []
    for own in (False, True):
        system, state = _case(False)
        if own:
            jm = system.neighbour.make().allocate(state.nbrs.reference_position)
            state = replace(state, nbrs=state.nbrs.set(update_fn=jm.update_fn))
        ref, rebuilds = np.asarray(state.nbrs.reference_position), 0
        for _ in range(6):
            state, _ = jaxdem.run(system, state, 10, segment=10)
            now = np.asarray(state.nbrs.reference_position)
            rebuilds += int(np.any(now != ref))
            ref = now
        out.append((state, rebuilds))
    (a, rb_a), (b, rb_b) = out
    assert rb_a == rb_b >= 3
    rows = lambda s: [tuple(sorted(int(j) for j in r if j < N)) for r in np.asarray(s.nbrs.idx)]
    assert rows(a) == rows(b) and not np.array_equal(np.asarray(a.nbrs.idx), np.asarray(b.nbrs.idx))
    assert int(a.n_contacts) == int(b.n_contacts) > 500
    for name in ("force", "torque", "wall_force"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * np.abs(y).max(), err_msg=name)
    for key in ("shear", "touching", "impact_speed", "max_overlap"):
        (ta, _), (tb, _) = _pair_table(a, key), _pair_table(b, key)
        np.testing.assert_allclose(ta, tb, rtol=0, atol=1e-9 * max(np.abs(tb).max(), 1e-300), err_msg="pair " + key)
        x, y = np.asarray(getattr(a.wall_hist, key)), np.asarray(getattr(b.wall_hist, key))
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * max(np.abs(y).max(), 1e-300), err_msg="wall " + key)
    np.testing.assert_allclose(np.asarray(a.particles.pos), np.asarray(b.particles.pos), rtol=0, atol=1e-12)
