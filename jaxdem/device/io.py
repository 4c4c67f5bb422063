"""Writing a device run: HDF5 (snapshots, per-step series, outcomes, config) and an XDMF index
so ParaView opens the snapshots (File > Open ``run.xdmf``, "Xdmf3 Reader"; glyph by ``radius``).

HDF5 layout:
    /attrs: config (JSON), design (JSON), outcomes (JSON)
    /series/<name>          per-step arrays (time, compression_force, scraper_force, ...)
    /snapshots/<k>/pos      (n_k, 3) float, the active spheres at snapshot k
    /snapshots/<k>/radius, material, kind (0 seed, 1 flesh), velocity (n_k, 3); attr time
"""
from __future__ import annotations

import dataclasses
import math
import json
from pathlib import Path

import h5py
import numpy as np

from ..errors import ConfigError


def snapshot(state, seed_material: int = 0) -> dict:
    """Host copy of the active spheres of ``state``."""
    p = state.particles
    act = np.asarray(p.active)
    mat = np.asarray(p.material)[act]
    return {"time": float(state.time), "pos": np.asarray(p.pos)[act], "velocity": np.asarray(p.vel)[act],
            "radius": np.asarray(p.radius)[act], "material": mat.astype(np.int32),
            "kind": np.where(mat == seed_material, 0, 1).astype(np.int32)}


def screen_layer(snap: dict, dims, within: float = 0.5e-3) -> dict:
    """What lies against the screen in one snapshot (``snapshot``): spheres of each kind whose
    surface is within ``within`` (m) of the screen (rho + r >= R_s - within), the flesh spheres
    among them whose centre is over a hole (``Dimensions.hole_offset`` < d/2) and, for the flesh,
    how many lie in radial bands (rho < R_s - 30 mm, within 30 mm, within 10 mm), and the depth of
    the seed bed: the median and 90th percentile over the seed spheres of R_s - rho (mm; None
    without seeds), the thickness juice must cross to reach the screen."""
    import jax
    import jax.numpy as jnp
    pos, r, kind = np.asarray(snap["pos"]), np.asarray(snap["radius"]), np.asarray(snap["kind"])
    rs = dims.screen_radius
    rho = np.hypot(pos[:, 1], pos[:, 2])
    at = rho + r >= rs - within
    flesh, seed = kind == 1, kind == 0
    over = np.zeros(len(pos), bool)
    if (at & flesh).any():
        off = np.asarray(jax.vmap(dims.hole_offset)(jnp.asarray(pos[at & flesh])))
        over[np.flatnonzero(at & flesh)] = off < 0.5 * dims.hole_diameter
    return {"time_s": float(snap["time"]), "flesh": int(flesh.sum()), "seed": int(seed.sum()),
            "flesh_at_screen": int((at & flesh).sum()), "seed_at_screen": int((at & seed).sum()),
            "flesh_at_screen_over_hole": int(over.sum()),
            "flesh_beyond_30mm": int((flesh & (rho < rs - 0.03)).sum()),
            "flesh_within_30mm": int((flesh & (rho >= rs - 0.03)).sum()),
            "flesh_within_10mm": int((flesh & (rho >= rs - 0.01)).sum()),
            **{f"seed_depth_p{q}_mm": (float(np.percentile(1e3 * (rs - rho[seed]), q)) if seed.any() else None)
               for q in (50, 90)}}


def bed_distribution(snap: dict, dims, omega: float | None = None) -> dict:
    """Where each kind of sphere is in one snapshot, about the drum axis (x): per kind ("flesh",
    "seed"), the count, the depth of the centres inside the screen (R_s - rho, mm: 10th, 50th,
    90th percentile), the share above the axis (z > 0: carried over the top against gravity,
    which is -z), and the median tangential speed (m/s, positive along +theta about +x,
    theta = atan2(z, y)); with the roller's ``omega`` (rad/s, > 0) the share turning with it,
    |v_t / (omega rho) - 1| < 0.1 (carried on the scrapers or by the bed at the roller's rate).
    Shapes: pos, velocity (n, 3), kind (n,) (0 seed, 1 flesh). Percentiles, speeds and shares
    are None for a kind with no sphere."""
    pos, kind = np.asarray(snap["pos"]), np.asarray(snap["kind"])
    vel = np.asarray(snap["velocity"])
    rho = np.hypot(pos[:, 1], pos[:, 2])
    safe = np.where(rho > 0, rho, 1.0)
    v_t = (pos[:, 1] * vel[:, 2] - pos[:, 2] * vel[:, 1]) / safe
    out = {"time_s": float(snap["time"])}
    for name, k in (("flesh", 1), ("seed", 0)):
        m = kind == k
        depth = 1e3 * (dims.screen_radius - rho[m])
        out[name] = {"count": int(m.sum()),
                     **{f"depth_p{q}_mm": (float(np.percentile(depth, q)) if m.any() else None) for q in (10, 50, 90)},
                     "above_axis_share": float(np.mean(pos[m, 2] > 0)) if m.any() else None,
                     "tangential_speed_p50_m_s": float(np.median(v_t[m])) if m.any() else None}
        if omega is not None:
            rate = v_t[m] / (omega * safe[m])
            out[name]["co_rotating_share"] = float(np.mean(np.abs(rate - 1.0) < 0.1)) if m.any() else None
    return out


def axial_profile(snap: dict, length: float, density, bins: int = 3, periodic: bool = False) -> dict:
    """The bed along the drum axis (x) in one snapshot (``snapshot``), in ``bins`` equal bins of
    [0, ``length``] (a periodic slice's unwrapped x taken modulo ``length``): per bin the sphere
    count of each kind, the mass (kg; m = density[material] 4/3 pi r^3, ``density`` (n_materials,)
    kg/m^3) and the mass-weighted mean axial velocity (m/s; None in an empty bin), the
    quantity ``separator``'s ``axial_speed`` series averages over the whole drum. Spheres outside
    [0, length) of a non-periodic drum (past its outlet) are left out. Shapes: pos, velocity (n, 3),
    radius, material, kind (n,)."""
    pos, vel = np.asarray(snap["pos"], float), np.asarray(snap["velocity"], float)
    kind, mat = np.asarray(snap["kind"]), np.asarray(snap["material"])
    m = np.asarray(density, float)[mat] * (4.0 / 3.0) * math.pi * np.asarray(snap["radius"], float) ** 3
    x = np.mod(pos[:, 0], length) if periodic else pos[:, 0]
    edges = np.linspace(0.0, length, bins + 1)
    rows = []
    for i in range(bins):
        inb = (x >= edges[i]) & (x < edges[i + 1])
        w = m[inb]
        rows.append({"x_lo_m": float(edges[i]), "x_hi_m": float(edges[i + 1]),
                     "seed": int((inb & (kind == 0)).sum()), "flesh": int((inb & (kind == 1)).sum()),
                     "mass_kg": float(w.sum()),
                     "axial_speed_m_s": float(np.sum(w * vel[inb, 0]) / w.sum()) if w.sum() > 0 else None})
    return {"time_s": float(snap["time"]), "bins": rows}


def read_meta(path) -> dict:
    """The ``design``, ``config`` and ``outcomes`` a run file (``write_run``) was written with."""
    with h5py.File(path, "r") as f:
        return {k: json.loads(f.attrs[k]) for k in ("design", "config", "outcomes") if k in f.attrs}


def read_snapshots(path) -> list[dict]:
    """The snapshots of a run file (``write_run``), in order."""
    with h5py.File(path, "r") as f:
        g = f["snapshots"]
        return [{**{k: g[key][k][:] for k in g[key]}, "time": float(g[key].attrs["time"])} for key in sorted(g)]


def _jsonable(obj):
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.generic,)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def write_run(path, config, design: dict, series: dict, snapshots: list, outcomes: dict) -> tuple[Path, Path]:
    """Write ``path`` (.h5) and the XDMF next to it (same stem, .xdmf). Returns both paths."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f.attrs["config"] = json.dumps(_jsonable(config))
        f.attrs["design"] = json.dumps(_jsonable(design))
        f.attrs["outcomes"] = json.dumps(_jsonable(outcomes))
        g = f.create_group("series")
        for k, v in series.items():
            g.create_dataset(k, data=np.asarray(v))
        s = f.create_group("snapshots")
        for k, snap in enumerate(snapshots):
            h = s.create_group(f"{k:05d}")
            h.attrs["time"] = snap["time"]
            for key in ("pos", "velocity", "radius", "material", "kind"):
                h.create_dataset(key, data=snap[key])
    xdmf = path.with_suffix(".xdmf")
    write_xdmf(xdmf, path.name, snapshots)
    return path, xdmf


def write_xdmf(path, h5_name: str, snapshots: list) -> None:
    """An XDMF 3 temporal collection of Polyvertex grids pointing into the HDF5 file."""
    grids = []
    for k, snap in enumerate(snapshots):
        n = len(snap["radius"])
        base = f"{h5_name}:/snapshots/{k:05d}"

        def attr(name, kind, dims, num="Float", prec=8 if snap["pos"].dtype == np.float64 else 4):
            return (f'        <Attribute Name="{name}" AttributeType="{kind}" Center="Node">\n'
                    f'          <DataItem Dimensions="{dims}" NumberType="{num}" Precision="{prec}" Format="HDF">'
                    f'{base}/{name}</DataItem>\n        </Attribute>\n')

        prec = 8 if snap["pos"].dtype == np.float64 else 4
        grids.append(
            f'      <Grid Name="t{k:05d}" GridType="Uniform">\n'
            f'        <Time Value="{snap["time"]:.6g}"/>\n'
            f'        <Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1"/>\n'
            f'        <Geometry GeometryType="XYZ">\n'
            f'          <DataItem Dimensions="{n} 3" NumberType="Float" Precision="{prec}" Format="HDF">'
            f'{base}/pos</DataItem>\n        </Geometry>\n'
            + attr("radius", "Scalar", f"{n}") + attr("velocity", "Vector", f"{n} 3")
            + attr("material", "Scalar", f"{n}", "Int", 4) + attr("kind", "Scalar", f"{n}", "Int", 4)
            + '      </Grid>\n')
    text = ('<?xml version="1.0" ?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n<Xdmf Version="3.0">\n  <Domain>\n'
            '    <Grid Name="separator" GridType="Collection" CollectionType="Temporal">\n'
            + "".join(grids) + '    </Grid>\n  </Domain>\n</Xdmf>\n')
    Path(path).write_text(text)


def read_run(path) -> dict:
    """Read back what ``write_run`` wrote: config, design, outcomes (dicts), series, snapshots."""
    with h5py.File(path, "r") as f:
        out = {k: json.loads(f.attrs[k]) for k in ("config", "design", "outcomes")}
        out["series"] = {k: np.asarray(v) for k, v in f["series"].items()}
        out["snapshots"] = [{"time": float(g.attrs["time"]), **{k: np.asarray(g[k]) for k in g}}
                            for _, g in sorted(f["snapshots"].items())]
    return out


#: Run options that must be finite and > 0 when given (None: the config's default).
_POSITIVE = ("time", "snapshot_every", "feed_mass", "flesh_strength", "flesh_shear_strength")
RUN_OPTIONS = _POSITIVE + ("segment", "plan")


def check_run_options(time=None, snapshot_every=None, feed_mass=None, flesh_strength=None,
                      flesh_shear_strength=None, segment=200, plan=0) -> None:
    """ConfigError naming the command-line option for a value outside its range (the design
    factors and the config are checked where they are built)."""
    values = dict(time=time, snapshot_every=snapshot_every, feed_mass=feed_mass, flesh_strength=flesh_strength,
                  flesh_shear_strength=flesh_shear_strength)
    for name, v in values.items():
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ConfigError(f"--{name.replace('_', '-')}: must be finite and > 0, got {v}")
    if int(segment) != segment or segment < 1:
        raise ConfigError(f"--segment: must be an integer >= 1, got {segment}")
    if int(plan) != plan or plan < 0:
        raise ConfigError(f"--plan: the mixture plan must be an integer >= 0, got {plan}")


def strict_json(obj):
    """``obj`` with numpy values as plain numbers and every non-finite float as None: strict JSON.
    A ratio with an empty denominator (e.g. G1 over the seed outlet before anything reached it) is
    None, and ``null_reasons`` says why."""
    reasons = {}

    def conv(v, key=""):
        if isinstance(v, dict):
            return {k: conv(x, k) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [conv(x, key) for x in v]
        if isinstance(v, np.ndarray):
            return [conv(x, key) for x in v.tolist()]
        if isinstance(v, (np.floating, float)):
            f = float(v)
            if not math.isfinite(f):
                reasons[key] = "empty denominator: no mass in the sample this ratio is taken over"
                return None
            return f
        if isinstance(v, (np.integer,)):
            return int(v)
        return v

    out = conv(obj)
    if reasons:
        out["null_reasons"] = reasons
    return out
