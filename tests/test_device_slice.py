"""The production model's periodic axial slice: a whole number of hole-pattern periods, blades
whose helical segments keep the gap B and the helix angle C with a bounded seam jump, and the
seed outlet reached by the unwrapped axial path."""
import jax

jax.config.update("jax_enable_x64", True)

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.device.geometry import Dimensions, HelicalScrapers, device_walls, make_design, seam_jump
from jaxdem.device.separator import SLICE, SLICE_LENGTH
from jaxdem.errors import ConfigError
from jaxdem.materials import paper_materials

F64 = jnp.float64
DIMS = SLICE.dims
R_MIN = 0.8 * 2e-3  # smallest flesh sphere (2 mm x 0.8)


def test_slice_is_two_hole_periods_and_holds_the_machines_load_per_metre():
    assert SLICE_LENGTH == pytest.approx(4 * DIMS.row_pitch, rel=1e-15)
    assert SLICE.feed_mass / SLICE_LENGTH == pytest.approx(10.0 / 1.150, rel=1e-12)
    assert DIMS.periodic and DIMS.inlet_length == DIMS.length
    x = np.random.default_rng(0).uniform(-0.2, 0.2, (200, 3)) * [0.1, 1, 1]
    x[:, 1:] *= 0.15 / np.linalg.norm(x[:, 1:], axis=1, keepdims=True)
    off = jax.vmap(DIMS.hole_offset)(jnp.asarray(x))
    shifted = jax.vmap(DIMS.hole_offset)(jnp.asarray(x + [SLICE_LENGTH, 0, 0]))
    assert np.max(np.abs(np.asarray(off - shifted))) < 1e-12  # the pattern tiles the slice
    with pytest.raises(ConfigError, match="dimensions.length"):
        dataclasses.replace(DIMS, length=0.03, inlet_length=0.03).validate()


@pytest.mark.parametrize("angle", [0.0, 5.0, 10.0])
def test_seam_jump_is_bounded_by_a_quarter_of_the_smallest_radius(angle):
    d = make_design(110.0, 3.0, angle, DIMS, F64)
    jump = float(seam_jump(d, DIMS))
    assert jump == pytest.approx(math.tan(math.radians(angle)) * SLICE_LENGTH / DIMS.helix_segments, rel=1e-12)
    assert jump <= 0.25 * R_MIN * (1 + 1e-9)


def _scrapers(angle):
    d = make_design(110.0, 3.0, angle, DIMS, F64)
    walls = device_walls(d, DIMS, paper_materials(dtype=F64), dtype=F64)
    names = [w.name for w in walls]
    assert "inlet_wall" not in names, "a periodic slice has no end wall"
    return walls[names.index("scrapers")].shape, d


def test_segments_keep_the_gap_and_the_helix_angle():
    sh, d = _scrapers(10.0)
    seg = sh.segment
    assert seg == pytest.approx(SLICE_LENGTH / DIMS.helix_segments)
    r_tip = DIMS.screen_radius - 3e-3
    kappa = -math.tan(math.radians(10.0)) / r_tip
    # points on the tip arc of blade 0 inside one segment: the pad's outer face is exactly at R_tip
    xs = np.linspace(-0.45 * seg, 0.45 * seg, 9) + 3 * seg
    for x in xs:
        th = kappa * (x - 3 * seg)
        p_out = jnp.array([x, (r_tip + 1e-4) * math.cos(th), (r_tip + 1e-4) * math.sin(th)])
        assert float(sh.distance(p_out)) == pytest.approx(1e-4, abs=1e-9)
    # the face normal (SDF gradient) has the helix's axial component within a segment
    th = 0.0
    u = 0.5 * DIMS.pad_thickness + 5e-4  # just off the pad's face
    rho = r_tip - 0.5 * DIMS.pad_height
    p = jnp.array([3 * seg, rho * math.cos(th + u / rho), rho * math.sin(th + u / rho)])
    g = np.asarray(jax.grad(sh.distance)(p))
    psi = math.atan(abs(kappa) * rho)
    assert abs(g[0]) == pytest.approx(math.sin(psi), rel=2e-2)
    # translation by one segment leaves the blade unchanged (periodic with the slice)
    q = np.random.default_rng(1).uniform(-0.14, 0.14, (50, 3))
    a = jax.vmap(sh.distance)(jnp.asarray(q))
    b = jax.vmap(sh.distance)(jnp.asarray(q + [seg, 0, 0]))
    assert np.max(np.abs(np.asarray(a - b))) < 1e-12


def test_continuous_helix_is_unchanged_without_segments():
    full = Dimensions()
    d = make_design(110.0, 3.0, 5.0, full, F64)
    walls = device_walls(d, full, paper_materials(dtype=F64), dtype=F64)
    sh = [w for w in walls if w.name == "scrapers"][0].shape
    assert isinstance(sh, HelicalScrapers) and sh.segment == 0.0
    assert float(seam_jump(d, full)) == 0.0


@pytest.fixture(scope="module")
def fed_slice():
    """The production slice's feed over its first 0.06 s (a fifth of the feed time), float32."""
    from jaxdem.device.separator import build_separator
    from jaxdem.engine import run
    sep = build_separator(SLICE, 110.0, 3.0, 5.0, plan=0, dtype=jnp.float32)
    state, series = run(sep.system, sep.state, sep.steps(0.06, 226), 226, sep.hooks)
    return sep, state, series


@pytest.mark.slow  # 0.06 s of the production slice: about 3 min here
def test_feed_balance_and_lag_while_feeding(fed_slice):
    """What the inlet guarantees today: exact integer balance, the feed never ahead of its plan by
    more than a body, and behind it by a bounded pipeline (measured 2.7 % of the feed, about 8 ms
    of feed, at 0.06 s)."""
    from jaxdem.device.runner import feed_record
    sep, state, series = fed_slice
    rec = feed_record(SLICE, series)
    body = 1.0e-3 / SLICE.feed_mass  # the largest body's share of the feed (a flesh cube, 1 g)
    assert rec["max_lead_fraction"] <= body, rec
    assert rec["max_lag_fraction"] <= 0.04, rec
    assert np.array_equal(series["fed_n"], series["inside_n"] + series["juice_n"] + series["out_n"])


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="the inlet delivers about 0.68 of the planned 0.91 kg/s: 76 % of the "
                   "feed is in by the planned 0.3 s, all of it by 0.4 s (experiments/results/device/runs)")
def test_feed_keeps_to_its_plan_within_two_percent(fed_slice):
    from jaxdem.device.runner import feed_record
    sep, state, series = fed_slice
    assert feed_record(SLICE, series)["max_lag_fraction"] <= 0.02
