"""Geometry of the seed–flesh separation device as signed-distance functions of the design.

Frame: the drum axis is +x, from the inlet end wall (x = 0) to the seed outlet (x = L); gravity
is -z. The roller turns at omega = 2 pi A / 60 rad/s about +x (right-handed).

Design parameters (the paper's factors, Table 6), array leaves in the paper's units so that
``jax.grad`` of an outcome is per r/min, per mm and per degree:
    A  ``speed``  roller speed, r/min         (paper range 70–150)
    B  ``gap``    scraper tip to screen, mm   (paper range 1–5)
    C  ``angle``  scraper inclination, deg    (paper range 0–10)

Parts (paper section 2.1.2 and Figure 3; dimensions the paper does not give are ``Dimensions``
fields with the values below, chosen and exposed):
* Screen: a cylinder of inner radius R_s = 150 mm (paper: diameter 300 mm) perforated with
  round holes of 6 mm (paper) on an equilateral-triangle (60° staggered) pattern: 104 holes round
  the circumference (circumferential pitch p = 2 pi R_s / 104 = 9.06 mm, hole rows every
  p sqrt(3)/2 = 7.85 mm along the axis, alternate rows shifted by p/2). Open-area fraction
  phi = (pi d^2 / 4) / (p . p sqrt(3)/2) = 0.397 (a common 6 mm / 9 mm staggered sheet gives
  0.40). For contact the screen is a smooth cylinder; the holes act through the sieving rule
  (``Dimensions.hole_offset`` and ``separator``), not through the contact geometry, so that the
  contact force stays a smooth function of the design.
* Inlet: an opening in the top of the screen at the inlet end (``inlet_length`` x
  ``inlet_width``) under a rectangular chute of height ``chute_height``; the chute's walls are
  the faces of the box cut out of the screen (SDF difference), so the mixture dropped into it
  falls into the drum.
* Roller shaft: a cylinder of radius ``shaft_radius`` = 30 mm (not in the paper).
* Three scrapers 120° apart. Each is a steel blade of thickness ``blade_thickness`` = 4 mm
  (not in the paper) from the shaft to R_tip - ``pad_height``, carrying at its tip a silicone pad
  10 mm thick (paper: "10 mm thick soft silicone pad ... in the center of the scrapers"; here
  the pad is centred on the blade plane, thicker than the blade, ``pad_height`` = 20 mm radial,
  not in the paper). The pad's outer face is the arc rho = R_tip = R_s - B, so the tip is
  exactly B from the screen at every rotation angle and every axial position.
  Inclination C: each blade is rotated about its radial line by C, i.e. its tip runs on a helix
  of helix angle C (theta_blade(x) = theta_k + kappa x, kappa = -tan(C) / R_tip; the sign makes
  the blade's leading face push the mixture towards +x, the seed outlet, for omega > 0). A flat
  plate tilted by C would cut the screen at its ends (its edge leaves the tip circle by
  (L sin C / 2)^2 / (2 R_tip)); the helical strip keeps the gap B everywhere.
  Without ``inlet_opening`` the screen is closed all round and the mixture is fed inside the
  drum (``separator.feed_region``): a slice of the machine downstream of its inlet, where the
  material arrives along the axis, not through an opening over the slice's whole length.
* End wall at the inlet (the plane x = 0). The seed end (x = L) is open: it is the seed outlet.

Periodic slice (``Dimensions.periodic``): an axial slice of the machine, periodic along x with
period L (a whole number of the hole pattern's axial period 2 p_x). No end wall; the inlet
opening and chute run the whole slice. A helix is screw-periodic, not translation-periodic, so
the blades are helical segments of length L / ``helix_segments``, each centred on the blade's
straight mid-plane: every face keeps the helix angle C (the axial push), and the blade's face
jumps back by ``seam_jump`` = tan(C) L / n_seg at the tip between segments (bounded, for the
paper's range C <= 10 deg, by a stated fraction of the smallest sphere radius; see
``separator.SLICE``).

Scraper SDF: in the blade's frame, rho = |(y, z)|, phi = angle from the nearest blade's
mid-plane (wrapped to [-pi/3, pi/3)), u = rho sin(phi) cos(psi) the distance from the blade's
helicoidal mid-surface (cos psi = 1 / sqrt(1 + (kappa rho)^2) corrects for the helix angle psi
at radius rho); the blade cross-section is the rectangle rho in [rho_0, rho_1], |u| <= h, with
the 2-D box SDF in (rho, u). It is exact on the faces and to O(phi^2) near them, where contacts
are evaluated.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from ..contact.base import safe_norm
from ..errors import ConfigError
from ..geometry import Box, CylinderInside, CylinderOutside, Difference, Plane, RigidMotion, Wall
from ..pytree import pytree_dataclass, static_field

#: Paper's factor ranges (Table 6) — the design study's region, not a validity limit.
PAPER_RANGE = {"speed": (70.0, 150.0), "gap": (1.0, 5.0), "angle": (0.0, 10.0)}
#: Largest roller speed accepted (r/min): beyond it the tip speed passes 10 m/s, far outside
#: what the machine or the paper's contact data describe.
MAX_SPEED_RPM = 600.0
#: Largest inclination accepted (deg): at 45 deg the blade is as much a screw flight as a scraper.
MAX_ANGLE_DEG = 45.0


@dataclasses.dataclass(frozen=True)
class Dimensions:
    """Fixed dimensions of the device (metres). Values marked (paper) are section 2.1.2."""

    length: float = 1.150  # axial length of screen and roller (paper: scraper length 1150 mm)
    screen_radius: float = 0.150  # (paper: screen diameter 300 mm)
    hole_diameter: float = 0.006  # (paper: aperture 6 mm)
    holes_around: int = 104  # holes round the circumference (60° staggered pattern)
    shaft_radius: float = 0.030
    blade_thickness: float = 0.004
    pad_thickness: float = 0.010  # (paper: 10 mm silicone pad)
    pad_height: float = 0.020  # radial height of the pad
    inlet_length: float = 0.150  # axial length of the inlet opening, from x = 0
    inlet_width: float = 0.120  # width (y) of the inlet opening and chute
    chute_height: float = 0.120  # height of the chute above the top of the screen
    outlet_margin: float = 0.0  # the seed outlet plane is x = length + outlet_margin
    periodic: bool = False  # an axial slice periodic along x (module docstring)
    helix_segments: int = 1  # helical blade segments per period (periodic slice only)
    axial_path: float = 0.850  # m, inlet-to-outlet path of the machine (1150 - 300 mm); periodic slice
    rows_along_axis: bool = False  # hole rows run along the axis (else round the circumference)
    inlet_opening: bool = True  # False: the screen is closed all round and the feed is inside the drum
    outlet_wall: bool = False  # a non-periodic drum closed at x = L by an end wall: no seed outlet

    @property
    def circumferential_pitch(self) -> float:
        return 2.0 * math.pi * self.screen_radius / self.holes_around

    @property
    def row_pitch(self) -> float:
        return self.circumferential_pitch * math.sqrt(3.0) / 2.0

    @property
    def rows_around(self) -> int:
        """Hole rows round the circumference when the rows run along the axis: the even number
        nearest to 2 pi R_s / (p sqrt(3) / 2), p the hole pitch along a row (``circumferential_pitch``)."""
        return 2 * max(1, round(math.pi * self.screen_radius / self.row_pitch))

    @property
    def row_spacing_around(self) -> float:
        """Arc length (m) between neighbouring rows that run along the axis."""
        return 2.0 * math.pi * self.screen_radius / self.rows_around

    @property
    def axial_period(self) -> float:
        """Axial period (m) of the hole pattern: two rows (rows round the circumference) or one
        hole pitch (rows along the axis)."""
        return self.circumferential_pitch if self.rows_along_axis else 2.0 * self.row_pitch

    @property
    def open_area(self) -> float:
        """Open-area fraction of the perforated screen."""
        cell = (self.circumferential_pitch * self.row_spacing_around if self.rows_along_axis
                else self.circumferential_pitch * self.row_pitch)
        return math.pi * self.hole_diameter ** 2 / 4.0 / cell

    @property
    def outlet_x(self) -> float:
        return self.length + self.outlet_margin

    @property
    def gap_clearance_mm(self) -> float:
        """Largest gap B (mm) that leaves a scraper with a pad: R_s - R_shaft - pad height."""
        return 1e3 * (self.screen_radius - self.shaft_radius - self.pad_height)

    def validate(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "outlet_margin":
                ok = v >= 0
            elif f.name in ("periodic", "rows_along_axis", "inlet_opening", "outlet_wall"):
                ok = isinstance(v, bool)
            elif f.name == "helix_segments":
                ok = isinstance(v, int) and v >= 1
            else:
                ok = v > 0 and math.isfinite(v)
            if not ok:
                raise ConfigError(f"dimensions.{f.name}: must be finite and > 0 (>= 0 for outlet_margin), got {v}")
        if self.hole_diameter >= self.circumferential_pitch:
            raise ConfigError(f"dimensions.hole_diameter: {self.hole_diameter} m must be smaller than the hole pitch "
                              f"{self.circumferential_pitch:.4f} m")
        if self.shaft_radius + self.pad_height >= self.screen_radius:
            raise ConfigError("dimensions.shaft_radius: shaft + pad must fit inside the screen radius")
        if self.periodic:
            period = self.axial_period
            k = self.length / period
            if abs(k - round(k)) > 1e-9 or round(k) < 1:
                raise ConfigError(f"dimensions.length: a periodic slice must be a whole number of the hole pattern's "
                                  f"axial period {period:.6f} m, got {self.length} m")
        if self.outlet_wall and self.periodic:
            raise ConfigError("dimensions.outlet_wall: a periodic slice has no end walls (outlet_wall must be False "
                              "with periodic True)")
        if self.inlet_width >= 2 * self.screen_radius or (self.inlet_length >= self.length and not self.periodic):
            raise ConfigError("dimensions.inlet_width/inlet_length: the inlet must fit on the screen "
                              f"(width < {2 * self.screen_radius} m, length < {self.length} m)")
        return self

    # ------------------------------------------------------------ the hole pattern

    def hole_offset(self, x):
        """Distance (m, on the unrolled screen) from the radial projection of the point x (3,) to the
        nearest hole centre. Rows j sit at x_j = (j + 1/2) p_x; row j's holes at arc length
        s = (j mod 2) p/2 + k p; the two rows either side of x are checked (that finds the nearest
        centre of a triangular lattice).

        ``rows_along_axis``: the same lattice turned by 90 deg on the unrolled screen: rows j at
        arc length s_j = (j + 1/2) q (q = ``row_spacing_around``, an even number of rows, so the
        pattern closes round the screen), row j's holes at x = (j mod 2) p/2 + k p. Then every
        circumferential line meets a hole within two rows; with rows round the circumference
        a sphere sliding round at an x between two rows (more than d/2 from both) never does."""
        p, px, rs = self.circumferential_pitch, self.row_pitch, self.screen_radius
        yy, zz = x[1], x[2]
        on_axis = (yy * yy + zz * zz) <= 0
        s = rs * jnp.arctan2(jnp.where(on_axis, 1.0, zz), jnp.where(on_axis, 1.0, yy))
        if self.rows_along_axis:
            circ = 2.0 * math.pi * rs
            return _row_lattice_distance(jnp.mod(s, circ), x[0], self.row_spacing_around, p, wrap=circ)
        return _row_lattice_distance(x[0], s, px, p)


def _row_lattice_distance(across, along, spacing, pitch, wrap: float = 0.0):
    """Distance from the point (across, along) to the nearest centre of a staggered lattice:
    rows j at across = (j + 1/2) ``spacing``, row j's centres at along = (j mod 2) pitch/2 + k
    pitch; the two rows either side are checked. ``wrap`` > 0: ``across`` is periodic with that
    length (the rows close round the screen)."""
    j0 = jnp.floor(across / spacing - 0.5)
    best = jnp.inf
    for dj in (0.0, 1.0):
        j = j0 + dj
        d_across = across - (j + 0.5) * spacing
        if wrap:
            d_across = jnp.mod(d_across + 0.5 * wrap, wrap) - 0.5 * wrap
        off = jnp.where(jnp.mod(j, 2.0) > 0.5, 0.5 * pitch, 0.0)
        d_along = along - (off + pitch * jnp.round((along - off) / pitch))
        best = jnp.minimum(best, d_across ** 2 + d_along ** 2)
    return jnp.sqrt(best)


@pytree_dataclass
class Design:
    """The three factors as array leaves, in the paper's units (r/min, mm, deg)."""

    speed: jnp.ndarray  # A, r/min
    gap: jnp.ndarray  # B, mm
    angle: jnp.ndarray  # C, deg

    @property
    def omega(self):
        """Roller angular speed (rad/s) about +x."""
        return 2.0 * jnp.pi * self.speed / 60.0

    @property
    def gap_m(self):
        return self.gap * 1e-3

    @property
    def angle_rad(self):
        return self.angle * (jnp.pi / 180.0)


def validate_design(speed, gap, angle, dims: Dimensions) -> None:
    """ConfigError naming the factor when A, B or C is outside its physical range."""
    for name, v in (("speed", speed), ("gap", gap), ("angle", angle)):
        if not np.isfinite(float(v)):
            raise ConfigError(f"{name}: must be finite, got {v}")
    if not (0.0 < float(speed) <= MAX_SPEED_RPM):
        raise ConfigError(f"speed (A): roller speed must be in (0, {MAX_SPEED_RPM}] r/min, got {speed} "
                          f"(paper range {PAPER_RANGE['speed']})")
    clearance = dims.gap_clearance_mm
    if not (0.0 < float(gap) < clearance):
        raise ConfigError(f"gap (B): scraper-screen gap must be in (0, {clearance:.1f}) mm (the clearance "
                          f"between screen, shaft and pad), got {gap} mm (paper range {PAPER_RANGE['gap']})")
    if not (-MAX_ANGLE_DEG < float(angle) < MAX_ANGLE_DEG):
        raise ConfigError(f"angle (C): scraper inclination must be in ({-MAX_ANGLE_DEG}, {MAX_ANGLE_DEG}) deg, "
                          f"got {angle} (paper range {PAPER_RANGE['angle']})")


def make_design(speed=110.0, gap=3.0, angle=5.0, dims: Dimensions | None = None, dtype=jnp.float32) -> Design:
    """Validated ``Design`` (ConfigError naming the factor otherwise)."""
    validate_design(speed, gap, angle, dims or Dimensions())
    f = lambda v: jnp.asarray(v, dtype)
    return Design(speed=f(speed), gap=f(gap), angle=f(angle))


def _box2(a, ha, b, hb):
    """2-D box SDF of |a| <= ha, |b| <= hb (positive outside)."""
    qa, qb = jnp.abs(a) - ha, jnp.abs(b) - hb
    outside = safe_norm(jnp.stack([jnp.maximum(qa, 0.0), jnp.maximum(qb, 0.0)]))
    return outside + jnp.minimum(jnp.maximum(qa, qb), 0.0)


@pytree_dataclass
class HelicalScrapers:
    """``count`` helical blades (solid), positive outside. Body frame: blade k's mid-surface is
    theta = 2 pi k / count + twist x. ``part``: 'all' (blade and pad), 'blade' or 'pad'."""

    tip_radius: jnp.ndarray  # () R_tip = R_s - B
    twist: jnp.ndarray  # () kappa (rad/m)
    root_radius: jnp.ndarray  # () inner end of the blade (inside the shaft)
    pad_height: jnp.ndarray  # ()
    blade_half: jnp.ndarray  # () half thickness of the steel blade
    pad_half: jnp.ndarray  # () half thickness of the pad
    count: int = static_field(default=3)
    part: str = static_field(default="all")
    segment: float = static_field(default=0.0)  # m, helical segment length (0: one continuous helix)

    def frame(self, x):
        """(rho, u): radius and signed distance from the nearest blade's mid-surface."""
        yy, zz = x[1], x[2]
        r2 = yy * yy + zz * zz
        on_axis = r2 <= 1e-24
        rho = safe_norm(x[1:3])
        theta = jnp.arctan2(jnp.where(on_axis, 1.0, zz), jnp.where(on_axis, 1.0, yy))
        sector = 2.0 * jnp.pi / self.count
        xs = x[0] - self.segment * jnp.round(x[0] / self.segment) if self.segment else x[0]
        phi = theta - self.twist * xs
        phi = phi - sector * jnp.round(phi / sector)
        cos_psi = 1.0 / jnp.sqrt(1.0 + (self.twist * rho) ** 2)
        return rho, rho * jnp.sin(phi) * cos_psi

    def distance(self, x):
        rho, u = self.frame(x)
        r_mid = self.tip_radius - self.pad_height
        d_pad = _box2(rho - (self.tip_radius - 0.5 * self.pad_height), 0.5 * self.pad_height, u, self.pad_half)
        d_blade = _box2(rho - 0.5 * (self.root_radius + r_mid), 0.5 * (r_mid - self.root_radius), u, self.blade_half)
        if self.part == "pad":
            return d_pad
        if self.part == "blade":
            return d_blade
        return jnp.minimum(d_pad, d_blade)


def scraper_twist(design: Design, dims: Dimensions):
    """kappa = -tan(C) / R_tip (rad/m): the tip helix has helix angle C, conveying towards +x."""
    return -jnp.tan(design.angle_rad) / (dims.screen_radius - design.gap_m)


def seam_jump(design: Design, dims: Dimensions):
    """Tangential jump (m) of the blade face at the tip between helical segments of a periodic
    slice, tan(C) L / n_seg (0 for a continuous helix)."""
    if not dims.periodic:
        return jnp.zeros_like(design.angle)
    return jnp.abs(jnp.tan(design.angle_rad)) * dims.length / dims.helix_segments


def screen_shape(dims: Dimensions, dtype=jnp.float32):
    """The screen (free inside rho < R_s) with the inlet opening and chute cut out of it (a
    closed cylinder without ``inlet_opening``)."""
    rs = dims.screen_radius
    cyl = CylinderInside(jnp.zeros(3, dtype), jnp.array([1.0, 0.0, 0.0], dtype), jnp.asarray(rs, dtype))
    if not dims.inlet_opening:
        return cyl
    z_lo = math.sqrt(rs ** 2 - (0.5 * dims.inlet_width) ** 2) - 0.01  # below the opening's edges
    z_hi = rs + dims.chute_height
    # a periodic slice's opening runs along the whole axis: a box far longer than any unwrapped x
    x_half = 1e3 if dims.periodic else 0.5 * dims.inlet_length
    chute = Box(center=jnp.array([0.0 if dims.periodic else 0.5 * dims.inlet_length, 0.0, 0.5 * (z_lo + z_hi)], dtype),
                half=jnp.array([x_half, 0.5 * dims.inlet_width, 0.5 * (z_hi - z_lo)], dtype),
                rotation=jnp.eye(3, dtype=dtype))
    return Difference(base=cyl, cut=chute)


def in_chute(x, dims: Dimensions):
    """True where the point is in the inlet chute's column above the drum (outside the screen)."""
    if not dims.inlet_opening:
        return jnp.zeros(x.shape[:-1], bool)
    if dims.periodic:
        return (jnp.abs(x[..., 1]) <= 0.5 * dims.inlet_width) & (x[..., 2] > 0.0)
    return ((x[..., 0] >= 0.0) & (x[..., 0] <= dims.inlet_length) & (jnp.abs(x[..., 1]) <= 0.5 * dims.inlet_width)
            & (x[..., 2] > 0.0))


def device_walls(design: Design, dims: Dimensions, materials, pad_material: str | None = None,
                 dtype=jnp.float32) -> tuple:
    """The device's walls: (screen, inlet_wall[, outlet_wall], shaft, scrapers[, pads]); a periodic
    slice has no end wall, a drum with ``dims.outlet_wall`` a second one at x = L (normal -x).

    All of steel (the paper models every part as 304 steel, section 2.2.2); with ``pad_material``
    (a material name in ``materials``) the pads are a separate wall of that material.
    """
    steel = materials.index("steel")
    fixed = RigidMotion.fixed(dtype)
    ex = jnp.array([1.0, 0.0, 0.0], dtype)
    roller = RigidMotion(origin=jnp.zeros(3, dtype), axis=ex, omega=design.omega.astype(dtype),
                         velocity=jnp.zeros(3, dtype))
    screen = Wall(screen_shape(dims, dtype), fixed, steel, "screen")
    inlet = Wall(Plane(jnp.zeros(3, dtype), ex), fixed, steel, "inlet_wall")
    shaft = Wall(CylinderOutside(jnp.zeros(3, dtype), ex, jnp.asarray(dims.shaft_radius, dtype)), roller, steel, "shaft")
    f = lambda v: jnp.asarray(v, dtype)
    common = dict(tip_radius=(dims.screen_radius - design.gap_m).astype(dtype),
                  twist=scraper_twist(design, dims).astype(dtype), root_radius=f(0.5 * dims.shaft_radius),
                  pad_height=f(dims.pad_height), blade_half=f(0.5 * dims.blade_thickness),
                  pad_half=f(0.5 * dims.pad_thickness),
                  segment=dims.length / dims.helix_segments if dims.periodic else 0.0)
    outlet = Wall(Plane(jnp.asarray([dims.length, 0.0, 0.0], dtype), -ex), fixed, steel, "outlet_wall")
    fixed_parts = ((screen, shaft) if dims.periodic else
                   (screen, inlet, outlet, shaft) if dims.outlet_wall else (screen, inlet, shaft))
    if pad_material is None:
        return fixed_parts + (Wall(HelicalScrapers(**common, part="all"), roller, steel, "scrapers"),)
    pad = materials.index(pad_material)
    return fixed_parts + (Wall(HelicalScrapers(**common, part="blade"), roller, steel, "scrapers"),
                          Wall(HelicalScrapers(**common, part="pad"), roller, pad, "pads"))


def with_design(walls: tuple, design: Design, dims: Dimensions) -> tuple:
    """``walls`` (from ``device_walls``) with the design leaves replaced: no rebuild, no recompile."""
    out = []
    for w in walls:
        if isinstance(w.shape, HelicalScrapers):
            dt = w.shape.tip_radius.dtype
            shape = dataclasses.replace(w.shape, tip_radius=(dims.screen_radius - design.gap_m).astype(dt),
                                        twist=scraper_twist(design, dims).astype(dt))
            w = dataclasses.replace(w, shape=shape,
                                    motion=dataclasses.replace(w.motion, omega=design.omega.astype(dt)))
        elif w.name == "shaft":
            w = dataclasses.replace(w, motion=dataclasses.replace(w.motion, omega=design.omega.astype(w.motion.omega.dtype)))
        out.append(w)
    return tuple(out)
