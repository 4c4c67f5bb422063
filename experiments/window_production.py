"""The device window on the production slice at one design: anchor, gradient, AD against FD, costs.

    python -m experiments.window_production --design 110,3,5 [--anchor] [--horizons 50] [--plans 3]
        [--seed 0] [--fd-step 1e-4] [--costs] [--warmup-time T] [--out experiments/results/window/production_A110_B3_C5.json]

Builds the production slice (``jaxdem.device.window.device_window``, float64: warm-up to the end
of the feed + 0.05 s, then K snapshots over one blade interval) at ``--design`` and records, as
strict JSON:
- with ``--anchor``: the scales (c_k, c_h) that bring the surrogate to jaxdem's hard G1, G2 of
  the full runs at this design (``hard_outcomes``; ``DeviceWindow.anchor``), also written to
  ``experiments/results/window/anchor.json`` (or ``--anchor-file``), which every later window
  reads by default;
- the anchored surrogate G1, G2, objective and its gradient (per coded unit and per natural
  unit) at the design, next to the hard outcomes of the full runs there where they exist;
- for each H in ``--horizons``: ``window.gradient_statistics`` (per-snapshot gradients, their
  spread, AD against central FD on the same snapshots);
- with ``--costs``: value, forward-mode and checkpointed reverse-mode wall times and XLA
  temporaries (``DeviceWindow.measure``), and the peak RSS.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import sys
import time
from pathlib import Path

import jax


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--design", default="110,3,5", help="A,B,C (r/min, mm, deg)")
    ap.add_argument("--anchor", action="store_true", help="anchor the surrogate to the hard outcomes here")
    ap.add_argument("--horizons", default="", help="window lengths H for the gradient statistics (comma-separated)")
    ap.add_argument("--plans", type=int, default=None, help="snapshots K (default design.optimise.DEFAULT_PLANS)")
    ap.add_argument("--seed", type=int, default=0, help="mixture plan of the warm-up run")
    ap.add_argument("--fd-step", type=float, default=1e-4, help="central-difference step (coded; 0: no FD)")
    ap.add_argument("--costs", action="store_true", help="time the value and both gradient modes")
    ap.add_argument("--anchor-file", default=None,
                    help="where --anchor writes the scales and where the window reads them otherwise "
                         "(default experiments/results/window/anchor.json, the optimiser's)")
    ap.add_argument("--warmup-time", type=float, default=None,
                    help="s of machine time before the snapshots (default: the feed time + 0.05 s, "
                         "window.device_window); later warm-ups put the windows in the run's tail")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    from design.optimise import DEFAULT_PLANS, grad_natural, parse_design
    from jaxdem.device import window as W
    from jaxdem.device.io import strict_json
    from jaxdem.errors import ConfigError

    x = jnp.asarray(parse_design(args.design, "design"))
    design = [float(v) for v in args.design.split(",")]
    K = DEFAULT_PLANS if args.plans is None else args.plans
    tag = "_".join(f"{f}{v:g}" for f, v in zip("ABC", design))
    out = Path(args.out or f"experiments/results/window/production_{tag}.json")
    key = jax.random.PRNGKey(args.seed)
    t0 = time.perf_counter()
    anchor_path = W.ANCHOR_PATH if args.anchor_file is None else Path(args.anchor_file)
    if args.anchor_file is not None and not args.anchor and not anchor_path.is_file():
        raise ConfigError(f"--anchor-file: {anchor_path} is not a file (write one with --anchor first)")
    scales, scales_source = ((1.0, 1.0), "anchored here") if args.anchor else \
        W.load_scales(None if args.anchor_file is None else anchor_path)
    if args.warmup_time is not None and not 0.0 < args.warmup_time < 1.0:
        raise ConfigError(f"--warmup-time: must lie in (0, 1) s (the full run's length), got {args.warmup_time}")
    win = W.device_window(design, plans=K, seed=args.seed, measure_cost=False, scales=scales,
                          warmup_time=args.warmup_time)
    res = {"design": design, "plans": K, "seed": args.seed, "horizon": int(win.config.horizon),
           "warmup_time_s": args.warmup_time,
           "spheres": int(win.sep.state.particles.capacity), "dt_s": float(win.sep.system.dt),
           "snapshot_time_s": np.asarray(win.snapshots.machine_time).tolist(),
           "wall_s": {"build_and_snapshots": time.perf_counter() - t0}}
    try:
        res["hard"] = W.hard_outcomes(design)
    except ConfigError as exc:
        res["hard"] = None
        res.setdefault("null_reasons", {})["hard"] = str(exc)
    if args.anchor:
        if res["hard"] is None:
            raise ConfigError(f"anchor: needs full runs at {design}: {res['null_reasons']['hard']}")
        targets = (res["hard"]["G1_mean"], res["hard"]["G2_mean"])
        res["anchor"] = win.anchor(x, key, targets)
        res["anchor"].update({"design": design, "hard": res["hard"], "seed": args.seed, "plans": K,
                              "snapshot_time_s": res["snapshot_time_s"], "horizon": res["horizon"],
                              "source": f"python -m experiments.window_production --design {args.design} --anchor"})
        anchor_path.parent.mkdir(parents=True, exist_ok=True)
        anchor_path.write_text(json.dumps(strict_json(res["anchor"]), indent=1, allow_nan=False))
    res["scales"] = np.asarray(win.scales).tolist()
    res["scales_source"] = scales_source
    t1 = time.perf_counter()
    v, g, aux = win.value_and_grad(x, key)
    res["wall_s"]["value_and_grad"] = time.perf_counter() - t1
    res["surrogate"] = {"objective": float(v), "grad_coded": np.asarray(g).tolist(),
                        "grad_natural": grad_natural(np.asarray(g)), **{k: aux[k] for k in
                        ("responses", "responses_se", "desirability", "value_se", "rates")}}
    out.parent.mkdir(parents=True, exist_ok=True)
    write = lambda: out.write_text(json.dumps(strict_json(res), indent=1, allow_nan=False))
    write()
    res["horizons"] = []
    for H in [int(h) for h in args.horizons.split(",") if h]:
        cfg = dataclasses.replace(win.config, horizon=H, segment=None)
        wh = W.DeviceWindow(win.sep, win.snapshots, win.protocol, cfg, plans=win.snapshots.count,
                            scalarisation=win.scalarisation, name=f"production H={H}", scales=win.scales)
        res["horizons"].append(W.gradient_statistics(wh, x, key, args.fd_step or None))
        write()
    if args.costs:
        res["cost"] = {**win.measure(x, key, ("forward", "reverse")),
                       "memory": {m: win.memory(m) for m in ("value", "forward", "reverse")}}
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    res["wall_s"]["total"] = time.perf_counter() - t0
    write()
    s = res["surrogate"]
    print(f"{design}: surrogate G1 {s['responses']['G1']:.3f} % G2 {s['responses']['G2']:.3f} % "
          f"(hard {None if res['hard'] is None else (res['hard']['G1_mean'], res['hard']['G2_mean'])}), "
          f"objective {s['objective']:.4f}, grad per natural unit {s['grad_natural']}; scales {res['scales']}")
    for r in res["horizons"]:
        print(f"H={r['horizon']}: rel_err {r.get('gradcheck', {}).get('rel_err')}")
    print(f"wall {res['wall_s']['total']:.0f} s, peak RSS {res['peak_rss_mb']:.0f} MB; wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
