"""Seed and flesh bodies against the paper's dimensions and masses; a flesh cube that survives
resting and fragments when dropped hard; the mixture factory's masses, overlaps, reproducibility
and its feeding at a mass rate."""
import dataclasses
import hashlib
import json
import pathlib
import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.sparse import coo_matrix  # noqa: E402
from scipy.sparse.csgraph import connected_components  # noqa: E402

import jaxdem  # noqa: E402
from jaxdem import bodies, bonds, factory, mixture  # noqa: E402
from jaxdem.engine import rollout  # noqa: E402
from jaxdem.errors import ConfigError  # noqa: E402
from jaxdem.geometry import Plane, RigidMotion, Wall  # noqa: E402
from jaxdem.pytree import replace  # noqa: E402

F64 = jnp.float64
MATS = jaxdem.paper_materials(dtype=F64)


def test_seed_clump_matches_the_measured_seed():
    t = bodies.seed_template()
    # the solid ellipsoid of the measured axes: M = rho pi L W T / 6, I = M/5 (b^2 + c^2, ...)
    a, b, c = 18.05e-3 / 2, 11.75e-3 / 2, 3.56e-3 / 2
    real_mass = 1028.4 * np.pi * 18.05e-3 * 11.75e-3 * 3.56e-3 / 6
    assert t.mass == pytest.approx(real_mass, rel=1e-12)
    np.testing.assert_allclose(t.inertia, real_mass / 5 * np.array([b * b + c * c, a * a + c * c, a * a + b * b]),
                               rtol=1e-12)
    assert abs(t.sphere_mass.sum() / t.mass - 1) < 1e-12
    # the bounding box is exactly the measured 18.05 x 11.75 x 3.56 mm
    np.testing.assert_allclose(t.extent, [18.05e-3, 11.75e-3, 3.56e-3], rtol=0, atol=1e-9)
    assert t.rigid and t.material == "seed"
    # members' radius fits the thickness and lies within the paper's 2 mm x (0.8-1.2) range
    assert np.all((t.radii >= 1.6e-3) & (t.radii <= 2.4e-3))
    # the member layout is centred (no gravity torque about the centre of mass)
    np.testing.assert_allclose(t.offsets.mean(0), 0.0, atol=1e-15)
    # neighbouring ring centres 3.51-3.65 mm apart (module docstring): no slit a 3.2 mm flesh sphere passes
    ring = t.offsets[:10]
    chord = np.linalg.norm(ring - np.roll(ring, -1, axis=0), axis=1)
    assert 3.51e-3 < chord.min() and chord.max() < 3.66e-3
    # other even rings keep the box exact too; an odd ring cannot be mirror-symmetric
    for n in (4, 6, 12, 14):
        np.testing.assert_allclose(bodies.seed_template(ring=n).extent, [18.05e-3, 11.75e-3, 3.56e-3], rtol=0,
                                   atol=1e-9)
    with pytest.raises(ConfigError, match="ring: need an even number"):
        bodies.seed_template(ring=9)
    # the union of the spheres, integrated on voxels, is the stated 22 % lighter than the seed
    u = bodies.seed_template(mass_from="union")
    assert u.mass / real_mass == pytest.approx(0.78, abs=0.005)
    np.testing.assert_allclose(u.extent, [18.05e-3, 11.75e-3, 3.56e-3], rtol=0, atol=1e-9)
    assert u.inertia[0] < u.inertia[1] < u.inertia[2]


def test_flesh_cube_template():
    rng = np.random.default_rng(3)
    for _ in range(20):
        t = bodies.flesh_template(rng)
        assert t.mass == pytest.approx(995.8e-6, rel=1e-12)
        assert t.sphere_mass.sum() == pytest.approx(t.mass, rel=1e-12)
        assert np.all((t.radii >= 1.6e-3) & (t.radii <= 2.4e-3))
        assert np.all(t.extent <= 10e-3 * 1.0 + 1e-12)  # inside the 10 mm cube
        d = np.linalg.norm(t.offsets[:, None] - t.offsets[None], axis=-1) + np.eye(len(t.radii))
        assert np.all(d >= t.radii[:, None] + t.radii[None, :] - 1e-12)  # never overlapping
        assert len(t.bonds) == 12
        # kn A L^-1 = E for every bond: the lattice has the tissue's Young's modulus
        length = np.linalg.norm(t.offsets[t.bonds[:, 0]] - t.offsets[t.bonds[:, 1]], axis=1)
        np.testing.assert_allclose(t.kn * np.pi * t.bond_radius ** 2 / length, 4.57e6, rtol=1e-12)
        np.testing.assert_allclose(t.ks * np.pi * t.bond_radius ** 2 / length, 1.55e6, rtol=1e-12)
    with pytest.raises(ConfigError, match="radius: spheres up to"):
        bodies.flesh_template(radius=2.3e-3)
    with pytest.raises(ConfigError, match="FleshBonds.sigma_c"):
        bodies.flesh_template(bonds=bodies.FleshBonds(sigma_c=-1.0))


# ---------------------------------------------------------------- one cube on a floor

CUBE_STEPS, CUBE_SEGMENT = 4000, 40
FLOOR = Wall(shape=Plane(jnp.zeros(3, F64), jnp.asarray([0.0, 0.0, 1.0], F64)), motion=RigidMotion.fixed(F64),
             material=MATS.index("steel"), name="floor")


def _cube(speed, height):
    """One randomly oriented cube whose lowest sphere is ``height`` above the floor, moving down at ``speed``."""
    mix = factory.mixture(MATS, 995.8e-6, 0.0, ((-0.01, -0.01, 0.0), (0.01, 0.01, 0.02)), plan=5,
                          velocity=(0.0, 0.0, -speed), dtype=F64)
    p = mix.particles
    lift = height - float(jnp.min(p.pos[:, 2] - p.radius))
    mix = dataclasses.replace(mix, particles=replace(p, pos=p.pos.at[:, 2].add(lift)))
    return mix, *mixture.build(mix, MATS, 1e-5, walls=(FLOOR,), domain=((-0.1, -0.1, -0.01), (0.1, 0.1, 0.1)))


def _cube_obs(system, s):
    p, bs = s.particles, mixture.bonds_state(system, s)
    return {"mass": jnp.sum(jnp.where(p.active, p.mass, 0.0)), "n_broken": bs.n_broken,
            "fn_max": bs.fn_max, "zmin": jnp.min(p.pos[:, 2] - p.radius)}


@jax.jit
def _cube_roll(system, state):
    return rollout(system, state, CUBE_STEPS, segment=CUBE_SEGMENT, checkpoint=False,
                   observe=lambda s: _cube_obs(system, s),
                   step_fn=mixture.mixture_step)


def _fragments(system, state):
    bp, bs = mixture.bonds_params(system), mixture.bonds_state(system, state)
    ok = np.asarray(bs.intact)
    i, j = np.asarray(bp.i)[ok], np.asarray(bp.j)[ok]
    n = state.particles.capacity
    g = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    return connected_components(g, directed=False)[0]


def test_flesh_cube_rests_intact_and_fragments_when_dropped_hard():
    # resting: released 0.2 mm above the steel floor, it settles with every bond intact
    mix, system, state = _cube(0.0, 2e-4)
    out, obs = _cube_roll(system, state)
    assert int(mixture.bonds_state(system, out).n_broken) == 0
    assert float(jnp.max(out.particles.pos[:, 2] - out.particles.radius)) < 0.012  # it stayed on the floor
    np.testing.assert_allclose(np.asarray(obs["mass"]), mix.piece_mass.sum(), rtol=1e-12)
    sig, tau = bonds.bond_stresses(mixture.bonds_params(system), mixture.bonds_state(system, out))
    assert float(jnp.max(jnp.maximum(sig, tau))) < 0.05 * bodies.FLESH_STRENGTH
    assert _fragments(system, out) == 1
    # dropped at 8 m/s (a 3.3 m fall) onto steel it breaks into pieces; the mass stays the same
    mix, system, state = _cube(8.0, 1e-3)
    out, obs = _cube_roll(system, state)
    assert int(mixture.bonds_state(system, out).n_broken) > 0
    assert _fragments(system, out) >= 2
    np.testing.assert_allclose(np.asarray(obs["mass"]), mix.piece_mass.sum(), rtol=1e-12)
    cnt = np.asarray(mixture.intact_bond_count(system, out))
    assert cnt.min() < 3  # some sphere lost a bond (each starts with 3)


# ---------------------------------------------------------------- the factory

def _pair_overlaps(pos, radius, body):
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    ov = (radius[:, None] + radius[None, :] - d) / np.minimum(radius[:, None], radius[None, :])
    same = (body[:, None] == body[None, :]) & (body[:, None] >= 0)
    np.fill_diagonal(ov, -np.inf)
    return np.where(same, -np.inf, ov)


def test_factory_masses_overlaps_and_reproducibility():
    region = ((-0.06, -0.06, 0.0), (0.06, 0.06, 0.2))
    mix = factory.mixture(MATS, 0.25, 0.2, region, plan=11, dtype=F64)
    m_seed, m_cube = bodies.seed_template().mass, 995.8e-6
    assert abs(mix.seed_mass - 0.05) <= m_seed and abs(mix.flesh_mass - 0.20) <= m_cube
    p = mix.particles
    act = np.asarray(p.active)
    assert act.all()
    mat = np.asarray(p.material)
    total = float(np.sum(np.asarray(p.mass)))
    assert total == pytest.approx(mix.seed_mass + mix.flesh_mass, rel=1e-12)
    assert float(np.sum(np.asarray(p.mass)[mat == MATS.index("seed")])) == pytest.approx(mix.seed_mass, rel=1e-12)
    # seeds are clumps (body >= 0, material 'seed'), flesh spheres are free (body -1) and bonded
    body = np.asarray(p.body)
    assert np.all((body >= 0) == (mat == MATS.index("seed")))
    assert len(np.unique(body[body >= 0])) == mix.n_seeds
    # no overlap between spheres of different bodies (nor inside a cube) above 1 % of a radius
    ov = _pair_overlaps(np.asarray(p.pos), np.asarray(p.radius), body)
    assert ov.max() < 0.01
    # all inside the region
    lo, hi = (np.asarray(v) for v in region)
    pos, r = np.asarray(p.pos), np.asarray(p.radius)[:, None]
    assert np.all(pos - r >= lo - 1e-12) and np.all(pos + r <= hi + 1e-12)
    # reproducible from the plan, different for another
    again = factory.mixture(MATS, 0.25, 0.2, region, plan=11, dtype=F64)
    other = factory.mixture(MATS, 0.25, 0.2, region, plan=12, dtype=F64)
    np.testing.assert_array_equal(np.asarray(again.particles.pos), pos)
    assert not np.allclose(np.asarray(other.particles.pos[:50]), pos[:50])
    # the paper's 10 kg mixture, planned at a rate: 2 kg seeds + 8 kg flesh within one body each
    big = factory.mixture(MATS, 10.0, 0.2, ((-0.1, -0.1, 0.3), (0.1, 0.1, 0.35)), rate=20.0, plan=0)
    assert abs(big.seed_mass - 2.0) <= m_seed and abs(big.flesh_mass - 8.0) <= m_cube
    assert big.n_seeds == round(2.0 / m_seed) and big.n_flesh == round(8.0 / m_cube)


def test_factory_rejects_bad_input():
    region = ((0, 0, 0), (0.05, 0.05, 0.05))
    with pytest.raises(ConfigError, match="seed_fraction"):
        factory.mixture(MATS, 1.0, 1.5, region)
    with pytest.raises(ConfigError, match="total_mass"):
        factory.mixture(MATS, -1.0, 0.2, region)
    with pytest.raises(ConfigError, match="rate"):
        factory.mixture(MATS, 0.01, 0.2, region, rate=0.0)
    with pytest.raises(ConfigError, match="region: holds 8 cells"):
        factory.mixture(MATS, 0.1, 0.2, region)
    with pytest.raises(ConfigError, match="region: need lo < hi"):
        factory.mixture(MATS, 0.01, 0.2, ((0, 0, 0), (0.05, -0.05, 0.05)))
    with pytest.raises(ConfigError, match="clearance: must be >= 0 m"):
        factory.mixture(MATS, 0.01, 0.2, region, rate=1.0, clearance=-1e-3)


def test_insert_waits_for_a_clear_cell():
    mix = factory.mixture(MATS, 0.01, 0.5, ((0, 0, 0), (0.04, 0.02, 0.02)), rate=1.0, plan=2, dtype=F64)
    ip, ist = mix.insert, mix.insert_state
    p = mix.particles
    assert not bool(jnp.any(p.active))
    # the first two bodies are due at t = 0 and t = m0 / rate; at t = 0 only the first goes in
    p1, ist1, _, new = factory.insert(ip, ist, p, 0.0, mix.clumps, mix.clump_state)
    assert int(ist1.next) == 1 and np.array_equal(np.asarray(new), mix.piece == 0)
    assert float(ist1.mass) == pytest.approx(mix.piece_mass[0])
    # body 2 shares body 0's cell (2 cells, round robin): still blocked while body 0 sits there
    t2 = float(ip.due[2]) + 1e-9
    p2, ist2, _, _ = factory.insert(ip, ist1, p1, t2, mix.clumps, mix.clump_state)
    assert int(ist2.next) == 2
    # once body 0 has moved away, body 2 goes in; its spheres carry the feed velocity
    away = replace(p2, pos=jnp.where(jnp.asarray(mix.piece == 0)[:, None], p2.pos + 0.1, p2.pos))
    p3, ist3, cs3, new3 = factory.insert(ip, ist2, away, t2, mix.clumps, mix.clump_state)
    assert int(ist3.next) == 3 and bool(jnp.all(p3.active[jnp.asarray(mix.piece == 2)]))
    if mix.piece_kind[2] == factory.SEED:
        assert bool(jnp.any(cs3.active))


@pytest.mark.slow  # 107 s; tests/test_device_feed.py checks the device feed
def test_feeding_at_a_mass_rate():
    rate = 0.05  # kg/s
    mix = factory.mixture(MATS, 0.004, 0.2, ((-0.02, -0.02, 0.10), (0.02, 0.02, 0.12)), rate=rate, plan=4,
                          velocity=(0.0, 0.0, -1.0), dtype=F64)
    system, state = mixture.build(mix, MATS, 1e-5, walls=(FLOOR,), domain=((-0.1, -0.1, -0.01), (0.1, 0.1, 0.14)))
    rec = []
    out, _ = jaxdem.run(system, state, 10000, segment=100, hooks=jaxdem.Hooks(mixture.mixture_step),
                        callback=lambda s, _: rec.append((float(mixture.factory_state(system, s).mass), float(s.time))))
    mass, time = np.asarray(rec).T
    big = max(mix.piece_mass)
    target = np.minimum(rate * time, mix.piece_mass.sum())
    # the inserted mass follows the rate within one body (the first body goes in at t = 0)
    assert np.all(mass <= target + big + 1e-12) and np.all(mass >= target - big - 1e-12)
    assert mass[-1] == pytest.approx(mix.piece_mass.sum(), rel=1e-12)
    assert int(mixture.factory_state(system, out).next) == mix.n_pieces
    p = out.particles
    assert bool(jnp.all(p.active[: int(np.sum(mix.piece >= 0))]))
    assert int(out.error) == 0


# ---------------------------------------------------------------- the factory's output is pinned

FINGERPRINTS = pathlib.Path(__file__).parent / "data" / "factory_fingerprints.json"
#: Tolerance of a float array's projections, relative to its norm |a|_2: float64 arrays differ
#: between CPUs in the last bits (numpy's SIMD trigonometry, LAPACK kernels: ~1e-16 |a|_2 here),
#: float32 arrays by one rounding of those; one value moved by 1e-6 of itself, or a reordered or
#: changed random draw, moves them by far more.
FINGERPRINT_RTOL = {"float64": 1e-10, "float32": 1e-6}


def _fingerprint(mix) -> list:
    """One entry per array the factory returns: dtype, shape and, for integers and booleans, the
    sha256 of the bytes (bit for bit); for floats three projections (sum a, w1 . a, w2 . a) with
    fixed weights from numpy's PCG64 (platform-independent) and the scale |a|_2."""
    parts = (mix.particles, mix.bonds, mix.bond_state, mix.clumps, mix.clump_state, mix.insert, mix.insert_state)
    out = []
    for leaf in jax.tree_util.tree_leaves(parts) + [mix.piece, mix.piece_kind, mix.piece_mass, mix.cell,
                                                     np.asarray([mix.n_cells, mix.exclusion_width])]:
        a = np.ascontiguousarray(np.asarray(leaf))
        entry = {"dtype": str(a.dtype), "shape": list(a.shape)}
        if np.issubdtype(a.dtype, np.floating):
            x = a.astype(np.float64).ravel()
            w = np.random.default_rng(1).uniform(-1.0, 1.0, (2, x.size))
            entry["projections"] = [float(x.sum()), float(w[0] @ x), float(w[1] @ x)]
            entry["scale"] = float(np.sqrt(x @ x))
        else:
            entry["sha256"] = hashlib.sha256(a.tobytes()).hexdigest()[:16]
        out.append(entry)
    return out


def _assert_same_fingerprint(got: list, ref: list):
    assert len(got) == len(ref), "the factory returns a different number of arrays"
    for k, (g, r) in enumerate(zip(got, ref)):
        assert (g["dtype"], g["shape"]) == (r["dtype"], r["shape"]), f"array {k}"
        if "sha256" in r:
            assert g["sha256"] == r["sha256"], f"array {k} ({r['dtype']} {r['shape']}) changed"
        else:
            tol = FINGERPRINT_RTOL[r["dtype"]] * r["scale"]
            err = float(np.abs(np.subtract(g["projections"], r["projections"])).max())
            assert err <= tol, f"array {k} ({r['dtype']} {r['shape']}): projections differ by {err:.3g} > {tol:.3g}"


def _recorded_seed():
    """The seed template the digests were recorded with: the ring on the ellipse (L/2 - r, W/2 - r)
    itself, 11.49 mm wide (the template now widens the ring to the measured 11.75 mm)."""
    t = bodies.seed_template()
    r = bodies.SEED_THICKNESS / 2
    ai, bi = bodies.SEED_LENGTH / 2 - r, bodies.SEED_WIDTH / 2 - r
    xy = np.concatenate([bodies._ellipse_ring(ai, bi, 10), np.stack([np.linspace(-0.5 * ai, 0.5 * ai, 3),
                                                                      np.zeros(3)], 1)])
    return dataclasses.replace(t, offsets=np.column_stack([xy, np.zeros(len(xy))]))


PINNED_CASES = {
    "at_once": dict(total_mass=0.25, seed_fraction=0.2, region=((-0.06, -0.06, 0.0), (0.06, 0.06, 0.2)), dtype=F64),
    "aligned_spare": dict(total_mass=0.05, seed_fraction=0.5, region=((-0.05, -0.05, 0.0), (0.05, 0.05, 0.1)),
                          orientation="aligned", extra_capacity=7, dtype=F64),
    "rate_rigid": dict(total_mass=0.1, seed_fraction=0.2, region=((-0.03, -0.03, 0.1), (0.03, 0.03, 0.12)),
                       rate=5.0, velocity=(0.0, 0.0, -1.0), flesh_rigid=True, dtype=F64),
    "rate_f32": dict(total_mass=0.08, seed_fraction=0.3, region=((-0.03, -0.03, 0.1), (0.03, 0.03, 0.12)),
                     rate=2.0, velocity=(0.5, 0.0, -1.0), extra_capacity=3, dtype=jnp.float32),
}
# Recorded from the factory (2026-12-17) once the principal frame was made canonical. Earlier pins
# were hashes of rounded values, which another CPU's last bits crossed at a rounding boundary.
# Regenerate with ``python tests/test_bodies_factory.py --record`` only when the plan is meant to
# change.
PINNED = sorted((case, plan) for case in PINNED_CASES for plan in (0, 7))


def _recorded():
    return json.loads(FINGERPRINTS.read_text())


@pytest.mark.parametrize("case,plan", PINNED)
def test_factory_output_matches_the_recorded_plan(case, plan):
    mix = factory.mixture(MATS, **PINNED_CASES[case], plan=plan, seed_body=_recorded_seed())
    _assert_same_fingerprint(_fingerprint(mix), _recorded()[f"{case}/{plan}"])


def test_fingerprint_catches_a_changed_draw():
    """The comparison can fail: another plan, or one coordinate moved by 1e-6 of itself, is caught."""
    ref = _recorded()["rate_rigid/0"]
    other = factory.mixture(MATS, **PINNED_CASES["rate_rigid"], plan=1, seed_body=_recorded_seed())
    with pytest.raises(AssertionError):
        _assert_same_fingerprint(_fingerprint(other), ref)
    mix = factory.mixture(MATS, **PINNED_CASES["at_once"], plan=0, seed_body=_recorded_seed())
    pos = np.asarray(mix.particles.pos).copy()
    # last-bit noise on every coordinate (what another CPU gives) passes ...
    noisy = pos * (1.0 + 4e-16 * np.random.default_rng(2).uniform(-1.0, 1.0, pos.shape))
    _assert_same_fingerprint(_fingerprint(dataclasses.replace(
        mix, particles=replace(mix.particles, pos=jnp.asarray(noisy)))), _recorded()["at_once/0"])
    # ... one coordinate moved by 1e-6 of itself does not
    pos[5, 0] *= 1.0 + 1e-6
    moved = dataclasses.replace(mix, particles=replace(mix.particles, pos=jnp.asarray(pos)))
    with pytest.raises(AssertionError, match="projections differ"):
        _assert_same_fingerprint(_fingerprint(moved), _recorded()["at_once/0"])


def test_former_seed_keyword_is_gone():
    """The random plan is ``plan=``; ``seed`` (the melon seed elsewhere) is not a keyword."""
    with pytest.raises(TypeError, match="seed"):
        factory.mixture(MATS, **PINNED_CASES["rate_f32"], seed=7, seed_body=_recorded_seed())


if __name__ == "__main__" and "--record" in sys.argv:
    FINGERPRINTS.write_text(json.dumps({f"{case}/{plan}": _fingerprint(factory.mixture(
        MATS, **PINNED_CASES[case], plan=plan, seed_body=_recorded_seed())) for case, plan in PINNED}, indent=1) + "\n")
