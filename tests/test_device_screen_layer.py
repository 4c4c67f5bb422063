"""The screen-layer census of a snapshot: spheres against the screen by kind, the flesh among
them over a hole, the flesh in radial bands; constructed positions with known answers."""
import math

import numpy as np
import pytest

from jaxdem.device import io as dio
from jaxdem.device.separator import SLICE_CLOSED

DIMS = SLICE_CLOSED.dims


def _at(x, theta, r, inset):
    rho = DIMS.screen_radius - r - inset
    return [x, rho * math.cos(theta), rho * math.sin(theta)]


def test_census_of_constructed_spheres():
    p, px, rs = DIMS.circumferential_pitch, DIMS.row_pitch, DIMS.screen_radius
    hole = (0.5 * px, 0.0)  # row 0's hole at arc length 0
    between = (0.5 * px, 0.5 * p / rs)  # half a pitch along the row: 4.5 mm from both holes > d/2
    r = 2e-3
    pos = [_at(*hole, r, 1e-4),  # flesh at the screen over a hole
           _at(*between, r, 1e-4),  # flesh at the screen, not over a hole
           _at(px, 1.0, r, 0.4e-3),  # flesh within 0.5 mm (x between two rows: over no hole)
           _at(px, 2.0, r, 0.6e-3),  # flesh 0.6 mm off: not at the screen, within 10 mm
           _at(px, 3.0, r, 0.02),  # flesh 20 mm in
           _at(px, -1.0, r, 0.05),  # flesh 50 mm in
           _at(px, -2.0, 1.78e-3, 1e-4)]  # a seed member at the screen
    snap = {"time": 0.5, "pos": np.array(pos), "radius": np.array([r] * 6 + [1.78e-3]),
            "kind": np.array([1] * 6 + [0])}
    c = dio.screen_layer(snap, DIMS)
    for q in (50, 90):  # one seed sphere 1.78 + 0.1 mm in (float rounding of the position: 1e-12)
        assert abs(c.pop(f"seed_depth_p{q}_mm") - 1.88) < 1e-9
    assert c == {"time_s": 0.5, "flesh": 6, "seed": 1, "flesh_at_screen": 3, "seed_at_screen": 1,
                 "flesh_at_screen_over_hole": 1, "flesh_beyond_30mm": 1, "flesh_within_30mm": 5,
                 "flesh_within_10mm": 4}


def test_seed_bed_depth_is_the_percentile_of_the_seed_centres_depth():
    depths = np.arange(1, 11) * 1e-3  # seed centres 1..10 mm inside the screen
    pos = [_at(0.01, 0.3 * k, 0.0, d) for k, d in enumerate(depths)]
    snap = {"time": 0.1, "pos": np.array(pos), "radius": np.full(10, 1.78e-3), "kind": np.zeros(10, int)}
    c = dio.screen_layer(snap, DIMS)
    assert abs(c["seed_depth_p50_mm"] - 5.5) < 1e-9 and abs(c["seed_depth_p90_mm"] - 9.1) < 1e-9
    none = dio.screen_layer(dict(snap, kind=np.ones(10, int)), DIMS)
    assert none["seed_depth_p50_mm"] is None and none["seed_depth_p90_mm"] is None


def test_bed_distribution_of_constructed_spheres():
    # flesh: 4 spheres 2, 4, 6, 8 mm inside the screen, two above the axis, turning at
    # v_t = +1, +1, +3, -1 m/s; one seed sphere below the axis at rest
    depths, thetas, vts = [2e-3, 4e-3, 6e-3, 8e-3], [0.5, 2.0, -0.5, -2.0], [1.0, 1.0, 3.0, -1.0]
    pos, vel = [], []
    for d, th, vt in zip(depths, thetas, vts):
        pos.append(_at(0.01, th, 0.0, d))
        vel.append([0.2, -vt * math.sin(th), vt * math.cos(th)])  # +theta about +x, plus axial drift
    pos.append(_at(0.01, -1.5, 0.0, 0.03))
    vel.append([0.0, 0.0, 0.0])
    snap = {"time": 0.7, "pos": np.array(pos), "velocity": np.array(vel), "kind": np.array([1, 1, 1, 1, 0])}
    b = dio.bed_distribution(snap, DIMS)
    f, s = b["flesh"], b["seed"]
    assert b["time_s"] == 0.7 and f["count"] == 4 and s["count"] == 1
    assert abs(f["depth_p50_mm"] - 5.0) < 1e-9 and abs(f["depth_p10_mm"] - 2.6) < 1e-9
    assert abs(f["depth_p90_mm"] - 7.4) < 1e-9
    assert f["above_axis_share"] == 0.5 and s["above_axis_share"] == 0.0
    assert abs(f["tangential_speed_p50_m_s"] - 1.0) < 1e-12 and abs(s["tangential_speed_p50_m_s"]) < 1e-15
    assert abs(s["depth_p50_mm"] - 30.0) < 1e-9
    empty = dio.bed_distribution(dict(snap, kind=np.ones(5, int)), DIMS)["seed"]
    assert empty["count"] == 0 and empty["depth_p50_mm"] is None and empty["tangential_speed_p50_m_s"] is None
    assert "co_rotating_share" not in f
    # a roller turning so that the first flesh sphere (v_t 1 m/s at rho = R_s - 2 mm) moves with it;
    # the second (same v_t, 2 mm deeper) is 1.4 % off its rate, the third 3x, the fourth backwards
    rho0 = DIMS.screen_radius - 2e-3
    b = dio.bed_distribution(snap, DIMS, omega=1.0 / rho0)
    assert b["flesh"]["co_rotating_share"] == 0.5 and b["seed"]["co_rotating_share"] == 0.0
    assert dio.bed_distribution(dict(snap, kind=np.ones(5, int)), DIMS, omega=1.0)["seed"]["co_rotating_share"] is None


def test_axial_profile_of_constructed_spheres():
    """Per axial third: counts by kind, mass from density and radius, the mass-weighted mean v_x;
    a periodic slice takes x modulo its length; a sphere past a drum's outlet is left out."""
    from jaxdem.device.io import axial_profile
    L = 0.09
    pos = np.array([[0.01, 0, -0.1], [0.02, 0, -0.1], [0.04, 0, -0.1], [0.08, 0, -0.1], [0.095, 0, -0.1]])
    vel = np.array([[0.1, 0, 0], [0.3, 0, 0], [0.05, 0, 0], [-0.2, 0, 0], [1.0, 0, 0]])
    radius = np.array([1e-3, 2e-3, 1e-3, 1e-3, 1e-3])
    material = np.array([0, 1, 1, 0, 0])
    snap = {"time": 0.5, "pos": pos, "velocity": vel, "radius": radius, "material": material,
            "kind": np.where(material == 0, 0, 1)}
    density = np.array([1000.0, 500.0])
    prof = axial_profile(snap, L, density)
    b0, b1, b2 = prof["bins"]
    assert (b0["seed"], b0["flesh"], b1["flesh"], b2["seed"]) == (1, 1, 1, 1)
    m0, m1 = 1000.0 * 4 / 3 * np.pi * 1e-9, 500.0 * 4 / 3 * np.pi * 8e-9     # the second is 4x the first
    assert b0["mass_kg"] == pytest.approx(m0 + m1, rel=1e-12)
    assert b0["axial_speed_m_s"] == pytest.approx((0.1 * m0 + 0.3 * m1) / (m0 + m1), rel=1e-12)
    assert b2["axial_speed_m_s"] == pytest.approx(-0.2, rel=1e-12)              # the one at 0.095 m is out
    assert axial_profile(snap, L, density, bins=1)["bins"][0]["seed"] == 2
    per = axial_profile(snap, L, density, periodic=True)                      # 0.095 -> 0.005: bin 0
    assert per["bins"][0]["seed"] == 2 and per["bins"][0]["axial_speed_m_s"] > b0["axial_speed_m_s"]
    empty = axial_profile({**snap, "pos": pos[:0], "velocity": vel[:0], "radius": radius[:0],
                           "material": material[:0], "kind": material[:0]}, L, density)
    assert empty["bins"][1]["axial_speed_m_s"] is None and empty["time_s"] == 0.5
