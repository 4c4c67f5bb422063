"""Rotating-drum benchmark: jaxdem timed on the LIGGGHTS peer case, optionally side by side.

The case (the same as ``experiments/peer/liggghts``): a closed drum of diameter 300 mm with its
axis along x, 14 mm long for N = 5 000 spheres (55 mm for 20 000; other N scale the length),
radius 2 mm x U(0.8, 1.2); one material for particles and wall (rho 1028.4 kg/m^3, E 4.66 MPa,
nu 0.35, e 0.2, mu 0.249, mu_r 0.25); Hertz-Mindlin with tangential history and type-A
(constant directional torque) rolling friction; gravity -z; dt 2e-5 s.

Protocol: fill (an fcc lattice in the lower part of the drum, no overlaps), settle 12 500 steps
with the drum at rest, turn the drum at 110 r/min about +x for 10 000 steps, then time 4 000
steps (jaxdem: after 3 more untimed driver segments, in which the driver narrows the list the
settling grew and compiles the narrowed step). The figure is particle-steps per second of the
timed part (compilation excluded and reported separately; ``reallocations`` lists any inside
it). The turning and timed parts run the driver with ``shrink_below=engine.SHRINK_BELOW``: the list the settling bed grew is narrowed once the flow
has loosened it (``engine.shrink_neighbours``; LIGGGHTS' paged lists have no width to narrow).

    python -m experiments.bench_drum --n 5000 [--peer [--ranks 1,2]] [--row-split 2] [--json] [--quick] [--out FILE]

``--row-split D``: the timed part is run a second time from the same turned state with the list
split by rows over D host devices (``jaxdem.parallel.RowSplitStep``; the process starts with
``--xla_force_host_platform_device_count=D``), recorded as ``jaxdem.row_split`` beside the
one-device figure (``ratio_row_split_over_liggghts`` beside ``ratio_jaxdem_over_liggghts``); then one more timed part of each, alternating
(``rounds_particle_steps_per_s``, ``over_one_device_by_round``), as the machine's speed drifts.

Sanity figures of the timed part: particle-particle contacts per particle (each contact
counted for both partners, as LIGGGHTS' ``compute contact/atom`` summed / N), the bed's centre
of mass (y, z) and its angle from the bottom in the direction of rotation (at 110 r/min, above
the critical speed sqrt(g/R) = 77 r/min, the bed is carried round and spreads on the wall).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxdem
from jaxdem import parallel
from jaxdem.engine import SHRINK_BELOW, Hooks, _segment
from jaxdem.geometry import CylinderInside, Plane, RigidMotion, Wall
from jaxdem.pytree import replace

DRUM_RADIUS = 0.150  # m
DRUM_LENGTHS = {5000: 0.014, 20000: 0.055}  # m, as the LIGGGHTS peer case
RPM = 110.0
DT = 2e-5
R_MEAN = 2e-3
SEED = dict(youngs=4.66e6, poisson=0.35, density=1028.4)
SEED_PAIR = dict(restitution=0.2, friction=0.249, rolling_friction=0.25, surface_energy=0.0)
PROTOCOL = dict(settle=12500, spin=10000, timed=4000)
WARM_SEGMENTS = 3  # untimed driver segments between the spin and the timed part (``run_jaxdem``)
QUICK = dict(settle=600, spin=400, timed=400)


def drum_length(n: int) -> float:
    return DRUM_LENGTHS.get(n, round(0.014 * n / 5000, 4))


def seed_table(dtype):
    """One material 'seed' (G = E / (2 (1 + nu)), as LIGGGHTS derives it), used by the wall too."""
    return jaxdem.make_material_table({"seed": SEED}, {("seed", "seed"): SEED_PAIR}, dtype=dtype)


def fcc_fill(n: int, length: float, radius: np.ndarray, rng) -> np.ndarray:
    """(n, 3) centres on an fcc lattice (nearest-neighbour distance 2.02 r_max, so no two spheres
    overlap) inside the drum (>= r_max + 0.5 mm from side wall and caps), lowest first."""
    r_max = float(radius.max())
    d = 2.02 * r_max
    c = d * math.sqrt(2.0)  # cubic cell of the fcc lattice
    gap = r_max + 5e-4
    xr, rr = 0.5 * length - gap, DRUM_RADIUS - gap
    basis = np.array([[0, 0, 0], [0, .5, .5], [.5, 0, .5], [.5, .5, 0]]) * c
    ix = np.arange(-math.ceil(xr / c) - 1, math.ceil(xr / c) + 2)
    iyz = np.arange(-math.ceil(rr / c) - 1, math.ceil(rr / c) + 2)
    g = np.stack(np.meshgrid(ix, iyz, iyz, indexing="ij"), -1).reshape(-1, 1, 3) * c
    pts = (g + basis[None]).reshape(-1, 3)
    ok = (np.abs(pts[:, 0]) <= xr) & (np.hypot(pts[:, 1], pts[:, 2]) <= rr)
    pts = pts[ok]
    if len(pts) < n:
        raise ValueError(f"n: only {len(pts)} lattice sites fit in a drum {length} m long, asked for {n}")
    order = np.lexsort((pts[:, 1], pts[:, 0], np.round(pts[:, 2] / (0.25 * c))))
    return pts[order[:n]]


def make_case(n: int, dtype=jnp.float32, seed: int = 0, skin: float | None = None, length: float | None = None):
    """(system, state) of the drum at rest, filled and ready to settle (``length`` overrides the
    case's drum length)."""
    rng = np.random.default_rng(seed)
    length = drum_length(n) if length is None else float(length)
    radius = R_MEAN * rng.uniform(0.8, 1.2, n)
    pos = fcc_fill(n, length, radius, rng)
    mats = seed_table(dtype)
    parts = jaxdem.make_particles(pos, radius, "seed", mats, dtype=dtype)
    still = RigidMotion.rotation((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0, dtype=dtype)
    walls = (Wall(CylinderInside(jnp.zeros(3, dtype), jnp.array([1.0, 0, 0], dtype), jnp.asarray(DRUM_RADIUS, dtype)),
                  still, 0, "shell"),
             Wall(Plane(jnp.array([-0.5 * length, 0, 0], dtype), jnp.array([1.0, 0, 0], dtype)), still, 0, "cap_lo"),
             Wall(Plane(jnp.array([0.5 * length, 0, 0], dtype), jnp.array([-1.0, 0, 0], dtype)), still, 0, "cap_hi"))
    m = 0.01
    domain = ((-0.5 * length - m, -DRUM_RADIUS - m, -DRUM_RADIUS - m), (0.5 * length + m, DRUM_RADIUS + m, DRUM_RADIUS + m))
    kw = {} if skin is None else {"skin": skin}
    system, state = jaxdem.build(parts, mats, DT, walls=walls, domain=domain, **kw)
    return system, state


def spin(system, rpm: float):
    """The system with every wall turning at ``rpm`` about +x (a leaf change: no recompilation)."""
    omega = rpm * 2.0 * math.pi / 60.0
    walls = tuple(replace(w, motion=replace(w.motion, omega=jnp.asarray(omega, w.motion.omega.dtype)))
                  for w in system.walls)
    return replace(system, walls=walls)


def bed_figures(state) -> dict:
    p = state.particles
    act = np.asarray(p.active)
    pos = np.asarray(p.pos)[act]
    m = np.asarray(p.mass)[act]
    com = (pos * m[:, None]).sum(0) / m.sum()
    n = int(act.sum())
    return {"com_y_m": float(com[1]), "com_z_m": float(com[2]),
            "com_angle_deg": float(math.degrees(math.atan2(com[1], -com[2]))),
            "com_radius_m": float(math.hypot(com[1], com[2])),
            "contacts_per_particle": 2.0 * int(state.n_contacts) / n,
            "kinetic_energy_J": float(jaxdem.kinetic_energy(state))}


def memory_figures() -> dict:
    out = {"host_peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # CPU backends may not implement it
        stats = None
    if stats:
        out["device_peak_bytes_in_use"] = stats.get("peak_bytes_in_use")
        out["device_bytes_in_use"] = stats.get("bytes_in_use")
    return out


def timed_part(system, state, timed: int, segment: int, hooks: Hooks = Hooks()) -> dict:
    """``timed`` steps of the driver from ``state`` (compiled beforehand): the figures of the timed part."""
    samples, events = [], []
    t_timed = time.perf_counter()
    state, _ = jaxdem.run(system, state, timed, segment=segment, shrink_below=SHRINK_BELOW, hooks=hooks,
                          callback=lambda s, _: samples.append(int(s.n_contacts)), on_reallocate=events.append)
    jax.block_until_ready(state)
    t_timed = time.perf_counter() - t_timed
    n_act = int(np.asarray(state.particles.active).sum())
    return {"N": n_act, "steps": timed, "loop_time_s": t_timed, "particle_steps_per_s": n_act * timed / t_timed,
            "contacts_per_particle": 2.0 * float(np.mean(samples)) / n_act,
            "neighbour_width": int(state.nbrs.idx.shape[1]), "final": bed_figures(state),
            "reallocations": events}  # each a recompilation inside the timed part


def run_jaxdem(n: int, settle: int, spin_steps: int, timed: int, segment: int = 200, dtype=jnp.float32,
               seed: int = 0, skin: float | None = None, progress: bool = False, row_split: int = 0) -> dict:
    t_build = time.perf_counter()
    system, state = make_case(n, dtype, seed, skin)
    t_build = time.perf_counter() - t_build
    log = (lambda *a: print(*a, file=sys.stderr, flush=True)) if progress else (lambda *a: None)

    # compile time: first segment (compile + run) minus a second identical segment (run only)
    t0 = time.perf_counter()
    s1 = _segment(system, state, segment)
    jax.block_until_ready(s1)
    t1 = time.perf_counter()
    s2 = _segment(system, state, segment)
    jax.block_until_ready(s2)
    t2 = time.perf_counter()
    compile_s = max((t1 - t0) - (t2 - t1), 0.0)
    log(f"compile ~{compile_s:.1f} s, segment of {segment} steps {t2 - t1:.2f} s")

    t_settle = time.perf_counter()
    state, _ = jaxdem.run(system, state, settle, segment=segment)
    t_settle = time.perf_counter() - t_settle
    settled = bed_figures(state)
    log(f"settled in {t_settle:.1f} s: {settled}")
    system = spin(system, RPM)
    t_spin = time.perf_counter()
    # the turning flow loosens the bed the settling packed: the driver may narrow the list it grew
    state, _ = jaxdem.run(system, state, spin_steps, segment=segment, shrink_below=SHRINK_BELOW)
    jax.block_until_ready(state)
    t_spin = time.perf_counter() - t_spin
    log(f"spun in {t_spin:.1f} s: {bed_figures(state)}")

    # untimed: the driver narrows a list the flow has outgrown only after two quiet segments of a
    # run, so a narrowing (and the compilation of the narrowed step) would otherwise fall inside the
    # timed part (it did at N = 20 000); the timed part starts from the list this leaves
    turned, _ = jaxdem.run(system, state, WARM_SEGMENTS * segment, segment=segment, shrink_below=SHRINK_BELOW)
    jax.block_until_ready(turned)
    one = timed_part(system, turned, timed, segment)
    res = {"code": "jaxdem", "shrink_below": SHRINK_BELOW, "drum_length_m": drum_length(n), "dtype": jnp.dtype(dtype).name,
           "dt": DT, "settle_steps": settle, "spin_steps": spin_steps, "segment": segment, "skin_m": system.neighbour.skin,
           "build_s": t_build, "compile_s": compile_s, "settle_s": t_settle, "spin_s": t_spin,
           "warm_steps": WARM_SEGMENTS * segment, **one,
           "settled": settled}
    if row_split:
        split = parallel.RowSplitStep(parallel.row_mesh(jax.devices()[:row_split]))
        split.check(system, turned)
        hooks = Hooks(step_fn=split, place=split.place)
        placed = split.place(turned)
        t = time.perf_counter()
        # one discarded driver segment compiles the very program the timed part runs (a call of
        # _segment with other arguments, or inputs placed otherwise, is another program)
        jax.block_until_ready(jaxdem.run(system, placed, segment, segment=segment, hooks=hooks,
                                         shrink_below=SHRINK_BELOW)[0])
        log(f"row split over {row_split} devices: compiled and ran a segment in {time.perf_counter() - t:.1f} s")
        res["row_split"] = {"devices": row_split, "compile_and_segment_s": time.perf_counter() - t,
                            **timed_part(system, placed, timed, segment, hooks)}
        # a second round of each, alternating, from the same turned state: the machine's speed drifts
        # within minutes, so the two modes compare round by round (the figures above are round 1)
        again = timed_part(system, turned, timed, segment)["particle_steps_per_s"]
        split_again = timed_part(system, placed, timed, segment, hooks)["particle_steps_per_s"]
        res["rounds_particle_steps_per_s"] = [res["particle_steps_per_s"], again]
        res["row_split"]["rounds_particle_steps_per_s"] = [res["row_split"]["particle_steps_per_s"], split_again]
        res["row_split"]["over_one_device_by_round"] = [a / b for a, b in zip(res["row_split"]["rounds_particle_steps_per_s"],
                                                                               res["rounds_particle_steps_per_s"])]
    return {**res, **memory_figures()}


def run_peer(n: int, settle: int, spin_steps: int, timed: int, ranks: int = 1) -> dict:
    from experiments.peer import liggghts
    import tempfile
    with tempfile.TemporaryDirectory(prefix="bench_drum_liggghts_") as work:
        t = time.perf_counter()
        res = liggghts.run_liggghts(n, ranks=ranks, settle_steps=settle, spin_steps=spin_steps,
                                    timed_steps=timed, workdir=work)
        res["total_wall_s"] = time.perf_counter() - t
        log = liggghts.parse_log((Path(work) / "log.bench").read_text())
        th = log.get("thermo", {})
        y, z = th.get("v_ycom", th.get("ycom")), th.get("v_zcom", th.get("zcom"))
        if y is not None and z is not None:
            res["final"] = {"com_y_m": y, "com_z_m": z, "com_angle_deg": math.degrees(math.atan2(y, -z)),
                            "com_radius_m": math.hypot(y, z)}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--peer", action="store_true", help="also run the case in LIGGGHTS (same invocation)")
    ap.add_argument("--ranks", default="1", help="LIGGGHTS MPI ranks, comma separated (e.g. 1,2): one peer run each")
    ap.add_argument("--quick", action="store_true", help=f"short protocol {QUICK} for smoke tests")
    ap.add_argument("--settle", type=int, default=None, help="override the settle steps")
    ap.add_argument("--spin", type=int, default=None, help="override the spin-up steps")
    ap.add_argument("--timed", type=int, default=None, help="override the timed steps")
    ap.add_argument("--segment", type=int, default=200)
    ap.add_argument("--float64", action="store_true")
    ap.add_argument("--skin", type=float, default=None, help="neighbour skin (m); default 0.5 r_max")
    ap.add_argument("--row-split", type=int, default=0, metavar="D",
                    help="also time the run split by list rows over D host devices (jaxdem.parallel)")
    ap.add_argument("--note", default=None, help="a line recorded in the JSON (BENCHMARKS.md prints it under the table)")
    ap.add_argument("--json", action="store_true", help="print one JSON object only")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    a = ap.parse_args(argv)
    try:
        ranks_list = [int(r) for r in str(a.ranks).split(",") if r.strip()]
    except ValueError:
        ranks_list = []
    if not ranks_list or min(ranks_list) < 1:
        raise SystemExit(f"--ranks: comma-separated MPI rank counts >= 1, got {a.ranks!r}")
    if a.row_split < 0 or a.row_split == 1 or a.row_split > (os.cpu_count() or 1):
        raise SystemExit(f"--row-split: 0 (off) or a device count from 2 to the {os.cpu_count()} cores, got {a.row_split}")
    if a.row_split and len(jax.devices()) < a.row_split:
        # XLA reads the host device count when its backend starts (already, on importing jaxdem):
        # the same command again in a fresh process that starts with it
        flags = jaxdem.xla_flags.merged(os.environ.get("XLA_FLAGS", ""),
                                        (("--xla_force_host_platform_device_count", str(a.row_split)),))
        os.execve(sys.executable, [sys.executable, "-m", "experiments.bench_drum"] + list(sys.argv[1:] if argv is None else argv),
                  {**os.environ, "XLA_FLAGS": flags})
    if a.float64:
        jax.config.update("jax_enable_x64", True)
    prot = dict(QUICK if a.quick else PROTOCOL)
    for key in prot:
        if getattr(a, key) is not None:
            prot[key] = getattr(a, key)
    res = {"host": platform.node(), "cpus": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)),
           "backend": jax.default_backend(),
           "jax": jax.__version__, "xla_flags": os.environ.get("XLA_FLAGS", ""), "protocol": prot,
           "jaxdem": run_jaxdem(a.n, prot["settle"], prot["spin"], prot["timed"], a.segment,
                                jnp.float64 if a.float64 else jnp.float32, skin=a.skin, progress=not a.json,
                                row_split=a.row_split)}
    if a.peer:
        peers = {}
        for ranks in ranks_list:
            try:
                peers[str(ranks)] = run_peer(a.n, prot["settle"], prot["spin"], prot["timed"], ranks)
            except (RuntimeError, FileNotFoundError, ImportError) as e:
                peers[str(ranks)] = {"error": str(e)}
        res["liggghts_by_ranks"] = peers
        ok = {r: v for r, v in peers.items() if "particle_steps_per_s" in v}
        if ok:  # the better of LIGGGHTS' figures is the one to beat
            best = max(ok, key=lambda r: ok[r]["particle_steps_per_s"])
            res["liggghts"] = ok[best]
            res["ratio_jaxdem_over_liggghts"] = (res["jaxdem"]["particle_steps_per_s"]
                                                 / ok[best]["particle_steps_per_s"])
            res["ratio_over"] = f"LIGGGHTS on {best} rank(s), the better of {sorted(ok)}"
            if "row_split" in res["jaxdem"]:
                res["ratio_row_split_over_liggghts"] = (res["jaxdem"]["row_split"]["particle_steps_per_s"]
                                                        / ok[best]["particle_steps_per_s"])
        else:
            res["liggghts"] = next(iter(peers.values()))
    if a.note:
        res["note"] = a.note
    text = json.dumps(res, indent=None if a.json else 2)
    print(text)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
