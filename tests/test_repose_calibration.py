"""The repose calibration study's logic (naming a cause, calibrating it, the gain) on synthetic
heap responses with a known cause; the heap runs themselves are in experiments (minutes each)."""
import math

import pytest

from experiments import repose_calibration as rc


class FakeRunner:
    """angle = f(coefficients) with a 1 deg standard error; counts the runs."""

    def __init__(self, f, se=1.0):
        self.f, self.se, self.calls = f, se, []

    def __call__(self, material, values):
        self.calls.append(dict(values))
        a = self.f(values)
        col = a >= 90.0
        return {"angle_deg": min(a, 90.0), "se_deg": float("nan") if col else self.se, "column": col}


def test_names_the_cohesion_and_removes_the_error():
    base = rc.table3("flesh")
    # only the JKR surface energy matters: 28.08 deg at 0.3 x Table 3, log-linear in it
    f = lambda v: 28.08 + 12.0 * math.log(v["surface_energy"] / (0.3 * base["surface_energy"]))
    res = rc.study("flesh", 28.08, FakeRunner(f))
    assert res["significant"] and res["verdict"] == "named" and res["cause"] == "surface_energy"
    assert res["calibrated"]["surface_energy"] == pytest.approx(0.3 * base["surface_energy"], rel=0.1)
    assert res["gain"] > 0.8


def test_names_rolling_friction_when_it_is_the_lever():
    base = rc.table3("seed")
    f = lambda v: 17.0 + 40.0 * (v["rolling_friction"] - base["rolling_friction"]) + 0.5 * (v["friction"] - base["friction"])
    res = rc.study("seed", 22.19, FakeRunner(f))
    assert res["verdict"] == "named" and res["cause"] == "rolling_friction"
    assert res["calibrated"]["rolling_friction"] == pytest.approx(base["rolling_friction"] + 5.19 / 40.0, abs=0.02)


def test_no_discrepancy_and_unexplained():
    assert rc.study("seed", 22.19, FakeRunner(lambda v: 22.5))["verdict"] == "none"
    # nothing moves the angle: a discrepancy that no candidate explains
    res = rc.study("seed", 22.19, FakeRunner(lambda v: 12.0))
    assert res["verdict"] == "unexplained" and res["cause"] is None
