"""Angle of repose by the cylinder-lifting test (seed paper, section 2.3.2) for seeds, flesh and
the seed-flesh mixture: the command line of ``jaxdem.repose`` (method and fitting there).

Usage:  python -m experiments.angle_of_repose --material seed --bodies 150
        python -m experiments.angle_of_repose --all --out experiments/out/repose_paper.json
Prints JSON: angle_deg, spread_deg (null with no_angle when the column stands), sectors_deg,
measured_deg (jaxdem/data/angle_of_repose.csv), and the run's settings and timings.
"""
from __future__ import annotations

import argparse
import json

from jaxdem.repose import MEASURED_KEYS, run_repose


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--material", choices=list(MEASURED_KEYS), default="seed")
    ap.add_argument("--all", action="store_true", help="seeds, flesh and the mixture in turn")
    ap.add_argument("--bodies", type=int, default=150)
    ap.add_argument("--radius", type=float, default=0.03, help="tube radius (m)")
    ap.add_argument("--lift-speed", type=float, default=0.1, help="m/s")
    ap.add_argument("--rolling-friction", type=float, default=None)
    ap.add_argument("--surface-energy-scale", type=float, default=1.0, help="factor on every JKR surface energy")
    ap.add_argument("--bonded-flesh", action="store_true")
    ap.add_argument("--plan", type=int, default=0, help="mixture plan (the factory's random seed)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    ap.add_argument("--verbose", action="store_true")
    a = ap.parse_args(argv)
    results = []
    for m in list(MEASURED_KEYS) if a.all else [a.material]:
        results.append(run_repose(m, a.bodies, a.radius, a.lift_speed, plan=a.plan, rolling_friction=a.rolling_friction,
                                  flesh_rigid=not a.bonded_flesh, surface_energy_scale=a.surface_energy_scale,
                                  verbose=a.verbose))
        if a.verbose:
            print(json.dumps(results[-1], allow_nan=False), flush=True)
    out = results if a.all else results[0]
    text = json.dumps(out, indent=2, allow_nan=False)
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")
    return out


if __name__ == "__main__":
    main()
