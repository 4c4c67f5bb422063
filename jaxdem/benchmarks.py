"""BENCHMARKS.md's generated sections, written from the committed raw benchmark JSON.

Each generated section sits between ``<!-- generated:NAME -->`` and ``<!-- end:NAME -->`` and is
rewritten from its JSON file; text outside the markers is left alone (``render``). Sections:
``device`` (``device_slice.json``, written by ``experiments.bench_device``; other
``device_slice_*.json`` files in the same folder are earlier runs of the same command, kept for
comparison and listed below it with their file name); ``drum`` (every ``drum_*.json``, written by
``experiments.bench_drum --peer``, with the time per particle-step across N); ``gradient`` (every
``gradient_*.json``, written by ``experiments.bench_gradient``); ``batch`` (every ``batch_*.json``,
written by ``experiments.bench_batch``); ``profile`` (every ``profile/*.json``, written by
``experiments.profile_step``); ``profile_gradient`` (``profile/gradient/*.json``, its
``--case gradient``). CLI: ``python -m experiments.bench_report``.
"""
from __future__ import annotations

import json
import os
import platform
import re
from pathlib import Path

import jax

import numpy as np

from .xla_flags import CPU_FLAGS

#: the XLA:CPU flag that selects the YNNPACK library fusions (jaxdem.xla_flags sets it empty)
YNN_FLAG = CPU_FLAGS[0][0]


def host_info() -> dict:
    """The machine a bench ran on, for its JSON: host name, CPU model, CPU count, the cores this
    process may use, JAX backend and version, and ``XLA_FLAGS``."""
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")),
               platform.processor()) if Path("/proc/cpuinfo").exists() else platform.processor()
    return {"host": platform.node(), "cpu": cpu, "cpus": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)),
            "backend": jax.default_backend(), "jax": jax.__version__, "xla_flags": os.environ.get("XLA_FLAGS", "")}


def emit(result: dict, out: str | None) -> None:
    """Print a bench's ``result`` as strict JSON (no NaN: ``ValueError``) and write it to ``out``
    (directories made) when given."""
    text = json.dumps(result, indent=2, allow_nan=False)
    print(text)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text + "\n")


def _g(v, digits=3) -> str:
    return f"{v:.{digits}g}"


def _ms(v) -> str:
    return "not measured" if v is None else f"{v:.1f}"


def device_section(d: dict, others: dict | None = None) -> str:
    runs = d["runs"]
    lines = [
        f"Case: {d['case']}; {d['spheres']} sphere slots, dt {_g(d['dt_s'])} s, skin {1e3 * d['skin_m']:.2f} mm, "
        f"cutoff {1e3 * d['cutoff_m']:.2f} mm; loaded bed after {d['load_time_s']:g} s of feed "
        f"({d['fill']['steps']} steps in {d['fill']['wall_s']:.0f} s). Backend {d['backend']}, jax {d['jax']}, "
        f"{d['affinity']} of {d['cpus']} cores available to the process; peak RSS {d['peak_rss_mb']:.0f} MB.",
        "",
        "    python -m experiments.bench_device",
        "",
        "| run | list width K | active spheres | ms/step | particle-steps/s | steps per rebuild | rebuild (ms) | history remap (ms) "
        "| pair forces (ms) | wall forces (ms) | device stage (ms) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [("device_slice.json", r, d["built_width"]) for r in runs]
    rows += [(name, r, o["built_width"]) for name, o in sorted((others or {}).items()) for r in o["runs"]]
    for fname, r, built in rows:
        tag = "" if r["neighbour_width"] == built else f" (built {built}, reallocated on overflow)"
        bad = "" if not r["error_bits"] else " **(list overflowed: not valid)**"
        lines.append(f"| {fname} | {r['neighbour_width']}{tag}{bad} | {r['active_spheres']} | {r['ms_per_step']:.2f} | "
                     f"{_g(r['particle_steps_per_s'])} | {r['steps_per_rebuild']:.1f} | {r['rebuild_ms']:.1f} | "
                     f"{_ms(r.get('remap_ms'))} | {r['pair_forces_ms']:.2f} | {r['wall_forces_ms']:.2f} | {r['device_update_ms']:.2f} |")
    for b in runs:
        per = b["rebuild_ms"] + (b.get("remap_ms") or 0.0)
        share = per / b["steps_per_rebuild"] / b["ms_per_step"]
        what = "the rebuild and its history remap" if "remap_ms" in b else "the rebuild"
        lines += ["", f"At K = {b['neighbour_width']} {what}, amortised over "
                      f"{b['steps_per_rebuild']:.1f} steps, {'are' if 'remap_ms' in b else 'is'} "
                      f"{100 * share:.0f} % of the step."]
    for name, o in sorted((others or {}).items()):
        lines += ["", f"{name}: {o['case']}; {o.get('cpu', 'CPU not recorded')}, {o['affinity']} of {o['cpus']} cores"
                      f"{'; ' + o['note'] if o.get('note') else ''}."]
    for fname, r, _ in rows:
        if "rebuild_ms_jaxmd" in r:  # the same state rebuilt and stepped by jax-md's own update
            lines += ["", f"{fname}: on the same loaded state, one rebuild takes {r['rebuild_ms']:.1f} ms "
                          f"(`neighbours.rebuild_dense`) against {r['rebuild_ms_jaxmd']:.1f} ms (jax-md's), and over "
                          f"{r['rebuild_steps_counted']} steps the list is rebuilt {r['rebuilds']} times (parked slots "
                          f"not triggering) against {r['rebuilds_jaxmd']} with jax-md's trigger."]
    return "\n".join(lines)


def _peer(d: dict, ranks: str):
    v = (d.get("liggghts_by_ranks") or {}).get(ranks)
    return v.get("particle_steps_per_s") if isinstance(v, dict) else None


def drum_section(files: dict) -> str:
    """The drum against LIGGGHTS, one row per ``drum_*.json`` (``experiments.bench_drum --peer``)."""
    lines = ["Case and protocol: `experiments/bench_drum.py` (LIGGGHTS deck in `experiments/peer/`); each row is one "
             "invocation, LIGGGHTS run in it on 1 and on 2 MPI ranks where the JSON has them.", "",
             "    python -m experiments.bench_drum --n 5000 --peer --ranks 1,2 --row-split 2 --out experiments/results/bench/drum_5000.json",
             "",
             "`--row-split 2` (the last two columns) times the same turned state again with the list split by rows "
             "over 2 host devices (`jaxdem.parallel.RowSplitStep`).", "",
             "| file | N | protocol (settle/spin/timed) | jaxdem particle-steps/s | cores | LIGGGHTS 1 rank | LIGGGHTS 2 ranks "
             "| jaxdem / better LIGGGHTS | contacts per particle (jaxdem / LIGGGHTS) | jaxdem compile (s) "
             "| row split particle-steps/s | row split / better LIGGGHTS |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, d in sorted(files.items(), key=lambda kv: (kv[1]["jaxdem"]["N"], kv[0])):
        j, pr = d["jaxdem"], d["protocol"]
        one, two = _peer(d, "1"), _peer(d, "2")
        best = max([x for x in (one, two) if x], default=None)
        ratio = _g(j["particle_steps_per_s"] / best, 2) if best else "no peer run"
        split = (j.get("row_split") or {}).get("particle_steps_per_s")
        split_cols = ((f"{_g(split)} ({j['row_split']['devices']} devices)", _g(split / best, 2) if best else "no peer run")
                      if split else ("not run", "not run"))
        lig = d.get("liggghts") or {}
        cpp = f"{j['contacts_per_particle']:.2f} / " + (f"{lig['contacts_per_particle']:.2f}"
                                                        if lig.get("contacts_per_particle") is not None else "n/a")
        lines.append(f"| {name} | {j['N']} | {pr['settle']} / {pr['spin']} / {pr['timed']} | "
                     f"{_g(j['particle_steps_per_s'])} | {d.get('affinity', d.get('cpus', 'n/a'))} | "
                     f"{_g(one) if one else 'not run'} | {_g(two) if two else 'not run'} | {ratio} | {cpp} | "
                     f"{j['compile_s']:.0f} | {split_cols[0]} | {split_cols[1]} |")
    lines += ["", "The rows may come from different dates and engine versions; the time per particle-step against N "
              "(issue 13's O(N) goal) is judged on one engine version in the scaling section."]
    for name, d in sorted(files.items()):
        by_round = (d["jaxdem"].get("row_split") or {}).get("over_one_device_by_round")
        if by_round:
            lines += ["", f"{name}: the row split over {d['jaxdem']['row_split']['devices']} devices against the one-device "
                          "step, round by round (each a timed part from the same turned state, the modes alternating): "
                          + ", ".join(f"{r:.2f}x" for r in by_round) + "."]
        if d.get("note"):
            lines += ["", f"{name}: {d['note']}."]
    return "\n".join(lines)


def _rel(a, b):
    """|a - b| / max(|a|, |b|) in norm (None without both)."""
    if a is None or b is None:
        return None
    a, b = np.asarray(a, float), np.asarray(b, float)
    den = max(np.linalg.norm(a), np.linalg.norm(b))
    return float(np.linalg.norm(a - b) / den) if den > 0 else 0.0


GRADIENT_MODES = (("grad_forward_mode", "forward mode (3 tangents)"), ("grad_checkpointed", "checkpointed reverse"),
                  ("grad_plain", "plain reverse"))


def library_fusions(xla_flags) -> str:
    """"off" where ``xla_flags`` (a bench file's recorded XLA_FLAGS) turns XLA:CPU's YNNPACK
    library fusions off (``jaxdem.xla_flags``), "on" where it sets none or some, "n/a" unrecorded."""
    if xla_flags is None:
        return "n/a"
    name = YNN_FLAG + "="
    for f in xla_flags.split():
        if f.startswith(name):
            value = f[len(name):]
            return "off" if value == "" else f"on ({value})"
    return "on"


#: issue 13's cost goals for a gradient in 3 parameters, in forward runs
GRADIENT_GOALS = {"grad_forward_mode": 4.0, "grad_checkpointed": 10.0}


def gradient_section(files: dict) -> str:
    """Gradient cost over the forward run, one row per mode and ``gradient_*.json``
    (``experiments.bench_gradient``): seconds, ratio (of the best times, and the median of the
    ratios within each timing round where the file has rounds), XLA temporaries, and the
    gradient's relative difference in norm from central finite differences and from the forward
    mode; then issue 13's goals (``GRADIENT_GOALS``) judged per file on the paired median (the
    ratio of best times where the file has no rounds)."""
    lines = ["Case: `experiments/bench_gradient.py` (the drum of bench_drum, settled, then turning; outcome the bed's "
             "centre-of-mass height; gradient in the drum speed, the friction and the restitution).", "",
             "    python -m experiments.bench_gradient --no-plain --out experiments/results/bench/gradient_float32.json",
             "    python -m experiments.bench_gradient --float64 --no-plain --out experiments/results/bench/gradient_float64.json",
             "",
             "`--no-plain` leaves out the un-checkpointed reverse mode: its tape (gigabytes of XLA temporaries, the row "
             "where a file has it) slowed the rounds of the programs timed beside it; `JAXDEM_XLA_FLAGS=0` before the "
             "command gives the `_library_fusions` files (XLA's default fusions).",
             "",
             "| file | dtype | XLA library fusions | N | steps (segment) | mode | seconds | x forward | "
             "x forward, paired median (rounds) | XLA temporaries (MB) | rel. difference from FD | from forward mode |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    verdicts, notes = [], []
    for name, d in sorted(files.items()):
        f = d["forward"]
        head = f"| {name} | {d['dtype']} | {library_fusions(d.get('xla_flags'))} | {d['N']} | {d['steps']} ({d['segment']}) |"
        if d.get("note"):
            notes.append(f"{name}: {d['note']}.")
        mem = (f.get("memory") or {}).get("temp_size_in_bytes")
        lines.append(f"{head} forward | {f['seconds']:.2f} | 1 | | {_g(mem / 1e6 if mem is not None else None)} | | |")
        ref = (d.get("grad_forward_mode") or {}).get("grad")
        judged = []
        for key, label in GRADIENT_MODES:
            g = d.get(key)
            if not g:
                continue
            mem = (g.get("memory") or {}).get("temp_size_in_bytes")
            vs_fwd = "" if key == "grad_forward_mode" else _g(_rel(g.get("grad"), ref), 2)
            paired = g.get("ratio_paired_median")
            paired_s = f"{paired:.2f} ({d['rounds']})" if paired is not None else "n/a"
            lines.append(f"{head} {label} | {g['seconds']:.2f} | {g['ratio_to_forward']:.2f} | {paired_s} | "
                         f"{_g(mem / 1e6 if mem is not None else None)} | {_g(_rel(g.get('grad'), d.get('finite_difference')), 2)} | "
                         f"{vs_fwd} |")
            if key in GRADIENT_GOALS:
                r = paired if paired is not None else g["ratio_to_forward"]
                goal = GRADIENT_GOALS[key]
                judged.append(f"{label} {r:.2f}x ({'within' if r <= goal else 'above'} {goal:g}x)")
        if judged:
            verdicts.append(f"{name}: " + ", ".join(judged))
    lines += [""] + notes if notes else []
    if verdicts:
        lines += ["", "Issue 13's gradient goals (forward mode with 3 tangents at most 4x the forward run, checkpointed "
                  "reverse at most 10x), on the paired median: " + "; ".join(verdicts) + "."]
    return "\n".join(lines)


def batch_section(files: dict) -> str:
    """A vmapped batch against the same runs in turn, one row per ``batch_*.json``
    (``experiments.bench_batch``): particle-steps/s both ways, their ratio, the largest position
    difference between a member's batched and own run, and the file's note."""
    lines = ["Case: `experiments/bench_batch.py` (the drum of bench_drum, settled once, then each member turning at its "
             "own speed); the batch is `jaxdem.batch.drive` on one device, the same runs in turn `jaxdem.run`, both "
             "timed after a first, compiling call.", "",
             "    python -m experiments.bench_batch --n 5000 --steps 1000 --out experiments/results/bench/batch_5000.json",
             "", "| file | N | members (r/min) | steps | cores | in turn (particle-steps/s) | batch (particle-steps/s) | "
             "batch / in turn | largest position difference (m) |", "|---|---|---|---|---|---|---|---|---|"]
    notes = []
    for name, d in files.items():
        lines.append(f"| {name} | {d['N']} | {d['members']} ({', '.join(f'{r:g}' for r in d['rpm'])}) | {d['steps']} | "
                     f"{d.get('affinity', 'n/a')} | {_g(d['sequential']['particle_steps_per_s'])} | "
                     f"{_g(d['batch']['particle_steps_per_s'])} | {d['batch_over_sequential']:.2f} | "
                     f"{_g(d['max_position_difference_m'])} |")
        if d.get("note"):
            notes.append(f"{name}: {d['note']}")
    return "\n".join(lines + ([""] + notes if notes else []))


# name: (main file, renderer of it and its ``<stem>_*.json`` siblings) or (glob, renderer of all matches)
def scaling_section(files: dict) -> str:
    """O(N) on one version of the engine: the drum at several N (``scaling/drum_*.json``, jaxdem
    only, run one after the other on the otherwise idle machine), time per particle-step and its
    spread."""
    lines = ["The drum case and protocol of the section above, jaxdem only, every N on one version of the engine, "
             "run one after the other on the otherwise idle machine (so the figures compare; the table above mixes "
             "invocations of different dates and engine versions):", "",
             "    for n in 5000 20000 80000; do",
             "      python -m experiments.bench_drum --n $n --json --out experiments/results/bench/scaling/drum_$n.json",
             "    done",
             "",
             "| file | N | drum length (m) | protocol (settle/spin/timed) | particle-steps/s | ns per particle-step | "
             "contacts per particle (timed) | list width K | settle + spin (s) | host peak RSS (MiB) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    rows = sorted(files.items(), key=lambda kv: kv[1]["jaxdem"]["N"])
    for name, d in rows:
        j, pr = d["jaxdem"], d["protocol"]
        lines.append(f"| {name} | {j['N']} | {j['drum_length_m']:g} | {pr['settle']} / {pr['spin']} / {pr['timed']} | "
                     f"{_g(j['particle_steps_per_s'])} | {1e9 / j['particle_steps_per_s']:.0f} | "
                     f"{j['contacts_per_particle']:.2f} | {j['neighbour_width']} | {j['settle_s'] + j['spin_s']:.0f} | "
                     f"{j.get('host_peak_rss_MiB', float('nan')):.0f} |")
    per = {d["jaxdem"]["N"]: 1e9 / d["jaxdem"]["particle_steps_per_s"] for _, d in rows}
    if len(per) > 1:
        lo, hi = min(per.values()), max(per.values())
        ok = hi / lo - 1 <= 0.30
        lines += ["", f"The largest time per particle-step is {100 * (hi / lo - 1):.0f} % above the smallest: issue 13's "
                  f"O(N) goal (within 30 %) is {'met' if ok else 'not met'} over N = "
                  + ", ".join(str(n) for n in sorted(per)) + "."]
    for name, d in rows:
        if d.get("note"):
            lines += ["", f"{name}: {d['note']}."]
    return "\n".join(lines)


def xla_flags_section(files: dict) -> str:
    """The engine step with jaxdem's XLA:CPU flags against XLA's defaults, one row per setting and
    ``xla_flags/*.json`` (``experiments.bench_xla_flags``): best and median step time over the
    alternating processes, the wall and pair stages alone, and the speed-up of the best times."""
    lines = ["Case: `experiments/bench_xla_flags.py` (the drum of bench_drum, settled, then turning; `engine.step` in one "
             "jitted scan; each setting in its own process, the processes alternating). `jaxdem`: the flags "
             "`import jaxdem` sets (`jaxdem.xla_flags`: XLA:CPU's YNNPACK library fusions off); `xla_default`: "
             "XLA's defaults (`JAXDEM_XLA_FLAGS=0`: XLA's cost model picks the library fusions).", "",
             "    python -m experiments.bench_xla_flags --n 5000 --out experiments/results/bench/xla_flags/drum_5000.json",
             "", "| file | N | setting | step ms, best | step ms, median | wall stage ms | pair stage ms | compile (s) |",
             "|---|---|---|---|---|---|---|---|"]
    notes = []
    for name, d in sorted(files.items()):
        b = {}
        for setting, runs in d["settings"].items():
            steps = [x for r in runs for x in r["step_ms_rounds"]]
            b[setting] = min(steps)
            lines.append(f"| {name} | {runs[0]['N']} | {setting} | {min(steps):.2f} | {float(np.median(steps)):.2f} | "
                         f"{min(r['wall_stage_ms'] for r in runs):.2f} | {min(r['pair_stage_ms'] for r in runs):.2f} | "
                         f"{min(r['compile_s'] for r in runs):.1f} |")
        notes.append(f"{name}: the step {b['xla_default'] / b['jaxdem']:.2f}x as fast with jaxdem's flags "
                     f"({d['rounds']} rounds a setting, {d['affinity']} cores); positions after the scan differ by at most "
                     f"{d['max_position_difference_m']:.1e} m (rounding, grown by the flow's chaos over the scan)")
    return "\n".join(lines + [""] + ["; ".join(notes) + "."])


def half_list_section(files: dict) -> str:
    """The engine with half neighbour lists against jax-md's full rows, one row per list kind and
    ``half_list/*.json`` (``experiments.bench_half_list``): best and median of the interleaved
    rounds for the step, the pair stage, one rebuild and one remap, and the step's speed-up; the
    pair stage's best with each buffer ladder where the file has them."""
    lines = ["Case: `experiments/bench_half_list.py` (the drum of bench_drum, settled, then turning; from that one state "
             "each list allocated afresh and timed in interleaved rounds: `engine.step` in one jitted scan, rebuilds as "
             "they fall, and the stages alone). `half`: each pair in its owner's row (`neighbours.owns`, the default); "
             "`full`: jax-md's rows, each pair twice (`build(half_list=False)`).", "",
             "    python -m experiments.bench_half_list --n 5000 --out experiments/results/bench/half_list/drum_5000.json",
             "", "| file | N | list | width | step ms, best | step ms, median | pair stage ms | rebuild ms | remap ms | "
                 "rebuilds in the scan |", "|---|---|---|---|---|---|---|---|---|---|"]
    notes = []
    for name, d in sorted(files.items()):
        best = {}
        for kind, k in d["kinds"].items():
            best[kind] = min(k["step_ms_rounds"])
            lines.append(f"| {name} | {d['N']} | {kind} | {k['width']} | {best[kind]:.2f} | "
                         f"{float(np.median(k['step_ms_rounds'])):.2f} | {min(k['pair_stage_ms_rounds']):.2f} | "
                         f"{min(k['rebuild_ms_rounds']):.1f} | {min(k['remap_ms_rounds']):.2f} | "
                         f"{k['rebuilds_in_scan']} in {d['steps']} |")
        note = (f"{name}: the step {best['full'] / best['half']:.2f}x as fast with the half list "
                f"({d['rounds']} rounds, {d['affinity']} cores); positions after the scan differ by at most "
                f"{d['max_position_difference_m']:.1e} m")
        ladders = d["kinds"]["half"].get("pair_stage_ms_rounds_by_ladder")
        if ladders:
            half = d["kinds"]["half"]
            note += (f"; the half list's pair stage ({half['candidates_per_particle']:.2f} candidates per particle) "
                     "with the buffer ladder " + ", ".join(f"({lv}) {min(v):.2f} ms" for lv, v in ladders.items()))
        notes.append(note)
    return "\n".join(lines + [""] + ["; ".join(notes) + "."])


def profile_section(files: dict) -> str:
    """Per-stage profiles (``profile/*.json``, ``experiments.profile_step``): for each file the
    wall and thread time per step, then every stage at depth 2 of jaxdem's call chain with its
    thread microseconds per step and share of the thread time (stages under 1 % pooled), and the
    five largest thunks."""
    out = ["Case: `experiments/profile_step.py` (a jitted scan of the step from the benchmark's own state, one "
           "traced call; `jaxdem.profiling`: each XLA:CPU thunk's time added to the chain of jaxdem functions that "
           "emitted it). Thread time: the thunks' durations summed; above the wall time where both cores run "
           "thunks at once. A stage's share of the thread time bounds what shortening it can save.", "",
           "    python -m experiments.profile_step --case device --out experiments/results/bench/profile/device_slice.json",
           "    python -m experiments.profile_step --case drum --n 5000 --out experiments/results/bench/profile/drum_5000.json"]
    for name, d in sorted(files.items()):
        thread = d["thread_us_per_step"]
        out += ["", f"**{name}** ({d['case']}; {d['active_spheres']} active spheres, width {d['neighbour_width']}, "
                    f"{d['affinity']} cores): wall {d['wall_us_per_step'] / 1e3:.2f} ms per step "
                    f"({_g(d['particle_steps_per_s'])} particle-steps/s), thread {thread / 1e3:.2f} ms; control-flow "
                    f"containers {d['container_us_per_step'] / 1e3:.2f} ms (not attributed).", "",
                "| stage (depth 2) | thread us/step | share |", "|---|---|---|"]
        small = 0.0
        for stage, us in d["stages_by_depth"]["2"].items():
            if us < 0.01 * thread:
                small += us
                continue
            out.append(f"| {stage} | {us:.0f} | {100 * us / thread:.1f} % |")
        out.append(f"| stages under 1 % each | {small:.0f} | {100 * small / thread:.1f} % |")
        out.append("")
        out.append("Largest thunks: " + "; ".join(
            f"{t['thunk']} ({t['opcode']}, {t['source'] or 'no jaxdem frame'}, {t['stage']}) {t['us_per_step']:.0f} us"
            for t in d["thunks"][:5]) + ".")
    return "\n".join(out)


def profile_gradient_section(files: dict) -> str:
    """Per-stage profiles of the gradient programs (``profile/gradient/*.json``,
    ``experiments.profile_step --case gradient``): each stage at depth 2 below ``engine.step`` with
    its thread microseconds per step in the forward run, forward mode and checkpointed reverse
    mode, and the two gradient modes' multiples of the forward stage (stages under 1 % of the
    forward-mode thread time pooled)."""
    out = ["Case: `experiments/profile_step.py --case gradient` (bench_gradient's three programs, each traced once; "
           "thread us per step by stage below `engine.step`; the reverse pass's transposed operations carry the "
           "rollout's frame, so they sit under `rollout / one_segment`).", "",
           "    python -m experiments.profile_step --case gradient --out experiments/results/bench/profile/gradient/float32.json"]
    for name, d in sorted(files.items()):
        prog = d["programs"]
        fwd, fm, ck = (prog[k] for k in ("forward", "forward_mode", "checkpointed"))
        out += ["", f"**{name}** ({d['case']}; {d['affinity']} cores): wall per step forward "
                    f"{fwd['wall_us_per_step']:.0f} us, forward mode {fm['wall_us_per_step']:.0f} us "
                    f"({fm['wall_us_per_step'] / fwd['wall_us_per_step']:.2f}x), checkpointed {ck['wall_us_per_step']:.0f} us "
                    f"({ck['wall_us_per_step'] / fwd['wall_us_per_step']:.2f}x).", "",
                "| stage (depth 2) | forward us | forward mode us (x) | checkpointed us (x) |", "|---|---|---|---|"]
        stages = [p_["stages_by_depth"]["2"] for p_ in (fwd, fm, ck)]
        keys = sorted(set().union(*stages), key=lambda k: -stages[1].get(k, 0.0))
        small = [0.0, 0.0, 0.0]
        for k in keys:
            v = [st.get(k, 0.0) for st in stages]
            if v[1] < 0.01 * fm["thread_us_per_step"] and v[2] < 0.01 * ck["thread_us_per_step"]:
                small = [a + b for a, b in zip(small, v)]
                continue
            x = lambda a: f" ({a / v[0]:.1f}x)" if v[0] > 0 else ""
            out.append(f"| {k} | {v[0]:.0f} | {v[1]:.0f}{x(v[1])} | {v[2]:.0f}{x(v[2])} |")
        out.append(f"| stages under 1 % each | {small[0]:.0f} | {small[1]:.0f} | {small[2]:.0f} |")
    return "\n".join(out)


SECTIONS = {"device": ("device_slice.json", device_section), "drum": ("drum_*.json", drum_section),
            "scaling": ("scaling/drum_*.json", scaling_section),
            "gradient": ("gradient_*.json", gradient_section), "batch": ("batch_*.json", batch_section),
            "xla_flags": ("xla_flags/*.json", xla_flags_section),
            "half_list": ("half_list/*.json", half_list_section), "profile": ("profile/*.json", profile_section),
            "profile_gradient": ("profile/gradient/*.json", profile_gradient_section)}


def render(doc: str, bench: Path, append: bool = True) -> str:
    """``doc`` with each generated section rewritten; a section the doc lacks is appended
    (``append``) or left out (a doc that carries only some sections, e.g. the README)."""
    for name, (fname, fn) in SECTIONS.items():
        if "*" in fname:
            files = {p.name: json.loads(p.read_text()) for p in sorted(bench.glob(fname))}
            if not files:
                continue
            body = fn(files)
        else:
            path = bench / fname
            if not path.exists():
                continue
            others = {p.name: json.loads(p.read_text()) for p in sorted(bench.glob(fname.replace(".json", "_*.json")))}
            body = fn(json.loads(path.read_text()), others)
        block = f"<!-- generated:{name} -->\n{body}\n<!-- end:{name} -->"
        pat = re.compile(rf"<!-- generated:{name} -->.*?<!-- end:{name} -->", re.S)
        if pat.search(doc):
            doc = pat.sub(lambda _: block, doc)
        elif append:
            doc = doc.rstrip() + "\n\n" + block + "\n"
    return doc
