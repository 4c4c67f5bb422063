"""The neighbour list is an optimisation only: the engine (jax-md cell list, pair history moved
across rebuilds, the driver re-running segments that overflowed) must give the same dynamics as a
brute-force all-pairs integrator written here independently (same contact law, same velocity
Verlet, history kept per pair in an (N, N) table).

Setup: a 4x4x4 lattice of spheres 2.6 R apart (beyond cutoff + skin = 2.5 R, so the first list
has no room for any neighbour) collapsing onto its centre with damping, friction and rolling
friction: the list overflows, the driver reallocates and re-runs, the pile ends dense.
"""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem.contact import ContactHistory, ContactInput, hertz_mindlin
from jaxdem.materials import effective_shear, effective_youngs

F64 = jnp.float64
R, RHO, E, NU, DT = 5e-3, 1000.0, 1e7, 0.3, 2e-5
N_STEPS = 1000


def brute_force_run(p, mats, law, n_steps, dt):
    """All-pairs velocity Verlet (no neighbour list); returns final positions, velocities, forces."""
    n = p.pos.shape[0]
    ii, jj = np.triu_indices(n, 1)
    m, inertia, rad = p.mass, p.inertia, p.radius
    E_, nu = mats.youngs[p.material], mats.poisson[p.material]
    e_eff = effective_youngs(E_[ii], nu[ii], E_[jj], nu[jj])
    g_eff = effective_shear(E_[ii], nu[ii], E_[jj], nu[jj])
    mi, mj = p.material[ii], p.material[jj]

    def forces(x, v, w, hist):
        d = x[ii] - x[jj]
        dist = jnp.linalg.norm(d, axis=1)
        nrm = d / dist[:, None]
        overlap = rad[ii] + rad[jj] - dist
        ai, aj = rad[ii] - overlap / 2, rad[jj] - overlap / 2
        vc = (v[ii] + jnp.cross(w[ii], -ai[:, None] * nrm)) - (v[jj] + jnp.cross(w[jj], aj[:, None] * nrm))
        ci = ContactInput(normal=nrm, overlap=overlap, velocity=vc, omega_rel=w[ii] - w[jj], arm_i=ai, arm_j=aj,
                          radius_i=rad[ii], radius_j=rad[jj], r_eff=rad[ii] * rad[jj] / (rad[ii] + rad[jj]),
                          m_eff=m[ii] * m[jj] / (m[ii] + m[jj]), e_eff=e_eff, g_eff=g_eff,
                          restitution=mats.restitution[mi, mj], friction=mats.friction[mi, mj],
                          rolling_friction=mats.rolling_friction[mi, mj],
                          surface_energy=mats.surface_energy[mi, mj], dt=jnp.full(ii.shape, dt, F64))
        out = jax.vmap(law)(ci, hist)
        f = jnp.zeros((n, 3), F64).at[ii].add(out.force).at[jj].add(-out.force)
        t = jnp.zeros((n, 3), F64).at[ii].add(out.torque[:, 0]).at[jj].add(out.torque[:, 1])
        return f, t, out.history

    hist = ContactHistory.zeros(ii.shape, F64)
    f, t, _ = forces(p.pos, p.vel, p.angvel, hist)

    def body(c, _):
        x, v, w, f, t, h = c
        v = v + 0.5 * dt * f / m[:, None]
        w = w + 0.5 * dt * t / inertia[:, None]
        x = x + dt * v
        f, t, h = forces(x, v, w, h)
        v = v + 0.5 * dt * f / m[:, None]
        w = w + 0.5 * dt * t / inertia[:, None]
        return (x, v, w, f, t, h), None

    (x, v, w, f, t, h), _ = jax.jit(lambda c: jax.lax.scan(body, c, None, length=n_steps))(
        (p.pos, p.vel, p.angvel, f, t, hist))
    return x, v, w, f


def collapsing_lattice():
    mats = jaxdem.make_material_table({"ball": {"youngs": E, "poisson": NU, "density": RHO}},
                                      {("ball", "ball"): {"restitution": 0.5, "friction": 0.5,
                                                          "rolling_friction": 0.05}}, dtype=F64)
    g = (np.arange(4) - 1.5) * 2.6 * R
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(2)
    vel = -pos / np.abs(pos).max() * 0.5 + rng.normal(0, 0.02, pos.shape)
    angvel = rng.normal(0, 20.0, pos.shape)
    p = jaxdem.make_particles(pos, R, "ball", mats, vel=vel, angvel=angvel, dtype=F64)
    return p, mats


def test_neighbour_list_matches_brute_force_through_overflow():
    p, mats = collapsing_lattice()
    system, state = jaxdem.build(p, mats, DT, gravity=(0, 0, 0), skin=0.5 * R)
    k0 = state.nbrs.idx.shape[1]
    contacts = []
    final, _ = jaxdem.run(system, state, N_STEPS, segment=100, callback=lambda s, _: contacts.append(int(s.n_contacts)))
    k1 = final.nbrs.idx.shape[1]
    assert k1 > k0  # the first list overflowed and the driver reallocated
    # dense at the end: every sphere touches others, the list holds many partners
    assert max(contacts) > 64, contacts
    x, v, w, f = brute_force_run(p, mats, hertz_mindlin(), N_STEPS, DT)
    scale_x, scale_v = R, 0.5
    f_scale = float(jnp.abs(f).max())
    np.testing.assert_allclose(np.asarray(final.particles.pos), np.asarray(x), rtol=0, atol=1e-9 * scale_x)
    np.testing.assert_allclose(np.asarray(final.particles.vel), np.asarray(v), rtol=0, atol=1e-8 * scale_v)
    np.testing.assert_allclose(np.asarray(final.particles.angvel), np.asarray(w), rtol=0, atol=1e-8 * scale_v / R)
    np.testing.assert_allclose(np.asarray(final.force), np.asarray(f), rtol=0, atol=1e-7 * f_scale)


# ---------------------------------------------------------------- history across rebuilds

TAN = 0.05


def stack_on_incline(skin):
    """Sphere B resting on sphere A resting on an incline (tan theta = 0.05, mu_s = 0.5, mu_r = 0.5):
    B is held by the A-B pair's static friction and rolling resistance. Four flyers pass 2.5 R from
    B (inside its list range, never touching), so the list is rebuilt and its slots reordered."""
    from jaxdem.contact import hertz_mindlin
    from jaxdem.geometry import Plane, RigidMotion, Wall
    mats = jaxdem.make_material_table(
        {"ball": {"youngs": E, "poisson": NU, "density": RHO}, "steel": {"youngs": 2e11, "poisson": 0.3,
                                                                         "density": 7800.0}},
        {("ball", "ball"): {"restitution": 0.5, "friction": 0.5, "rolling_friction": 0.5},
         ("ball", "steel"): {"restitution": 0.5, "friction": 0.5, "rolling_friction": 0.5}}, dtype=F64)
    cos = 1 / np.sqrt(1 + TAN ** 2)
    gx, gz = 9.81 * TAN * cos, 9.81 * cos
    m = RHO * 4 / 3 * np.pi * R ** 3
    ew = 1 / ((1 - NU ** 2) / E + (1 - 0.3 ** 2) / 2e11)
    ep = E / (2 * (1 - NU ** 2))
    d_wall = (2 * m * gz / (4 / 3 * ew * np.sqrt(R))) ** (2 / 3)
    d_pair = (m * gz / (4 / 3 * ep * np.sqrt(R / 2))) ** (2 / 3)
    za, zb = R - d_wall, 3 * R - d_wall - d_pair
    pos, vel = [[0, 0, za], [0, 0, zb]], [[0, 0, 0], [0, 0, 0]]
    vy = 2.0
    for t_pass in (0.01, 0.02, 0.03, 0.04):  # ballistic flyers through (2.5 R, 0, zb) at t_pass
        z0 = zb + 0.01
        pos.append([2.5 * R - 0.5 * gx * t_pass ** 2, -vy * t_pass, z0])
        vel.append([0.0, vy, (zb - z0 + 0.5 * gz * t_pass ** 2) / t_pass])
    p = jaxdem.make_particles(pos, R, "ball", mats, vel=vel, dtype=F64)
    law = hertz_mindlin(smooth_rolling=1e-3)  # regularised type A: a resting sphere does not chatter
    floor = Wall(shape=Plane(jnp.zeros(3, F64), jnp.array([0.0, 0.0, 1.0], F64)), motion=RigidMotion.fixed(F64),
                 material=1, name="incline")
    return jaxdem.build(p, mats, 2e-5, walls=(floor,), gravity=(gx, 0, -gz), pair_law=law, wall_law=law,
                        skin=skin, domain=((-0.05, -0.12, -0.01), (0.05, 0.12, 0.05)))


def counting(step_fn, drop_history=False):
    """step_fn that counts list rebuilds and slot reorderings in State.extra; optionally (a
    deliberately broken engine) forgets the pair history whenever the slots change."""
    def wrapped(system, s):
        new = step_fn(system, s)
        rebuilt = jnp.any(new.nbrs.reference_position != s.nbrs.reference_position)
        moved = jnp.any(new.nbrs.idx != s.nbrs.idx)
        if drop_history:
            new = jaxdem.pytree.replace(new, pair_hist=jax.tree_util.tree_map(
                lambda h: jnp.where(moved, jnp.zeros_like(h), h), new.pair_hist))
        return jaxdem.pytree.replace(new, extra=new.extra + jnp.stack([rebuilt, moved]).astype(jnp.int32))
    return wrapped


@pytest.mark.slow  # three runs of 3000 steps (~2 min on 2 cores)
def test_static_friction_survives_rebuilds():
    n = 3000  # 60 ms: all four flyers pass
    runs = {}
    for name, skin, drop in (("rebuilt", R, False), ("wide", 6 * R, False), ("forgetful", R, True)):
        system, state = stack_on_incline(skin)
        state = jaxdem.pytree.replace(state, extra=jnp.zeros(2, jnp.int32))
        runs[name] = jaxdem.run(system, state, n, 1000, jaxdem.Hooks(counting(jaxdem.step, drop)))[0]
    rebuilds, reorders = (int(c) for c in runs["rebuilt"].extra)
    assert rebuilds >= 20 and reorders >= 4
    assert int(runs["wide"].extra[0]) < rebuilds
    x = {k: np.asarray(s.particles.pos) for k, s in runs.items()}
    slide = lambda k: x[k][1, 0] - x[k][0, 0]  # B relative to A, down the slope
    # B stays on A. Type-A rolling resistance (a torque of constant size along w_rel/|w_rel|) lets
    # a resting stack creep (~0.4 mm/s here, insensitive to the slope): the tangential springs'
    # oscillation flips the sign of w and the torque ratchets; hence a loose bound of 1 % of R
    assert abs(slide("rebuilt")) < 1e-2 * R
    # the rebuild schedule does not change the dynamics
    np.testing.assert_allclose(x["rebuilt"][:2], x["wide"][:2], rtol=0, atol=1e-12)
    # a list that forgot the history on reordering lets B slip down each time (~1 um per reset:
    # m g sin / k_t), a million times the agreement above
    assert slide("forgetful") - slide("rebuilt") > 1e-6


@pytest.mark.slow  # 68 s; the overflow test stays
def test_compacted_buffer_ladder_gives_the_full_evaluation():
    """Every branch of the pair stage's buffer ladder (smallest buffer that holds the candidates,
    fallback to all slots) gives the all-slots result bit for bit: forces, torques, history (a
    vmapped batch takes the largest level any member needs, ``jaxdem.members.max_member``)."""
    from jaxdem.forces import pair_forces
    from jaxdem.pytree import replace
    rng = np.random.default_rng(4)
    side = 10
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3) * 1.7 * R
    pos = g + 0.05 * R * rng.standard_normal(g.shape)  # 1000 spheres, many in contact
    mats = jaxdem.make_material_table({"m": dict(youngs=E, poisson=NU, density=RHO)},
                                      {("m", "m"): dict(restitution=0.5, friction=0.4, rolling_friction=0.1,
                                                        surface_energy=0.0)}, dtype=F64)
    p = jaxdem.make_particles(pos, R, ["m"] * len(pos), mats, vel=0.01 * rng.standard_normal(pos.shape), dtype=F64)
    p = replace(p, active=p.active.at[::7].set(False))
    system, state = jaxdem.build(p, mats, DT, gravity=(0.0, 0.0, 0.0))
    idx = state.nbrs.idx
    n, k = idx.shape
    assert n * k > 16384  # the ladder is in use
    run = lambda levels: jax.jit(lambda s: pair_forces(system.pair_law, p, mats, s.nbrs.idx, s.pair_hist, s.exclude,
                                                       DT, levels=levels))(state)
    full = run(())
    count = int(full[3])
    assert count > 0.5 * n  # a dense pile: the first levels are too small for it
    for levels in ((0.01,), (count / n * 1.001, 4.0), (count / n * 0.5, count / n * 2.0)):
        out = run(levels)
        for a, b in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(out)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("n,k,density", [(1, 1, 1.0), (70, 5, 0.3), (3494, 39, 0.01), (200, 64, 0.9), (129, 3, 0.0)])
def test_compact_slots_is_nonzero(n, k, density):
    """The pair stage's compaction is jnp.nonzero's first ``size`` flat indices, entry for entry,
    for buffers smaller than, equal to and larger than the number of candidates."""
    from jaxdem.forces import compact_slots
    rng = np.random.default_rng(n * k)
    mask = jnp.asarray(rng.random((n, k)) < density)
    count = int(mask.sum())
    for size in {1, max(count // 2, 1), max(count, 1), count + 7, n * k}:
        want = np.asarray(jnp.nonzero(mask.reshape(-1), size=size, fill_value=0)[0])
        got = np.asarray(jax.jit(compact_slots, static_argnums=1)(mask, size))
        np.testing.assert_array_equal(got, want)


def test_row_prefix_counts_is_cumsum():
    """The matmul running count equals the integer cumulative sum along the last axis, inclusive
    and exclusive, for booleans and small integer counts."""
    from jaxdem.neighbours import row_prefix_counts
    rng = np.random.default_rng(9)
    for x in (rng.random((50, 27, 12)) < 0.4, rng.integers(0, 40, (300, 64))):
        xj = jnp.asarray(x)
        c = np.cumsum(np.asarray(x, np.int64), axis=-1)
        np.testing.assert_array_equal(np.asarray(row_prefix_counts(xj, inclusive=True)), c)
        np.testing.assert_array_equal(np.asarray(row_prefix_counts(xj)), c - np.asarray(x, np.int64))


# ---------------------------------------------------------------- reallocation: which buffer, never smaller

def _loose_and_cluster():
    """The 4x4x4 lattice 2.6 R apart (no sphere has a partner within cutoff + skin = 2.5 R) and
    the same spheres with 16 of them gathered at sphere 0's place (0.02 R apart: one cell, above
    its capacity of 12, and 15 partners each)."""
    p, mats = collapsing_lattice()
    pos = np.asarray(p.pos).copy()
    k = np.arange(16)
    pos[:16] = pos[0] + 0.02 * R * np.stack([k % 2, (k // 2) % 2, k // 4], 1)
    return p, mats, pos


def test_overflow_kind_names_the_buffer_that_overflowed():
    """Lists allocated for the loose lattice, then updated at the cluster (16 spheres in one cell,
    15 partners each): a list wide enough but with 8 cell slots overflows its cells, one with
    room in its cells but sized for the loose rows overflows its rows, one with neither both."""
    from jaxdem.engine import overflow_kind
    p, mats, pos = _loose_and_cluster()
    system, state = jaxdem.build(p, mats, DT, gravity=(0, 0, 0), skin=0.5 * R)
    q = jnp.asarray(np.asarray(p.pos))
    few_cells = lambda nb: nb.set(cell_list_capacity=8)
    wide_rows = few_cells(system.allocate(q, min_width=40))
    big_cells = system.allocate(q, min_cell_capacity=20)
    assert wide_rows.idx.shape[1] >= 40 and big_cells.cell_list_capacity >= 20 and big_cells.idx.shape[1] < 15
    assert overflow_kind(wide_rows.update(jnp.asarray(pos))) == "cell"
    assert overflow_kind(big_cells.update(jnp.asarray(pos))) == "row"
    assert overflow_kind(few_cells(system.allocate(q)).update(jnp.asarray(pos))) == "row+cell"
    assert overflow_kind(system.allocate(jnp.asarray(pos)).update(jnp.asarray(pos))) == ""


def test_driver_reports_each_reallocation_and_never_shrinks_a_buffer():
    p, mats = collapsing_lattice()
    system, state = jaxdem.build(p, mats, DT, gravity=(0, 0, 0), skin=0.5 * R)
    events = []
    final, _ = jaxdem.run(system, state, 300, segment=100, on_reallocate=events.append)
    assert events, "the collapsing lattice overflows its first list"
    for e in events:
        # a run that overflowed keeps its widths: no "shrink"
        assert e["kind"] in ("row", "cell", "row+cell") and 0 <= e["step"] < 300
        (w0, w1), (c0, c1) = e["width"], e["cell_capacity"]
        assert w1 >= w0 and c1 >= c0
        assert ("row" not in e["kind"] or w1 > w0) and ("cell" not in e["kind"] or c1 > c0)
        assert e["kind"] != "cell" or w1 == w0  # a cell-only overflow leaves the list's width alone
    assert any(e["kind"] == "cell" for e in events)  # the collapse overflows its cells alone at least once
    assert final.nbrs.idx.shape[1] == events[-1]["width"][1]


def test_driver_narrows_an_outgrown_list_and_changes_no_physics():
    """A list far wider than its fullest row (allocated 3x wide) is sized afresh by the driver
    (``shrink_below=SHRINK_BELOW``) after two quiet segments: one "shrink" event, to at most SHRINK_GAIN of the width, the cell
    capacity kept; the 800-sphere float64 turning drum of test_half_list then ends its 60 steps
    with the positions, velocities, forces and pair loads of the run that kept the wide list
    (the default) to 1e-9 relative."""
    from test_half_list import _case
    from jaxdem.engine import SHRINK_BELOW, SHRINK_GAIN, initial_forces, reallocate
    system, state = _case(True)
    wide = initial_forces(system, reallocate(system, state, min_width=3 * int(state.nbrs.idx.shape[1])))
    w0 = int(wide.nbrs.idx.shape[1])
    events = []
    narrow, _ = jaxdem.run(system, wide, 60, segment=10, on_reallocate=events.append, shrink_below=SHRINK_BELOW)
    kept, _ = jaxdem.run(system, wide, 60, segment=10)  # the default keeps every width
    assert [e["kind"] for e in events] == ["shrink"]
    (a, b), (c0, c1) = events[0]["width"], events[0]["cell_capacity"]
    assert a == w0 and b <= SHRINK_GAIN * w0 and b == narrow.nbrs.idx.shape[1] and c1 == c0
    assert events[0]["step"] == 20 and kept.nbrs.idx.shape[1] == w0
    for name in ("pos", "vel", "angvel"):
        x, y = np.asarray(getattr(narrow.particles, name)), np.asarray(getattr(kept.particles, name))
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * np.abs(y).max())
    for x, y in ((narrow.force, kept.force), (narrow.torque, kept.torque), (narrow.wall_force, kept.wall_force)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=1e-9 * np.abs(np.asarray(y)).max())
    assert int(narrow.n_contacts) == int(kept.n_contacts) > 0


def test_driver_waits_for_a_steady_particle_count_before_narrowing():
    """A sphere taken out at step 15 (as an outlet would) holds the narrowing back until two
    segments have ended with the same count: the 3x wide list narrows at step 40, not 20."""
    from test_half_list import _case
    from jaxdem.engine import SHRINK_BELOW, initial_forces, reallocate, step
    from jaxdem.pytree import replace
    system, state = _case(True)
    wide = initial_forces(system, reallocate(system, state, min_width=3 * int(state.nbrs.idx.shape[1])))

    def outlet(system, state):
        new = step(system, state)
        p = new.particles
        return replace(new, particles=replace(p, active=p.active.at[0].set(p.active[0] & (new.step != 15))))

    events = []
    jaxdem.run(system, wide, 50, segment=10, hooks=jaxdem.engine.Hooks(step_fn=outlet), on_reallocate=events.append,
               shrink_below=SHRINK_BELOW)
    assert [(e["kind"], e["step"]) for e in events] == [("shrink", 40)]


def test_reallocate_grow_only_keeps_both_buffers():
    from jaxdem.engine import reallocate
    from jaxdem.pytree import replace
    p, mats = collapsing_lattice()
    system, state = jaxdem.build(p, mats, DT, gravity=(0, 0, 0), skin=0.5 * R)
    wide = replace(state, nbrs=system.allocate(jnp.asarray(np.asarray(p.pos)), min_width=40, min_cell_capacity=20))
    wide = replace(wide, pair_hist=ContactHistory.zeros(wide.nbrs.idx.shape, F64))
    fresh = reallocate(system, wide, extra_capacity=8)
    kept = reallocate(system, wide, extra_capacity=8, grow_only=True)
    assert fresh.nbrs.idx.shape[1] < 40 and fresh.nbrs.cell_list_capacity < 20  # sized afresh: smaller
    assert kept.nbrs.idx.shape[1] == 40 and kept.nbrs.cell_list_capacity == 20
