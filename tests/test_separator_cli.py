"""The device CLI's contract: every option outside its range is refused with an error naming it
(exit 2, nothing run), and the JSON is strict (a ratio with an empty denominator is null with a
reason)."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxdem.device import io as dio

ROOT = Path(__file__).resolve().parents[1]


def _cli(args):
    return subprocess.run([sys.executable, "-m", "experiments.separator", *args, "--no-progress"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)

BAD = [
    (["--time", "-1"], "--time"),
    (["--time", "0"], "--time"),
    (["--time", "nan"], "--time"),
    (["--snapshot-every", "-1"], "--snapshot-every"),
    (["--snapshot-every", "0"], "--snapshot-every"),
    (["--segment", "0"], "--segment"),
    (["--plan", "-3"], "--plan"),
    (["--seed", "-3"], "--plan"),
    (["--feed-mass", "-0.1"], "--feed-mass"),
    (["--flesh-strength", "0"], "--flesh-strength"),
    (["--flesh-shear-strength", "-5"], "--flesh-shear-strength"),
    (["--speed", "-10"], "speed"),
    (["--gap", "200"], "gap"),
    (["--angle", "60"], "angle"),
    (["--cohesion-scale", "-1"], "cohesion_scale"),
    (["--pulp-cohesion", "-1"], "pulp_cohesion"),
    (["--pulp-cohesion", "0", "--pulp-drain", "-1"], "pulp_drain"),
    (["--pulp-drain-exponent", "-0.5"], "pulp_drain_exponent"),
    (["--pulp-drain-exponent", "5"], "pulp_drain_exponent"),
    (["--scratch-scale", "-1"], "scratch_scale"),
    (["--scratch-scale", "0", "--model", "uncalibrated"], "scratch_scale"),
]


# One interpreter runs the CLI's main() on every bad option (each call's stdout and stderr captured
# apart): one JAX import instead of one per option.
_MANY = """
import contextlib, io, json, sys
from experiments.separator import main
out = []
for args in json.loads(sys.argv[1]):
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        try:
            rc = main(args + ["--no-progress"])
        except SystemExit as x:
            rc = x.code
    out.append({"rc": rc, "stdout": o.getvalue(), "stderr": e.getvalue()})
sys.__stdout__.write(json.dumps(out))
"""


@pytest.fixture(scope="module")
def refused():
    r = subprocess.run([sys.executable, "-c", _MANY, json.dumps([b[0] for b in BAD])], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout)


@pytest.mark.parametrize("k", range(len(BAD)), ids=[b[1] + " " + b[0][1] for b in BAD])
def test_bad_option_is_refused_naming_it(refused, k):
    field, r = BAD[k][1], refused[k]
    assert r["rc"] == 2, r["stderr"][-500:]
    assert field in r["stderr"] and "error" in r["stderr"]
    assert r["stdout"] == ""  # nothing ran, nothing printed


@pytest.mark.parametrize("args", [["--config", "huge"], ["--g1-basis", "juice"], ["--model", "tuned"]])
def test_choices_are_enforced(args):
    r = _cli(args)
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_strict_json_turns_non_finite_values_into_null_with_a_reason():
    doc = dio.strict_json({"G1": float("nan"), "G2": np.float32(2.5), "n": np.int64(3),
                           "series": np.array([1.0, np.inf])})
    text = json.dumps(doc, allow_nan=False)  # raises on NaN/inf
    back = json.loads(text)
    assert back["G1"] is None and back["series"] == [1.0, None]
    assert back["G2"] == 2.5 and back["n"] == 3
    assert "G1" in back["null_reasons"] and "series" in back["null_reasons"]
    assert not any(isinstance(v, float) and not math.isfinite(v) for v in back.values())


def test_the_calibrated_model_is_the_default_and_an_option_overrides_it():
    """``--model calibrated`` (default) runs the adopted calibration's strength, pulp, drain and
    F0; an explicit option replaces only its own value; ``uncalibrated`` leaves them unset (the
    config's and the bodies' defaults: no pulp, F0 = 5 N)."""
    from experiments.separator import build_parser, case_of
    from jaxdem.device.calibration import calibrated_model
    m = calibrated_model()
    c = case_of(build_parser().parse_args([]))
    assert (c.flesh_strength, c.pulp_cohesion, c.pulp_drain, c.scratch_scale) == (
        m.flesh_strength, m.pulp_cohesion, m.pulp_drain, m.scratch_scale)
    c = case_of(build_parser().parse_args(["--scratch-scale", "2.5"]))
    assert c.scratch_scale == 2.5 and c.pulp_drain == m.pulp_drain
    c = case_of(build_parser().parse_args(["--model", "uncalibrated"]))
    assert (c.flesh_strength, c.pulp_cohesion, c.pulp_drain, c.scratch_scale) == (None, None, None, None)


def test_seed_is_the_plan_option_of_the_contract():
    """The contract's ``--seed K`` picks mixture plan K, as ``--plan K`` does."""
    from experiments.separator import build_parser, case_of
    a, b = build_parser().parse_args(["--seed", "2"]), build_parser().parse_args(["--plan", "2"])
    assert a.plan == b.plan == 2 and case_of(a) == case_of(b)
