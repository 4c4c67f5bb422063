"""Device benchmark: the production slice's step on a loaded bed, whole and per stage.

    python -m experiments.bench_device [--load-time 0.4] [--timed 1000] [--widths 0,75] \
        [--out experiments/results/bench/device_slice.json]

Builds the slice at the centre (110 r/min, 3 mm, 5 deg, plan 0, float32), runs the feed for
``--load-time`` s (the whole 0.273 kg is in by 0.4 s) and then times ``--timed`` steps of the
production step (mixture + device) from that loaded state, once per neighbour-list width in
``--widths`` (0: the width the build sizes; any other K: the list reallocated to that width, e.g.
75, the width the build used to give). Stage timings (best of 20 jitted calls on the loaded
state): forced jax-md rebuild, pair forces, wall forces, device bookkeeping; and how many of the
timed steps rebuilt the list. Particle-steps/s count active spheres.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.device import separator as sep_mod
from jaxdem.engine import reallocate
from jaxdem.forces import pair_forces, wall_forces
from jaxdem.neighbours import search_positions


def _best(f, *args, n=20) -> float:
    f = jax.jit(f)
    jax.block_until_ready(f(*args))
    best = float("inf")
    for _ in range(n):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t)
    return best


def stages(sep, state) -> dict:
    system, p = sep.system, state.particles
    q = search_positions(p.pos, p.active, system.lo, system.park)
    skin = system.neighbour.skin
    return {
        "rebuild_ms": 1e3 * _best(lambda x: state.nbrs.update(x + skin).idx, q),
        "pair_forces_ms": 1e3 * _best(lambda: pair_forces(system.pair_law, p, system.materials, state.nbrs.idx,
                                                          state.pair_hist, state.exclude, system.dt,
                                                          period=system.neighbour.period)[0]),
        "wall_forces_ms": 1e3 * _best(lambda: wall_forces(system.wall_law, system.walls, p, system.materials,
                                                          state.wall_hist, state.time, system.dt)[0]),
        "device_update_ms": 1e3 * _best(lambda: sep_mod.device_update(system, state).particles.pos),
    }


def timed_steps(sep, state, n: int, segment: int) -> dict:
    system = sep.system

    def body(c, _):
        nxt = sep.step(system, c)
        return nxt, jnp.any(nxt.nbrs.idx != c.nbrs.idx)

    seg = jax.jit(lambda s: jax.lax.scan(body, s, None, length=segment))
    t = time.perf_counter()
    s, _ = jax.block_until_ready(seg(state))
    compile_s = time.perf_counter() - t
    rebuilds, t = 0, time.perf_counter()
    for _ in range(n // segment):
        s, ch = jax.block_until_ready(seg(s))
        rebuilds += int(ch.sum())
    wall = time.perf_counter() - t
    steps = segment * (n // segment)
    active = int(np.asarray(state.particles.active).sum())
    return {"neighbour_width": int(state.nbrs.idx.shape[1]), "active_spheres": active, "steps": steps,
            "wall_s": wall, "first_segment_s": compile_s, "ms_per_step": 1e3 * wall / steps,
            "particle_steps_per_s": active * steps / wall, "rebuilds": rebuilds,
            "steps_per_rebuild": steps / max(rebuilds, 1), "error_bits": int(s.error), **stages(sep, state)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--load-time", type=float, default=0.4)
    ap.add_argument("--timed", type=int, default=1000)
    ap.add_argument("--segment", type=int, default=200)
    ap.add_argument("--widths", default="0,75", help="comma-separated list widths K (0: as built)")
    ap.add_argument("--out", default="experiments/results/bench/device_slice.json")
    a = ap.parse_args(argv)
    sep = sep_mod.build_separator(sep_mod.SLICE, 110.0, 3.0, 5.0, plan=0)
    t = time.perf_counter()
    state, _ = sep_mod.run(sep, machine_time=a.load_time, segment=a.segment)
    fill_s = time.perf_counter() - t
    fill_steps = int(state.step)
    runs = []
    for k in (int(w) for w in a.widths.split(",")):
        s = state
        if k and k != s.nbrs.idx.shape[1]:
            s = reallocate(sep.system, s)
            s = reallocate(sep.system, s, extra_capacity=max(k - s.nbrs.idx.shape[1], 0))
        runs.append(timed_steps(sep, s, a.timed, a.segment))
        print(json.dumps(runs[-1]), flush=True)
    res = {"case": "slice, centre 110 r/min / 3 mm / 5 deg, plan 0, float32", "host": platform.node(),
           "cpus": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)), "backend": jax.default_backend(),
           "jax": jax.__version__, "load_time_s": a.load_time, "fill": {"steps": fill_steps, "wall_s": fill_s},
           "spheres": int(state.particles.capacity), "dt_s": float(sep.system.dt),
           "skin_m": sep.system.neighbour.skin, "cutoff_m": sep.system.neighbour.cutoff,
           "built_width": int(sep.state.nbrs.idx.shape[1]), "runs": runs,
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps({k: v for k, v in res.items() if k != "runs"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
