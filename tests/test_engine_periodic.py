"""A domain periodic along x (the device's axial slice): pairs across the seam interact through
the nearest image, positions stay unwrapped, and nothing depends on where the seam falls.

Setup: a 4 x 4 x 4 lattice of spheres 2.05 R apart that tiles the period exactly (so the seam is
like any other lattice plane), random velocities of 0.5 m/s plus a common drift of 3 m/s along x
(Galilean: the drift carries every sphere across the seam within the run), no gravity, no walls.
"""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem.errors import ConfigError

F64 = jnp.float64
R, DT, STEPS = 5e-3, 2e-5, 600
SPACING = 2.05 * R
PERIOD = 4 * SPACING


def _case(shift=0.0, drift=3.0):
    mats = jaxdem.paper_materials(dtype=F64)
    g = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3) * SPACING + 0.5 * SPACING
    g[:, 0] += shift
    rng = np.random.default_rng(3)
    v = rng.normal(size=g.shape) * 0.5
    v[:, 0] += drift
    p = jaxdem.make_particles(g, radius=R, material="seed", materials=mats, dtype=F64)
    p = jaxdem.pytree.replace(p, vel=jnp.asarray(v, F64))
    domain = ((0.0, -0.2, -0.2), (PERIOD, 0.2, 0.2))
    return jaxdem.build(p, mats, dt=DT, gravity=(0.0, 0.0, 0.0), domain=domain, period=PERIOD, check_dt=False)


@pytest.fixture(scope="module")
def runs():
    sys0, st0 = _case()
    a, _ = jaxdem.run(sys0, st0, STEPS)
    sys1, st1 = _case(shift=0.37 * PERIOD)
    b, _ = jaxdem.run(sys1, st1, STEPS)
    return (sys0, st0, a), (sys1, st1, b)


def test_momentum_is_conserved_across_the_seam(runs):
    (_, st0, a), _ = runs
    p0, p1 = st0.particles, a.particles
    mom0 = np.sum(np.asarray(p0.mass)[:, None] * np.asarray(p0.vel), 0)
    mom1 = np.sum(np.asarray(p1.mass)[:, None] * np.asarray(p1.vel), 0)
    assert np.max(np.abs(mom1 - mom0)) < 1e-12 * np.sum(np.asarray(p0.mass)) * 3.0
    x = np.asarray(p1.pos[:, 0])
    assert (x > PERIOD).sum() >= 16, "the drift must carry spheres across the seam (positions stay unwrapped)"
    assert int(a.n_contacts) > 0


def test_dynamics_do_not_depend_on_where_the_seam_falls(runs):
    (_, _, a), (_, _, b) = runs
    pa, pb = a.particles, b.particles
    dx = np.asarray(pb.pos) - np.asarray(pa.pos)
    dx[:, 0] -= 0.37 * PERIOD
    assert np.max(np.abs(dx)) < 1e-9
    assert np.max(np.abs(np.asarray(pb.vel) - np.asarray(pa.vel))) < 1e-7
    assert np.max(np.abs(np.asarray(pb.angvel) - np.asarray(pa.angvel))) < 1e-5


def _missing_and_across(state, reach):
    x = np.asarray(state.particles.pos)
    d = x[:, None, :] - x[None, :, :]
    d[..., 0] -= PERIOD * np.round(d[..., 0] / PERIOD)
    dist = np.linalg.norm(d, axis=-1)
    n = x.shape[0]
    idx = np.asarray(state.nbrs.idx)
    missing, across = [], 0
    rows, cols = np.nonzero(idx < n)
    partners = [set() for _ in range(n)]
    for i, j in zip(rows, idx[rows, cols]):  # a half list holds each pair in one of its two rows
        partners[i].add(int(j))
        partners[int(j)].add(int(i))
    for i in range(n):
        near = set(np.nonzero((dist[i] < reach) & (np.arange(n) != i))[0].tolist())
        listed = partners[i]
        missing += [(i, j) for j in sorted(near - listed)]
        across += sum(abs(x[i, 0] - x[j, 0]) > 0.5 * PERIOD for j in near)
    return missing, across


def test_every_pair_within_cutoff_is_listed_through_the_seam(runs):
    (sys0, st0, a), _ = runs
    spec = sys0.neighbour
    missing, across = _missing_and_across(st0, spec.cutoff + spec.skin)  # a fresh list holds cutoff + skin
    assert not missing and across >= 2 * 16, (missing[:5], across)  # the lattice's seam plane: 16 pairs
    missing, _ = _missing_and_across(a, spec.cutoff)
    assert not missing, missing[:5]


def test_period_must_match_the_domain():
    mats = jaxdem.paper_materials(dtype=F64)
    p = jaxdem.make_particles(np.array([[0.01, 0.0, 0.0]]), radius=R, material="seed", materials=mats, dtype=F64)
    with pytest.raises(ConfigError, match="period"):
        jaxdem.build(p, mats, dt=DT, domain=((0.0, -0.1, -0.1), (0.05, 0.1, 0.1)), period=0.04, check_dt=False)
    with pytest.raises(ConfigError, match="period"):
        jaxdem.build(p, mats, dt=DT, domain=((0.0, -0.1, -0.1), (0.02, 0.1, 0.1)), period=0.02, check_dt=False)
