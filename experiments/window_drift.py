"""The optimiser's re-warming at a fixed design: how far the window surrogate drifts per move.

    python -m experiments.window_drift [--design 110,3,5] [--moves 15] [--plans 3] [--seed 0]
        [--out experiments/results/window/drift_A110_B3_C5.json]

Builds the production window at ``--design`` as ``design.optimise --objective device`` does
(``window.device_window``: float64, the committed anchor) and re-warms it ``--moves`` times at the
same design (``window.rewarm_drift``), as an optimiser run of that many iterations would whether or
not the design moved; writes the objective, G1, G2 per move and their slope per move as strict
JSON. ``experiments.optimise_report`` reads it beside the optimiser's trajectories.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax


def _project_relative(args):
    """The command line with paths inside the working directory written relative to it (the
    record names the project's files, not this machine's)."""
    cwd = str(Path.cwd().resolve()) + "/"
    return [a[len(cwd):] if a.startswith(cwd) else a for a in args]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--design", default="110,3,5", help="A,B,C (r/min, mm, deg)")
    ap.add_argument("--moves", type=int, default=15)
    ap.add_argument("--plans", type=int, default=None, help="snapshots K (default design.optimise.DEFAULT_PLANS)")
    ap.add_argument("--seed", type=int, default=0, help="mixture plan of the warm-up run")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from design.optimise import parse_design
    from jaxdem.device import window as W
    from jaxdem.device.io import strict_json

    x = jnp.asarray(parse_design(args.design, "design"))
    design = [float(v) for v in args.design.split(",")]
    tag = "_".join(f"{f}{v:g}" for f, v in zip("ABC", design))
    out = Path(args.out or f"experiments/results/window/drift_{tag}.json")
    t0 = time.perf_counter()
    win = W.device_window(design, plans=args.plans, seed=args.seed, measure_cost=False)
    build_s = time.perf_counter() - t0
    res = W.rewarm_drift(win, x, jax.random.PRNGKey(args.seed), args.moves)
    res.update({"seed": args.seed, "plans": win.plans, "horizon": int(win.config.horizon),
                "scales": [float(v) for v in win.scales], "wall_s": {"build": build_s, "total": time.perf_counter() - t0},
                "source": "python -m experiments.window_drift " + " ".join(_project_relative(argv if argv is not None
                                                                                        else sys.argv[1:]))})
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(strict_json(res), indent=1, allow_nan=False))
    sl = res["slope"]
    print(f"{design}: objective {res['rows'][0]['objective']:.4f} -> {res['rows'][-1]['objective']:.4f} over "
          f"{args.moves} re-warms ({res['rows'][-1]['machine_time_s'] - res['rows'][0]['machine_time_s']:.3f} s of machine "
          f"time); per move: objective {sl['objective']['per_move']:+.4f} (se {sl['objective']['se']}), G1 "
          f"{sl['G1']['per_move']:+.3f}, G2 {sl['G2']['per_move']:+.3f}; wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
