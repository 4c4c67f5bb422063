"""The seed–flesh separation device as a simulation: configurations, the device step (sieving,
outlets, exact mass balance, seed loads), and building a run.

Configurations (``FULL``, ``REDUCED``)
-------------------------------------
``full``: the paper's machine (section 2.4.1): 1150 mm long, 10 kg of mixture (2 kg seeds +
8 kg flesh) fed through the inlet chute, 1 s of machine time. With the bodies of ``bodies.py``
(13-sphere seed clumps, 8-sphere flesh cubes) that is about 1.3e5 spheres: a GPU case.

``slice`` (production): an axial slice of the machine, periodic along x (``Dimensions.periodic``),
``SLICE_LENGTH`` = two axial periods of the hole pattern (31.4 mm), holding the machine's load
per unit length (10 kg / 1150 mm = 8.7 kg/m, so 0.273 kg) fed over the slice's whole length
through an inlet opening as wide as the machine's. Every body stays under the scrapers for the
whole run, as in the 1150 mm machine; each sphere carries its unwrapped axial distance from
where it was fed, and reaches the seed outlet when that passes the machine's inlet-to-outlet
path (``Dimensions.axial_path``, 850 mm). The helix seam: ``geometry`` (helical segments,
face jump tan(C) L / 14 at the tip: 0.20 mm at C = 5 deg, 0.40 mm = 0.25 of the smallest
sphere radius at C = 10 deg).

``reduced``: the same cross-section -- screen, holes, shaft, scrapers, pads, gap B, speed A,
angle C, materials, sphere sizes -- in a drum shortened to ``REDUCED_LENGTH``, fed with
10 kg x L_reduced / 1150 mm of the same mixture over the same feed time. Scaling argument: the
separation is driven by what happens in a cross-section (the scraper sweeping the bed against
the screen: bed depth, tip-screen gap, tip speed, loads per unit length); keeping the mass per
unit length, all radial dimensions and the speeds keeps the bed depth, the fill fraction, the
scraper load per unit length and the contact forces on a seed as in the full machine, and the
feed rate per unit length with them. What does not scale is the axial path: material travels
L - inlet instead of 1150 mm - inlet, so the residence time is shorter and absolute G1, G2 are
not those of the full machine; trends with A, B, C are what the reduced model is for. The
length is set by the CPU budget: 0.5 s of machine time in under 10 minutes on 2 cores.

The device step (``MODULE``, a module of the composed step, ``modules``: its ``after`` phase runs
after the mixture step, before the clumps follow; ``device_params_of`` / ``device_state`` read it)
-----------------------------------------------------------------------------------------------
1. Feeding: slots that became active since the last step (the factory inserted them) are fed:
   counts and masses per kind (seed, flesh) are added to ``fed``.
2. Lost particles: an active sphere wholly outside the screen (rho - r > R_s + margin) and not in
   the inlet chute, or behind the inlet wall, escaped the geometry: the engine's ESCAPED bit is
   set with its index (``engine.check`` raises SimulationError naming step and particle).
3. Sieving (juice outlet): a flesh fragment (a connected component of intact bonds, ``groups``;
   a single sphere is a fragment of one) passes the screen when its footprint fits a hole and its
   centroid is over one (``fragments.fragment_passes``); for a single sphere the rule is:
   - a free flesh sphere: material flesh, not a clump member, no intact bond to an active sphere;
   - smaller than the hole: r < d_hole / 2;
   - at the screen: rho + r >= R_s - tolerance, in the perforated part (0 <= x <= L, not in the
     inlet opening);
   - over a hole: its centre's radial projection lies within d_hole / 2 of a hole centre (the
     sphere's centre is over the opening; pressed outwards on the rim it slides in, the rim's
     contact normal pointing to the hole's axis). The open-area fraction is the chance that a
     sphere at a random spot of the screen is over a hole.
   Seeds (clump members) never pass. A passing fragment is deactivated and its mass counted once
   in ``juice``.
4. Seed outlet: a sphere whose centre passes the outlet plane x = x_out (periodic slice: whose
   unwrapped path from its feed point passes ``Dimensions.axial_path``) leaves there, with its
   whole piece (a seed's clump, a flesh fragment). Counted in ``out`` and deactivated.
5. Balance: per kind, fed = inside + juice + out is checked in integer counts every step
   (exact); masses are accumulated alongside. A failure records the step in ``balance_step``.
6. Seed loads: for every sphere, the largest elastic normal force it met on steel (screen, shaft,
   scrapers, end wall) so far, F = 4/3 E* sqrt(r) delta_max^(3/2) from the wall contacts' largest
   overlap (``ContactHistory.max_overlap``) -- what ``outcomes`` judges scratches by.
"""
from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .. import bonds as bonds_mod
from .. import errors
from .. import factory as factory_mod
from .. import mixture as mixture_mod
from .. import modules
from . import damage as damage_mod
from . import fragments as fragments_mod
from .damage import hertz_force
from ..engine import State, System
from ..contact.base import safe_norm
from ..errors import ConfigError, SimulationError
from ..materials import MaterialTable, effective_youngs, paper_materials, with_pulp
from ..neighbours import search_positions
from ..pytree import pytree_dataclass, replace, static_field
from ..forces import wall_frames
from .geometry import MAX_SPEED_RPM, Design, Dimensions, device_walls, in_chute, make_design, with_design

SEED_KIND, FLESH_KIND = 0, 1
#: ``DeviceState.exit`` codes: where a sphere left. The seed outlet is called ``out`` throughout
#: (the ``out_*`` counts, the records' ``out_kg``); the juice outlet ``juice``.
INSIDE, JUICE_EXIT, OUT_EXIT = 0, 1, 2
KINDS = ("seed", "flesh")
GRAVITY = 9.81  # m/s^2, the separator's gravity (mixture.build's default, along -z)
DRAIN_EXPONENT_MAX = 4.0  # beta of drain_depth: Darcy is 1; 4 bounds a calibration's search

FULL_LENGTH = 1.150  # m, the paper's scraper length
FULL_FEED_MASS = 10.0  # kg (section 2.4.1)
SEED_FRACTION = 0.2  # 2 kg of 10
REDUCED_LENGTH = 0.080  # m
SLICE_PERIODS = 2  # hole-pattern axial periods (2 rows each) in the production slice
SLICE_SEGMENTS = 14  # helical blade segments per slice: seam jump <= 0.25 r_min at C = 10 deg
#: G1 bases: 'product' = everything not sieved by the end of the run (what would reach the seed
#: outlet), 'outlet' = the mass that crossed the seed outlet (paper Eq. 1 as counted at the outlet).
G1_BASES = ("product", "outlet")


@dataclasses.dataclass(frozen=True)
class SeparatorConfig:
    """One configuration of the device run (see the module docstring)."""

    name: str
    dims: Dimensions
    feed_mass: float  # kg
    seed_fraction: float = SEED_FRACTION
    feed_time: float = 0.3  # s over which the feed is due (the rate is feed_mass / feed_time)
    machine_time: float = 0.5  # s, default run length
    feed_speed: float = 1.5  # m/s downward speed of the bodies leaving the feeder
    feed_radius: float = 0.135  # m, outer radius of the insertion annulus of a closed screen's feed
    free_cells: bool = False  # a due body takes the next clear feed cell (factory.mixture), not only its own
    feed_candidates: int = 4  # bodies the feed may insert per step
    dt_fraction: float = 1.0  # dt = dt_fraction x min(0.4 x Rayleigh, bonds' critical step)
    sieve_tolerance: float = 2e-4  # m, how close to the screen a sphere must be to be sieved
    lost_margin: float = 1e-3  # m
    smoothing: float = 0.0  # m, Hertz onset smoothing of the contact laws (0: hard contacts)
    skin: float | None = None  # neighbour-list skin (None: engine default 0.5 r_max)
    # m, sphere spacing of the dense packing the lists are sized for: at 3.5 mm a lattice point sees
    # 18 others within cutoff + skin (6.02 mm), width 27; the largest row measured over full 1 s runs
    # is 17 (experiments/results/bench/occupancy_*.json). 3.4 mm (26 others, width 39) cost a third
    # more per slot for slots that stayed empty; a row that outgrows it reallocates and re-runs
    neighbour_spacing: float = 3.5e-3
    pad_material: str | None = None  # None: pads are steel, as the paper models every part
    g1_basis: str = "outlet"  # which G1 the run reports as G1 (G1_BASES); both are always computed
    scratch_scale: float = damage_mod.DEFAULT_SCALE  # the scratch rule's scale (to calibrate): F0 in N, J for energies
    scratch_measure: str = "load_sum"  # the load measure the rule scores (damage.MEASURES)
    pulp_cohesion: float | None = None  # broken flesh becomes pulp with this x Table 3's JKR (None: no pulp)
    pulp_drain: float | None = None  # m, pulp's juice drains from this far off the screen (None: sieve_tolerance)
    # beta of drain_depth: D grows as the bed's normal acceleration (g + omega^2 R_s) to this power,
    # normalised at pulp_drain_speed (where D was calibrated); 0: D is one fixed depth at every speed
    pulp_drain_exponent: float = 0.0
    pulp_drain_speed: float = 110.0  # r/min, the speed at which the drain depth is pulp_drain

    def validate(self):
        self.dims.validate()
        for name in ("feed_mass", "feed_time", "machine_time", "feed_speed", "dt_fraction", "sieve_tolerance",
                     "lost_margin", "neighbour_spacing", "feed_radius"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ConfigError(f"config.{name}: must be finite and > 0, got {v}")
        if not (0.0 <= self.seed_fraction <= 1.0):
            raise ConfigError(f"config.seed_fraction: must be in [0, 1], got {self.seed_fraction}")
        if self.dt_fraction > 1.0:
            raise ConfigError(f"config.dt_fraction: must be in (0, 1] (1 = 0.4 x Rayleigh), got {self.dt_fraction}")
        if not (self.smoothing >= 0):
            raise ConfigError(f"config.smoothing: must be >= 0, got {self.smoothing}")
        if not (self.scratch_scale > 0 and math.isfinite(self.scratch_scale)):
            raise ConfigError(f"config.scratch_scale: must be finite and > 0 (N for load_sum, J for the energies), "
                              f"got {self.scratch_scale}")
        try:
            damage_mod.measure_named(self.scratch_measure)
        except ConfigError as e:
            raise ConfigError(f"config.{e}") from None
        if not (isinstance(self.feed_candidates, int) and self.feed_candidates >= 1):
            raise ConfigError(f"config.feed_candidates: must be an integer >= 1, got {self.feed_candidates}")
        lo = self.dims.shaft_radius + 0.01
        if not (lo < self.feed_radius < self.dims.screen_radius):
            raise ConfigError(f"config.feed_radius: must lie between the shaft + 10 mm and the screen "
                              f"({lo:.3f} .. {self.dims.screen_radius:.3f} m), got {self.feed_radius}")
        if self.pulp_cohesion is not None and not (self.pulp_cohesion >= 0 and math.isfinite(self.pulp_cohesion)):
            raise ConfigError(f"config.pulp_cohesion: must be finite and >= 0 (x Table 3's flesh JKR) or None, "
                              f"got {self.pulp_cohesion}")
        if self.pulp_drain is not None and not (0 < self.pulp_drain < 0.02 and self.pulp_cohesion is not None):
            raise ConfigError(f"config.pulp_drain: must be in (0, 0.02) m, with pulp_cohesion set, or None; got "
                              f"{self.pulp_drain} (pulp_cohesion {self.pulp_cohesion})")
        if not (0.0 <= self.pulp_drain_exponent <= DRAIN_EXPONENT_MAX):
            raise ConfigError(f"config.pulp_drain_exponent: must be in [0, {DRAIN_EXPONENT_MAX}], got "
                              f"{self.pulp_drain_exponent}")
        if self.pulp_drain_exponent > 0 and self.pulp_drain is None:
            raise ConfigError("config.pulp_drain_exponent: needs pulp_drain (the depth it scales) set, got "
                              f"exponent {self.pulp_drain_exponent} without a drain depth")
        if not (0.0 < self.pulp_drain_speed <= MAX_SPEED_RPM):
            raise ConfigError(f"config.pulp_drain_speed: must be in (0, {MAX_SPEED_RPM}] r/min, got "
                              f"{self.pulp_drain_speed}")
        if self.g1_basis not in G1_BASES:
            raise ConfigError(f"config.g1_basis: must be one of {G1_BASES}, got {self.g1_basis!r}")
        return self

    @property
    def feed_rate(self) -> float:
        return self.feed_mass / self.feed_time

    def scaled(self, length: float, name: str | None = None) -> "SeparatorConfig":
        """This configuration with the drum shortened (or lengthened) to ``length``, the feed
        scaled to keep the mass per unit length; the inlet is kept unless it would not fit."""
        ratio = length / self.dims.length
        inlet = min(self.dims.inlet_length, 0.6 * length)
        return dataclasses.replace(self, name=name or f"{self.name}-{length:g}m",
                                   dims=dataclasses.replace(self.dims, length=length, inlet_length=inlet),
                                   feed_mass=self.feed_mass * ratio)


FULL = SeparatorConfig(name="full", dims=Dimensions(length=FULL_LENGTH, inlet_length=0.300, chute_height=0.200),
                       feed_mass=FULL_FEED_MASS, machine_time=1.0)
REDUCED = dataclasses.replace(FULL, name="reduced", machine_time=0.5, feed_mass=FULL_FEED_MASS * REDUCED_LENGTH / FULL_LENGTH,
                              dims=Dimensions(length=REDUCED_LENGTH, inlet_length=0.045, chute_height=0.120))
_SLICE_DIMS = Dimensions(length=1.0, inlet_length=1.0, chute_height=0.120, periodic=True,
                         helix_segments=SLICE_SEGMENTS)
SLICE_LENGTH = SLICE_PERIODS * 2.0 * _SLICE_DIMS.row_pitch  # m (31.39 mm)
SLICE = dataclasses.replace(
    FULL, name="slice", machine_time=1.0, feed_mass=FULL_FEED_MASS * SLICE_LENGTH / FULL_LENGTH, feed_speed=2.5,
    g1_basis="product", dims=dataclasses.replace(_SLICE_DIMS, length=SLICE_LENGTH, inlet_length=SLICE_LENGTH))
#: The slice's check: a non-periodic drum three slices long (end wall at x = 0, open seed outlet at
#: x = L), the same load per metre fed through an inlet over all but its last 5 mm, with the
#: continuous helix. Flesh passage per unit screen area and the bed's axial
#: speed must agree with the slice's within their plan-to-plan scatter.
VALIDATION_LENGTH = 3 * SLICE_LENGTH
VALIDATION = dataclasses.replace(
    SLICE, name="drum3", g1_basis="product", feed_mass=SLICE.feed_mass * 3,
    dims=Dimensions(length=VALIDATION_LENGTH, inlet_length=VALIDATION_LENGTH - 0.005, chute_height=0.120))
#: The slice with the hole rows along the axis (``Dimensions.rows_along_axis``): three axial
#: periods (27.2 mm, 0.236 kg), the same open area, no circumferential line without holes.
_AXIAL_DIMS = dataclasses.replace(_SLICE_DIMS, rows_along_axis=True)
SLICE_AXIAL_LENGTH = 3 * _AXIAL_DIMS.axial_period
SLICE_AXIAL = dataclasses.replace(
    SLICE, name="slice-axial", feed_mass=FULL_FEED_MASS * SLICE_AXIAL_LENGTH / FULL_LENGTH,
    dims=dataclasses.replace(_AXIAL_DIMS, length=SLICE_AXIAL_LENGTH, inlet_length=SLICE_AXIAL_LENGTH))
#: The slice with the screen closed all round (``Dimensions.inlet_opening`` False) and the feed
#: inside the drum, between the shaft and ``feed_radius``: a slice of the machine downstream of
#: its inlet. With an opening over the whole slice (``SLICE``) the bed that co-rotates with the
#: scrapers is flung into the chute every turn (about half the spheres sit there after 0.85 s),
#: out of the screen's reach; in the machine the opening is over the first 300 mm only.
SLICE_CLOSED = dataclasses.replace(SLICE, name="slice-closed", feed_speed=0.5, free_cells=True,
                                   dims=dataclasses.replace(SLICE.dims, inlet_opening=False))
#: The production model: the runs, campaigns and report default to it.
PRODUCTION = SLICE_CLOSED
#: The production model's check: ``VALIDATION`` with the production slice's closed screen, inner
#: feed and protocol (end wall at x = 0, open seed outlet at x = L, three slices long, the same
#: load per metre). Its flesh through the screen per unit area and its bed's axial speed must
#: agree with the closed slice's within their plan-to-plan scatter (``report.validation_section``).
VALIDATION_CLOSED = dataclasses.replace(
    SLICE_CLOSED, name="drum3-closed", feed_mass=SLICE_CLOSED.feed_mass * 3,
    dims=dataclasses.replace(VALIDATION.dims, inlet_opening=False))
#: ``VALIDATION_CLOSED`` with an end wall at x = L in place of the open outlet: without the outlet's
#: discharge (the bed drains towards an open end: its axial speed rises along the drum), the
#: periodic boundary and the segmented helix are what the slice differs from it in.
VALIDATION_SEALED = dataclasses.replace(VALIDATION_CLOSED, name="drum3-sealed",
                                        dims=dataclasses.replace(VALIDATION_CLOSED.dims, outlet_wall=True))
CONFIGS = {"slice": SLICE, "slice-closed": SLICE_CLOSED, "full": FULL, "reduced": REDUCED, "drum3": VALIDATION,
           "drum3-closed": VALIDATION_CLOSED, "drum3-sealed": VALIDATION_SEALED, "slice-axial": SLICE_AXIAL}


# ---------------------------------------------------------------- pytrees

@pytree_dataclass
class DeviceParams:
    """The device's parameters in the composed step (``device_params_of``): the design and the
    constants of the device step."""

    design: Design
    outlet_x: jnp.ndarray  # () m
    screen_radius: jnp.ndarray  # ()
    hole_radius: jnp.ndarray  # ()
    sieve_tolerance: jnp.ndarray  # ()
    lost_margin: jnp.ndarray  # ()
    steel_estar: jnp.ndarray  # (M,) E* of each material against steel
    damage: damage_mod.DamageParams  # the scratch rule's Weibull scale F0 (calibrated) and modulus m
    scratch_u: jnp.ndarray  # (B,) the plan's uniform draw per seed clump (hard scratch iff u < P)
    dims: Dimensions = static_field()
    seed_material: int = static_field(default=0)
    flesh_material: int = static_field(default=1)
    pulp_material: int = static_field(default=-1)  # broken flesh's material (-1: flesh stays flesh)
    screen_wall: int = static_field(default=0)
    scraper_walls: tuple = static_field(default=())
    steel_walls: tuple = static_field(default=())
    n_walls: int = static_field(default=0)  # W, walls of the system (the damage state's (N, W) overlaps)
    pulp_drain: jnp.ndarray = None  # () m, pulp sieves within this of the screen at pulp_drain_speed (None: sieve_tolerance)
    pulp_drain_exponent: jnp.ndarray = None  # () beta of drain_depth (None with pulp_drain None)
    pulp_drain_speed: jnp.ndarray = None  # () r/min, the speed at which drain_depth is pulp_drain


@pytree_dataclass
class DeviceState:
    """The device's state in the composed step (``device_state``): bookkeeping of the device step
    (kinds: 0 seed, 1 flesh)."""

    prev_active: jnp.ndarray  # (N,) bool, active after the last device step
    x_fed: jnp.ndarray  # (N,) m, axial position where the sphere was fed (periodic slice: path origin)
    exit: jnp.ndarray  # (N,) int32: INSIDE, JUICE_EXIT (juice outlet) or OUT_EXIT (seed outlet)
    exit_time: jnp.ndarray  # (N,) s (-1 while in)
    peak_force: jnp.ndarray  # (N,) N, largest elastic normal force met on steel
    fed_n: jnp.ndarray  # (2,) int32
    juice_n: jnp.ndarray  # (2,) int32
    out_n: jnp.ndarray  # (2,) int32
    inside_n: jnp.ndarray  # (2,) int32
    fed_m: jnp.ndarray  # (2,) kg
    juice_m: jnp.ndarray  # (2,) kg
    out_m: jnp.ndarray  # (2,) kg
    inside_m: jnp.ndarray  # (2,) kg
    balance_step: jnp.ndarray  # () int32 first step whose counts did not balance (-1: none)
    compression: jnp.ndarray  # () N, elastic normal force the mixture exerts on the screen (last step)
    damage: damage_mod.DamageState  # closed loading events' sum F_k^m per sphere (N,), last overlaps (N, W)
    labels: jnp.ndarray  # (N,) int32 flesh-fragment labels of the last device step (``fragment_labels_cached``)
    labels_active: jnp.ndarray  # (N,) bool, the active spheres ``labels`` were computed for
    labels_broken: jnp.ndarray  # () int32, the bonds' broken count ``labels`` were computed at (-1: never)


def initial_device_state(particles, dtype, n_walls: int, damage=None) -> DeviceState:
    n = particles.capacity
    damage = damage or damage_mod.damage_params(dtype=dtype)
    zi, zf = jnp.zeros((2,), jnp.int32), jnp.zeros((2,), dtype)
    return DeviceState(prev_active=jnp.zeros((n,), bool), x_fed=jnp.zeros((n,), dtype), exit=jnp.zeros((n,), jnp.int32),
                       exit_time=jnp.full((n,), -1.0, dtype), peak_force=jnp.zeros((n,), dtype),
                       fed_n=zi, juice_n=zi, out_n=zi, inside_n=zi, fed_m=zf, juice_m=zf, out_m=zf, inside_m=zf,
                       balance_step=jnp.full((), -1, jnp.int32), compression=jnp.zeros((), dtype),
                       damage=damage_mod.init(damage, n, n_walls, dtype),
                       labels=jnp.arange(n, dtype=jnp.int32), labels_active=jnp.zeros((n,), bool),
                       labels_broken=jnp.full((), -1, jnp.int32))


# ---------------------------------------------------------------- the device step

def _per_kind(mask, kind, values):
    """(2,) sums of ``values`` over ``mask`` split by kind."""
    return jnp.stack([jnp.sum(jnp.where(mask & (kind == k), values, 0)) for k in (SEED_KIND, FLESH_KIND)])


def sieve_mask(dp: DeviceParams, p, free) -> jnp.ndarray:
    """(N,) bool: the sphere passes the screen this step (module docstring, item 3)."""
    dims = dp.dims
    rho = jnp.sqrt(jnp.sum(p.pos[:, 1:] ** 2, axis=1))
    at_screen = rho + p.radius >= dp.screen_radius - dp.sieve_tolerance
    x = p.pos[:, 0]
    zone = ~in_chute(p.pos, dims) if dims.periodic else (x >= 0.0) & (x <= dims.length) & ~in_chute(p.pos, dims)
    over = jax.vmap(dims.hole_offset)(p.pos) < dp.hole_radius
    fits = p.radius < dp.hole_radius
    flesh = p.material == dp.flesh_material
    return p.active & free & flesh & fits & at_screen & zone & over


def lost_mask(dp: DeviceParams, p) -> jnp.ndarray:
    """(N,) bool: active spheres that left the device other than through an outlet."""
    rho = jnp.sqrt(jnp.sum(p.pos[:, 1:] ** 2, axis=1))
    through_screen = (rho - p.radius > dp.screen_radius + dp.lost_margin) & ~in_chute(p.pos, dp.dims)
    if dp.dims.periodic:
        return p.active & through_screen
    behind_inlet = p.pos[:, 0] + p.radius < -dp.lost_margin
    return p.active & (through_screen | behind_inlet)


#: Label-propagation passes for flesh fragments: a fragment of k spheres has a bond-graph
#: diameter <= k - 1, and a flesh cube has 8 spheres (``bonds.fragment_labels``).
FRAGMENT_ITERATIONS = 7


def feed_stage(ds: DeviceState, p, kind):
    """Item 1: slots switched on since the last step. Returns (fed (N,), fed_n (2,), fed_m (2,), x_fed (N,))."""
    fed = p.active & ~ds.prev_active
    return (fed, ds.fed_n + _per_kind(fed, kind, 1).astype(jnp.int32), ds.fed_m + _per_kind(fed, kind, p.mass),
            jnp.where(fed, p.pos[:, 0], ds.x_fed))


class ScreenContact(NamedTuple):
    """Each sphere against the (static) screen cylinder, once per device step (``screen_contact``)."""

    normal: jnp.ndarray  # (N, 3) outward unit normal (0, y, z) / rho
    overlap: jnp.ndarray  # (N,) m, r - (R_s - rho); 0 for inactive spheres and in the chute's opening
    force: jnp.ndarray  # (N,) N, the elastic Hertz force of that overlap against steel


def screen_contact(dp: DeviceParams, p) -> ScreenContact:
    """The screen contact of every sphere: rho the distance from the axis (guarded norm: finite
    gradients on the axis), the overlap delta = r - (R_s - rho) outside the chute's opening and its
    Hertz force 4/3 E* sqrt(r) delta^(3/2) (``hertz_force``, E* against steel)."""
    yz = p.pos[:, 1:]
    rho = safe_norm(yz)
    overlap = jnp.where(p.active & ~in_chute(p.pos, dp.dims), p.radius - (dp.screen_radius - rho), 0.0)
    normal = jnp.concatenate([jnp.zeros_like(rho)[:, None], yz / jnp.where(rho > 0, rho, 1.0)[:, None]], axis=1)
    return ScreenContact(normal=normal, overlap=overlap,
                         force=hertz_force(dp.steel_estar[p.material], p.radius, overlap))


def load_stage(dp: DeviceParams, ds: DeviceState, state: State, p, screen: ScreenContact):
    """Item 6: peak elastic steel load per sphere (N,) and the mixture's compression on the screen ()
    (the sum of ``screen``'s forces)."""
    est = dp.steel_estar[p.material]
    peak = ds.peak_force
    if dp.steel_walls:
        dmax = state.wall_hist.max_overlap[:, jnp.asarray(dp.steel_walls)]
        fpk = jnp.max(hertz_force(est[:, None], p.radius[:, None], dmax), axis=1)
        peak = jnp.where(p.active, jnp.maximum(peak, fpk), peak)
    return peak, jnp.sum(screen.force)


def screen_abrasion_power(p, screen: ScreenContact) -> jnp.ndarray:
    """(N,) W/mu: F_n |v_t| of each sphere on the (static) screen, the Archard sliding power over the
    friction coefficient (``damage.ABRASION``). F_n and the outward normal n from ``screen``
    (``screen_contact``), v_t the tangential part of the contact point's velocity
    v + w x ((r - delta) n), as the wall law takes it (``forces.wall_forces``). Guarded norm:
    finite gradients for v_t = 0."""
    n = screen.normal
    arm = (p.radius - jnp.maximum(screen.overlap, 0.0))[:, None]
    vc = p.vel + jnp.cross(p.angvel, arm * n)
    vt = vc - jnp.sum(vc * n, axis=1, keepdims=True) * n
    return screen.force * safe_norm(vt)


def blade_abrasion_power(dp: DeviceParams, walls: tuple, p, time, screen: ScreenContact, frames=None):
    """(N,) W/mu each: the Archard sliding power F_n |v_t| of each sphere on the steel scrapers
    (``damage.BLADE_ABRASION``), and its screen power (``screen_abrasion_power``) plus that blade
    power while it touches the screen and a blade at once (``damage.PINCH_ABRASION``).

    Per steel scraper wall (``dp.scraper_walls`` that are steel; ``geometry.device_walls``) the
    contact frame at ``time`` (``forces.wall_frames``: distance d, normal n, the blade's
    velocity v_w at the closest point), the overlap delta = r - d, its elastic Hertz force against
    steel, and v_t the tangential part of the contact point's slip v + w x ((r - delta)(-n)) - v_w,
    as ``forces.wall_forces`` takes it. Walls added in wall order. Guarded norms: finite gradients
    at v_t = 0. Without steel scrapers both are the zero powers (blade) and zero (pinch).
    ``frames``: the walls' frames at ``p.pos`` and ``time``, exact at least on the lanes within
    reach of each wall, as the composed step's wall stage gives them
    (``forces.wall_forces(with_frames=True)``, ``modules.Context.wall_frames``; the powers need
    the lanes with overlap > 0 only); None computes the scrapers' own at every sphere
    (``forces.wall_frames``). Why: the scrapers' helical SDF and its gradient cost as much as every
    other wall's frame together (profile of the loaded slice, ``experiments.profile_step``)."""
    blades = [k for k in dp.scraper_walls if k in dp.steel_walls]
    screen_power = screen_abrasion_power(p, screen)
    if not blades:
        z = jnp.zeros_like(screen_power)
        return z, z
    est = dp.steel_estar[p.material]
    blade_power = jnp.zeros_like(screen_power)
    blade_force = jnp.zeros_like(screen_power)
    if frames is None:  # the scrapers' own frames, indexed as the walls
        own = wall_frames(tuple(walls[k] for k in blades), p.pos, time)
        frames = tuple({k: f[m] for m, k in enumerate(blades)} for f in own)
    for k in blades:
        d, n, vw = frames[0][k], frames[1][k], frames[2][k]
        overlap = jnp.where(p.active, p.radius - d, 0.0)
        force = hertz_force(est, p.radius, overlap)
        arm = (p.radius - jnp.maximum(overlap, 0.0))[:, None]
        vc = p.vel + jnp.cross(p.angvel, -arm * n) - vw
        vt = vc - jnp.sum(vc * n, axis=1, keepdims=True) * n
        blade_power = blade_power + force * safe_norm(vt)
        blade_force = blade_force + force
    pinched = (screen.force > 0) & (blade_force > 0)
    return blade_power, jnp.where(pinched, screen_power + blade_power, 0.0)


def fragment_labels_cached(system: System, state: State, p, ds: DeviceState):
    """``(labels, broken)``: the (N,) int32 flesh-fragment labels of ``p`` (``bonds.fragment_labels``;
    each sphere its own label without bonds) and the bonds' broken count they hold for.

    The labels are a function of the intact bonds and the active spheres only. Bonds only ever
    break, and ``BondState.n_broken`` counts every break, so an unchanged count and an unchanged
    active set mean the same intact bonds between the same spheres: the labels of the last device
    step (``ds.labels``) are then the labels, exactly, and the propagation (``FRAGMENT_ITERATIONS``
    passes of two scatters over every bond; 163 us of a 3.4 ms step of the loaded slice,
    ``experiments.profile_step``) is skipped (``lax.cond``; in a vmapped batch both branches run,
    as before)."""
    n = p.capacity
    bp = mixture_mod.bonds_params(system)
    if bp is None:
        return jnp.arange(n, dtype=jnp.int32), jnp.zeros((), jnp.int32)
    bs = mixture_mod.bonds_state(system, state)
    broken = jnp.asarray(bs.n_broken, jnp.int32)
    same = (broken == ds.labels_broken) & jnp.all(p.active == ds.labels_active)
    labels = lax.cond(same, lambda: ds.labels,
                      lambda: bonds_mod.fragment_labels(bp, bs, p.active, n, FRAGMENT_ITERATIONS))
    return labels, broken


def groups(system: System, p, labels):
    """(N,) int32 the piece each sphere leaves with: a seed's clump (N + clump index) or its flesh
    fragment's label (< N, ``labels`` from ``fragment_labels_cached``; a sphere alone labels
    itself); ids < 2N + 1."""
    n = p.capacity
    cp = mixture_mod.clumps_params(system)
    if cp is None or cp.count == 0:
        return labels
    member = cp.body < cp.count
    return jnp.where(member, n + jnp.where(member, cp.body, 0), labels).astype(jnp.int32)


def is_flesh(dp: DeviceParams, material) -> jnp.ndarray:
    """Flesh, intact or crushed to pulp (``pulp_stage``)."""
    return (material == dp.flesh_material) | (material == dp.pulp_material)


def pulp_stage(dp: DeviceParams, p, group) -> jnp.ndarray:
    """(N,) int32 materials after crushing: a flesh sphere alone in its fragment (every bond
    broken, not a clump member) becomes pulp (``materials.with_pulp``) and stays pulp. Without
    a pulp material (-1) the materials are returned unchanged."""
    if dp.pulp_material < 0:
        return p.material
    n = p.capacity
    size = jax.ops.segment_sum(p.active.astype(jnp.int32), group, 2 * n + 1)[group]
    alone = p.active & (p.material == dp.flesh_material) & (group < n) & (size == 1)
    return jnp.where(alone, dp.pulp_material, p.material).astype(p.material.dtype)


def sieve_stage(dp: DeviceParams, p, group):
    """Item 3: (N,) spheres whose flesh fragment passes the screen this step (``fragments``): every
    member is active free flesh (no clump) in the perforated zone, and the fragment fits a hole."""
    dims = dp.dims
    x = p.pos[:, 0]
    zone = ~in_chute(p.pos, dims) if dims.periodic else (x >= 0.0) & (x <= dims.length) & ~in_chute(p.pos, dims)
    n = p.capacity
    candidate = p.active & is_flesh(dp, p.material) & (group < n) & zone
    labels = jnp.where(group < n, group, jnp.arange(n, dtype=group.dtype))
    return fragments_mod.fragment_passes(p.pos, p.radius, labels, candidate, dims.hole_offset, dp.hole_radius,
                                         dp.screen_radius, sieve_tolerance(dp, p.material))


def bed_acceleration(speed_rpm, screen_radius):
    """() m/s^2, the bed's largest normal acceleration on the screen over a revolution,
    g + omega^2 R_s (at the bottom, where gravity adds to the centripetal load): the bed turns
    with the roller (measured speed ratio 0.98-1.01, report "Why G1 rises with speed here")."""
    omega = 2.0 * jnp.pi * speed_rpm / 60.0
    return GRAVITY + omega ** 2 * screen_radius


def drain_depth(dp: DeviceParams):
    """() m, how far off the screen pulp's juice still drains at the design's speed:

        D(omega) = D_c * [(g + omega^2 R_s) / (g + omega_c^2 R_s)]^beta

    D_c (``pulp_drain``) is the depth at the reference speed omega_c (``pulp_drain_speed``, where
    D_c was calibrated), beta (``pulp_drain_exponent``) one exponent to calibrate. The juice of
    crushed flesh is pressed through the seed layer by the bed's weight under its normal
    acceleration; Darcy flow through a layer of fixed permeability gives a flux proportional to that
    head, beta = 1. beta = 0 is the fixed depth. At omega = omega_c the ratio is x / x of one
    computation, so D = D_c exactly whatever beta. A leaf of ``dp.design`` (speed), so ``grad``
    reaches it."""
    a = bed_acceleration(dp.design.speed, dp.screen_radius)
    a_c = bed_acceleration(dp.pulp_drain_speed, dp.screen_radius)
    return dp.pulp_drain * (a / a_c) ** dp.pulp_drain_exponent


def sieve_tolerance(dp: DeviceParams, material):
    """(N,) or () how far off the screen (m) a sphere over a hole still passes: the sieve's
    tolerance, and for pulp with a drainage depth set (``SeparatorConfig.pulp_drain``) the depth
    ``drain_depth`` -- the juice of crushed flesh drains through what lies on the screen (the
    seed layer)."""
    if dp.pulp_material >= 0 and dp.pulp_drain is not None:
        return jnp.where(material == dp.pulp_material, drain_depth(dp), dp.sieve_tolerance)
    return dp.sieve_tolerance


def outlet_stage(dp: DeviceParams, p, x_fed, group, blocked):
    """Item 4: (N,) spheres leaving by the seed outlet: a piece (clump or fragment) leaves whole
    when any member passes the outlet (periodic slice: its unwrapped path from the feed point
    passes the machine's ``axial_path``)."""
    if dp.dims.periodic:
        past = p.pos[:, 0] - x_fed > dp.dims.axial_path
    else:
        past = p.pos[:, 0] > dp.outlet_x
    n = p.capacity
    hit = (p.active & ~blocked & past).astype(jnp.int32)
    piece_out = jax.ops.segment_max(hit, group, 2 * n + 1) > 0
    return p.active & ~blocked & piece_out[group]


def _after(dp: DeviceParams, ds: DeviceState, p, ctx):
    """Items 1-6 of the module docstring on the state after a mixture step (``ctx.state``), as a
    straight sequence of stages: ``(particles, DeviceState, Flag)`` (a lost sphere raises ESCAPED).
    A seed clump that leaves is switched off by the clumps module after this one."""
    system, state = ctx.system, ctx.state
    kind = jnp.where(p.material == dp.seed_material, SEED_KIND, FLESH_KIND)
    m = p.mass
    _, fed_n, fed_m, x_fed = feed_stage(ds, p, kind)
    lost = lost_mask(dp, p)
    flag = modules.Flag(jnp.where(lost.any(), errors.ESCAPED, 0).astype(jnp.int32),
                        jnp.argmax(lost).astype(jnp.int32))
    screen = screen_contact(dp, p)
    peak, compression = load_stage(dp, ds, state, p, screen)  # before anything leaves, so the last contact counts
    blade_power, pinch_power = blade_abrasion_power(dp, system.walls, p, state.time, screen, ctx.wall_frames)
    dmg = damage_mod.update(dp.damage, ds.damage, state.wall_hist.max_overlap, dp.steel_estar[p.material], p.radius,
                            dp.steel_walls, p.active, impact_speed_now=state.wall_hist.impact_speed, mass=p.mass,
                            abrasion_power=screen_abrasion_power(p, screen), dt=system.dt if ctx.advance else 0.0,
                            blade_power=blade_power, pinch_power=pinch_power)
    labels, broken = fragment_labels_cached(system, state, p, ds)
    labels_active = p.active
    group = groups(system, p, labels)
    juice = sieve_stage(dp, p, group) & ~lost
    out = outlet_stage(dp, p, x_fed, group, juice | lost)
    leave = juice | out
    exit_code = jnp.where(juice, JUICE_EXIT, jnp.where(out, OUT_EXIT, ds.exit))
    exit_time = jnp.where(leave, state.time, ds.exit_time)
    juice_n = ds.juice_n + _per_kind(juice, kind, 1).astype(jnp.int32)
    juice_m = ds.juice_m + _per_kind(juice, kind, m)
    out_n = ds.out_n + _per_kind(out, kind, 1).astype(jnp.int32)
    out_m = ds.out_m + _per_kind(out, kind, m)
    active = p.active & ~leave
    stop = leave[:, None]
    p = replace(p, active=active, vel=jnp.where(stop, 0.0, p.vel), angvel=jnp.where(stop, 0.0, p.angvel),
                material=pulp_stage(dp, p, group))
    # 5. balance (exact in counts)
    inside_n = _per_kind(active, kind, 1).astype(jnp.int32)
    inside_m = _per_kind(active, kind, m)
    ok = jnp.all(fed_n == inside_n + juice_n + out_n)
    balance_step = jnp.where((ds.balance_step < 0) & ~ok, state.step, ds.balance_step)
    ds = DeviceState(prev_active=active, x_fed=x_fed, exit=exit_code, exit_time=exit_time, peak_force=peak,
                     fed_n=fed_n, juice_n=juice_n, out_n=out_n, inside_n=inside_n, fed_m=fed_m, juice_m=juice_m,
                     out_m=out_m, inside_m=inside_m, balance_step=balance_step, compression=compression, damage=dmg,
                     labels=labels, labels_active=labels_active, labels_broken=broken)
    return p, ds, flag


def _init(dp: DeviceParams, particles) -> DeviceState:
    return initial_device_state(particles, particles.pos.dtype, dp.n_walls, dp.damage)


#: The device in the composed step (``modules``): parameters ``DeviceParams``, state ``DeviceState``.
MODULE = modules.module(init=_init, after=_after)

#: The device run's step: the composed step of a system holding ``MODULE`` (``modules.step``).
device_step = mixture_mod.mixture_step


def device_params_of(system: System) -> DeviceParams:
    """The device's parameters in ``system`` (None without a device)."""
    return modules.params_of(system, MODULE)


def device_state(system: System, state: State) -> DeviceState:
    """The device's state in ``state`` (None without a device)."""
    return modules.state_of(system, state, MODULE)


def device_update(system: System, state: State, advance: bool = True) -> State:
    """Phase 6 of the composed step on ``state``: the device's stages (items 1-6), then the clumps
    whose members left switched off. ``advance`` False (static): a registration with no step
    behind it (the spheres active from the start), so the abrasion integral does not advance.
    Pure; jittable."""
    return modules.after(system, state, advance)


# one compilation per case structure: evaluated eagerly every stage's ops compiled on their own
_device_update_jit = jax.jit(device_update, static_argnames="advance")


def check_balance(system: System, state: State) -> None:
    """Host check: SimulationError naming the step and the counts if the balance ever failed."""
    ds = device_state(system, state)
    s = int(ds.balance_step)
    fed, ins, ju, out = (np.asarray(a) for a in (ds.fed_n, ds.inside_n, ds.juice_n, ds.out_n))
    if s >= 0 or not np.array_equal(fed, ins + ju + out):
        raise SimulationError(f"mass balance broken at step {s}: fed {fed.tolist()} != inside {ins.tolist()} + "
                              f"juice {ju.tolist()} + seed outlet {out.tolist()} (seed, flesh spheres)")


def diagnostics(system: System, state: State) -> dict:
    """Per-step scalars: the seed paper's Figure 12 (compression on the mixture, bond normal force,
    force on the scrapers, broken bonds) and the mass balance."""
    dp, ds = device_params_of(system), device_state(system, state)
    out = {"time": state.time, "compression_force": ds.compression}
    wf = state.wall_force
    scr = sum(wf[k] for k in dp.scraper_walls) if dp.scraper_walls else jnp.zeros(3, wf.dtype)
    out["scraper_force"] = jnp.sqrt(jnp.sum(scr * scr))
    bs = mixture_mod.bonds_state(system, state)
    z = jnp.zeros((), ds.compression.dtype)
    out["bond_fn_mean"] = bs.fn_mean if bs is not None else z
    out["bond_fn_max"] = bs.fn_max if bs is not None else z
    out["broken_bonds"] = bs.n_broken if bs is not None else jnp.zeros((), jnp.int32)
    out["n_contacts"] = state.n_contacts
    p = state.particles
    w = jnp.where(p.active, p.mass, 0.0)
    # the bed's axial speed: mass-weighted mean axial velocity of what is inside (conveying by C)
    out["axial_speed"] = jnp.sum(w * p.vel[:, 0]) / jnp.maximum(jnp.sum(w), 1e-30)
    for name in ("fed", "inside", "juice", "out"):
        out[f"{name}_n"] = getattr(ds, f"{name}_n")
        out[f"{name}_m"] = getattr(ds, f"{name}_m")
    return out


# ---------------------------------------------------------------- building a run

@dataclasses.dataclass(frozen=True)
class Separator:
    """A built device run: ``system``, initial ``state``, ``step`` and what made them."""

    config: SeparatorConfig
    design: Design
    system: System
    state: State
    step: object
    mixture: object  # factory.Mixture (None for a custom particle set)
    dims: Dimensions

    @property
    def n_steps_per_second(self) -> int:
        return int(round(1.0 / float(self.system.dt)))

    @property
    def hooks(self):
        """The device's ``engine.Hooks`` for the host driver ``engine.run``: its step, the per-step
        ``diagnostics`` (the series of a run) and the integer mass balance (``check_balance``),
        checked after each segment. A run of the device:
            state, series = engine.run(sep.system, sep.state, sep.steps(), segment, sep.hooks)"""
        from ..engine import Hooks
        return Hooks(self.step, diagnostics, partial(check_balance, self.system))

    def steps(self, machine_time: float | None = None, segment: int = 200) -> int:
        """Steps for ``machine_time`` s (default the config's), rounded up to whole segments
        (``whole_segment_steps``: by less than ``segment`` steps)."""
        t = self.config.machine_time if machine_time is None else float(machine_time)
        return whole_segment_steps(t, float(self.system.dt), segment)


def _domain(dims: Dimensions, margin: float = 0.02):
    rs = dims.screen_radius
    top = rs + (dims.chute_height if dims.inlet_opening else 0.0) + margin
    if dims.periodic:  # x: exactly one period
        return ((0.0, -rs - margin, -rs - margin), (dims.length, rs + margin, top))
    return ((-margin, -rs - margin, -rs - margin), (dims.outlet_x + margin, rs + margin, top))


def perforated_area(dims: Dimensions) -> float:
    """Screen area (m^2) where flesh can pass: the screen less the inlet opening's strip."""
    rs = dims.screen_radius
    if not dims.inlet_opening:
        return 2.0 * math.pi * rs * dims.length
    strip = 2.0 * rs * math.asin(0.5 * dims.inlet_width / rs)  # arc length of the opening
    return (2.0 * math.pi * rs - strip) * dims.inlet_length + 2.0 * math.pi * rs * (dims.length - dims.inlet_length)


def feed_region(dims: Dimensions, feed_radius: float, margin: float = 2e-3):
    """``(box, about_axis)``, the factory's insertion cells: the upper part of the inlet chute
    (``about_axis`` None), or, with a closed screen (no ``inlet_opening``), the annulus from the
    shaft to ``feed_radius`` over the inlet length (the insertion waits while a blade or a body
    is in a cell, ``factory.insert``)."""
    rs = dims.screen_radius
    if not dims.inlet_opening:
        lo = (margin, -feed_radius, -feed_radius)
        hi = (dims.inlet_length - margin, feed_radius, feed_radius)
        return (lo, hi), (dims.shaft_radius + margin, feed_radius)
    lo = (margin, -0.5 * dims.inlet_width + margin, rs + 0.02)
    hi = (dims.inlet_length - margin, 0.5 * dims.inlet_width - margin, rs + dims.chute_height - margin)
    return (lo, hi), None


def device_params(design: Design, dims: Dimensions, materials: MaterialTable, walls: tuple,
                  config: SeparatorConfig, dtype, n_seeds: int = 0, plan: int = 0) -> DeviceParams:
    names = [w.name for w in walls]
    steel = materials.index("steel")
    E, nu = np.asarray(materials.youngs), np.asarray(materials.poisson)
    est = effective_youngs(E, nu, E[steel], nu[steel])
    f = lambda v: jnp.asarray(v, dtype)
    # the plan's scratch draws: one uniform per seed clump, from its own stream of the plan
    u = np.random.default_rng([int(plan), 0x5C7A]).random(max(int(n_seeds), 0))
    drain = beta = drain_speed = None
    if config.pulp_drain is not None:
        drain, beta, drain_speed = f(config.pulp_drain), f(config.pulp_drain_exponent), f(config.pulp_drain_speed)
    return DeviceParams(design=design, outlet_x=f(dims.outlet_x), screen_radius=f(dims.screen_radius), pulp_drain=drain,
                        pulp_drain_exponent=beta, pulp_drain_speed=drain_speed,
                        damage=damage_mod.damage_params(config.scratch_scale, dtype=dtype, measure=config.scratch_measure), scratch_u=f(u),
                        hole_radius=f(0.5 * dims.hole_diameter), sieve_tolerance=f(config.sieve_tolerance),
                        lost_margin=f(config.lost_margin), steel_estar=f(est), dims=dims,
                        seed_material=materials.index("seed"), flesh_material=materials.index("flesh"),
                        pulp_material=materials.index("pulp") if "pulp" in materials.names else -1,
                        screen_wall=names.index("screen"),
                        scraper_walls=tuple(k for k, nm in enumerate(names) if nm in ("scrapers", "pads")),
                        steel_walls=tuple(k for k, w in enumerate(walls) if w.material == steel), n_walls=len(walls))


def sizing_lattice(n: int, spacing: float, box, period: float = 0.0) -> np.ndarray:
    """(n, 3) points of a simple cubic lattice of ``spacing`` centred in ``box`` (3,): the dense
    packing the neighbour and cell lists are sized for. Along a periodic x (``period`` > 0) the
    lattice spans at most whole periods' worth of columns that fit, so it never folds onto
    itself (a folded lattice doubles the occupancy and the list width)."""
    box = np.asarray(box, float)
    side = int(math.ceil(n ** (1.0 / 3.0))) + 1
    nx = min(side, max(int(math.floor(period / spacing)), 1)) if period else side
    nyz = int(math.ceil(math.sqrt(n / nx))) + 1
    k = np.arange(n)
    g = np.stack([k % nx, (k // nx) % nyz, k // (nx * nyz)], 1) * spacing
    return g + 0.5 * (box - g.max(0))[None, :]


def size_neighbours(system: System, state: State, spacing: float) -> State:
    """Neighbour list (and cell list) sized for a dense packing of every slot at ``spacing``
    (``sizing_lattice``): the run starts empty (everything is fed later), so the initial
    allocation would be too small and every growth would re-allocate and re-compile."""
    n = state.particles.capacity
    box = np.asarray(system.hi) - np.asarray(system.lo)
    g = sizing_lattice(n, spacing, box, system.neighbour.period)
    nbrs = system.allocate(jnp.asarray(g, system.lo.dtype))
    p = state.particles
    nbrs = nbrs.update(search_positions(p.pos, p.active, system.lo, system.park))
    from ..contact import ContactHistory
    return replace(state, nbrs=nbrs, pair_hist=ContactHistory.zeros(nbrs.idx.shape, p.pos.dtype))


def build_separator(config: SeparatorConfig = SLICE, speed=110.0, gap=3.0, angle=5.0, plan: int = 0,
                    materials: MaterialTable | None = None, dtype=jnp.float32, feed_mass: float | None = None,
                    flesh_options: dict | None = None) -> Separator:
    """A ready device run: validated design, walls, the mixture fed through the inlet chute at
    ``config.feed_rate``, the composed step (mixture + device). ConfigError names a bad field."""
    config.validate()
    dims = config.dims
    design = make_design(speed, gap, angle, dims, dtype)
    mats = materials if materials is not None else paper_materials(dtype=dtype)
    if config.pulp_cohesion is not None:
        mats = with_pulp(mats, config.pulp_cohesion)
    walls = device_walls(design, dims, mats, pad_material=config.pad_material, dtype=dtype)
    mass = config.feed_mass if feed_mass is None else float(feed_mass)
    rate = mass / config.feed_time
    region, about_axis = feed_region(dims, config.feed_radius)
    mix = factory_mod.mixture(mats, mass, config.seed_fraction, region, rate=rate, plan=plan, about_axis=about_axis,
                              free_cells=config.free_cells, candidates=config.feed_candidates,
                              velocity=(0.0, 0.0, -config.feed_speed), flesh_options=flesh_options, dtype=dtype)
    return build_from_mixture(config, design, mix, mats, walls, dtype, plan=plan)


def build_from_mixture(config: SeparatorConfig, design: Design, mix, mats, walls, dtype, plan: int = 0) -> Separator:
    dims = config.dims
    from ..engine import max_time_step
    from ..contact import hertz_mindlin, hertz_mindlin_jkr
    probe = replace(mix.particles, active=jnp.ones_like(mix.particles.active))
    dt = config.dt_fraction * min(max_time_step(probe, mats), bonds_mod.critical_time_step(mix.bonds, probe))
    pair_law = hertz_mindlin_jkr()
    wall_law = hertz_mindlin(smoothing=config.smoothing)
    dp = device_params(design, dims, mats, walls, config, dtype, n_seeds=mix.clumps.count, plan=plan)
    system, state = mixture_mod.build(mix, mats, dt, walls=walls, pair_law=pair_law, wall_law=wall_law,
                                      domain=_domain(dims), skin=config.skin, modules=((MODULE, dp),),
                                      period=dims.length if dims.periodic else 0.0)
    state = size_neighbours(system, state, config.neighbour_spacing)
    return Separator(config=config, design=design, system=system, state=state, step=device_step, mixture=mix,
                     dims=dims)


def build_custom(config: SeparatorConfig, particles, materials: MaterialTable, speed=110.0, gap=3.0, angle=5.0,
                 dt: float | None = None, bonds=None, clumps=None, insert=None, walls: tuple | None = None,
                 dtype=None) -> Separator:
    """A device run on a given particle set (tests, studies): ``bonds``, ``clumps``, ``insert`` as
    ``mixture.build_parts`` takes them; ``walls`` default to the device's. The neighbour list is
    sized from the particles as given."""
    config.validate()
    dims = config.dims
    dtype = dtype or particles.pos.dtype
    design = make_design(speed, gap, angle, dims, dtype)
    if walls is None:
        walls = device_walls(design, dims, materials, pad_material=config.pad_material, dtype=dtype)
    from ..contact import hertz_mindlin, hertz_mindlin_jkr
    from ..engine import max_time_step
    probe = replace(particles, active=jnp.ones_like(particles.active))
    if dt is None:
        dt_b = bonds_mod.critical_time_step(bonds[0], probe) if bonds is not None else float("inf")
        dt = config.dt_fraction * min(max_time_step(probe, materials), dt_b)
    dt = float(dt)
    n_seeds = clumps[0].count if clumps is not None else 0
    dp = device_params(design, dims, materials, walls, config, dtype, n_seeds=n_seeds)
    system, state = mixture_mod.build_parts(
        particles, materials, dt, bonds=bonds, clumps=clumps, insert=insert, walls=walls,
        pair_law=hertz_mindlin_jkr(), wall_law=hertz_mindlin(smoothing=config.smoothing), domain=_domain(dims),
        skin=config.skin, modules=((MODULE, dp),), period=dims.length if dims.periodic else 0.0)
    # Spheres active from the start are fed at step 0.
    state = _device_update_jit(system, state, advance=False)
    return Separator(config=config, design=design, system=system, state=state, step=device_step, mixture=None,
                     dims=dims)


def set_design(system: System, design: Design) -> System:
    """``system`` with the design's leaves in the walls and the device parameters (differentiable:
    use it inside the function you differentiate)."""
    dp = device_params_of(system)
    walls = with_design(system.walls, design, dp.dims)
    return modules.with_params(replace(system, walls=walls), MODULE, replace(dp, design=design))


# ---------------------------------------------------------------- the host driver

def whole_segment_steps(machine_time: float, dt: float, segment: int) -> int:
    """Steps for ``machine_time`` rounded up to whole segments: a shorter last segment would
    compile the segment a second time (~1 min)."""
    return int(math.ceil(round(machine_time / dt, 6) / segment)) * segment
