"""The model-extension terms against theory, and the calibration's derivatives against finite differences.

Seed-like sphere (R = 4.5 mm, rho = 1028 kg/m^3, E = 4.66 MPa, nu = 0.35) on a rigid wall, head-on.
"""
import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxdem.discrepancy import Baseline, apply_extension, baseline_law, format_csv, parse_rows, simulate  # noqa: E402
from jaxdem.discrepancy.calibrate import Evaluator, make_design, make_spec, to_unconstrained  # noqa: E402
from jaxdem.discrepancy.extensions import thornton_plastic_factor  # noqa: E402

R, RHO, E, NU = 4.5e-3, 1028.0, 4.66e6, 0.35
M = dict(radius_m=R, density_kg_m3=RHO, youngs_Pa=E, poisson=NU, target="wall")


def head_on(speeds, angle=0.0, **outputs):
    rows = [dict(experiment="impact", speed_m_s=float(v), angle_deg=angle, normal_restitution=0.5, **M, **outputs)
            for v in speeds]
    return parse_rows(format_csv(rows))["impact"]


def restitution(law, speeds, coeff, steps=100):
    ds = head_on(speeds)
    c = dict(restitution=0.9, friction=0.3, rolling_friction=0.0)
    c.update(coeff)
    return simulate(ds, law, c, ("normal_restitution",), Baseline(steps_per_contact=steps))[:, 0]


def test_thornton_factor_closed_form():
    vy = 0.7
    # continuous at the yield speed, 1 below it, Thornton's asymptote 1.185 (v_y/v)^(1/4) far above
    assert float(thornton_plastic_factor(vy * (1 + 1e-9), vy)) == pytest.approx(1.0, abs=1e-6)
    assert float(thornton_plastic_factor(0.5 * vy, vy)) == 1.0
    big = 1e6
    assert float(thornton_plastic_factor(big * vy, vy)) == pytest.approx(1.185 * big ** -0.25, rel=2e-3)
    g = jax.grad(lambda y: thornton_plastic_factor(2.0, y))(vy)
    h = 1e-6
    fd = (thornton_plastic_factor(2.0, vy + h) - thornton_plastic_factor(2.0, vy - h)) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-6)


def test_thornton_term_reproduces_the_restitution_curve():
    speeds = np.array([0.1, 0.4, 0.8, 1.6, 3.2, 6.4])
    vy, e0 = 0.4, 0.9
    law = apply_extension(baseline_law(), "thornton_plastic", {"yield_speed": vy})
    e = restitution(law, speeds, dict(restitution=e0))
    expect = e0 * np.asarray(thornton_plastic_factor(speeds, vy))
    np.testing.assert_allclose(e, expect, rtol=3e-3)


def test_kuwabara_kono_matches_the_viscoelastic_expansion():
    # 1 - e = C1 (3/2) A (rho/m*)^(2/5) v^(1/5) to first order in A, rho = (4/3) E* sqrt(R*), C1 = 1.15344
    speeds = np.geomspace(0.1, 5.0, 5)
    A = 1e-7
    law = apply_extension(baseline_law(), "kuwabara_kono", {"dissipation_time": A})
    e = restitution(law, speeds, dict(restitution=1.0), steps=200)
    m = RHO * 4.0 / 3.0 * np.pi * R ** 3
    alpha = 4.0 / 3.0 * E / (1 - NU ** 2) * np.sqrt(R) / m
    theory = 1.15344 * 1.5 * A * alpha ** 0.4 * speeds ** 0.2
    np.testing.assert_allclose(1 - e, theory, rtol=0.01)
    # stronger damping: restitution still falls monotonically with speed
    e_strong = restitution(apply_extension(baseline_law(), "kuwabara_kono", {"dissipation_time": 3e-5}), speeds,
                           dict(restitution=1.0))
    assert np.all(np.diff(e_strong) < 0) and e_strong[0] < 0.95


@pytest.mark.slow  # 45 s
def test_jkr_adhesion_sticks_slow_impacts_and_vanishes_at_zero_energy():
    speeds = np.array([0.005, 0.02, 0.05, 0.2, 1.0])
    e_adh = restitution(apply_extension(baseline_law(), "jkr_adhesion", {"surface_energy": 0.2}), speeds,
                        dict(restitution=0.7))
    assert e_adh[0] == 0.0  # stuck
    assert np.all(np.diff(e_adh) >= 0) and 0 < e_adh[2] < e_adh[-1] < 0.7
    e_tiny = restitution(apply_extension(baseline_law(), "jkr_adhesion", {"surface_energy": 1e-9}), speeds[2:],
                         dict(restitution=0.7))
    np.testing.assert_allclose(e_tiny, 0.7, rtol=2e-3)


@pytest.mark.parametrize("extension,value", [("thornton_plastic", 0.4),
                                             pytest.param("jkr_adhesion", 0.1, marks=pytest.mark.slow),  # 41 s
                                             ("tangential_compliance", 0.5), ("microslip", 0.5)])
def test_residual_jacobian_matches_finite_differences(extension, value):
    speeds = np.geomspace(0.05, 3.0, 4)
    rows = [dict(experiment="impact", speed_m_s=float(v), angle_deg=float(a), normal_restitution=0.6,
                 rebound_angle_deg=(5.0 if a > 0 else None), **M) for v in speeds for a in (0.0, 30.0)]
    ds = parse_rows(format_csv(rows))["impact"]
    b = Baseline()
    spec = make_spec(ds, b, extension)
    ev = Evaluator(spec, ds.outputs, b, make_design(ds, b, np.array([0.01, 1.0])))
    start = {"restitution": 0.7, "friction": 0.25, spec.free[-1]: value}
    theta = np.array([to_unconstrained(n, p, start.get(n, p.start)) for n, p in zip(spec.free, spec.bounds)])
    w = np.ones(ds.n_groups)
    r, j, _ = ev(theta, w)
    assert np.all(np.isfinite(j))
    h = 1e-5
    for i in range(len(theta)):
        tp, tm = theta.copy(), theta.copy()
        tp[i] += h
        tm[i] -= h
        fd = (ev(tp, w)[0] - ev(tm, w)[0]) / (2 * h)
        # the contact-time step count and stick/slip switches are piecewise constant; compare where smooth
        smooth = np.abs(fd - j[:, i]) <= 1e-3 * (np.abs(fd) + np.abs(j[:, i])) + 1e-6 * np.abs(r).max()
        assert np.mean(smooth) > 0.9, (extension, spec.free[i], fd, j[:, i])
