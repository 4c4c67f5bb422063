"""One-factor sweeps of the seed paper's section 3.2 on the device model, and a markdown report.

    python -m experiments.sweeps [--config reduced] [--time 0.5] [--seeds 0] [--out experiments/out/sweeps]

Runs the centre point (A = 110 r/min, B = 3 mm, C = 5 deg) and each factor at its other two
levels with the others at the centre (A in {70, 110, 150}, B in {1, 3, 5}, C in {0, 5, 10}):
7 distinct runs per seed. All runs share one compiled step (the design is an array leaf of the
walls, the mixture plan is the same), so only the first pays for compilation. Each run's
outcomes go to ``<out>/<name>.json`` (a finished run is not repeated); ``<out>/report.md``
tabulates G1, G2 (hard and smooth) and compares the trends with the paper's:
    impurity G1 falls with speed and rises with gap; scratch G2 rises with speed and falls with
    gap; the angle matters least.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

CENTRE = {"speed": 110.0, "gap": 3.0, "angle": 5.0}
LEVELS = {"speed": (70.0, 110.0, 150.0), "gap": (1.0, 3.0, 5.0), "angle": (0.0, 5.0, 10.0)}
LABEL = {"speed": "A (r/min)", "gap": "B (mm)", "angle": "C (deg)"}
PAPER = {  # expected signs of the change from low to high level (section 3.2, Figures 14-16)
    ("speed", "G1"): -1, ("gap", "G1"): +1, ("speed", "G2"): +1, ("gap", "G2"): -1,
}
PAPER_G1_CENTRE = {"prototype": 3.77, "EDEM": 3.90}


def designs():
    out = [dict(CENTRE)]
    for f, lv in LEVELS.items():
        for v in lv:
            d = dict(CENTRE, **{f: v})
            if d not in out:
                out.append(d)
    return out


def name_of(d, seed):
    return f"A{d['speed']:g}_B{d['gap']:g}_C{d['angle']:g}_s{seed}"


def run_one(sep_cache, cfg_name, d, seed, t, progress=True, segment=500):
    import jax
    from tqdm import tqdm

    from jaxdem.device.geometry import make_design
    from jaxdem.device.outcomes import outcomes_numpy
    from jaxdem.device.separator import CONFIGS, build_separator, run, set_design, whole_segment_steps
    from jaxdem.pytree import replace
    cfg = CONFIGS[cfg_name]
    key = (cfg_name, seed)
    if key not in sep_cache:
        sep_cache[key] = build_separator(cfg, CENTRE["speed"], CENTRE["gap"], CENTRE["angle"], seed=seed)
    sep = sep_cache[key]
    design = make_design(d["speed"], d["gap"], d["angle"], cfg.dims, sep.system.dt.dtype)
    sep_d = replace(sep, system=set_design(sep.system, design), design=design)
    n_steps = whole_segment_steps(t, float(sep.system.dt), segment)
    bar = tqdm(total=n_steps, unit="step", disable=not progress, desc=name_of(d, seed))
    last = [0]

    def cb(state, done):
        bar.update(done - last[0])
        last[0] = done

    t0 = time.perf_counter()
    state, series = run(sep_d, machine_time=t, segment=segment, callback=cb)
    jax.block_until_ready(state.particles.pos)
    wall = time.perf_counter() - t0
    bar.close()
    res = outcomes_numpy(sep_d.system, state)
    res.update({"design": d, "seed": seed, "time_s": t, "machine_time_s": n_steps * float(sep.system.dt), "wall_s": wall, "spheres": sep.state.particles.capacity,
                "steps": n_steps, "broken_bonds": int(series["broken_bonds"][-1]),
                "mean_compression_N": float(np.mean(series["compression_force"])),
                "mean_scraper_force_N": float(np.mean(series["scraper_force"]))})
    return res


def trend(values):
    """Sign of the change from the low to the high level (0 if within 5 % of the mean)."""
    lo, hi = values[0], values[-1]
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    scale = max(abs(np.mean(values)), 1e-9)
    return 0 if abs(hi - lo) < 0.05 * scale else int(np.sign(hi - lo))


def report(results: dict, cfg_name: str, seeds, t: float) -> str:
    def mean_of(d, key):
        v = [results[name_of(d, s)][key] for s in seeds if name_of(d, s) in results]
        v = [x for x in v if x is not None and np.isfinite(x)]
        return float(np.mean(v)) if v else float("nan")

    lines = [f"# One-factor sweeps of the separation device ({cfg_name} model, {t:g} s of machine time, "
             f"seeds {list(seeds)})", "",
             "Written by `experiments/sweeps.py`. G1 = flesh mass / mass at the seed outlet (Eq. 1); "
             "G2 = scratched seed mass / seed mass at the seed outlet (Eq. 2; scratch rule in "
             "`jaxdem/device/outcomes.py`); G2_fed over every seed fed. `~` = smooth surrogate.", ""]
    c = CENTRE
    lines += [f"Centre point (A {c['speed']:g} r/min, B {c['gap']:g} mm, C {c['angle']:g} deg): "
              f"G1 = {mean_of(c, 'G1'):.2f} % (smooth {mean_of(c, 'G1_smooth'):.2f} %), paper: "
              f"{PAPER_G1_CENTRE['prototype']} % (prototype), {PAPER_G1_CENTRE['EDEM']} % (EDEM).", ""]
    hdr = ("| factor | level | G1 % | G1~ % | G2 % | G2~ % | G2_fed % | seed-outlet kg | juice kg | fed kg | "
           "broken bonds | wall s |")
    lines += [hdr, "|" + "---|" * 12]
    trends = {}
    for f, lv in LEVELS.items():
        for k in ("G1", "G2", "G2_fed", "G1_smooth", "G2_smooth"):
            trends[(f, k)] = trend([mean_of(dict(CENTRE, **{f: v}), k) for v in lv])
        for v in lv:
            d = dict(CENTRE, **{f: v})
            lines.append(f"| {LABEL[f]} | {v:g} | {mean_of(d, 'G1'):.2f} | {mean_of(d, 'G1_smooth'):.2f} | "
                         f"{mean_of(d, 'G2'):.2f} | {mean_of(d, 'G2_smooth'):.2f} | {mean_of(d, 'G2_fed'):.2f} | "
                         f"{mean_of(d, 'seed_outlet_mass'):.4f} | {mean_of(d, 'juice_mass'):.4f} | "
                         f"{mean_of(d, 'fed_mass'):.4f} | {mean_of(d, 'broken_bonds'):.0f} | {mean_of(d, 'wall_s'):.0f} |")
    reps = [results[name_of(CENTRE, s_)] for s_ in seeds if name_of(CENTRE, s_) in results]
    keys = ("G1", "G2", "G1_smooth", "G2_smooth")
    sd = {k: float(np.std([r[k] for r in reps], ddof=1)) if len(reps) >= 2 else float("nan") for k in keys}
    lines += ["", "## Trends against the paper (change from the low to the high level)", "",
              "A change counts as resolved when it exceeds 2 sqrt(2) x the seed-to-seed standard deviation at the "
              "centre (two single runs differing by more than their noise); without two centre seeds it is not judged. "
              "A standard deviation from two or three seeds is itself uncertain by a factor ~2: read 'resolved' "
              "as indicative.",
              "", "| factor | outcome | paper | model hard: change | model smooth: change | resolved beyond seed "
              "scatter (hard / smooth) | agrees (hard / smooth) |", "|---|---|---|---|---|---|---|"]
    sym = {1: "rises", -1: "falls", 0: "flat (<5 %)", None: "n/a"}

    def judge(f, k):
        lv = LEVELS[f]
        v = [mean_of(dict(CENTRE, **{f: x}), k) for x in lv]
        delta = v[-1] - v[0]
        ok = np.isfinite(delta) and np.isfinite(sd[k]) and abs(delta) > 2 * np.sqrt(2) * sd[k] and delta != 0
        return delta, bool(ok)

    for (f, k), sgn in PAPER.items():
        dh, rh = judge(f, k)
        ds, rs = judge(f, k + "_smooth")
        agree = lambda d, r: "yes" if r and np.sign(d) == sgn else ("no" if r else "unresolved")
        lines.append(f"| {LABEL[f]} | {k} | {sym[sgn]} | {sym[trend([mean_of(dict(CENTRE, **{f: x}), k) for x in LEVELS[f]])]}"
                     f" ({dh:+.2f}) | {sym[trend([mean_of(dict(CENTRE, **{f: x}), k + '_smooth') for x in LEVELS[f]])]}"
                     f" ({ds:+.2f}) | {'yes' if rh else 'no'} / {'yes' if rs else 'no'} | {agree(dh, rh)} / {agree(ds, rs)} |")
    reps = [results[name_of(CENTRE, s_)] for s_ in seeds if name_of(CENTRE, s_) in results]
    if len(reps) >= 2:
        sd = {k: float(np.std([r[k] for r in reps], ddof=1)) for k in ("G1", "G2")}
        lines += ["", f"Seed-to-seed scatter at the centre ({len(reps)} mixture plans): G1 "
                  + ", ".join(f"{r['G1']:.2f}" for r in reps) + f" % (sd {sd['G1']:.2f}), G2 "
                  + ", ".join(f"{r['G2']:.2f}" for r in reps) + f" % (sd {sd['G2']:.2f}). A one-seed change "
                  f"smaller than 2 sqrt(2) sd ({2 * np.sqrt(2) * sd['G1']:.2f} % for G1) is within this scatter."]
    spans = {}
    for f, lv in LEVELS.items():
        g = [mean_of(dict(CENTRE, **{f: v}), "G1") for v in lv]
        spans[f] = float(np.nanmax(g) - np.nanmin(g)) if np.isfinite(g).any() else float("nan")
    least = min(spans, key=lambda f: spans[f] if np.isfinite(spans[f]) else np.inf)
    lines += ["", f"Range of G1 over each factor's levels: " + ", ".join(f"{LABEL[f]} {spans[f]:.2f} %" for f in spans)
              + f". Least influential on G1: {LABEL[least]} (paper: the angle C)."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", choices=("reduced", "full"), default="reduced")
    ap.add_argument("--time", type=float, default=0.5)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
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
    for seed in a.seeds:
        for k, d in enumerate(designs()):
            nm = name_of(d, seed)
            f = out / f"{nm}.json"
            if f.exists():
                results[nm] = json.loads(f.read_text())
                continue
            if a.report_only or (a.designs is not None and k not in a.designs):
                continue
            res = run_one(cache, a.config, d, seed, a.time, progress=not a.no_progress, segment=a.segment)
            f.write_text(json.dumps(res, indent=1, default=float))
            results[nm] = res
            (out / "report.md").write_text(report(results, a.config, a.seeds, a.time))
    (out / "report.md").write_text(report(results, a.config, a.seeds, a.time))
    print(out / "report.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
