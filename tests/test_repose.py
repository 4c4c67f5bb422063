"""The angle-of-repose measurement on heaps of known shape, and (slow) small cylinder-lifting runs:
a finite angle, and a steeper heap for a higher rolling friction."""
import json

import numpy as np
import pytest

from jaxdem.errors import ConfigError
from jaxdem.repose import heap_angle, measured_angles, run_repose


def _cone(angle_deg, radius=0.05, r_sphere=2e-3, rng=None, tilt=None):
    """Spheres filling a cone of base ``radius`` and slope ``angle_deg``: columns on a square
    lattice of spacing 2 r whose top sphere touches the cone surface; optionally with a slope
    varying with azimuth; positions jittered by 10 % of r."""
    rng = np.random.default_rng(0) if rng is None else rng
    h = 2 * r_sphere
    g = np.arange(-radius, radius + h, h)
    pts = []
    for x in g:
        for y in g:
            rho = np.hypot(x, y)
            if rho > radius:
                continue
            a = angle_deg if tilt is None else angle_deg + tilt * np.cos(np.arctan2(y, x))
            zs = (radius - rho) * np.tan(np.radians(a))
            if zs < h:
                continue  # no whole sphere fits under the surface
            for z in np.arange(zs - r_sphere, 0.0, -h):  # the top sphere touches the surface
                pts.append((x, y, z))
    pos = np.asarray(pts) + rng.uniform(-0.1, 0.1, (len(pts), 3)) * r_sphere
    return pos, np.full(len(pos), r_sphere)


@pytest.mark.parametrize("angle", [15.0, 25.0, 35.0])
def test_heap_angle_recovers_a_cone(angle):
    pos, r = _cone(angle)
    res = heap_angle(pos, r)
    assert res["angle_deg"] == pytest.approx(angle, abs=1.5)
    assert res["spread_deg"] < 1.5
    # the outermost column stands where the cone is one sphere diameter high
    assert res["foot_radius"] == pytest.approx(0.05 - 4e-3 / np.tan(np.radians(angle)), abs=8e-3)


def test_heap_angle_spread_sees_an_uneven_heap():
    pos, r = _cone(25.0, tilt=8.0)  # slope 17..33 deg around the heap
    res = heap_angle(pos, r)
    sec = np.asarray([s for s in res["sectors_deg"] if s is not None])
    assert res["spread_deg"] > 3.0
    assert sec.max() - sec.min() > 8.0
    assert res["angle_deg"] == pytest.approx(25.0, abs=2.0)


def test_a_standing_column_has_no_angle_and_strict_json():
    # a 16 mm wide, 80 mm tall column: no sector has a flank of 3 envelope points
    g = np.arange(-6e-3, 6.1e-3, 4e-3)
    pos = np.asarray([(x, y, z) for x in g for y in g for z in np.arange(2e-3, 0.08, 4e-3) if np.hypot(x, y) <= 8e-3])
    res = heap_angle(pos, np.full(len(pos), 2e-3))
    assert res["angle_deg"] is None and res["spread_deg"] is None and "column stands" in res["no_angle"]
    assert res["height"] == pytest.approx(pos[:, 2].max() + 2e-3)
    json.dumps(res, allow_nan=False)  # strict JSON: no NaN


@pytest.mark.parametrize("field,kw", [("material", dict(material="sand")), ("bodies_count", dict(bodies_count=0)),
                                      ("cylinder_radius", dict(cylinder_radius=0.01)),
                                      ("lift_speed", dict(lift_speed=0.0)), ("fill_packing", dict(fill_packing=1.2)),
                                      ("settle_speed", dict(settle_speed=-1.0)), ("max_settle", dict(max_settle=0.0)),
                                      ("surface_energy_scale", dict(surface_energy_scale=-0.5))])
def test_run_repose_rejects_bad_input(field, kw):
    with pytest.raises(ConfigError, match=f"^{field}: "):
        run_repose(**kw)


def test_measured_angles_are_the_papers():
    assert measured_angles() == {"seed": 22.19, "flesh": 28.08, "mixture": 25.33}


@pytest.mark.slow
def test_small_seed_heap_angle_is_finite_and_reproducible_over_plans():
    """A 150-body seed heap (rolling friction 0.05) gives a finite angle, the same within a few
    degrees for three mixture plans (measured 21.9, 23.0, 21.2 deg: sd 0.9).

    Measured with this test's settings, three plans each (2026-12-16): rolling friction 0.05 gives
    22.0 deg (sd 0.9), 0.6 gives 21.2 deg (26.3, 22.7, 14.4: sd 6.0); the mean moves by -0.9 deg
    against a 95 % bound of 9.9 deg on the difference. No trend with rolling friction is resolved:
    flat seeds slide rather than roll, and one heap per setting (the earlier form of this test)
    read plan-to-plan scatter as a trend."""
    # the fill is planned for a packing of 0.35 (at 0.5 a rolling friction 0.6 fill reached the inlet)
    angles = np.array([run_repose("seed", 150, cylinder_radius=0.03, lift_speed=0.1, plan=plan,
                                  rolling_friction=0.05, fill_packing=0.35)["angle_deg"] for plan in (0, 1, 2)], float)
    assert np.all((10.0 < angles) & (angles < 60.0)), angles
    assert angles.std(ddof=1) < 3.0, angles
