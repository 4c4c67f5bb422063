"""One-factor sweeps of the seed paper's section 3.2 on the device model, and a markdown report.

    python -m experiments.sweeps [--config reduced] [--time 0.5] [--plans 0] [--out experiments/out/sweeps]

Runs the 7 designs of ``design.sweeps`` (the centre and each factor at its other two levels)
once per mixture plan (``--plans``: the factory's random draws). All runs share one compiled
step (the design is an array leaf of the walls, the mixture plan is the same), so only the first
pays for compilation. Each run's outcomes go to ``<out>/<name>.json`` (a finished run is not
repeated); ``<out>/report.md`` is ``design.sweeps.report`` (a trend is resolved only against the
scatter of >= 3 centre plans).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from design.sweeps import CENTRE, designs, name_of, report, strict_outcomes


def run_one(sep_cache, cfg_name, d, plan, t, progress=True, segment=500):
    """One device run of design ``d`` under mixture ``plan`` for ``t`` s of machine time."""
    import jax
    from tqdm import tqdm

    from jaxdem.device.geometry import make_design
    from jaxdem.device.outcomes import outcomes_numpy
    from jaxdem.device.separator import CONFIGS, build_separator, set_design, whole_segment_steps
    from jaxdem.engine import run
    from jaxdem.pytree import replace
    cfg = CONFIGS[cfg_name]
    key = (cfg_name, plan)
    if key not in sep_cache:
        sep_cache[key] = build_separator(cfg, CENTRE["speed"], CENTRE["gap"], CENTRE["angle"], plan=plan)
    sep = sep_cache[key]
    design = make_design(d["speed"], d["gap"], d["angle"], cfg.dims, sep.system.dt.dtype)
    sep_d = replace(sep, system=set_design(sep.system, design), design=design)
    n_steps = whole_segment_steps(t, float(sep.system.dt), segment)
    bar = tqdm(total=n_steps, unit="step", disable=not progress, desc=name_of(d, plan))
    last = [0]

    def cb(state, done):
        bar.update(done - last[0])
        last[0] = done

    t0 = time.perf_counter()
    state, series = run(sep_d.system, sep_d.state, n_steps, segment, sep_d.hooks, callback=cb)
    jax.block_until_ready(state.particles.pos)
    wall = time.perf_counter() - t0
    bar.close()
    res = outcomes_numpy(sep_d.system, state)
    res.update({"design": d, "plan": plan, "time_s": t, "machine_time_s": n_steps * float(sep.system.dt),
                "wall_s": wall, "spheres": sep.state.particles.capacity, "steps": n_steps,
                "broken_bonds": int(series["broken_bonds"][-1]),
                "mean_compression_N": float(np.mean(series["compression_force"])),
                "mean_scraper_force_N": float(np.mean(series["scraper_force"]))})
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", choices=("reduced", "full"), default="reduced")
    ap.add_argument("--time", type=float, default=0.5)
    ap.add_argument("--plans", type=int, nargs="+", default=[0],
                    help="mixture plans (the factory's random seeds); >= 3 for a trend verdict")
    ap.add_argument("--out", default="experiments/out/sweeps")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--designs", type=int, nargs="+", default=None,
                    help="indices into the 7 designs (0 = centre) to run here; others are only read "
                         "(lets two processes share the sweep)")
    ap.add_argument("--segment", type=int, default=500, help="steps per jitted segment")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    cache: dict = {}
    for plan in a.plans:
        for k, d in enumerate(designs()):
            nm = name_of(d, plan)
            f = out / f"{nm}.json"
            if f.exists():
                results[nm] = json.loads(f.read_text())
                continue
            if a.report_only or (a.designs is not None and k not in a.designs):
                continue
            res = run_one(cache, a.config, d, plan, a.time, progress=not a.no_progress, segment=a.segment)
            res = strict_outcomes(res)
            f.write_text(json.dumps(res, indent=1, default=float, allow_nan=False))
            results[nm] = res
            (out / "report.md").write_text(report(results, a.config, a.plans, a.time))
    (out / "report.md").write_text(report(results, a.config, a.plans, a.time))
    print(out / "report.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
