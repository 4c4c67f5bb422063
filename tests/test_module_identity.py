"""Behaviour identity of the composed device step: a small reduced-drum run (600 steps, float64:
feeding, bonds breaking, flesh passing the screen, seeds and flesh reaching the seed outlet)
against the reference ``tests/data/device_reference.npz`` recorded with the step as it was
before the module protocol (``mixture`` + ``device_update`` on ``System.extra`` dicts). The
outcome counts must agree exactly; positions, velocities and masses to 1e-6 relative."""
import jax

jax.config.update("jax_enable_x64", True)

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem import factory
from jaxdem.bodies import FleshBonds
from jaxdem.device.geometry import device_walls, make_design
from jaxdem.device.separator import REDUCED, build_from_mixture
from jaxdem.engine import run

F64 = jnp.float64
REFERENCE = Path(__file__).parent / "data" / "device_reference.npz"
N_STEPS = 600
#: exact (integer) records and float records (compared to RTOL)
COUNTS = ("step", "fed_n", "inside_n", "juice_n", "out_n", "exit", "active", "n_broken", "series_fed_n",
          "series_juice_n", "series_out_n", "series_broken_bonds", "factory_next")
RTOL = 1e-6


def run_case(device_state, bonds_state, factory_state):
    """The reference run; the three accessors read the device, bond and factory states of a state
    (the only part that depends on how the step stores its modules)."""
    cfg = dataclasses.replace(REDUCED, name="identity-test")
    mats = jaxdem.paper_materials(dtype=F64)
    region = ((0.035, -0.035, -0.125), (0.075, 0.035, -0.085))
    mix = factory.mixture(mats, 0.03, 0.2, region, rate=0.03 / 0.006, plan=3, velocity=(1.5, 0.0, -2.5),
                          flesh_options={"bonds": FleshBonds(sigma_c=2e4, tau_c=2e4)}, dtype=F64)
    design = make_design(70.0, 3.0, 5.0, cfg.dims, F64)
    sep = build_from_mixture(cfg, design, mix, mats, device_walls(design, cfg.dims, mats, dtype=F64), F64)
    state, series = run(sep.system, sep.state, sep.steps((N_STEPS - 50) * float(sep.system.dt), 200), 200, sep.hooks)
    ds, bs, fs = device_state(sep.system, state), bonds_state(sep.system, state), factory_state(sep.system, state)
    p = state.particles
    out = {"step": state.step, "fed_n": ds.fed_n, "inside_n": ds.inside_n, "juice_n": ds.juice_n,
           "out_n": ds.out_n, "exit": ds.exit, "active": p.active, "n_broken": bs.n_broken,
           "factory_next": fs.next, "pos": p.pos, "vel": p.vel, "angvel": p.angvel, "exit_time": ds.exit_time,
           "juice_m": ds.juice_m, "out_m": ds.out_m, "peak_force": ds.peak_force, "health": bs.health,
           "fn": bs.fn}
    for k in ("fed_n", "juice_n", "out_n", "broken_bonds", "compression_force", "scraper_force"):
        out[f"series_{k}"] = series[k]
    return {k: np.asarray(v) for k, v in out.items()}


def test_device_run_matches_the_reference():
    from jaxdem import mixture
    from jaxdem.device import separator
    got = run_case(separator.device_state, mixture.bonds_state, mixture.factory_state)
    ref = dict(np.load(REFERENCE))
    assert set(got) == set(ref)
    assert int(ref["step"]) == N_STEPS
    # the reference exercises every event of the device step
    assert ref["juice_n"][1] > 0 and ref["out_n"].sum() > 0 and ref["n_broken"] > 0
    for k in COUNTS:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    for k in sorted(set(ref) - set(COUNTS)):
        scale = max(float(np.max(np.abs(ref[k]))), 1e-300)
        np.testing.assert_allclose(got[k], ref[k], rtol=RTOL, atol=RTOL * scale, err_msg=k)
