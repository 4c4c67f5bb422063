"""Per-stage profile of a production step: XLA:CPU's thunk trace attributed to jaxdem's functions.

    python -m experiments.profile_step --case device [--out experiments/results/bench/profile/device_slice.json]
    python -m experiments.profile_step --case drum [--n 5000] [--out experiments/results/bench/profile/drum_5000.json]
    python -m experiments.profile_step --case gradient [--out experiments/results/bench/profile/gradient_float32.json]

``device``: the state ``experiments.bench_device`` times (slice-closed, pulp cohesion 0, drain
10.68 mm, centre design, plan 0, float32; feed run for ``--load-time`` s and two more segments
through the production driver), then a jitted scan of ``--steps`` production steps
(``Separator.step``: mixture + device). ``drum``: ``experiments.bench_drum``'s drum settled and
turned for its protocol's steps (narrowing on, as bench_drum), then a scan of ``engine.step``.
``gradient``: ``experiments.bench_gradient``'s three programs (the forward rollout, forward mode
with 3 tangents, checkpointed reverse mode; N = 1000, 400 steps in segments of 50, float32), each
profiled the same way, stages named below ``engine.step``: where the tangent and adjoint passes
cost more than the forward pass, stage by stage (``programs``; the reverse pass's transposed
operations carry the rollout's frame, so its stages are coarse).
The scan is profiled by ``jaxdem.profiling.profile_stages`` (wall time the best of 3 calls, one
traced call attributed): thread microseconds per step by stage at depths 1, 2 and 4 of jaxdem's
call chain below the step function, and the 40 largest thunks. Thread time exceeds the wall time
where both cores run thunks at once (see ``jaxdem.profiling``).
"""
from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp

import jaxdem
from jaxdem import engine, profiling
from jaxdem.benchmarks import emit, host_info

DEPTHS = (1, 2, 4)


def device_case(load_time: float, segment: int = 200):
    from experiments.bench_device import loaded_slice
    from jaxdem.device import separator as sep_mod
    cfg = dataclasses.replace(sep_mod.CONFIGS["slice-closed"], pulp_cohesion=0.0, pulp_drain=0.01068)
    sep, state, _ = loaded_slice(cfg, load_time, segment)
    state, _ = engine.run(sep.system, state, 2 * segment, segment, sep.hooks)
    case = f"{cfg.name}, centre 110 r/min / 3 mm / 5 deg, plan 0, float32, after {load_time} s of feed"
    return sep.system, state, sep.step, case


def drum_case(n: int, settle: int, spin_steps: int, segment: int = 200):
    from experiments.bench_drum import RPM, make_case, spin
    system, state = make_case(n, jnp.float32)
    state, _ = jaxdem.run(system, state, settle, segment=segment)
    system = spin(system, RPM)
    state, _ = jaxdem.run(system, state, spin_steps, segment=segment, shrink_below=engine.SHRINK_BELOW)
    return system, state, engine.step, f"drum N = {n}, float32, settled {settle} steps, turned {spin_steps} steps"


def gradient_programs(steps: int = 400, segment: int = 50, n: int = 1000, settle: int = 3000) -> dict:
    from experiments.bench_gradient import outcome_fn, setup
    system, state, theta = setup(n, 110.0, jnp.float32, settle)
    fns = {"forward": outcome_fn(system, state, steps, segment, False),
           "forward_mode": jax.jacfwd(outcome_fn(system, state, steps, segment, False)),
           "checkpointed": jax.value_and_grad(outcome_fn(system, state, steps, segment, True))}
    out = {}
    for name, fn in fns.items():
        compiled = jax.jit(fn).lower(theta).compile()
        prof = profiling.profile_stages(compiled, (theta,), steps, depth=max(DEPTHS), below="step")
        out[name] = {k: prof[k] for k in ("wall_us_per_step", "thread_us_per_step", "container_us_per_step")}
        out[name]["stages_by_depth"] = {str(d): profiling.coarse(prof["stages"], d) for d in DEPTHS}
    return {"case": f"bench_gradient's drum, N = {n}, {steps} steps (segments of {segment}), float32",
            "steps": steps, "programs": out}


def main(argv=None) -> int:
    from experiments.bench_drum import PROTOCOL
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=("device", "drum", "gradient"), default="device")
    ap.add_argument("--n", type=int, default=5000, help="drum spheres")
    ap.add_argument("--settle", type=int, default=PROTOCOL["settle"])
    ap.add_argument("--spin", type=int, default=PROTOCOL["spin"])
    ap.add_argument("--load-time", type=float, default=0.4, help="device feed time before the profile (s)")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    for name, value, low in (("--n", a.n, 1), ("--settle", a.settle, 0), ("--spin", a.spin, 0), ("--steps", a.steps, 1)):
        if value < low:
            ap.error(f"{name}: must be >= {low}, got {value}")
    if not a.load_time > 0:
        ap.error(f"--load-time: must be > 0 s, got {a.load_time}")
    host = host_info()
    if a.case == "gradient":
        emit({**gradient_programs(), **host}, a.out)
        return 0
    if a.case == "device":
        system, state, step_fn, case = device_case(a.load_time)
    else:
        system, state, step_fn, case = drum_case(a.n, a.settle, a.spin)

    def body(c, _):
        return step_fn(system, c), None

    compiled = jax.jit(lambda s: jax.lax.scan(body, s, None, length=a.steps)[0]).lower(state).compile()
    prof = profiling.profile_stages(compiled, (state,), a.steps, depth=max(DEPTHS))
    active = int(jnp.sum(state.particles.active))
    res = {"case": case, **host, "active_spheres": active, "neighbour_width": int(state.nbrs.idx.shape[1]),
           "cell_capacity": int(state.nbrs.cell_list_capacity or 0),
           "particle_steps_per_s": active / (1e-6 * prof["wall_us_per_step"]),
           **{k: prof[k] for k in ("steps", "wall_us_per_step", "thread_us_per_step", "container_us_per_step")},
           "stages_by_depth": {str(d): profiling.coarse(prof["stages"], d) for d in DEPTHS},
           "thunks": prof["thunks"]}
    emit(res, a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
