"""Device benchmark: the production slice's step on a loaded bed, whole and per stage.

    python -m experiments.bench_device [--config slice-closed] [--pulp-cohesion 0 --pulp-drain 0.01068] \
        [--load-time 0.4] [--timed 1000] [--out experiments/results/bench/device_slice.json]

Builds the slice (``--config``, default the production model) at the centre (110 r/min, 3 mm,
5 deg, plan 0, float32), runs the feed for
``--load-time`` s through the production driver (the whole 0.273 kg is in by 0.4 s), runs two
more segments through the driver (so a list that overflows on the loaded bed is reallocated as
in production, outside the timing), then times ``--timed`` steps of the production step
(mixture + device) in jitted segments. Stage timings (best of 20 jitted calls on the loaded
state): forced rebuild, the pair-history remap onto a list rebuilt after a random-looking
displacement of up to 0.3 skin, pair forces, wall forces, device bookkeeping; and how many of the
timed steps rebuilt the list. Particle-steps/s count active spheres. ``error_bits`` != 0 means
the timed part overflowed its list (its figure is then not valid). The same state is also
stepped and rebuilt with jax-md's own update (its rebuild and its trigger, in which a slot
jumping to or from its park rebuilds the list): ``rebuild_ms_jaxmd`` and ``rebuilds_jaxmd``
against this project's (``neighbours.rebuild_dense``, parked slots not triggering).
"""
from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import engine
from jaxdem.benchmarks import host_info
from jaxdem.device import separator as sep_mod
from jaxdem.forces import pair_forces, wall_forces
from jaxdem.neighbours import remap_history, search_positions
from jaxdem.pytree import replace


def _best(f, *args, n=20) -> float:
    f = jax.jit(f)
    jax.block_until_ready(f(*args))
    best = float("inf")
    for _ in range(n):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t)
    return best


def jaxmd_lists(sep, state):
    """``state`` with its neighbour list updated by jax-md's own function (same capacities)."""
    system, p = sep.system, state.particles
    q = search_positions(p.pos, p.active, system.lo, system.park)
    return replace(state, nbrs=state.nbrs.set(update_fn=system.neighbour.make().allocate(q).update_fn))


def stages(sep, state) -> dict:
    system, p = sep.system, state.particles
    q = search_positions(p.pos, p.active, system.lo, system.park)
    skin = system.neighbour.skin
    theirs = jaxmd_lists(sep, state).nbrs
    moved = jax.jit(lambda x: state.nbrs.update(x + 0.3 * skin * jnp.sin(1e3 * x[:, ::-1])).idx)(q)
    return {
        "remap_ms": 1e3 * _best(lambda h: remap_history(state.nbrs.idx, moved, h), state.pair_hist),
        "rebuild_ms": 1e3 * _best(lambda x: state.nbrs.update(x + skin).idx, q),
        "rebuild_ms_jaxmd": 1e3 * _best(lambda x: theirs.update(x + skin).idx, q),
        "pair_forces_ms": 1e3 * _best(lambda: pair_forces(system.pair_law, p, system.materials, state.nbrs.idx,
                                                          state.pair_hist, state.exclude, system.dt,
                                                          period=system.neighbour.period)[0]),
        "wall_forces_ms": 1e3 * _best(lambda: wall_forces(system.wall_law, system.walls, p, system.materials,
                                                          state.wall_hist, state.time, system.dt)[0]),
        "device_update_ms": 1e3 * _best(lambda: jax.tree_util.tree_leaves(sep_mod.device_update(system, state))),
    }


def timed_steps(sep, state, n: int, segment: int) -> dict:
    """``n`` steps through the production driver (a list that overflows is reallocated and the
    segment re-run, as in a production run), each segment timed; the step cost is the median
    segment (segments that reallocated include a compilation). Then one jitted segment from the
    final state counts the list rebuilds."""
    system = sep.system
    marks, widths = [time.perf_counter()], [int(state.nbrs.idx.shape[1])]

    def on_segment(s, done):
        marks.append(time.perf_counter())
        widths.append(int(s.nbrs.idx.shape[1]))

    t0 = time.perf_counter()
    state, _ = engine.run(system, state, sep.steps(n * float(system.dt), segment), segment, sep.hooks,
                          callback=on_segment)
    wall = time.perf_counter() - t0
    seg_s = np.diff(marks)
    ms = 1e3 * float(np.median(seg_s)) / segment

    def body(c, _):
        nxt = sep.step(system, c)
        return nxt, jnp.any(nxt.nbrs.idx != c.nbrs.idx)

    scan = jax.jit(lambda s: jax.lax.scan(body, s, None, length=segment))
    s, changed = jax.block_until_ready(scan(state))
    rebuilds = int(changed.sum())
    s_jm, changed_jm = jax.block_until_ready(scan(jaxmd_lists(sep, state)))
    active = int(np.asarray(state.particles.active).sum())
    return {"neighbour_width": widths[-1], "widths_seen": sorted(set(widths)), "active_spheres": active,
            "steps": int(segment * len(seg_s)), "wall_s": wall, "segment_s": [float(x) for x in seg_s],
            "ms_per_step": ms, "particle_steps_per_s": active / (1e-3 * ms), "rebuilds": rebuilds,
            "steps_per_rebuild": segment / max(rebuilds, 1), "error_bits": int(s.error),
            "rebuilds_jaxmd": int(changed_jm.sum()), "rebuild_steps_counted": segment, **stages(sep, state)}


def loaded_slice(cfg, load_time: float, segment: int = 200):
    """``(separator, state, fill seconds)``: ``cfg`` built at the centre (110 r/min, 3 mm, 5 deg,
    plan 0, float32) and its feed run for ``load_time`` s through the production driver."""
    sep = sep_mod.build_separator(cfg, 110.0, 3.0, 5.0, plan=0)
    t = time.perf_counter()
    state, _ = engine.run(sep.system, sep.state, sep.steps(load_time, segment), segment, sep.hooks)
    return sep, state, time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--load-time", type=float, default=0.4)
    ap.add_argument("--timed", type=int, default=1000)
    ap.add_argument("--segment", type=int, default=200)
    ap.add_argument("--out", default="experiments/results/bench/device_slice.json")
    ap.add_argument("--config", default=sep_mod.PRODUCTION.name, choices=tuple(sep_mod.CONFIGS))
    ap.add_argument("--pulp-cohesion", type=float, default=None)
    ap.add_argument("--pulp-drain", type=float, default=None)
    ap.add_argument("--note", default=None, help="what this run measures (kept in the JSON, printed in BENCHMARKS)")
    a = ap.parse_args(argv)
    import dataclasses
    cfg = sep_mod.CONFIGS[a.config]
    if a.pulp_cohesion is not None:
        cfg = dataclasses.replace(cfg, pulp_cohesion=a.pulp_cohesion, pulp_drain=a.pulp_drain)
    sep, state, fill_s = loaded_slice(cfg, a.load_time, a.segment)
    fill_steps = int(state.step)
    runs = [timed_steps(sep, state, a.timed, a.segment)]
    print(json.dumps(runs[-1]), flush=True)
    res = {"case": f"{cfg.name}, centre 110 r/min / 3 mm / 5 deg, plan 0, float32", **host_info(),
           "pulp_cohesion": cfg.pulp_cohesion, "pulp_drain_m": cfg.pulp_drain,
           "load_time_s": a.load_time, "fill": {"steps": fill_steps, "wall_s": fill_s},
           "spheres": int(state.particles.capacity), "dt_s": float(sep.system.dt),
           "skin_m": sep.system.neighbour.skin, "cutoff_m": sep.system.neighbour.cutoff,
           "built_width": int(sep.state.nbrs.idx.shape[1]), "runs": runs,
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    if a.note:
        res["note"] = a.note
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps({k: v for k, v in res.items() if k != "runs"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
