"""What the heap test gets wrong with the seed paper's Table 3 coefficients, which coefficient
explains it, and the gain after calibrating it (the discrepancy workflow's real-data part).

For each material (seed, flesh, the mixture) the cylinder-lifting test of
``experiments.angle_of_repose`` is run with Table 3 (the baseline), then once with each candidate
cause moved towards the measured angle:

    surface_energy    JKR cohesion of the material's pair (factor on Table 3's value)
    rolling_friction  rolling friction of the pair (absolute step)
    friction          sliding friction of the pair (absolute step)

A heap that does not form -- the column stands after the tube is lifted, no flank to fit -- is
recorded as 90 deg (``column``: true). Each run's angle has a measurement error, the sector
spread over sqrt(number of fitted sectors); the measured angles carry none in the paper, so the
noise of a comparison is the run's.

Naming the cause: the baseline's discrepancy is significant when |angle - measured| > 2 SE.
Each candidate's secant (baseline and moved run) predicts the value that closes the gap; those
inside their physical range (surface-energy factor 0.01..10, rolling friction 0..0.6, friction
0.05..1.2) are ranked by how far the one moved run went towards the measurement, and the first
is verified by a run at its predicted value (a second secant step when the first misses by more
than 2 SE). Verdict: ``named`` when the verified run is within 2 SE of the measurement,
``unexplained`` when no candidate gets there, ``none`` when the baseline is within 2 SE. Gain:
the fraction of the baseline's absolute error removed by the calibrated value.

One run is one heap: 5-15 minutes of one CPU core at 300 bodies. Results are cached per run in
``--cache`` (JSON lines), so an interrupted study resumes where it stopped.

    python -m experiments.repose_calibration [--bodies 300] [--materials seed flesh mixture]
        [--cache experiments/out/repose_calibration/runs.jsonl] [--out .../summary.json]
        [--baseline-json experiments/out/repose_paper_300.json]
"""
from __future__ import annotations

import argparse
import json
import math
import os

import numpy as np

MATERIAL_PAIR = {"seed": ("seed", "seed"), "flesh": ("flesh", "flesh"), "mixture": ("seed", "flesh")}
CANDIDATES = ("surface_energy", "rolling_friction", "friction")
RANGES = {"surface_energy": (0.01, 10.0), "rolling_friction": (0.0, 0.6), "friction": (0.05, 1.2)}
STEPS = {"surface_energy": 0.5, "rolling_friction": 0.1, "friction": 0.1}  # factor / absolute
COLUMN_DEG = 90.0


def table3(material: str) -> dict:
    """Table 3's coefficients of the material's pair (float64 host values)."""
    import jaxdem
    mats = jaxdem.paper_materials()
    a, b = (mats.index(n) for n in MATERIAL_PAIR[material])
    return {"surface_energy": float(mats.surface_energy[a, b]), "rolling_friction": float(mats.rolling_friction[a, b]),
            "friction": float(mats.friction[a, b])}


def angle_of(result: dict) -> tuple:
    """(angle deg, standard error deg, column?) of one heap run."""
    good = [v for v in result["sectors_deg"] if v is not None]
    if not good or not math.isfinite(result["angle_deg"]):
        return COLUMN_DEG, float("nan"), True
    se = result["spread_deg"] / math.sqrt(len(good)) if len(good) > 1 else float("nan")
    return float(result["angle_deg"]), float(se), False


class Runner:
    """Heap runs with a JSON-lines cache keyed by (material, bodies, seed, coefficient values)."""

    def __init__(self, cache: str, bodies: int, seed: int = 0, verbose: bool = False):
        self.cache, self.bodies, self.seed, self.verbose = cache, bodies, seed, verbose
        self.done = {}
        if os.path.exists(cache):
            with open(cache) as f:
                for line in f:
                    if line.strip():
                        r = json.loads(line)
                        self.done[r["key"]] = r
        os.makedirs(os.path.dirname(cache) or ".", exist_ok=True)

    def adopt(self, path: str) -> int:
        """Take Table 3 baseline heaps already run by ``experiments.angle_of_repose --out`` (same
        bodies count and seed, no overrides) into the cache; returns how many were taken."""
        with open(path) as f:
            data = json.load(f)
        taken = 0
        for res in data if isinstance(data, list) else [data]:
            if (res.get("n_bodies") != self.bodies or res.get("seed") != self.seed
                    or res.get("rolling_friction_override") is not None or res.get("surface_energy_scale", 1.0) != 1.0
                    or not res.get("flesh_rigid", True)):
                continue
            values = table3(res["material"])
            k = self.key(res["material"], values)
            if k in self.done:
                continue
            self._store(k, res["material"], values, res, source=path)
            taken += 1
        return taken

    def _store(self, k, material, values, res, source=None) -> dict:
        """Cache one heap run's record (appended to the JSON-lines file)."""
        ang, se, col = angle_of(res)
        rec = {"key": k, "material": material, "values": values, "angle_deg": ang, "se_deg": se, "column": col,
               "sectors_deg": res["sectors_deg"], "height_m": res["height"], "wall_time_s": res["wall_time_s"],
               "n_spheres": res["n_spheres"]}
        if source:
            rec["source"] = source
        with open(self.cache, "a") as f:
            f.write(json.dumps(rec) + "\n")
        self.done[k] = rec
        return rec

    def key(self, material, values):
        return json.dumps([material, self.bodies, self.seed, {k: round(v, 6) for k, v in sorted(values.items())}])

    def __call__(self, material: str, values: dict) -> dict:
        k = self.key(material, values)
        if k in self.done:
            return self.done[k]
        import jaxdem
        from experiments.angle_of_repose import run_repose
        mats = jaxdem.paper_materials()
        a, b = MATERIAL_PAIR[material]
        mats = mats.with_pair(a, b, **values)
        res = run_repose(material, self.bodies, seed=self.seed, materials=mats)
        rec = self._store(k, material, values, res)
        if self.verbose:
            print(json.dumps(rec), flush=True)
        return rec


def moved(name: str, base: dict, towards_up: bool) -> dict:
    """Table 3 with one coefficient moved in the direction that raises (or lowers) the angle.
    All three raise the angle when increased."""
    v = dict(base)
    if name == "surface_energy":
        v[name] = base[name] / STEPS[name] if towards_up else base[name] * STEPS[name]
    else:
        v[name] = base[name] + (STEPS[name] if towards_up else -STEPS[name])
        lo, hi = RANGES[name]
        v[name] = min(max(v[name], lo), hi)
    return v


def _coord(name, value, base):
    """Coordinate the secant works in: log factor for the surface energy, the value otherwise."""
    return math.log(value / base[name]) if name == "surface_energy" else value


def _value(name, coord, base):
    return base[name] * math.exp(coord) if name == "surface_energy" else coord


def _in_range(name, value, base):
    lo, hi = RANGES[name]
    x = value / base[name] if name == "surface_energy" else value
    return lo <= x <= hi


def study(material: str, measured: float, run: Runner) -> dict:
    base = table3(material)
    b = run(material, base)
    err0 = b["angle_deg"] - measured
    se0 = b["se_deg"] if math.isfinite(b["se_deg"]) else 2.0
    out = {"material": material, "measured_deg": measured, "table3": base, "baseline": b, "error_deg": err0,
           "noise_deg": se0, "significant": abs(err0) > 2 * se0, "candidates": []}
    if not out["significant"]:
        out.update(verdict="none", cause=None, gain=0.0)
        return out
    up = err0 < 0
    for name in CANDIDATES:
        v = moved(name, base, up)
        r = run(material, v)
        x0, x1 = _coord(name, base[name], base), _coord(name, v[name], base)
        slope = (r["angle_deg"] - b["angle_deg"]) / (x1 - x0) if x1 != x0 else 0.0
        pred = _value(name, x0 + (measured - b["angle_deg"]) / slope, base) if slope != 0 else float("nan")
        progress = (b["angle_deg"] - r["angle_deg"]) / err0  # fraction of the gap the step closed
        out["candidates"].append({"name": name, "moved_value": v[name], "angle_deg": r["angle_deg"],
                                  "column": r["column"], "dangle_dcoord": slope, "predicted_value": pred,
                                  "feasible": bool(math.isfinite(pred) and _in_range(name, pred, base)),
                                  "progress": progress})
    ranked = sorted([c for c in out["candidates"] if c["feasible"] and c["progress"] > 0], key=lambda c: -c["progress"])
    out["verdict"], out["cause"], out["gain"] = "unexplained", None, 0.0
    for c in ranked[:1]:
        name = c["name"]
        pts = [(_coord(name, base[name], base), b["angle_deg"]), (_coord(name, c["moved_value"], base), c["angle_deg"])]
        value = c["predicted_value"]
        for _ in range(2):
            v = dict(base)
            v[name] = value
            r = run(material, v)
            pts.append((_coord(name, value, base), r["angle_deg"]))
            err = r["angle_deg"] - measured
            se = r["se_deg"] if math.isfinite(r["se_deg"]) else se0
            c["verified"] = {"value": value, "angle_deg": r["angle_deg"], "se_deg": se, "error_deg": err}
            if abs(err) <= 2 * max(se, se0):
                out.update(verdict="named", cause=name, calibrated={name: value},
                           gain=1.0 - abs(err) / abs(err0))
                break
            # secant through the two points that bracket or are nearest the measurement
            (xa, ya), (xb, yb) = sorted(pts, key=lambda p: abs(p[1] - measured))[:2]
            if yb == ya:
                break
            value = _value(name, xa + (measured - ya) * (xb - xa) / (yb - ya), base)
            if not _in_range(name, value, base):
                break
        if out["verdict"] != "named" and "verified" in c:
            out["gain"] = 1.0 - abs(c["verified"]["error_deg"]) / abs(err0)
    return out


def main(argv=None):
    from experiments.angle_of_repose import measured_angles
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--materials", nargs="+", default=["seed", "flesh", "mixture"], choices=list(MATERIAL_PAIR))
    ap.add_argument("--cache", default=os.path.join("experiments", "out", "repose_calibration", "runs.jsonl"))
    ap.add_argument("--out", default=os.path.join("experiments", "out", "repose_calibration", "summary.json"))
    ap.add_argument("--baseline-json", default=None,
                    help="Table 3 heaps already run by experiments.angle_of_repose --out (reused as baselines)")
    ap.add_argument("--verbose", action="store_true")
    a = ap.parse_args(argv)
    run = Runner(a.cache, a.bodies, a.seed, a.verbose)
    if a.baseline_json:
        print(f"baselines taken from {a.baseline_json}: {run.adopt(a.baseline_json)}", flush=True)
    meas = measured_angles()
    res = {}
    for m in a.materials:
        res[m] = study(m, meas[m], run)
        with open(a.out, "w") as f:
            json.dump({"bodies": a.bodies, "seed": a.seed, "materials": res}, f, indent=1)
    print(json.dumps({m: {k: r[k] for k in ("verdict", "cause", "error_deg", "gain")} for m, r in res.items()}, indent=1))
    return res


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
