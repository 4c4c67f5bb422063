"""The hole pattern turned by 90 deg (``Dimensions.rows_along_axis``) and the slice built on it.

A 60-degree staggered pattern with pitch p along its rows and row spacing q ~ p sqrt(3)/2:
- rows round the circumference (the default): a circumferential line at an axial position
  midway between two rows is q/2 = 3.93 mm from every hole centre, more than d/2 = 3 mm, so a
  sphere sliding round there never comes over a hole;
- rows along the axis: any circumferential line is at most p/4 = 2.27 mm from a hole centre
  (the two row types' holes are offset by p/2 along x), so every such line meets holes.
Both have the same open area pi d^2 / (4 p q).
"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.device import separator as sep_mod
from jaxdem.device.geometry import seam_jump

AX = sep_mod.SLICE_AXIAL.dims
CIRC = sep_mod.SLICE.dims


def _worst_line_offset(dims, n_x=240, n_s=6000):
    """max over axial positions x of (min over the circumferential line at x of the hole offset)."""
    f = jax.jit(jax.vmap(dims.hole_offset))
    th = np.linspace(-np.pi, np.pi, n_s, endpoint=False)
    worst = 0.0
    for x in np.linspace(0.0, dims.length, n_x, endpoint=False):
        pts = np.stack([np.full_like(th, x), dims.screen_radius * np.cos(th), dims.screen_radius * np.sin(th)], 1)
        worst = max(worst, float(f(jnp.asarray(pts)).min()))
    return worst


def test_every_circumferential_line_meets_a_hole_only_with_axial_rows():
    p = AX.circumferential_pitch
    w_ax = _worst_line_offset(AX)
    assert p / 4 - 2e-5 <= w_ax <= p / 4 + 1e-7 < 0.5 * AX.hole_diameter
    w_c = _worst_line_offset(CIRC)
    assert CIRC.row_pitch / 2 - 2e-5 <= w_c <= CIRC.row_pitch / 2 + 1e-7
    assert w_c > 0.5 * CIRC.hole_diameter


def test_axial_rows_keep_the_open_area_and_close_round_the_screen():
    assert AX.rows_around % 2 == 0
    assert AX.open_area == pytest.approx(math.pi * AX.hole_diameter ** 2 / 4 / (AX.circumferential_pitch
                                                                                * AX.row_spacing_around), rel=1e-12)
    assert AX.open_area == pytest.approx(CIRC.open_area, rel=2e-3)  # 120 rows round vs 104 holes round
    rng = np.random.default_rng(1)
    n = 400_000
    th = rng.uniform(-np.pi, np.pi, n)
    pts = np.stack([rng.uniform(0, AX.length, n), AX.screen_radius * np.cos(th), AX.screen_radius * np.sin(th)], 1)
    off = np.asarray(jax.jit(jax.vmap(AX.hole_offset))(jnp.asarray(pts)))
    frac = float((off < 0.5 * AX.hole_diameter).mean())
    assert abs(frac - AX.open_area) < 4 * math.sqrt(AX.open_area * (1 - AX.open_area) / n)
    # periodic along x, and continuous across the seam of the angle at theta = pi
    q = jnp.asarray(pts[:2000])
    f = jax.jit(jax.vmap(AX.hole_offset))
    assert float(jnp.max(jnp.abs(f(q) - f(q.at[:, 0].add(AX.length))))) < 1e-8
    eps = 1e-7
    a = jnp.asarray([[0.004, AX.screen_radius * math.cos(math.pi - eps), AX.screen_radius * math.sin(math.pi - eps)]])
    b = jnp.asarray([[0.004, AX.screen_radius * math.cos(-math.pi + eps), AX.screen_radius * math.sin(-math.pi + eps)]])
    assert abs(float(f(a)[0]) - float(f(b)[0])) < 1e-6


def test_axial_row_slice_is_whole_periods_at_the_machine_load_with_a_small_seam():
    cfg = sep_mod.SLICE_AXIAL
    cfg.validate()
    assert cfg.dims.length == pytest.approx(3 * AX.circumferential_pitch, rel=1e-15)
    assert cfg.feed_mass / cfg.dims.length == pytest.approx(sep_mod.SLICE.feed_mass / sep_mod.SLICE.dims.length,
                                                            rel=1e-12)
    from jaxdem.device.geometry import make_design
    jump = float(seam_jump(make_design(110.0, 3.0, 10.0, cfg.dims), cfg.dims))
    assert jump <= 0.25 * 1.6e-3  # a quarter of the smallest sphere radius at C = 10 deg
