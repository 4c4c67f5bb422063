"""Campaigns of device runs (production slice, 1 s of machine time by default), cached one JSON
per run under ``--out`` so that an interrupted campaign resumes.

    python -m experiments.device_campaign --study strength --strengths 5e4,2e4,5e3
    python -m experiments.device_campaign --study centre --strength 2e4 --plans 0,1,2
    python -m experiments.device_campaign --study sweeps --strength 2e4 --plans 0
    python -m experiments.device_campaign --study strength --strengths 2e4 --only 0/2   # share 0 of 2
    python -m experiments.device_campaign --study table8 --strength 5e3 --pulp-cohesion 0 --pulp-drain 0.01068 --plans 0,1
    python -m experiments.device_campaign --study points --points "117.53,5,10;70,5,2.457" --strength 5e3 ...

``--only K/M`` runs every M-th case starting at K (two processes on two cores).
"""
from __future__ import annotations

import argparse
import sys

from jaxdem.device.report import CENTRE
from jaxdem.device.runner import Case, campaign

SWEEPS = [(70.0, 3.0, 5.0), (150.0, 3.0, 5.0), (110.0, 1.0, 5.0), (110.0, 5.0, 5.0), (110.0, 3.0, 0.0),
          (110.0, 3.0, 10.0)]


def cases(study, strengths, plans, time, config, cohesion=None, pulp_cohesion=None, pulp_drain=None, points=(),
          pulp_drain_exponent=None):
    pulp = {"pulp_cohesion": pulp_cohesion, "pulp_drain": pulp_drain, "pulp_drain_exponent": pulp_drain_exponent}
    if study == "points":
        return [Case(*d, plan=p, flesh_strength=strengths[0], time=time, config=config, **pulp)
                for p in plans for d in points]
    if study == "cohesion":
        return [Case(*CENTRE, plan=p, flesh_strength=strengths[0], time=time, config=config, cohesion_scale=cohesion,
                     **pulp) for p in plans]
    if study == "strength":
        return [Case(*CENTRE, plan=p, flesh_strength=s, time=time, config=config, **pulp)
                for s in strengths for p in plans]
    if study == "centre":
        return [Case(*CENTRE, plan=p, flesh_strength=strengths[0], time=time, config=config, **pulp) for p in plans]
    if study == "sweeps":
        return [Case(*d, plan=p, flesh_strength=strengths[0], time=time, config=config, **pulp)
                for d in SWEEPS for p in plans]
    if study == "table8":
        return [Case(*d, plan=p, flesh_strength=strengths[0], time=time, config=config, **pulp)
                for p in plans for d in table8_points()]
    raise SystemExit(f"error: --study: one of strength, centre, sweeps, cohesion, table8, points, got {study!r}")


def table8_points() -> list[tuple]:
    """The 12 non-centre points of the paper's Box-Behnken design (Table 8 runs 1-12) in natural
    units, in the table's order (``report._table8_rows``, the packaged CSV)."""
    from jaxdem.device.report import _table8_rows
    return [t["design"] for t in _table8_rows() if any(t["coded"])]


def parse_points(text: str) -> list[tuple]:
    """``"A,B,C;A,B,C"`` -> [(A, B, C), ...] inside the paper's factor ranges (``design.optimise.RANGES``);
    anything else exits naming ``--points`` and the allowed ranges."""
    from design.optimise import RANGES
    out = []
    for part in (q for q in text.split(";") if q.strip()):
        try:
            d = tuple(float(v) for v in part.split(","))
        except ValueError:
            d = ()
        if len(d) != 3:
            raise SystemExit(f"error: --points: {part!r} is not A,B,C (three numbers)")
        for v, (f, (lo, hi)) in zip(d, RANGES.items()):
            if not lo <= v <= hi:
                raise SystemExit(f"error: --points: {f} = {v:g} outside [{lo:g}, {hi:g}]")
        out.append(d)
    if not out:
        raise SystemExit("error: --points: give at least one design A,B,C")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--study", required=True, choices=("strength", "centre", "sweeps", "cohesion", "table8", "points"))
    ap.add_argument("--points", default="", help='points study: designs "A,B,C;A,B,C" (r/min, mm, deg)')
    ap.add_argument("--cohesion", type=float, default=0.0, help="cohesion study: x Table 3's flesh JKR surface energy")
    ap.add_argument("--strengths", "--strength", default="2e5", help="flesh bond strength(s) sigma_c = tau_c, Pa")
    ap.add_argument("--plans", default="0", help="mixture plans, comma separated")
    ap.add_argument("--time", type=float, default=None, help="machine time (s); default: the config's (1 s)")
    ap.add_argument("--config", default="slice-closed")
    ap.add_argument("--pulp-cohesion", type=float, default=None,
                    help="broken flesh becomes pulp with this x Table 3's flesh JKR energy (default: no pulp)")
    ap.add_argument("--pulp-drain", type=float, default=None,
                    help="m: pulp sieves within this of the screen over a hole (needs --pulp-cohesion)")
    ap.add_argument("--pulp-drain-exponent", type=float, default=None,
                    help="beta: the drain depth grows as (g + omega^2 R)^beta, --pulp-drain at 110 r/min (default 0)")
    ap.add_argument("--only", default="0/1", help="K/M: run every M-th case from K")
    ap.add_argument("--out", default="experiments/results/device/runs")
    a = ap.parse_args(argv)
    strengths = [float(s) for s in a.strengths.split(",")]
    plans = [int(p) for p in a.plans.split(",")]
    k, m = (int(v) for v in a.only.split("/"))
    points = parse_points(a.points) if a.study == "points" else ()
    todo = cases(a.study, strengths, plans, a.time, a.config, a.cohesion, a.pulp_cohesion, a.pulp_drain, points,
                 a.pulp_drain_exponent)[k::m]
    campaign(todo, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
