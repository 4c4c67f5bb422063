"""Sieving through the screen holes: what fits passes once, what does not (too large, bonded,
a seed) stays; passed mass is counted once."""
import jax

jax.config.update("jax_enable_x64", True)

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem.bonds import make_bonds
from jaxdem.device.geometry import Dimensions, screen_shape
from jaxdem.device.separator import REDUCED, build_custom, device_state
from jaxdem.engine import run
from jaxdem.geometry import Plane, RigidMotion, Wall

F64 = jnp.float64
DIMS = REDUCED.dims
CFG = dataclasses.replace(REDUCED, name="sieve-test")


def hole_centre(dims: Dimensions, row: int, theta: float):
    """(x, theta) of the hole of ``row`` nearest to angle ``theta``."""
    p, px, rs = dims.circumferential_pitch, dims.row_pitch, dims.screen_radius
    off = 0.5 * p if row % 2 else 0.0
    k = round((rs * theta - off) / p)
    return (row + 0.5) * px, (off + k * p) / rs


def at_screen(x, theta, r, inset=2e-4):
    """Centre of a sphere of radius r just inside the screen at (x, theta)."""
    rho = DIMS.screen_radius - r - inset
    return np.array([x, rho * math.cos(theta), rho * math.sin(theta)])


def outward(theta, speed=0.3):
    return speed * np.array([0.0, math.cos(theta), math.sin(theta)])


def static_walls(mats):
    steel = mats.index("steel")
    fixed = RigidMotion.fixed(F64)
    return (Wall(screen_shape(DIMS, F64), fixed, steel, "screen"),
            Wall(Plane(jnp.zeros(3, F64), jnp.array([1.0, 0, 0], F64)), fixed, steel, "inlet_wall"))


def make(pos, radius, material, vel, bonds=None):
    mats = jaxdem.paper_materials(dtype=F64)
    parts = jaxdem.make_particles(np.array(pos), np.array(radius), material, mats, vel=np.array(vel), dtype=F64)
    return build_custom(CFG, parts, mats, walls=static_walls(mats), bonds=bonds, dt=2e-5), mats


def test_hole_pattern_and_open_area():
    """Hole centres have offset 0; the fraction of random screen points over a hole equals the
    analytic open area pi d^2 / (4 p p_x) (Monte Carlo, 4 sigma)."""
    x, th = hole_centre(DIMS, 3, -1.2)
    pt = jnp.array(at_screen(x, th, 0.0, 0.0))
    assert float(DIMS.hole_offset(pt)) < 1e-9
    rng = np.random.default_rng(1)
    n = 40000
    xs = rng.uniform(0.0, DIMS.length, n)
    ths = rng.uniform(-math.pi, math.pi, n)
    pts = np.column_stack([xs, DIMS.screen_radius * np.cos(ths), DIMS.screen_radius * np.sin(ths)])
    off = np.asarray(jax.vmap(DIMS.hole_offset)(jnp.asarray(pts)))
    frac = np.mean(off < 0.5 * DIMS.hole_diameter)
    phi = DIMS.open_area
    assert abs(phi - math.pi * 0.006 ** 2 / 4 / (DIMS.circumferential_pitch * DIMS.row_pitch)) < 1e-12
    assert abs(frac - phi) < 4 * math.sqrt(phi * (1 - phi) / n)
    # the largest offset on a triangular lattice is the circumradius p / sqrt(3)
    assert abs(off.max() - DIMS.circumferential_pitch / math.sqrt(3)) < 2e-4


def test_what_fits_passes_once_what_does_not_stays():
    """One run: a small free flesh sphere over a hole passes (once); a flesh sphere larger than
    the hole, a seed-material sphere, a bonded pair with one sphere over a hole and a free sphere
    between holes stay; the same pair without its bond passes (the bond alone kept it in)."""
    th0 = -math.pi / 2
    dth = 4.2e-3 / DIMS.screen_radius
    x1, t1 = hole_centre(DIMS, 1, th0)            # small free flesh sphere over a hole -> passes
    x2, t2 = hole_centre(DIMS, 3, th0)            # large flesh sphere over a hole -> stays
    x3, t3 = hole_centre(DIMS, 5, th0)            # seed-material sphere over a hole -> stays
    xb, tb = hole_centre(DIMS, 7, th0)            # bonded flesh pair, one sphere over a hole -> stays
    xm = 8.5 * DIMS.row_pitch + DIMS.row_pitch / 3.0   # free sphere at the centre of a hole triangle
    _, tm = hole_centre(DIMS, 8, th0)
    tm += 0.5 * DIMS.circumferential_pitch / DIMS.screen_radius
    xu, tu = hole_centre(DIMS, 7, th0 + 0.3)     # unbonded pair, one sphere over a hole -> that one passes
    r_small, r_big = 2.0e-3, 3.3e-3
    pos = [at_screen(x1, t1, r_small), at_screen(x2, t2, r_big), at_screen(x3, t3, 1.78e-3),
           at_screen(xb, tb, r_small), at_screen(xb, tb + dth, r_small), at_screen(xm, tm, r_small),
           at_screen(xu, tu, r_small), at_screen(xu, tu + dth, r_small)]
    rad = [r_small, r_big, 1.78e-3, r_small, r_small, r_small, r_small, r_small]
    mat = ["flesh", "flesh", "seed", "flesh", "flesh", "flesh", "flesh", "flesh"]
    vel = [outward(t) for t in (t1, t2, t3, tb, tb + dth, tm, tu, tu + dth)]
    offs = np.asarray(jax.vmap(DIMS.hole_offset)(jnp.asarray(np.array(pos))))
    assert offs[5] > 0.0045 and offs[[0, 1, 2, 3, 6]].max() < 1e-4
    assert max(p[0] for p in pos) < DIMS.length - 0.005
    bonds = make_bonds([3], [4], [2e-3], [1.8e9], [6e8], [np.inf], [np.inf], 8, dtype=F64)
    sep, mats = make(pos, rad, mat, vel, bonds=bonds)
    st, series = run(sep.system, sep.state, sep.steps(300 * 2e-5, 100), 100, sep.hooks)
    ds = device_state(sep.system, st)
    act = np.asarray(st.particles.active)
    ext = np.asarray(ds.exit)
    assert act[[1, 2, 3, 4, 5]].all() and not act[0] and not act[6]
    assert ext[0] == 1 and ext[6] == 1
    mass = np.asarray(st.particles.mass)
    gone = ~act
    assert np.asarray(ds.juice_n).tolist() == [0, int(gone.sum())]
    assert float(ds.juice_m[1]) == pytest.approx(mass[gone].sum(), rel=1e-12)
    # counted once: the juice count only ever steps up by the spheres that left, never twice
    assert series["juice_n"][:, 1].max() == gone.sum() and (np.diff(series["juice_n"][:, 1]) >= 0).all()
    # the spheres that stayed did press on the screen (so the rule, not distance, kept them in)
    assert (np.asarray(ds.peak_force)[[1, 2, 3, 4, 5]] > 0.0).all()
