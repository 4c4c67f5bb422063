"""Angle of repose by the cylinder-lifting test (seed paper, section 2.3.2), for seeds, flesh and
the seed-flesh mixture, with the paper's contact parameters (Tables 3 and 4).

Test (``run_repose``): a steel tube of radius R stands on a steel floor; the bodies, randomly
oriented, are poured into it through an inlet above the expected fill (factory feeding as fast
as the inlet cells clear; bodies placed at once would need a column several times taller, and
aligned flat seeds would stack like coins and stand as a column), and settle; the tube is then
lifted at a constant speed until its lower edge is one body above the material, and the heap
settles.

Heap angle (``heap_angle``, the fitting method): the heap is cut into ``sectors`` azimuthal
sectors about the tube axis; in each sector the free surface is the upper envelope of the
spheres, the largest z + r of the spheres in radial bins of ``bin_width`` (default: two mean
sphere diameters). A straight line z = a - r tan(theta) is fitted by least squares to the
envelope points on the outer flank (beyond the summit) whose height lies between 20 % and 80 %
of the heap height, which leaves out the rounded summit and the loose foot. The angle is the
mean of the sectors' theta; the spread is their standard deviation. Where no sector has a flank
to fit (the column stood after lifting) the angle and spread are None, with the reason in
``no_angle``.

Flesh cubes are rigid clumps by default (``flesh_rigid=False`` keeps the bonds): in a heap no
bond comes near its strength (the run reports the broken bonds when bonded), and rigid cubes
lift the bonds' ~1e-5 s time-step limit to the contacts' Rayleigh limit.

The measured angles are the packaged jaxdem/data/angle_of_repose.csv. The command line is
``python -m experiments.angle_of_repose``.
"""
from __future__ import annotations

import csv
import time
from importlib import resources

import jax.numpy as jnp
import numpy as np

from . import bodies, factory, mixture
from . import bonds as bonds_mod
from .engine import Hooks, max_time_step, run
from .errors import ConfigError, SimulationError
from .geometry import CylinderInside, Intersection, Plane, RigidMotion, Wall
from .materials import paper_materials
from .pytree import replace

MEASURED_KEYS = {"seed": "melon_seed", "flesh": "melon_flesh", "mixture": "seed_flesh_mixture"}


def measured_angles() -> dict:
    """The paper's measured angles of repose (deg) keyed 'seed', 'flesh', 'mixture'."""
    with resources.files("jaxdem.data").joinpath("angle_of_repose.csv").open() as f:
        rows = {r["material"]: float(r["measured_angle_of_repose_deg"]) for r in csv.DictReader(f)}
    return {k: rows[v] for k, v in MEASURED_KEYS.items()}


# ---------------------------------------------------------------- the measurement

def heap_angle(pos, radius, centre=(0.0, 0.0), floor_z: float = 0.0, sectors: int = 8, bin_width=None,
               band=(0.2, 0.8)) -> dict:
    """Heap angle from sphere centres ``pos`` (n, 3) and radii (n,) (method: module docstring).

    Returns {'angle_deg', 'spread_deg' (None, with 'no_angle' saying why, when no sector fits),
    'sectors_deg' (None where a sector has < 3 points in the band), 'height', 'foot_radius'} (m).
    """
    pos = np.asarray(pos, float)
    radius = np.asarray(radius, float)
    dx, dy = pos[:, 0] - centre[0], pos[:, 1] - centre[1]
    r = np.hypot(dx, dy)
    phi = np.mod(np.arctan2(dy, dx), 2 * np.pi)
    top = pos[:, 2] + radius - floor_z
    w = 4.0 * radius.mean() if bin_width is None else float(bin_width)
    angles = []
    heights = []
    feet = []
    for s in range(sectors):
        sel = (phi >= 2 * np.pi * s / sectors) & (phi < 2 * np.pi * (s + 1) / sectors)
        if sel.sum() < 3:
            angles.append(np.nan)
            continue
        b = np.floor(r[sel] / w).astype(int)
        nb = b.max() + 1
        env = np.full(nb, -np.inf)
        np.maximum.at(env, b, top[sel])
        rc = (np.arange(nb) + 0.5) * w
        ok = np.isfinite(env)
        rc, env = rc[ok], env[ok]
        h = env.max()
        summit = rc[np.argmax(env)]
        flank = (rc >= summit) & (env >= band[0] * h) & (env <= band[1] * h)
        heights.append(h)
        feet.append(rc[env > 0.05 * h].max())
        if flank.sum() < 3:
            angles.append(np.nan)
            continue
        slope = np.polyfit(rc[flank], env[flank], 1)[0]
        angles.append(float(np.degrees(np.arctan(-slope))))
    a = np.asarray(angles)
    good = np.isfinite(a)
    out = {"angle_deg": float(np.mean(a[good])) if good.any() else None,
           "spread_deg": float(np.std(a[good])) if good.any() else None,
           "sectors_deg": [None if not np.isfinite(v) else round(float(v), 3) for v in a],
           "height": float(np.max(heights)) if heights else 0.0,
           "foot_radius": float(np.max(feet)) if feet else 0.0}
    if not good.any():
        out["no_angle"] = "no sector has 3 envelope points on a flank: no heap formed (the column stands)"
    return out


# ---------------------------------------------------------------- the test

def _tube(radius, edge_z, speed, t0, mat, dtype):
    """A tube of ``radius`` whose lower edge is at ``edge_z`` at time ``t0`` and rises at ``speed``."""
    motion = RigidMotion(origin=jnp.zeros(3, dtype), axis=jnp.asarray([0.0, 0.0, 1.0], dtype),
                         omega=jnp.zeros((), dtype), velocity=jnp.asarray([0.0, 0.0, speed], dtype))
    shape = Intersection(shapes=(
        CylinderInside(point=jnp.zeros(3, dtype), axis=jnp.asarray([0.0, 0.0, 1.0], dtype),
                       radius=jnp.asarray(radius, dtype)),
        Plane(point=jnp.asarray([0.0, 0.0, edge_z - speed * t0], dtype), normal=jnp.asarray([0.0, 0.0, -1.0], dtype))))
    return Wall(shape=shape, motion=motion, material=mat, name="tube")


def run_repose(material: str = "seed", bodies_count: int = 150, cylinder_radius: float = 0.03,
               lift_speed: float = 0.1, plan: int = 0, rolling_friction: float | None = None,
               flesh_rigid: bool = True, materials=None, dtype=jnp.float32, max_settle: float = 1.5,
               settle_speed: float = 5e-3, segment: int = 500, surface_energy_scale: float = 1.0,
               fill_packing: float = 0.5, verbose: bool = False) -> dict:
    """One cylinder-lifting test with the mixture ``plan`` (the factory's random seed); returns the
    heap angle dict plus the run's settings.

    ``rolling_friction`` overrides the rolling friction of every particle-particle pair and
    ``surface_energy_scale`` scales their JKR surface energies (sensitivity knobs). The poured
    fill and the final heap settle until the largest sphere speed
    is below ``settle_speed`` (m/s) or ``max_settle`` seconds have passed since the last body
    went in. ``fill_packing`` is the bulk packing fraction the inlet height is planned with (a
    looser fill, e.g. at high rolling friction, needs a lower value or it reaches the inlet).
    """
    if material not in MEASURED_KEYS:
        raise ConfigError(f"material: one of {list(MEASURED_KEYS)}, got {material!r}")
    checks = (("bodies_count", bodies_count, bodies_count >= 1, ">= 1"),
              ("cylinder_radius", cylinder_radius, cylinder_radius > 2e-2, "> 0.02 m (two seed lengths across)"),
              ("lift_speed", lift_speed, lift_speed > 0, "> 0 m/s"),
              ("fill_packing", fill_packing, 0 < fill_packing < 1, "in (0, 1)"),
              ("settle_speed", settle_speed, settle_speed > 0, "> 0 m/s"),
              ("max_settle", max_settle, max_settle > 0, "> 0 s"),
              ("surface_energy_scale", surface_energy_scale, surface_energy_scale >= 0, ">= 0"))
    for name, value, ok, allowed in checks:
        if not ok:
            raise ConfigError(f"{name}: must be {allowed}, got {value}")
    t_start = time.time()
    mats = materials if materials is not None else paper_materials(dtype=dtype)
    if rolling_friction is not None:
        for a, b in (("seed", "seed"), ("flesh", "flesh"), ("seed", "flesh")):
            mats = mats.with_pair(a, b, rolling_friction=rolling_friction)
    if surface_energy_scale != 1.0:
        mats = replace(mats, surface_energy=mats.surface_energy * surface_energy_scale)
    m_seed = bodies.seed_template().mass
    m_cube = bodies.FLESH_DENSITY * bodies.FLESH_EDGE ** 3
    frac = {"seed": 1.0, "flesh": 0.0, "mixture": 0.2}[material]
    total = bodies_count / (frac / m_seed + (1.0 - frac) / m_cube)
    side = np.sqrt(2.0) * (cylinder_radius - 1e-3)
    # Pour: feed the bodies through an inlet inside the tube, above the expected fill (bulk
    # packing ~0.5), as fast as the inlet cells clear; the column never gets tall.
    bulk = total / (fill_packing * (frac * bodies.SEED_DENSITY + (1 - frac) * bodies.FLESH_DENSITY))
    z_in = 1.3 * bulk / (np.pi * cylinder_radius ** 2) + 0.01
    cell_h = 2 * 9.1e-3 + 1e-3
    region = ((-side / 2, -side / 2, z_in), (side / 2, side / 2, z_in + cell_h))
    mix = factory.mixture(mats, total, frac, region, rate=10.0, velocity=(0.0, 0.0, -0.5), plan=plan,
                          flesh_rigid=flesh_rigid, dtype=dtype)
    top = z_in + cell_h
    steel = mats.index("steel")
    outer = 3.0 * cylinder_radius
    floor = Wall(shape=Plane(jnp.zeros(3, dtype), jnp.asarray([0.0, 0.0, 1.0], dtype)),
                 motion=RigidMotion.fixed(dtype), material=steel, name="floor")
    rim = Wall(shape=CylinderInside(point=jnp.zeros(3, dtype), axis=jnp.asarray([0.0, 0.0, 1.0], dtype),
                                    radius=jnp.asarray(outer, dtype)), motion=RigidMotion.fixed(dtype),
               material=steel, name="rim")
    tube = _tube(cylinder_radius, 0.0, 0.0, 0.0, steel, dtype)
    p0 = replace(mix.particles, active=jnp.ones_like(mix.particles.active))
    dt = 0.9 * max_time_step(p0, mats)
    if mix.bonds.count:
        dt = min(dt, 0.9 * bonds_mod.critical_time_step(mix.bonds, p0))
    domain = ((-outer - 0.01, -outer - 0.01, -0.01), (outer + 0.01, outer + 0.01, top + 0.02))
    # A heap packs more neighbours than the loose stream: size the list once (no reallocations).
    system, state = mixture.build(mix, mats, dt, walls=(floor, tube, rim), domain=domain, skin=2e-3,
                                  neighbour_extra=24)
    step = mixture.mixture_step

    def vmax(s):
        p = s.particles
        return float(np.max(np.where(np.asarray(p.active), np.linalg.norm(np.asarray(p.vel), axis=1), 0.0)))

    # the factory feeds as fast as the inlet clears: ~130-180 bodies/s observed; 2x margin
    t_pour_max = mix.n_pieces / 65.0 + 1.0

    def settle(system, state, t_min):
        t_end = None  # max_settle counts from the moment every body is in
        while True:
            state, _ = run(system, state, segment, segment, Hooks(step))
            v = vmax(state)
            fed = int(mixture.factory_state(system, state).next)
            if verbose:
                print(f"  t={float(state.time):.3f} s  v_max={v:.4f} m/s  bodies in: {fed}", flush=True)
            if fed < mix.n_pieces:
                if float(state.time) > t_pour_max:
                    raise SimulationError(
                        f"pour: only {fed} of {mix.n_pieces} bodies inserted by t = {float(state.time):.2f} s "
                        f"(limit {t_pour_max:.2f} s): the fill reaches the inlet; use a taller tube or fewer bodies")
                continue
            t_end = float(state.time) + max_settle if t_end is None else t_end
            if (float(state.time) >= t_min and v < settle_speed) or float(state.time) >= t_end:
                return state

    state = settle(system, state, 0.1)
    p = state.particles
    fill = float(np.max(np.where(np.asarray(p.active), np.asarray(p.pos[:, 2] + p.radius), 0.0)))
    t0 = float(state.time)
    lift_to = fill + 0.02
    system = replace(system, walls=(floor, _tube(cylinder_radius, 0.0, lift_speed, t0, steel, dtype), rim))
    n_lift = int(np.ceil(lift_to / lift_speed / dt / segment)) * segment
    state, _ = run(system, state, n_lift, segment, Hooks(step))
    state = settle(system, state, float(state.time) + 0.1)
    p = state.particles
    act = np.asarray(p.active)
    res = heap_angle(np.asarray(p.pos)[act], np.asarray(p.radius)[act])
    res.update({"material": material, "measured_deg": measured_angles()[material], "n_bodies": mix.n_pieces,
                "n_seeds": mix.n_seeds, "n_flesh": mix.n_flesh, "n_spheres": int(act.sum()),
                "mass_kg": float(mix.seed_mass + mix.flesh_mass), "cylinder_radius_m": cylinder_radius,
                "fill_height_m": fill, "lift_speed_m_s": lift_speed, "dt_s": dt, "sim_time_s": float(state.time),
                "wall_time_s": round(time.time() - t_start, 1), "flesh_rigid": flesh_rigid, "plan": plan,
                "rolling_friction_override": rolling_friction, "surface_energy_scale": surface_energy_scale})
    bs = mixture.bonds_state(system, state)
    if not flesh_rigid and bs is not None:
        res["n_broken_bonds"] = int(bs.n_broken)
    return res
