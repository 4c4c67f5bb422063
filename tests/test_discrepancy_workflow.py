"""Hidden-effect tests of the discrepancy workflow.

Each "measured" dataset is made here by the impact simulator with a mechanism switched on that
the workflow is not told about, with realistic noise (2.5 % on restitution, 1 degree on the
rebound angle), 3 replicates, at 8 speeds x 2 angles chosen to excite the mechanism. The workflow
must name the mechanism, recover its parameter within 15 % and remove at least half of the
baseline's held-out error; a dataset without effect must give "none", and one with an effect
outside the library (normal restitution that falls with the tangential slip) "unexplained".
All datasets share one design size and output set, so each candidate compiles once.
"""
import json

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxdem.contact import ViscousDamping, beta_from_restitution, safe_norm, safe_sqrt  # noqa: E402
from jaxdem.contact.hertz_mindlin import SQRT_5_6  # noqa: E402
from jaxdem.discrepancy import (Baseline, apply_extension, baseline_law, discrepancy, format_csv,  # noqa: E402
                                parse_rows, simulate, to_json, write_csv)
from jaxdem.discrepancy.__main__ import main  # noqa: E402
from jaxdem.pytree import pytree_dataclass  # noqa: E402

OUTPUTS = ("normal_restitution", "rebound_angle_deg")
SEED_MATERIAL = dict(radius_m=4.5e-3, density_kg_m3=1028.0, youngs_Pa=4.66e6, poisson=0.35, target="wall")


@pytree_dataclass
class SlipDependentDamping(ViscousDamping):
    """Outside the library: e = e0 (1 - s tanh(|v_t| / v_impact)), lower for oblique impacts."""

    strength: float = 0.5

    def coefficient(self, ci, acc, history):
        vt = ci.velocity - jnp.dot(ci.velocity, ci.normal) * ci.normal
        ratio = safe_norm(vt) / jnp.maximum(history.impact_speed, 1e-9)
        e = ci.restitution * (1.0 - self.strength * jnp.tanh(ratio))
        return -2.0 * SQRT_5_6 * beta_from_restitution(e) * safe_sqrt(acc.sn * ci.m_eff)


def conditions(speeds, angles=(0.0, 40.0)):
    return [dict(experiment="impact", speed_m_s=float(v), angle_deg=float(a), **SEED_MATERIAL)
            for v in speeds for a in angles]


def measure(conds, law, coeff, seed, reps=3, e_noise=0.025, angle_noise=1.0):
    """Simulate every condition, then draw noisy replicates (a stuck sphere has no rebound angle)."""
    rng = np.random.default_rng(seed)
    design = parse_rows(format_csv([dict(c, normal_restitution=0.5) for c in conds]))["impact"]
    truth = simulate(design, law, coeff, OUTPUTS)
    rows = []
    for g, c in enumerate(conds):
        e, ang = truth[g]
        for _ in range(reps):
            rebound = ang + angle_noise * rng.standard_normal() if (c["angle_deg"] > 0 and e > 0) else None
            rows.append(dict(c, normal_restitution=max(e * (1 + e_noise * rng.standard_normal()), 0.0),
                             rebound_angle_deg=rebound))
    return parse_rows(format_csv(rows))["impact"], rows


BASE = baseline_law()
MECHANISMS = {
    # name: (law, case coefficients, speeds, seed, parameter, true value)
    "thornton_plastic": (apply_extension(BASE, "thornton_plastic", {"yield_speed": 0.5}),
                         dict(restitution=0.9, friction=0.3), np.geomspace(0.2, 5.0, 8), 11, "yield_speed", 0.5),
    "kuwabara_kono": (apply_extension(BASE, "kuwabara_kono", {"dissipation_time": 3e-5}),
                      dict(restitution=1.0, friction=0.3), np.geomspace(0.1, 5.0, 8), 12, "dissipation_time", 3e-5),
    "jkr_adhesion": (apply_extension(BASE, "jkr_adhesion", {"surface_energy": 0.2}),
                     dict(restitution=0.6, friction=0.3), np.geomspace(0.015, 1.0, 8), 13, "surface_energy", 0.2),
}
_cache = {}


def analysed(name):
    if name not in _cache:
        if name in MECHANISMS:
            law, coeff, speeds, seed, _, _ = MECHANISMS[name]
        elif name == "none":
            law, coeff, speeds, seed = BASE, dict(restitution=0.6, friction=0.3), np.geomspace(0.1, 5.0, 8), 14
        else:
            law = BASE.replace_term(ViscousDamping, SlipDependentDamping(strength=0.5))
            coeff, speeds, seed = dict(restitution=0.8, friction=0.3), np.geomspace(0.1, 5.0, 8), 15
        ds, rows = measure(conditions(speeds), law, dict(coeff, rolling_friction=0.0), seed)
        res = discrepancy(ds, Baseline())
        _cache[name] = (res, to_json(res), rows)
    return _cache[name]


# One mechanism in the default suite (kuwabara_kono, 30 s); the others (thornton_plastic 150 s,
# jkr_adhesion 60 s, ...) with -m slow.
@pytest.mark.parametrize("name", [n if n == "kuwabara_kono" else pytest.param(n, marks=pytest.mark.slow)
                                  for n in MECHANISMS])
def test_hidden_mechanism_is_named_and_recovered(name):
    res, js, _ = analysed(name)
    _, _, _, _, param, true = MECHANISMS[name]
    assert js["verdict"] == "named", (js["verdict"], [(c["name"], c["ic"], c["p_lack_of_fit"]) for c in js["candidates"]])
    assert js["cause"] == name
    fitted = js["params"][param]
    assert abs(fitted / true - 1) < 0.15, (param, fitted, true)
    # the curvature uncertainty is honest: the true value lies within 4 standard deviations
    assert abs(fitted - true) < 4 * js["param_std"][param] + 0.02 * true, (fitted, true, js["param_std"][param])
    assert js["gain"] >= 0.5, js["gain"]
    assert js["heldout_rmse"] < js["baseline"]["heldout_rmse"]
    # before calibration the residuals trend with speed; the verdict's tests are the ones reported
    assert js["baseline"]["p_lack_of_fit"] < 0.01
    named = next(c for c in js["candidates"] if c["name"] == name)
    assert named["significant"] and named["p_wilcoxon_vs_baseline"] < 0.01 and named["delta_ic_vs_baseline"] > 10


def test_no_effect_gives_none():
    _, js, _ = analysed("none")
    assert js["verdict"] == "none", [(c["name"], c["delta_ic_vs_baseline"], c["p_wilcoxon_vs_baseline"])
                                     for c in js["candidates"]]
    assert js["cause"] is None and js["gain"] == 0.0
    assert abs(js["params"]["restitution"] / 0.6 - 1) < 0.02
    assert abs(js["params"]["friction"] / 0.3 - 1) < 0.1
    assert js["baseline"]["p_lack_of_fit"] >= 0.01


def test_effect_outside_library_is_unexplained():
    _, js, _ = analysed("unexplained")
    assert js["verdict"] == "unexplained", (js["verdict"], js["cause"])
    assert js["cause"] is None
    assert all(c["p_lack_of_fit"] < 0.01 for c in js["candidates"])
    # the residual pattern names the input that carries the effect: the impact angle
    assert any(t["input"] == "angle_deg" for t in js["residual_pattern"]), js["residual_pattern"]


def test_command_line_json_and_report(tmp_path):
    _, _, rows = analysed("none")
    data = tmp_path / "data.csv"
    write_csv(data, rows)
    model = tmp_path / "model.toml"
    model.write_text("[impact]\nrestitution = 0.5\nfriction = 0.3\n")
    out = tmp_path / "report"
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main([str(data), "--baseline", str(model), "--json", "--report", str(out),
                   "--candidates", "thornton_plastic"])
    assert rc == 0
    js = json.loads(buf.getvalue())
    for key in ("baseline", "verdict", "cause", "params", "param_std", "heldout_rmse", "gain", "candidates"):
        assert key in js
    assert js["verdict"] == "none" and [c["name"] for c in js["candidates"]] == ["thornton_plastic"]
    assert (out / "report.md").exists() and (out / "residuals_normal_restitution.png").stat().st_size > 1000
    bad = tmp_path / "bad.csv"
    bad.write_text(data.read_text().replace("wall", "floor", 1))
    assert main([str(bad), "--json"]) == 2
