"""One device run from end to end (build, run, outcomes, performance, files), and campaigns of
runs cached one JSON file per run so that an interrupted campaign resumes where it stopped.

``run_case`` is what ``python -m experiments.separator`` runs; ``campaign`` is what the studies
(strength scans, sweeps, Box-Behnken designs) run. Every record is strict JSON (``io.strict_json``).
"""
from __future__ import annotations

import dataclasses
import json
import resource
import time as _time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import mixture as mixture_mod
from . import damage as damage_mod
from . import io as dio
from .outcomes import outcomes_numpy, seed_loads
from .separator import (CONFIGS, SeparatorConfig, build_separator, device_params_of, drain_depth, perforated_area,
                        whole_segment_steps)
from ..engine import run

#: Samples of the time series kept in a run's JSON (the Figure 12 analogue).
SERIES_SAMPLES = 200


@dataclasses.dataclass(frozen=True)
class Case:
    """One run of a campaign: the design, the mixture plan, the flesh strength, the length."""

    speed: float = 110.0  # A, r/min
    gap: float = 3.0  # B, mm
    angle: float = 5.0  # C, deg
    plan: int = 0  # mixture plan (random seed of the factory and the scratch draws)
    flesh_strength: float | None = None  # sigma_c, Pa (None: bodies.FLESH_STRENGTH)
    flesh_shear_strength: float | None = None  # tau_c, Pa (None: = sigma_c)
    time: float | None = None  # s of machine time (None: the config's)
    config: str = "slice-closed"  # separator.PRODUCTION
    cohesion_scale: float | None = None  # x the JKR surface energy of flesh-flesh and seed-flesh (None: Table 3)
    pulp_cohesion: float | None = None  # broken flesh's JKR x Table 3's (None: the config's)
    pulp_drain: float | None = None  # m, pulp drains from this far off the screen (None: the config's)
    pulp_drain_exponent: float | None = None  # beta of separator.drain_depth (None: the config's)
    scratch_scale: float | None = None  # the scratch rule's scale: F0 in N, or J on an energy measure (None: the config's)
    scratch_measure: str | None = None  # the measure it scores (damage.MEASURES; None: the config's)

    @property
    def name(self) -> str:
        s = "" if self.flesh_strength is None else f"_s{self.flesh_strength:g}"
        t = "" if self.time is None else f"_t{self.time:g}"
        j = "" if self.cohesion_scale is None else f"_jkr{self.cohesion_scale:g}"
        u = "" if self.pulp_cohesion is None else f"_pulp{self.pulp_cohesion:g}"
        w = "" if self.pulp_drain is None else f"_drain{1e3 * self.pulp_drain:g}mm"
        # beta 0 is the fixed depth every earlier record ran with: no suffix, the same name
        b = f"_beta{self.pulp_drain_exponent:g}" if self.pulp_drain_exponent else ""
        energy = self.scratch_measure not in (None, damage_mod.PEAK_FORCE.key)
        f = "" if self.scratch_scale is None else (f"_{self.scratch_measure}{self.scratch_scale:.4g}J" if energy
                                                   else f"_F{self.scratch_scale:.4g}N")
        if energy and self.scratch_scale is None:
            f = f"_{self.scratch_measure}"
        return f"{self.config}_A{self.speed:g}_B{self.gap:g}_C{self.angle:g}_p{self.plan}{s}{t}{j}{u}{w}{b}{f}"


def _bond_count(system) -> int:
    """B, the bond slots of the run (0 without bonds)."""
    bp = mixture_mod.bonds_params(system)
    return 0 if bp is None else int(bp.count)


def case_materials(case: Case, dtype):
    """The paper's materials, with the flesh pairs' JKR surface energy scaled by ``cohesion_scale``
    (a sensitivity study of Table 3's cohesion; None: as printed)."""
    from ..materials import paper_materials
    mats = paper_materials(dtype=dtype)
    if case.cohesion_scale is None:
        return mats
    k = float(case.cohesion_scale)
    if not (k >= 0 and np.isfinite(k)):
        from ..errors import ConfigError
        raise ConfigError(f"cohesion_scale: must be finite and >= 0, got {k}")
    gamma = np.asarray(mats.surface_energy)
    for a in ("flesh", "seed"):
        ia, ib = mats.index(a), mats.index("flesh")
        mats = mats.with_pair(a, "flesh", surface_energy=k * float(gamma[ia, ib]))
    return mats


def flesh_options(flesh_strength=None, flesh_shear_strength=None):
    """``build_separator``'s ``flesh_options`` for the given bond strengths (None: defaults)."""
    if flesh_strength is None and flesh_shear_strength is None:
        return None
    from ..bodies import FLESH_STRENGTH, FleshBonds
    sc = FLESH_STRENGTH if flesh_strength is None else float(flesh_strength)
    tc = sc if flesh_shear_strength is None else float(flesh_shear_strength)
    bonds = FleshBonds(sigma_c=sc, tau_c=tc)
    bonds.check()
    return {"bonds": bonds}


def feed_record(cfg: SeparatorConfig, series: dict, feed_mass: float | None = None) -> dict:
    """How the feed kept to its plan: the planned mass (rate x t, capped at the feed mass) minus
    the mass fed, at every step; its largest value as a fraction of the feed mass (a burst or a
    clogged inlet shows as a large lag), and the fraction fed by the planned feed time."""
    total = cfg.feed_mass if feed_mass is None else float(feed_mass)
    t = np.asarray(series["time"])
    fed = np.asarray(series["fed_m"]).sum(1)
    planned = np.minimum(cfg.feed_rate * t, total)
    lag = planned - fed
    at_end = t >= cfg.feed_time
    return {"feed_mass_kg": total, "feed_time_s": cfg.feed_time, "max_lag_fraction": float(lag.max() / total),
            "max_lead_fraction": float(-lag.min() / total),
            "fed_fraction_at_feed_time": float(fed[at_end][0] / total) if at_end.any() else None}


def run_case(case: Case, config: SeparatorConfig | None = None, out: str | Path | None = None,
             snapshot_every: float = 0.01, segment: int = 200, progress: bool = False,
             dtype=jnp.float32) -> dict:
    """Build and run ``case``; returns the strict-JSON record (design, outcomes on both G1 bases,
    exact counts, the sampled time series, performance). With ``out`` (.h5) also writes the
    snapshots and the ParaView XDMF next to it. ConfigError names a bad field."""
    cfg = config or CONFIGS[case.config]
    if case.pulp_cohesion is not None:
        cfg = dataclasses.replace(cfg, pulp_cohesion=float(case.pulp_cohesion))
    if case.pulp_drain is not None:
        cfg = dataclasses.replace(cfg, pulp_drain=float(case.pulp_drain))
    if case.pulp_drain_exponent is not None:
        cfg = dataclasses.replace(cfg, pulp_drain_exponent=float(case.pulp_drain_exponent))
    if case.scratch_scale is not None:
        cfg = dataclasses.replace(cfg, scratch_scale=float(case.scratch_scale))
    if case.scratch_measure is not None:
        cfg = dataclasses.replace(cfg, scratch_measure=str(case.scratch_measure))
    dio.check_run_options(time=case.time, snapshot_every=snapshot_every, flesh_strength=case.flesh_strength,
                          flesh_shear_strength=case.flesh_shear_strength, segment=segment, plan=case.plan)
    t_build = _time.perf_counter()
    sep = build_separator(cfg, case.speed, case.gap, case.angle, plan=case.plan, dtype=dtype,
                          materials=case_materials(case, dtype),
                          flesh_options=flesh_options(case.flesh_strength, case.flesh_shear_strength))
    build_s = _time.perf_counter() - t_build
    t_run = cfg.machine_time if case.time is None else float(case.time)
    dt = float(sep.system.dt)
    every = max(1, int(round(snapshot_every / dt)))
    seg = max(1, min(int(segment), every))
    n_steps = whole_segment_steps(t_run, dt, seg)
    snaps = [dio.snapshot(sep.state)] if out is not None else []
    timing: dict = {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n_steps, unit="step", desc=case.name)
    t0 = _time.perf_counter()
    last = [0]

    def on_segment(state, done):
        if "t_after_first" not in timing:
            timing["first_segment_s"] = _time.perf_counter() - t0
            timing["t_after_first"] = _time.perf_counter()
            timing["steps_after_first"] = done
        if out is not None and (done // every > last[0] // every or done == n_steps):
            snaps.append(dio.snapshot(state))
        if bar is not None:
            bar.update(done - last[0])
        last[0] = done

    reallocations: list = []
    state, series = run(sep.system, sep.state, sep.steps(t_run, seg), seg, sep.hooks, callback=on_segment,
                        on_reallocate=reallocations.append)
    jax.block_until_ready(state.particles.pos)
    wall = _time.perf_counter() - t0
    if bar is not None:
        bar.close()
    res = outcomes_numpy(sep.system, state, g1_basis=cfg.g1_basis)
    n = sep.state.particles.capacity
    timed_steps = n_steps - timing.get("steps_after_first", 0)
    timed = _time.perf_counter() - timing.get("t_after_first", t0)
    sps = timed_steps / timed if timed_steps > 0 and timed > 0 else float("nan")
    res["performance"] = {"spheres": n, "steps": n_steps, "dt_s": dt, "wall_s": wall, "build_s": build_s,
                          "first_segment_s": timing.get("first_segment_s"), "steps_per_s": sps,
                          "particle_steps_per_s": sps * n,
                          "neighbour_width": {"built": int(sep.state.nbrs.idx.shape[1]),
                                              "final": int(state.nbrs.idx.shape[1])},
                          "cell_capacity": {"built": int(sep.state.nbrs.cell_list_capacity or 0),
                                            "final": int(state.nbrs.cell_list_capacity or 0)},
                          "reallocations": reallocations,
                          "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                          "device": str(jax.devices()[0])}
    sep_dp = device_params_of(sep.system)
    design = {"speed_rpm": case.speed, "gap_mm": case.gap, "angle_deg": case.angle, "plan": case.plan,
              "time_s": t_run, "flesh_strength_Pa": case.flesh_strength,
              "flesh_shear_strength_Pa": case.flesh_shear_strength, "g1_basis": cfg.g1_basis,
              "cohesion_scale": case.cohesion_scale, "pulp_cohesion": cfg.pulp_cohesion,
              "pulp_drain_m": cfg.pulp_drain, "pulp_drain_exponent": cfg.pulp_drain_exponent,
              "pulp_drain_speed_rpm": cfg.pulp_drain_speed,
              "pulp_drain_depth_m": None if sep_dp.pulp_drain is None else float(drain_depth(sep_dp)),
              "scratch_measure": cfg.scratch_measure}
    k = max(1, len(series["time"]) // SERIES_SAMPLES)
    doc = {"name": case.name, "design": design, "config": cfg.name, **res,
           "bonds_total": _bond_count(sep.system),
           "series": {"time": series["time"][::k], "fed_kg": series["fed_m"][::k].sum(1),
                      "juice_flesh_kg": series["juice_m"][::k, 1], "out_kg": series["out_m"][::k].sum(1),
                      "broken_bonds": series["broken_bonds"][::k], "compression_force": series["compression_force"][::k],
                      "bond_fn_max": series["bond_fn_max"][::k], "scraper_force": series["scraper_force"][::k],
                      "axial_speed": series["axial_speed"][::k]}}
    loads = {k: np.asarray(v) for k, v in seed_loads(sep.system, state).items()}
    # per seed: G2 can be re-scored at any scale F0 from these (outcomes.g2_at_scale)
    dmg = sep_dp.damage
    doc["seed_loads"] = {"measure": dmg.measure, "scale": float(np.asarray(dmg.scale)),
                         **({"scale_N": float(np.asarray(dmg.scale))} if dmg.measure == damage_mod.PEAK_FORCE.key else {}),
                         "modulus": float(np.asarray(dmg.modulus)),
                         **{m.record_key: loads[m.key].astype(float).tolist() for m in damage_mod.MEASURES},
                         "mass_kg": loads["mass"].astype(float).tolist(),
                         "fed": loads["fed"].tolist(), "outlet": loads["outlet"].tolist(),
                         "u": loads["u"].astype(float).tolist()}
    doc["feed"] = feed_record(cfg, series)
    area = perforated_area(cfg.dims)
    doc["screen_area_m2"] = area
    doc["juice_flesh_per_area_kg_m2"] = res["juice_kg"]["flesh"] / area
    half = series["time"] >= 0.5 * t_run  # the bed's axial speed once fed (second half of the run)
    doc["axial_speed_m_s"] = float(np.mean(series["axial_speed"][half])) if half.any() else None
    if out is not None:
        h5, xdmf = dio.write_run(out, cfg, design, series, snaps, res)
        doc["paraview"] = str(xdmf)
    return dio.strict_json(doc)


def campaign(cases, out_dir, config_overrides: dict | None = None, log=print) -> list[dict]:
    """Run every case not yet cached in ``out_dir`` (one ``<case.name>.json`` per run, written as
    soon as the run ends: an interrupted campaign resumes); returns all the records in order."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    records = []
    for case in cases:
        path = out_dir / f"{case.name}.json"
        if path.exists():
            records.append(json.loads(path.read_text()))
            continue
        cfg = CONFIGS[case.config]
        if config_overrides:
            cfg = dataclasses.replace(cfg, **config_overrides)
        rec = run_case(case, cfg)
        path.write_text(json.dumps(rec, indent=1, allow_nan=False))
        log(f"{case.name}: G1 {rec['G1']} G2 {rec['G2']} ({rec['performance']['wall_s']:.0f} s)")
        records.append(rec)
    return records
