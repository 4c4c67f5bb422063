"""Materials and the pair table of contact coefficients.

Per material: Young's modulus E, Poisson's ratio nu, density rho and shear modulus G (given,
or derived as E / (2 (1 + nu))). Per pair of materials: coefficient of restitution e, static
friction mu_s, rolling friction mu_r and JKR surface energy gamma (J/m^2, EDEM convention: the
surface energy of one surface, so the work of adhesion is 2 gamma).

Effective properties follow EDEM / LIGGGHTS (Hertz–Mindlin):
    1/E* = (1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j
    1/G* = 2 (2 - nu_i)(1 + nu_i)/E_i + 2 (2 - nu_j)(1 + nu_j)/E_j
    1/R* = 1/R_i + 1/R_j,   1/m* = 1/m_i + 1/m_j
A rigid body (a wall of infinite stiffness) is E = inf, which drops its term.

The paper's materials (seed paper, Tables 2-4) ship as package data: ``paper_materials()``.
"""
from __future__ import annotations

import csv
import math
from importlib import resources
from typing import Mapping

import jax.numpy as jnp
import numpy as np

from .errors import ConfigError
from .pytree import pytree_dataclass, static_field


@pytree_dataclass
class MaterialTable:
    """Per-material properties (shape (M,)) and per-pair coefficients (shape (M, M), symmetric)."""

    youngs: jnp.ndarray  # (M,) Pa
    poisson: jnp.ndarray  # (M,)
    density: jnp.ndarray  # (M,) kg/m^3
    shear: jnp.ndarray  # (M,) Pa
    restitution: jnp.ndarray  # (M, M)
    friction: jnp.ndarray  # (M, M) static (Coulomb) friction
    rolling_friction: jnp.ndarray  # (M, M)
    surface_energy: jnp.ndarray  # (M, M) JKR gamma, J/m^2 (surface energy, not work of adhesion)
    names: tuple = static_field(default=())

    def index(self, name: str) -> int:
        """Index of material ``name``; ConfigError naming the known materials otherwise."""
        if name not in self.names:
            raise ConfigError(f"material: unknown material {name!r}; known materials are {list(self.names)}")
        return self.names.index(name)

    @property
    def count(self) -> int:
        return len(self.names)

    def with_pair(self, a: str, b: str, **values: float) -> "MaterialTable":
        """A copy with pair coefficients of (a, b) replaced (keys: restitution, friction,
        rolling_friction, surface_energy)."""
        i, j = self.index(a), self.index(b)
        changes = {}
        for key, v in values.items():
            if key not in _PAIR_FIELDS:
                raise ConfigError(f"{key}: not a pair coefficient; allowed {_PAIR_FIELDS}")
            arr = getattr(self, key)
            arr = arr.at[i, j].set(v).at[j, i].set(v)
            changes[key] = arr
        import dataclasses
        return dataclasses.replace(self, **changes)


_PAIR_FIELDS = ("restitution", "friction", "rolling_friction", "surface_energy")
_PAIR_RANGES = {"restitution": (0.0, 1.0), "friction": (0.0, 10.0), "rolling_friction": (0.0, 10.0),
                "surface_energy": (0.0, 1e3)}


def make_material_table(materials: Mapping[str, Mapping[str, float]],
                        pairs: Mapping[tuple, Mapping[str, float]],
                        defaults: Mapping[str, float] | None = None,
                        dtype=jnp.float32) -> MaterialTable:
    """Build a table from ``materials[name] = {youngs, poisson, density[, shear]}`` and
    ``pairs[(a, b)] = {restitution, friction, rolling_friction, surface_energy}``.

    Missing pairs take ``defaults`` (restitution 0.5, friction 0.5, rolling 0, gamma 0 unless
    given). Values are validated: E > 0 (inf allowed for rigid), -1 < nu < 0.5, rho > 0,
    0 < e <= 1, mu >= 0, gamma >= 0; a bad value raises ConfigError naming material and field.
    """
    names = tuple(materials)
    if not names:
        raise ConfigError("materials: at least one material is required")
    m = len(names)
    E = np.zeros(m); nu = np.zeros(m); rho = np.zeros(m); G = np.zeros(m)
    for k, name in enumerate(names):
        p = materials[name]
        for key in ("youngs", "poisson", "density"):
            if key not in p:
                raise ConfigError(f"materials[{name!r}].{key}: missing")
        E[k], nu[k], rho[k] = float(p["youngs"]), float(p["poisson"]), float(p["density"])
        if not (E[k] > 0):
            raise ConfigError(f"materials[{name!r}].youngs: must be > 0 (inf for rigid), got {E[k]}")
        if not (-1.0 < nu[k] < 0.5):
            raise ConfigError(f"materials[{name!r}].poisson: must be in (-1, 0.5), got {nu[k]}")
        if not (rho[k] > 0 and math.isfinite(rho[k])):
            raise ConfigError(f"materials[{name!r}].density: must be finite and > 0, got {rho[k]}")
        G[k] = float(p["shear"]) if p.get("shear") is not None else E[k] / (2.0 * (1.0 + nu[k]))
        if not (G[k] > 0):
            raise ConfigError(f"materials[{name!r}].shear: must be > 0, got {G[k]}")
    d = {"restitution": 0.5, "friction": 0.5, "rolling_friction": 0.0, "surface_energy": 0.0}
    d.update(defaults or {})
    tables = {key: np.full((m, m), float(d[key])) for key in _PAIR_FIELDS}
    for (a, b), vals in pairs.items():
        for nm in (a, b):
            if nm not in names:
                raise ConfigError(f"pairs[({a!r}, {b!r})]: unknown material {nm!r}; known {list(names)}")
        i, j = names.index(a), names.index(b)
        for key, v in vals.items():
            if key not in _PAIR_FIELDS:
                raise ConfigError(f"pairs[({a!r}, {b!r})].{key}: unknown coefficient; allowed {_PAIR_FIELDS}")
            lo, hi = _PAIR_RANGES[key]
            v = float(v)
            ok = (lo < v <= hi) if key == "restitution" else (lo <= v <= hi)
            if not ok:
                raise ConfigError(f"pairs[({a!r}, {b!r})].{key}: must be in "
                                  f"{'(' if key == 'restitution' else '['}{lo}, {hi}], got {v}")
            tables[key][i, j] = tables[key][j, i] = v
    return MaterialTable(youngs=jnp.asarray(E, dtype), poisson=jnp.asarray(nu, dtype),
                         density=jnp.asarray(rho, dtype), shear=jnp.asarray(G, dtype),
                         names=names, **{k: jnp.asarray(v, dtype) for k, v in tables.items()})


def _read_csv(name: str) -> list[dict]:
    with resources.files("jaxdem.data").joinpath(name).open() as f:
        return list(csv.DictReader(f))


#: Rolling friction against steel is not given in the paper (Table 4 lists static friction,
#: "sliding dynamic friction" and restitution only); jaxdem assumes this value and exposes it.
STEEL_ROLLING_FRICTION = 0.05

_SHORT = {"melon_seed": "seed", "melon_flesh": "flesh", "steel_304": "steel"}


def paper_materials(dtype=jnp.float32, steel_rolling_friction: float = STEEL_ROLLING_FRICTION) -> MaterialTable:
    """The seed paper's materials: ``seed``, ``flesh`` and ``steel`` (Tables 2, 3, 4).

    Kept as printed (see data/NOTES.md): steel with rho = 2500, E = 194 MPa, G = 2.55 MPa; the
    seed-steel "sliding dynamic friction" 0.753 is not used (jaxdem's Coulomb limit is the static
    coefficient, as in EDEM's Hertz-Mindlin). Steel-steel never touches (walls only): its pair
    entries are placeholders. Rolling friction against steel: ``steel_rolling_friction``.
    """
    mats = {}
    for row in _read_csv("table2_intrinsic.csv"):
        mats[_SHORT[row["material"]]] = {"youngs": float(row["elastic_modulus_Pa"]),
                                         "poisson": float(row["poisson_ratio"]),
                                         "density": float(row["density_kg_m3"]),
                                         "shear": float(row["shear_modulus_Pa"])}
    pairs = {}
    for row in _read_csv("table3_contact_particles.csv"):
        a, b = row["pair"].split("-")
        pairs[(a, b)] = {"restitution": float(row["restitution"]), "friction": float(row["static_friction"]),
                         "rolling_friction": float(row["rolling_friction"]),
                         "surface_energy": float(row["jkr_surface_energy_J_m2"])}
    for row in _read_csv("table4_contact_steel.csv"):
        a, b = row["pair"].split("-")
        pairs[(a, b)] = {"restitution": float(row["restitution"]), "friction": float(row["static_friction"]),
                         "rolling_friction": steel_rolling_friction, "surface_energy": 0.0}
    return make_material_table(mats, pairs, dtype=dtype)


def with_pulp(mats: MaterialTable, cohesion: float, name: str = "pulp", like: str = "flesh") -> MaterialTable:
    """``mats`` with one more material, ``name``: crushed ``like`` (a flesh sphere whose bonds
    have all broken, ``device.separator``). Elastic and density values, restitution, friction
    and rolling friction are those of ``like`` against every partner (itself included); the JKR
    surface energy of every pair it is in is ``cohesion`` x that of ``like`` with the same
    partner. Table 3's surface energies were calibrated on heaps of intact flesh cubes; what the
    pulp of broken flesh, wet with its own juice, keeps of them no measurement in the paper
    gives: the factor is a parameter to calibrate. ConfigError for a negative or non-finite
    factor or a name already in the table."""
    cohesion = float(cohesion)
    if not (cohesion >= 0 and math.isfinite(cohesion)):
        raise ConfigError(f"cohesion: must be finite and >= 0 (x the surface energies of {like!r}), got {cohesion}")
    if name in mats.names:
        raise ConfigError(f"name: material {name!r} is already in the table {list(mats.names)}")
    k = mats.index(like)

    idx = jnp.asarray(list(range(mats.count)) + [k])  # the new material is a copy of ``like``
    per = lambda a: a[idx]
    pair = lambda a: a[idx][:, idx]
    m = mats.count
    gamma = pair(mats.surface_energy)
    gamma = gamma.at[m, :].multiply(cohesion).at[:, m].multiply(cohesion)
    gamma = gamma.at[m, m].set(cohesion * mats.surface_energy[k, k])  # once, not cohesion^2
    import dataclasses
    return dataclasses.replace(mats, youngs=per(mats.youngs), poisson=per(mats.poisson), density=per(mats.density),
                               shear=per(mats.shear), restitution=pair(mats.restitution),
                               friction=pair(mats.friction), rolling_friction=pair(mats.rolling_friction),
                               surface_energy=gamma, names=mats.names + (name,))


def effective_youngs(E_i, nu_i, E_j, nu_j):
    """E* with 1/E* = (1-nu_i^2)/E_i + (1-nu_j^2)/E_j (E = inf is rigid)."""
    return 1.0 / ((1.0 - nu_i ** 2) / E_i + (1.0 - nu_j ** 2) / E_j)


def effective_shear(E_i, nu_i, E_j, nu_j):
    """G* with 1/G* = 2(2-nu_i)(1+nu_i)/E_i + 2(2-nu_j)(1+nu_j)/E_j (EDEM/LIGGGHTS)."""
    return 1.0 / (2.0 * (2.0 - nu_i) * (1.0 + nu_i) / E_i + 2.0 * (2.0 - nu_j) * (1.0 + nu_j) / E_j)


def rayleigh_time_step(radius, density, shear, poisson):
    """Rayleigh time step dt_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766) (EDEM's criterion)."""
    return np.pi * radius * np.sqrt(density / shear) / (0.1631 * poisson + 0.8766)
