"""Run the seed–flesh separation device.

    python -m experiments.separator --speed 110 --gap 3 --angle 5 [--config slice-closed|slice|reduced|full] \
        [--time 1.0] [--out run.h5] [--json] [--plan 0 (or --seed 0)] [--snapshot-every 0.01] [--float64] \
        [--flesh-strength PA] [--flesh-shear-strength PA] [--g1-basis product|outlet] [--pulp-cohesion K [--pulp-drain M [--pulp-drain-exponent BETA]]] \
        [--scratch-scale N] [--model calibrated|uncalibrated]

The default is the production model (``slice-closed``: a periodic axial slice of the machine,
its screen closed all round and the mixture fed inside the drum, under the paper's protocol,
1 s); ``--time`` shortens it. ``--model calibrated`` (the default) takes the flesh strength,
pulp, drainage depth and scratch scale calibrated at the centre and the drain depth's exponent
in speed calibrated on the speed effect (``jaxdem/data/calibrated_model.json``,
``python -m experiments.device_calibration --drain-exponent --adopt``); an explicit option overrides its value;
``--model uncalibrated`` keeps the config's and the bodies' defaults (no pulp).

Writes ``run.h5`` (snapshots of the active spheres, per-step time series, outcomes, the config)
and ``run.xdmf`` next to it (ParaView: open the .xdmf, Xdmf3 reader, glyph spheres by radius).
``--json`` prints the outcomes (hard and smooth G1, G2, masses, exact counts) and the run's
performance (spheres, steps/s, particle-steps/s, peak memory) as JSON.
"""
from __future__ import annotations

import argparse
import json
import sys

import jax

from jaxdem.device.damage import MEASURES


def build_parser() -> argparse.ArgumentParser:
    from jaxdem.device.separator import CONFIGS
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", choices=tuple(CONFIGS), default="slice-closed",
                    help="slice-closed: the production model (periodic axial slice, screen closed all round, fed inside the drum); "
                         "slice: the same with the inlet opening and chute over the slice; reduced: 80 mm drum; "
                         "full: 1150 mm; drum3: the slice's non-periodic check; drum3-closed: the production slice's; drum3-sealed: the same with an end wall for its outlet")
    ap.add_argument("--speed", type=float, default=110.0, help="A, roller speed (r/min)")
    ap.add_argument("--gap", type=float, default=3.0, help="B, scraper-screen gap (mm)")
    ap.add_argument("--angle", type=float, default=5.0, help="C, scraper inclination (deg)")
    ap.add_argument("--time", type=float, default=None, help="machine time (s); default: the config's")
    ap.add_argument("--plan", "--seed", dest="plan", type=int, default=0,
                    help="mixture plan (the factory's random draw); --seed is the same option")
    ap.add_argument("--out", default="run.h5")
    ap.add_argument("--snapshot-every", type=float, default=0.01, help="s between snapshots")
    ap.add_argument("--segment", type=int, default=200, help="steps per jitted segment")
    ap.add_argument("--feed-mass", type=float, default=None, help="override the config's feed mass (kg)")
    ap.add_argument("--flesh-strength", type=float, default=None,
                    help="flesh bond tensile strength sigma_c (Pa); default: the model's (uncalibrated: "
                         "bodies.FLESH_STRENGTH, 0.2 MPa, assumed)")
    ap.add_argument("--flesh-shear-strength", type=float, default=None,
                    help="flesh bond shear strength tau_c (Pa); default: equal to sigma_c")
    ap.add_argument("--g1-basis", choices=("product", "outlet"), default=None,
                    help="which G1 is reported as G1 (both are always in the JSON); default: the config's")
    ap.add_argument("--pulp-cohesion", type=float, default=None,
                    help="broken flesh becomes pulp with this x Table 3's flesh JKR surface energy (default: the config's)")
    ap.add_argument("--pulp-drain", type=float, default=None,
                    help="m: pulp (with --pulp-cohesion) sieves when within this of the screen over a hole, "
                         "its juice draining through the layer on the screen (default: the config's sieve tolerance)")
    ap.add_argument("--pulp-drain-exponent", type=float, default=None,
                    help="beta: the drain depth grows as the bed's normal acceleration (g + omega^2 R) to this power, "
                         "equal to --pulp-drain at the centre speed (separator.drain_depth; default: the model's)")
    ap.add_argument("--scratch-scale", type=float, default=None,
                    help="N, Weibull scale F0 of the scratch rule (default: the model's)")
    ap.add_argument("--scratch-measure", choices=[m.key for m in MEASURES], default=None,
                    help="the load measure the scratch rule scores (jaxdem.device.damage.MEASURES; default: the "
                         "model's); --scratch-scale is then in its unit (N for load_sum, J for the energies)")
    ap.add_argument("--model", choices=("calibrated", "uncalibrated"), default="calibrated",
                    help="calibrated: the centre calibration's strength, pulp, drain and F0 (default)")
    ap.add_argument("--cohesion-scale", type=float, default=None,
                    help="x Table 3's JKR surface energy of flesh-flesh and seed-flesh (default: as printed)")
    ap.add_argument("--float64", action="store_true")
    ap.add_argument("--json", action="store_true", help="print the outcomes as JSON")
    ap.add_argument("--no-progress", action="store_true")
    return ap


MODEL_OPTIONS = ("flesh_strength", "pulp_cohesion", "pulp_drain", "pulp_drain_exponent", "scratch_scale",
                 "scratch_measure")


def case_of(a):
    """The run of the parsed options ``a``: the model's parameters (``--model``), each overridden
    by its option where given."""
    from jaxdem.device.runner import Case
    model = {}
    if a.model == "calibrated":
        from jaxdem.device.calibration import calibrated_model
        m = calibrated_model()
        model = {k: getattr(m, k) for k in MODEL_OPTIONS}
    if a.scratch_measure is not None and a.scratch_scale is None and model.get("scratch_measure", "load_sum") != a.scratch_measure:
        from jaxdem.errors import ConfigError
        raise ConfigError(f"--scratch-scale: needed with --scratch-measure {a.scratch_measure} (the model's scale is "
                          f"for {model.get('scratch_measure', 'load_sum')})")
    model.update({k: getattr(a, k) for k in MODEL_OPTIONS if getattr(a, k) is not None})
    return Case(speed=a.speed, gap=a.gap, angle=a.angle, plan=a.plan, flesh_shear_strength=a.flesh_shear_strength,
                time=a.time, config=a.config, cohesion_scale=a.cohesion_scale, **model)


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    if a.float64:
        jax.config.update("jax_enable_x64", True)
    import dataclasses

    import jax.numpy as jnp

    from jaxdem.device import io as dio
    from jaxdem.device.runner import run_case
    from jaxdem.device.separator import CONFIGS
    from jaxdem.errors import ConfigError

    cfg = CONFIGS[a.config]
    if a.g1_basis is not None:
        cfg = dataclasses.replace(cfg, g1_basis=a.g1_basis)
    try:
        dio.check_run_options(**{k: getattr(a, k) for k in dio.RUN_OPTIONS})
        if a.feed_mass is not None:
            cfg = dataclasses.replace(cfg, feed_mass=a.feed_mass)
        case = case_of(a)
        doc = run_case(case, cfg, out=a.out, snapshot_every=a.snapshot_every, segment=a.segment,
                       progress=not a.no_progress, dtype=jnp.float64 if a.float64 else jnp.float32)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(doc, indent=1, allow_nan=False))
    else:
        fmt = lambda v: "n/a (nothing in its sample yet)" if v is None else f"{v:.2f} %"
        print(f"G1 = {fmt(doc['G1'])} ({cfg.g1_basis}), G2 = {fmt(doc['G2'])}; "
              f"G1 outlet {fmt(doc['G1_outlet'])}, product {fmt(doc['G1_product'])}; ParaView: {doc['paraview']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
