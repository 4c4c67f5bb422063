"""The command line on the shipped example (a synthetic oblique-impact table: an alumina sphere on a
glass plate, 24 angles, one value per angle with a stated uncertainty, made with micro-slip
gamma = 1/3, e = 0.98, mu = 0.1): the JSON contract, the report, and bad uncertainty cells.

Without a model file the restitution stays at 0.5 and the friction comes out about 60 % high;
the JSON lists that assumption and warns. With restitution 0.98 the micro-slip is named.
"""
import contextlib
import io
import json
from importlib import resources

import jax

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402

from jaxdem.discrepancy.__main__ import main  # noqa: E402

EXAMPLE = resources.files("jaxdem.data").joinpath("example_synthetic_oblique_impact.csv")


def run(*argv):
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main([str(a) for a in argv])
    return rc, buf.getvalue()


@pytest.mark.slow  # 56 s
def test_example_with_and_without_the_restitution(tmp_path):
    model = tmp_path / "alumina.toml"
    model.write_text("[impact]\nrestitution = 0.98\nrestitution_range = [0.95, 0.99]\n")
    rc, out = run(EXAMPLE, "--baseline", model, "--json", "--report", tmp_path / "rep")
    assert rc == 0
    js = json.loads(out, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))  # strict: no NaN
    for key in ("baseline", "verdict", "cause", "params", "param_std", "heldout_rmse", "gain", "candidates",
                "noise_model", "assumptions", "reason"):
        assert key in js
    assert js["noise_model"] == "stated" and js["verdict"] == "named" and js["cause"] == "microslip"
    assert abs(js["params"]["slip_exponent"] * 3 - 1) < 0.15 and abs(js["params"]["friction"] / 0.1 - 1) < 0.03
    a = {x["name"]: x for x in js["assumptions"]}
    assert a["restitution"]["value"] == 0.98 and a["restitution"]["plausible_range"] == [0.95, 0.99]
    assert a["rolling_friction"]["constrained_by_data"]  # rebound angles see the spin, so the data fix mu_r
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "Noise model: **stated**" in text and "## Assumptions" in text and "restitution = 0.98" in text
    # the default restitution 0.5: friction absorbs the error, and the assumption is flagged
    rc, out = run(EXAMPLE, "--json", "--candidates", "microslip")
    js = json.loads(out)
    assert 1.4 < js["params"]["friction"] / 0.1 < 1.8
    r = next(x for x in js["assumptions"] if x["name"] == "restitution")
    assert r["value"] == 0.5 and r["warning"] and "friction" in r["warns"]


def test_malformed_uncertainty_exits_2_naming_line_and_column(tmp_path, capsys):
    lines = EXAMPLE.read_text().splitlines()
    head = lines[0].split(",")
    col = head.index("rebound_angle_deg_sd")
    for bad in ("-1.0", "one"):
        cells = lines[3].split(",")
        cells[col] = bad
        p = tmp_path / "bad.csv"
        p.write_text("\n".join(lines[:3] + [",".join(cells)] + lines[4:]) + "\n")
        assert main([str(p), "--json"]) == 2
        err = capsys.readouterr().err
        assert "line 4" in err and "'rebound_angle_deg_sd'" in err, err
