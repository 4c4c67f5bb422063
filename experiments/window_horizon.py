"""Gradient mean and variance of the device window against its length H, and the gradient costs.

    python -m experiments.window_horizon [--horizons 50,100,200,400,800] [--snapshots 4] \
        [--feed-mass 0.01] [--flesh-strength 2e4] [--warmup 1900] [--spacing 250] \
        [--cost-horizon 200] [--fd-step 1e-4] [--repeats 1] [--out experiments/results/window/horizon.json] \
        [--figure-only]

A small case (``jaxdem.device.window.bottom_case``: the production slice's cross-section with
``--feed-mass`` kg of mixture placed at once above the bottom of the screen, flesh bonds of
``--flesh-strength`` Pa), snapshots from one forward run (float64), and for each H
``window.gradient_statistics`` (per-snapshot gradients of the flesh sieving rate k and the seeds'
mean hazard rate, their mean and sd over the snapshots, AD against central FD on the same
window); at ``--cost-horizon`` both gradient modes are timed (``DeviceWindow.measure``).
Writes the JSON (strict) and a PNG figure next to it, and prints the costs.
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import jax


def _figure(res: dict, path: Path) -> None:
    from design.plots import horizon_figure
    horizon_figure(res["horizons"], res["rows"], ((0, "d k / d x (1/s per coded unit)"),
                                                  (1, "d hbar / d x (1/s per coded unit)")),
                   f"device window, small case ({res['case']['spheres']} spheres, {res['case']['snapshots']} snapshots,"
                   f" dt {res['dt_s']:.3g} s)", path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--horizons", default="50,100,200,400,800", help="window lengths H (steps), comma-separated")
    ap.add_argument("--snapshots", type=int, default=4)
    ap.add_argument("--feed-mass", type=float, default=0.01, help="kg of mixture in the small case")
    ap.add_argument("--flesh-strength", type=float, default=2e4, help="flesh bond strength sigma_c = tau_c (Pa)")
    ap.add_argument("--warmup", type=int, default=1900, help="steps before the first snapshot")
    ap.add_argument("--spacing", type=int, default=250, help="steps between snapshots")
    ap.add_argument("--cost-horizon", type=int, default=200, help="H at which both gradient modes are timed (0: none)")
    ap.add_argument("--fd-step", type=float, default=1e-4, help="central-difference step (coded units; 0: no FD)")
    ap.add_argument("--repeats", type=int, default=1, help="timed calls per function (the fastest is kept)")
    ap.add_argument("--plan", type=int, default=0, help="mixture plan")
    ap.add_argument("--out", default="experiments/results/window/horizon.json")
    ap.add_argument("--figure-only", action="store_true", help="redraw the PNG from an existing --out JSON")
    args = ap.parse_args(argv)
    if args.figure_only:
        _figure(json.loads(Path(args.out).read_text()), Path(args.out).with_suffix(".png"))
        return 0
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from jaxdem.bodies import FleshBonds
    from jaxdem.device import window as W
    from jaxdem.device.io import strict_json
    horizons = [int(h) for h in args.horizons.split(",")]
    t0 = time.perf_counter()
    sep, proto = W.bottom_case(args.feed_mass, plan=args.plan,
                               flesh_options={"bonds": FleshBonds(sigma_c=args.flesh_strength, tau_c=args.flesh_strength)})
    snaps = W.collect_snapshots(sep, args.snapshots, args.warmup, args.spacing)
    t_build = time.perf_counter() - t0
    x = jnp.zeros(3)
    res = W.horizon_study(sep, snaps, proto, horizons, x, jax.random.PRNGKey(args.plan), fd_step=args.fd_step or None,
                          cost_horizon=args.cost_horizon or None, repeats=args.repeats)
    res["case"] = {"spheres": int(sep.state.particles.capacity), "feed_mass_kg": args.feed_mass,
                   "flesh_strength_pa": args.flesh_strength, "snapshots": args.snapshots, "warmup_steps": args.warmup,
                   "spacing_steps": args.spacing, "plan": args.plan, "design": [110.0, 3.0, 5.0],
                   "protocol": {"machine_time_s": proto.machine_time, "feed_time_s": proto.feed_time,
                                "seed_mass_kg": proto.seed_mass, "flesh_mass_kg": proto.flesh_mass}}
    res["wall_s"] = {"build_and_snapshots": t_build, "total": time.perf_counter() - t0}
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    res["note"] = "2-core CPU shared with other jobs: wall times are slow and noisy"
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(strict_json(res), indent=1, allow_nan=False))
    _figure(res, out.with_suffix(".png"))
    c = res["cost"]
    if c:
        print(f"H={c['horizon']} x {c['samples']} windows: forward window {c['value_s']:.3f} s; "
              f"jvp (3 tangents) {c['forward_s']:.3f} s = {c['forward_ratio']:.2f} x; "
              f"checkpointed reverse {c['reverse_s']:.3f} s = {c['reverse_ratio']:.2f} x; XLA temporaries "
              f"value {c['value_temp_bytes']}, forward {c['forward_temp_bytes']}, reverse {c['reverse_temp_bytes']} B")
    for r in res["rows"]:
        gc = r.get("gradcheck", {})
        print(f"H={r['horizon']}: dk/dx mean {r['mean'][0]} sd {r['sd'][0]}; rel_err {gc.get('rel_err')}")
    print(f"peak RSS {res['peak_rss_mb']:.0f} MB; wall {res['wall_s']['total']:.0f} s; wrote {out} and "
          f"{out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
