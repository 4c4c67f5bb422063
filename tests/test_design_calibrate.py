"""The calibration pieces recover known answers on cheap synthetic responses, and fail loudly."""
import jax

jax.config.update("jax_enable_x64", True)

import math

import jax.numpy as jnp
import numpy as np
import pytest

from design import calibrate
from jaxdem.errors import ConfigError


def weibull_rate(scale, loads=jnp.asarray([0.5, 3.0, 40.0, 300.0, 2000.0]), m=4.0):
    """A G2-like response: mean of 100 (1 - exp(-S / F0^m)) over five seeds' load sums S."""
    return jnp.mean(100.0 * -jnp.expm1(-loads / scale ** m))


def test_newton_recovers_the_scale_of_a_weibull_rate():
    """The answer is known: F0* solves y(F0*) = y(3.7) -- recovered to 1e-9 relative, with the
    target met to the tolerance and every iterate recorded."""
    target = float(weibull_rate(3.7))
    res = calibrate.newton(weibull_rate, target, (0.1, 100.0), tol=1e-10)
    assert res.converged and res.x == pytest.approx(3.7, rel=1e-9)
    assert abs(res.value - target) <= 1e-10
    assert res.history[-1].method == "converged" and 2 <= len(res.history) <= 30
    # the recorded slope is the derivative (central difference of the response)
    it = res.history[0]
    h = 1e-6 * it.x
    fd = (float(weibull_rate(it.x + h)) - float(weibull_rate(it.x - h))) / (2 * h)
    assert it.slope == pytest.approx(fd, rel=1e-6)


def test_newton_in_linear_space_and_from_a_start():
    res = calibrate.newton(lambda x: x ** 3 - 2.0 * x, 5.0, (-0.5, 4.0), x0=3.5, log=False, tol=1e-12)
    root = float(np.real(max(r for r in np.roots([1, 0, -2, -5]) if abs(np.imag(r)) < 1e-12)))
    assert res.x == pytest.approx(root, abs=1e-10)


def test_newton_fails_loudly_with_the_last_iterate():
    with pytest.raises(calibrate.CalibrationError, match="last iterate") as e:
        calibrate.newton(weibull_rate, float(weibull_rate(3.7)), (0.1, 100.0), tol=1e-12, max_iterations=2)
    assert e.value.last is not None and len(e.value.history) == 2
    assert math.isfinite(e.value.last.x)
    # a target outside the response's range on the bracket
    with pytest.raises(calibrate.CalibrationError, match="not bracketed"):
        calibrate.newton(weibull_rate, 150.0, (0.1, 100.0))
    for bad in [(5.0, 1.0), (0.0, 1.0), (float("nan"), 1.0)]:
        with pytest.raises(ConfigError, match="bracket"):
            calibrate.newton(weibull_rate, 10.0, bad)


def test_secant_on_a_linear_hard_response():
    """y = 40 - 3.5 x measured at x = 2 and 6 (3 replicates each, sd 1): the secant lands on the
    root (40 - 5) / 3.5 exactly; its standard error is se(y) / |slope|; the stop rule holds once
    the current level's mean is within one se of the target."""
    noise = np.array([-1.0, 0.0, 1.0])
    y = lambda x: 40.0 - 3.5 * x + noise
    lv = [calibrate.level(2.0, y(2.0)), calibrate.level(6.0, y(6.0))]
    res = calibrate.secant_step(lv, 5.0)
    assert res.x == pytest.approx(35.0 / 3.5, rel=1e-12)
    assert res.se == pytest.approx((1.0 / math.sqrt(3)) / 3.5, rel=1e-12)
    assert not res.converged  # 4 units of x from the nearest level
    near = [calibrate.level(9.9, y(9.9)), calibrate.level(6.0, y(6.0))]
    again = calibrate.secant_step(near, 5.0)
    assert again.converged and again.x == pytest.approx(10.0, rel=1e-12)
    two = [calibrate.level(9.9, y(9.9)[:2]), calibrate.level(6.0, y(6.0))]
    assert not calibrate.secant_step(two, 5.0).converged  # two replicates are too few to stop on
    with pytest.raises(ConfigError, match="two distinct"):
        calibrate.secant_step([calibrate.level(2.0, y(2.0))], 5.0)
    with pytest.raises(ConfigError, match="finite"):
        calibrate.level(1.0, [1.0, float("nan")])
