"""Design windows: short differentiable rollouts of the device from snapshots of its operating
state, a smooth surrogate of G1 and G2 from the window's rates, and the design objective of
``python -m design.optimise --objective device`` and ``python -m design.gradcheck``.

The hard outcomes of a run (a sphere is sieved or not, a bond breaks or not, a seed is scratched
or not) have zero or undefined derivatives in the design x = (A, B, C). A window measures
*rates* over H time steps from an operating state with smooth expressions only, and a stated
model maps the rates to G1 and G2 at the end of the production protocol.

Snapshots and re-warming (:class:`Snapshots`, :func:`collect_snapshots`, :meth:`DeviceWindow.rewarm`)
------------------------------------------------------------------------------------------------
A forward run at the current design (float64) warms up for ``warmup`` steps, then saves S
states ``spacing`` steps apart (``engine.run``: neighbour-list retries, error and balance
checks). After each design move the optimiser calls ``rewarm(x)``. **Rule:** every snapshot is
advanced W = ``WindowConfig.rewarm_steps`` steps with the production step at the new design x,
starting from the latest snapshot (``anchor="latest"``: the states follow the design as it moves,
and their machine time advances by W dt per move, recorded in ``Snapshots.machine_time``) or from
the snapshots first collected (``anchor="base"``: no drift in machine time; the states have only W
steps of the new design behind them). The default W = 400 steps (10 ms) is several contact
durations, so the contact network and the loads relax to the new design, but far less than a
blade passage (0.18 s at 110 r/min): the bed's flow pattern follows the design only over many
small moves, as in a continuation.

Clock rule (blade phase). The engine turns the roller by omega t with the absolute time t, so a
new speed at time t_s would jump the blades by (omega_new - omega_old) t_s: in the window (and in
re-warming) that is a phase slip, not the design's effect, and its derivative (t_s per rad/s)
would swamp the gradient. Each snapshot therefore records the speed its clock ran at
(``Snapshots.speed``), and at a new speed A the clock is rescaled, t' = t A_s / A, so the blades
start the window where they were and turn at the new speed (d phase / dA = 0 at the window
start). ``State.time`` otherwise only times the factory's feed schedule (and exit times): a
snapshot taken while the feed is still running sees its remaining schedule rescaled too.

Window surrogate (:func:`window_rates`; the window system has the design set by
``separator.set_design`` and, with ``bond_smooth`` = w > 0, the bonds' smooth damage
``BondParams.smooth = w``)
-----------------------------------------------------------------------------------------------
Flesh sieving rate constant k (1/s). A free flesh sphere (no live bond, not a clump member,
r < d_hole / 2, outside the inlet opening) at the screen sliding at speed v_t over the
perforated sheet sweeps a strip of width d_hole and so meets hole centres at the rate
lambda = d_hole v_t / A_cell (A_cell = p p_x, the screen area per hole); one landing on the
screen is over a hole with probability phi (the open-area fraction). Per step n, with
    s_i = sigmoid((rho_i + r_i - (R_s - tol_i)) / w_s)    (at the screen: smooth band, w_s = ``band_width``;
          tol_i the hard sieve's tolerance, for pulp the drainage depth D: the drain band)
    f_i = prod over sphere i's live bonds b of (1 - clip(2 h_b - 1, 0, 1))   (free: 1; bonded: 0;
          continuous in the bond health h through the breakage at h = 1/2)
    v_t,i = |v_i - (v_i . e_rho) e_rho|                    (sliding speed on the screen)
the smooth sieve flux of free flesh (kg/s) over the window is
    F = 1 / (H dt) sum_n sum_i m_i f_i [s_i lambda_i dt + phi relu(s_i(n) - s_i(n-1))],
and k = F / Mbar_f, Mbar_f the mean flesh mass inside over the window. The hard sieve keeps
running in the window (spheres that pass are removed, as in production).

Seed damage hazard rate h_b (1/s). For seed clump b, H_b(t) = sum_{i in b} sum_k (F_k / F0)^m,
the Weibull hazard of its loading events on steel (``damage``: closed events plus open ones at
their peak so far, F = 4/3 E* sqrt(r) delta^(3/2) from the wall overlaps), and
h_b = (H_b(t_0 + H dt) - H_b(t_0)) / (H dt), over the seeds active at the window start.

Model (:func:`surrogate_responses`, :class:`Protocol`): over the protocol the mixture is fed
uniformly over [0, T_f] and the run ends at T. With constant rates, a piece fed at t_0 survives
(flesh: is not sieved; seed: is not scratched) to T with probability exp(-r (T - t_0)), so the
fed mass's surviving fraction is
    S(r) = (1 / T_f) int_0^T_f exp(-r (T - t_0)) dt_0 = exp(-r (T - T_f)) phi1(r T_f),
    phi1(z) = (1 - exp(-z)) / z  (phi1(0) = 1; T_f = 0: all present from the start, S = exp(-r T)),
and, with M_s, M_f the seed and flesh mass of the protocol's feed,
    G1 = 100 M_f S(k) / (M_s + M_f S(k))          (the product basis: what is not sieved)
    G2 = 100 sum_b m_b (1 - S(h_b)) / sum_b m_b    (mass-weighted mean scratch probability).

What it captures: how the design changes, from the same operating state, the rate at which the
free flesh at the screen meets holes (tip speed, gap and angle move the bed over the screen) and
the rate of damaging steel contacts of the seeds (Hertz loads of the blade, pad and screen);
flesh freed within the window through the smooth bond damage. What it does not: breakage over
the protocol (the free fraction is that of the snapshot; bonds breaking in the window enter k
only through f_i), the evolution of the bed over the run (rates are held constant), seeds
leaving by the outlet (every seed is in the sample for the whole protocol), the correlation of a
sphere's position with the hole pattern (lambda is the mean-field rate; the hard rule in the
window is the real one), and the blade phase beyond the S snapshots (a short window sees part of
one blade passage; the snapshots spread the phase). Absolute G1, G2 are model values, not the
hard outcomes, and whether the surrogate's change with the design tracks the hard G1, G2 over
full runs has not been checked. A check of the flux model: on the small case the mean smooth k
over 4 snapshots and the hard sieve's rate in the same windows (mass sieved per second per kg
inside) are 7.5 and 7.5 /s at H = 200, 8.0 and 6.2 at 400, 9.7 and 7.0 at 800 (shorter windows
see too few hard passes to compare; ``experiments/results/window/horizon.json``).

Anchor (:func:`solve_scales`, :meth:`DeviceWindow.anchor`, ``scales``)
-------------------------------------------------------------------
The constant-rate model's *level* is not the hard outcome's. On the production slice at the
centre (``experiments/results/window/anchor.json``: ``window_responses`` against ``targets``,
the full 1 s runs' mean over 3 plans) the unanchored surrogate's G1 is a few times too low (the
windows see the bed shortly after the feed, at its fastest sieving) and its G2 about a
hundred times too low (the seeds' rare pinches, which carry the Weibull hazard (F/F0)^m, hardly
ever fall inside a 1.3 ms window; the hazard the windows do see is that of ordinary loads). Near
or below the desirability's lower bounds d = 1 and the gradient is zero (the first unanchored
optimiser step at the centre reached D = 1). So the surrogate is anchored, multiplicatively, at one design: the rates are
scaled, k -> c_k k and h_b -> c_h h_b, with (c_k, c_h) solved so that the surrogate equals the
hard outcomes of full runs at the anchoring design (the centre, where jaxdem has 3 plans), then
held fixed over the design space. The window thus supplies the design's *relative* change of
the rates (d ln k / dx, d ln h / dx), the full runs the level: a multiplicative discrepancy model
of one constant per response, fitted on one condition (issue 11's rule). Default scales (1, 1):
no anchor.

Gradients (:class:`DeviceWindow`)
---------------------------------
Forward mode (``mode="forward"``): ``jax.jacfwd`` of the K-mean responses in the 3 coded
coordinates (3 tangents carried with the primal, nothing stored for a backward pass). Reverse
mode (``mode="reverse"``): ``jax.value_and_grad`` through ``engine.rollout(checkpoint=True)``
with ``segment`` steps per checkpoint (default the divisor of H nearest sqrt(H)). The K windows
run one after the other (``lax.map``), each window with its own list-rebuild schedule. A ``vmap``
keeps the engine's branches too (``jaxdem.members``), but rebuilds every window's list whenever one
window needs it: on one CPU that is up to K times the rebuilds for no gain in parallel work;
on a GPU the batched windows would be the better choice (not measured: none was lent).
``grad_cost`` is the measured ratio of one value-and-gradient call to one value call
(:meth:`DeviceWindow.measure`).

Measured on the small case (``experiments/window_horizon.py``; :func:`bottom_case`, 129 spheres,
4 snapshots, float64, the project's 2-core CPU shared with other jobs, so absolute times are
slow and noisy): value-and-gradient over value, forward 3.75x / 3.89x / 3.77x and checkpointed
reverse 2.96x / 3.03x / 3.21x at H = 50 / 100 (3 snapshots) / 200; XLA temporaries 17 MB
forward, 46 / 59 / 76 MB reverse (12.6 MB for the value). On the production slice (3 494
sphere slots, 3 snapshots, H = 50, one core; ``experiments/results/window/production_report.md``,
generated) the order is reversed and wide: forward mode costs a few values, checkpointed reverse
mode several times more, with several times the temporaries (the per-step residuals of the
contact stages of 3 494 spheres). Forward mode is therefore the default (``DEFAULT_MODE``), as
measured where the optimiser runs; it also keeps the memory flat in H.

Horizon (``design.optimise.DEFAULT_HORIZON`` = 50 steps, 1.3 ms). Same case, AD against central
FD (h = 1e-4 coded) of the objective on the same snapshots: largest componentwise relative error
0.058 at H = 50, 0.22 at 100 (in dB, the smallest component, 3 % of the gradient norm; 2 % in
norm), 1.18 at 200 (dB of the wrong sign; 8 % in norm), 0.99 at 400 and 1.0 at 800, where AD is
1e2 and 1e8 times FD: the tangent dynamics of the contacts diverges (the contact dynamics is
chaotic; the Hertz damping, whose coefficient goes as delta^(1/4), also has an unbounded slope
at contact onset; the two causes were not separated). The per-snapshot dk/dA is 1.30, 1.75,
1.38, 1.30 /s at H = 50 (relative sd 0.15), one snapshot already 10x the others at H = 100,
spread over 3 orders of magnitude with a change of sign at 400 and over 10 at 800. H = 50 is the largest window that passes 10 % in
every component; more snapshots, not longer windows, reduce the variance. On the production
slice (the report above, from ``experiments.window_production --horizons 25,50,100``) AD and FD
agree in norm at H = 25 and 50 and disagree at H = 100 (the speed component of the wrong sign),
so H = 50 holds there too; the smallest component (dC) misses 10 % at H = 50 while its absolute
error is a small fraction of the gradient's norm.

Direct and bed-mediated effects (:func:`relaxation`). The window's gradient is the design's
effect on the rates *from a given bed*; a full run also carries the design's effect on the bed
itself (how much flesh and seed lie where, how fast they move) built up over the run. The two are
measured apart without differentiating through a long rollout: from the base snapshots the states
are re-warmed m times W steps at x + step and at x - step (one factor at a time) and the
surrogate's central difference is taken after each m. At m = 0 it is the direct effect; as m W dt
grows beyond a blade passage the states carry the bed's response as well, and the difference's
noise grows as the two chains decorrelate (``experiments.window_relaxation``; the window report
sets each m against the full runs' central differences).

Objective (:func:`make_objective`, :class:`DeviceWindow`): one sample is a window from one
snapshot; an evaluation with key ``key`` takes K = ``plans`` distinct snapshots
``jax.random.permutation(key, S)[:K]`` (all of them when S = K). The snapshots are instants of
one run (one mixture plan), spread over the blade cycle, so the protocol's rates are their time
average: ybar = model(rbar), rbar the K-mean of k and of each seed's h_b (not the mean of the
model at each sample's rates, which the exponentials would bias towards the slowest instant).
The value is f(ybar) (``design.optimise``'s scalarisation), with its gradient in coded units;
the standard errors come from the delta method, the spread over the samples of
ybar + dy/dr (r_k - rbar) (ddof 1, / sqrt K). The same key gives the same snapshots (common
random numbers). The window functions are compiled once (static shapes;
``set_design`` swaps the design leaves; snapshots are arguments, so re-warming does not
recompile).

Shapes: N sphere slots, B seed clumps, S snapshots (leading axis of ``Snapshots``), K plans.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .. import bonds as bonds_mod
from .. import errors as errors_mod
from .. import mixture as mixture_mod
from .. import modules
from ..contact.base import safe_norm
from ..engine import State, System, rollout, run as engine_run
from ..errors import ConfigError, SimulationError
from ..pytree import pytree_dataclass, replace
from . import damage as damage_mod
from .geometry import Design, in_chute
from .separator import (SLICE, Separator, SeparatorConfig, device_params_of, device_state, is_flesh,
                        set_design, sieve_tolerance)

__all__ = ["Protocol", "WindowConfig", "Snapshots", "DeviceWindow", "design_from_coded", "survival",
           "surrogate_responses", "window_rates", "free_factor", "screen_band", "sliding_speed", "seed_hazard",
           "collect_snapshots", "common_neighbours", "scale_rates", "solve_scales", "hard_outcomes", "load_scales", "tracking",
           "ANCHOR_PATH", "rewarm_drift", "bottom_case", "make_window", "make_objective", "device_window",
           "gradient_statistics", "horizon_study", "relaxation", "relaxation_summary", "rsm_gradient_check", "remainder_difference", "log_rate_gradients", "tail_layer", "RATES", "RELAXATION_REFERENCES", "mean_responses", "delta_pseudo_values", "DEFAULT_MODE", "DEFAULT_BAND_WIDTH",
           "DEFAULT_BOND_SMOOTH", "RESPONSES"]

#: Response order of the window (the scalarisation's names).
RESPONSES = ("G1", "G2")
#: Gradient mode chosen by measurement on the production slice (module docstring: forward the cheaper).
DEFAULT_MODE = "forward"
#: m, width of the smooth screen band (a quarter of the hard sieve tolerance, 0.2 mm).
DEFAULT_BAND_WIDTH = 5e-5
#: Smooth bond-damage width in the window (``BondParams.smooth``).
DEFAULT_BOND_SMOOTH = 0.05
_CODED_LO = np.array([70.0, 1.0, 0.0])  # the design box, natural units (design.optimise.RANGES)
_CODED_HI = np.array([150.0, 5.0, 10.0])


# ---------------------------------------------------------------- configuration

@dataclasses.dataclass(frozen=True)
class Protocol:
    """The production protocol the rates are mapped over: run length T (s), uniform feed over
    [0, T_f] (T_f = 0: everything present from the start), seed and flesh mass of the feed (kg)."""

    machine_time: float
    feed_time: float
    seed_mass: float
    flesh_mass: float

    def check(self) -> "Protocol":
        for name in ("machine_time", "seed_mass", "flesh_mass"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"protocol.{name}: must be finite and > 0, got {v}")
        if not (math.isfinite(self.feed_time) and 0 <= self.feed_time <= self.machine_time):
            raise ConfigError(f"protocol.feed_time: must lie in [0, machine_time = {self.machine_time}] s, "
                              f"got {self.feed_time}")
        return self

    @classmethod
    def from_config(cls, config: SeparatorConfig, feed_mass: float | None = None) -> "Protocol":
        """The configuration's protocol: its machine time, feed time and feed split."""
        m = config.feed_mass if feed_mass is None else float(feed_mass)
        return cls(config.machine_time, config.feed_time, m * config.seed_fraction,
                   m * (1.0 - config.seed_fraction)).check()


def _default_segment(h: int) -> int:
    """The divisor of h nearest sqrt(h) (checkpoint memory ~ h / segment + segment)."""
    divs = [d for d in range(1, h + 1) if h % d == 0]
    return min(divs, key=lambda d: (abs(d - math.sqrt(h)), d))


@dataclasses.dataclass(frozen=True)
class WindowConfig:
    """Window length H (steps), checkpoint segment (None: the divisor of H nearest sqrt(H)),
    re-warming W steps and anchor ('latest' | 'base'), the screen band width (m), the bonds'
    smooth-damage width in the window (0: the hard rule), gradient mode ('forward' | 'reverse')."""

    horizon: int = 50
    segment: int | None = None
    rewarm_steps: int = 400
    anchor: str = "latest"
    band_width: float = DEFAULT_BAND_WIDTH
    bond_smooth: float = DEFAULT_BOND_SMOOTH
    mode: str = DEFAULT_MODE

    def check(self) -> "WindowConfig":
        if not (isinstance(self.horizon, (int, np.integer)) and self.horizon >= 1):
            raise ConfigError(f"horizon: must be a positive integer (time steps), got {self.horizon!r}")
        seg = self.checkpoint_segment
        if not (isinstance(seg, (int, np.integer)) and 1 <= seg <= self.horizon and self.horizon % seg == 0):
            raise ConfigError(f"segment: must be a positive divisor of horizon = {self.horizon}, got {seg!r}")
        if not (isinstance(self.rewarm_steps, (int, np.integer)) and self.rewarm_steps >= 0):
            raise ConfigError(f"rewarm_steps: must be an integer >= 0, got {self.rewarm_steps!r}")
        if self.anchor not in ("latest", "base"):
            raise ConfigError(f"anchor: must be 'latest' or 'base', got {self.anchor!r}")
        if not (math.isfinite(self.band_width) and self.band_width > 0):
            raise ConfigError(f"band_width: must be finite and > 0 m, got {self.band_width}")
        if not (math.isfinite(self.bond_smooth) and self.bond_smooth >= 0):
            raise ConfigError(f"bond_smooth: must be finite and >= 0, got {self.bond_smooth}")
        if self.mode not in ("forward", "reverse"):
            raise ConfigError(f"mode: must be 'forward' or 'reverse', got {self.mode!r}")
        return self

    @property
    def checkpoint_segment(self) -> int:
        return _default_segment(int(self.horizon)) if self.segment is None else self.segment


@pytree_dataclass
class Snapshots:
    """S operating states stacked on a leading axis, with the speed (r/min) each one's clock runs
    at (blade phase = omega(speed) x time) and the machine time (s) each has been run for."""

    states: State  # leaves (S, ...)
    speed: jnp.ndarray  # (S,)
    machine_time: jnp.ndarray  # (S,)

    @property
    def count(self) -> int:
        return int(self.speed.shape[0])

    def take(self, idx) -> "Snapshots":
        return jax.tree_util.tree_map(lambda a: a[idx], self)


# ---------------------------------------------------------------- smooth pieces

def design_from_coded(x) -> Design:
    """Design (r/min, mm, deg) of a coded x (3,): X = centre + x half-range over the design box
    A 70-150 r/min, B 1-5 mm, C 0-10 deg (``design.optimise.RANGES``)."""
    lo, hi = jnp.asarray(_CODED_LO, x.dtype), jnp.asarray(_CODED_HI, x.dtype)
    nat = 0.5 * (lo + hi) + x * 0.5 * (hi - lo)
    return Design(speed=nat[0], gap=nat[1], angle=nat[2])


def _phi1(z):
    """(1 - exp(-z)) / z with phi1(0) = 1, stable near 0 (series) and with finite gradients
    there (double where)."""
    small = jnp.abs(z) < 1e-4
    zs = jnp.where(small, 1.0, z)
    return jnp.where(small, 1.0 - 0.5 * z + z * z / 6.0, -jnp.expm1(-zs) / zs)


def survival(rate, protocol: Protocol):
    """S(r) = exp(-r (T - T_f)) phi1(r T_f): the surviving fraction of a uniform feed over
    [0, T_f] at a constant hazard rate r (1/s) by the end T of the run (module docstring)."""
    T, Tf = protocol.machine_time, protocol.feed_time
    return jnp.exp(-rate * (T - Tf)) * _phi1(rate * Tf)


def surrogate_responses(k, hazard_rate, seed_weight, protocol: Protocol):
    """(G1, G2) in % from the flesh sieving rate constant k (1/s, scalar), the seeds' hazard
    rates (B,) 1/s and their mass weights (B,) (0 for seeds not in the sample); module docstring.
    No seed in the sample gives G2 = 0."""
    ms, mf = protocol.seed_mass, protocol.flesh_mass
    left = mf * survival(k, protocol)
    g1 = 100.0 * left / (ms + left)
    w = seed_weight
    den = jnp.sum(w)
    p = 1.0 - survival(hazard_rate, protocol)
    g2 = 100.0 * jnp.sum(w * p) / jnp.where(den > 0, den, 1.0)
    return jnp.stack([g1, g2])


def screen_band(dp, p, width):
    """(N,) s_i = sigmoid((rho + r - (R_s - tol_i)) / width): smoothly 1 at the screen (within the
    hard sieve's tolerance tol_i, ``separator.sieve_tolerance``: for pulp the drainage depth D,
    the drain band), 0 away from it."""
    rho = safe_norm(p.pos[:, 1:])
    return jax.nn.sigmoid((rho + p.radius - (dp.screen_radius - sieve_tolerance(dp, p.material))) / width)


def sliding_speed(p):
    """(N,) |v - (v . e_rho) e_rho|: the speed along the screen (axial and circumferential)."""
    rho = safe_norm(p.pos[:, 1:])
    ok = rho > 0
    e = jnp.where(ok[:, None], p.pos[:, 1:] / jnp.where(ok, rho, 1.0)[:, None], 0.0)
    vr = jnp.sum(p.vel[:, 1:] * e, axis=1)
    vt = p.vel - jnp.concatenate([jnp.zeros_like(vr)[:, None], vr[:, None] * e], axis=1)
    return safe_norm(vt)


def free_factor(system: System, state: State):
    """(N,) f_i = prod over sphere i's live bonds of (1 - clip(2 h - 1, 0, 1)): 1 for a sphere
    without a live bond, 0 while one holds (h = 1), continuous through the breakage at h = 1/2.
    A bond is live while both its spheres are active. No bonds: all ones."""
    p = state.particles
    n = p.capacity
    bp = mixture_mod.bonds_params(system)
    if bp is None or bp.count == 0:
        return jnp.ones((n,), p.pos.dtype)
    bs = mixture_mod.bonds_state(system, state)
    real = (bp.i < n) & (bp.j < n)
    ic, jc = jnp.where(real, bp.i, 0), jnp.where(real, bp.j, 0)
    live = real & p.active[ic] & p.active[jc]
    hold = jnp.where(live, jnp.clip(2.0 * bs.health - 1.0, 0.0, 1.0), 0.0)
    width = state.exclude.shape[1]
    # one column per bond slot of each sphere (State.exclude's layout), then a product over columns
    tab = jnp.zeros((n + 1, max(width, 1)), p.pos.dtype)
    tab = tab.at[jnp.where(real, bp.i, n), bp.slot_i].set(hold, mode="drop")
    tab = tab.at[jnp.where(real, bp.j, n), bp.slot_j].set(hold, mode="drop")
    out = jnp.ones((n,), p.pos.dtype)
    for c in range(tab.shape[1]):
        out = out * (1.0 - tab[:n, c])
    return out


def seed_hazard(system: System, state: State):
    """(B,) H_b = sum over clump b's members of their Weibull hazards (``damage.sphere_hazard``:
    closed steel events and open ones at their peak so far). No clumps: shape (0,)."""
    cp = mixture_mod.clumps_params(system)
    p = state.particles
    if cp is None or cp.count == 0:
        return jnp.zeros((0,), p.pos.dtype)
    dp, ds = device_params_of(system), device_state(system, state)
    h = damage_mod.sphere_hazard(dp.damage, ds.damage, state.wall_hist.max_overlap, dp.steel_estar[p.material],
                                 p.radius)
    nb = cp.count
    seg = jnp.where(cp.body < nb, cp.body, nb)
    return jax.ops.segment_sum(h, seg, nb + 1)[:nb]


def _seed_weight(system: System, state: State):
    """(B,) mass of each seed clump active at this state (0 otherwise)."""
    cp = mixture_mod.clumps_params(system)
    p = state.particles
    if cp is None or cp.count == 0:
        return jnp.zeros((0,), p.pos.dtype)
    return jnp.where(mixture_mod.clumps_state(system, state).active, cp.mass, 0.0).astype(p.pos.dtype)


def _candidates(system: System, state: State):
    """(N,) bool: active flesh spheres that could pass as single spheres (not clump members,
    smaller than a hole, outside the inlet opening), and (N,) bool flesh inside."""
    dp = device_params_of(system)
    p = state.particles
    n = p.capacity
    cp = mixture_mod.clumps_params(system)
    member = (cp.body < cp.count) if (cp is not None and cp.count > 0) else jnp.zeros((n,), bool)
    flesh = p.active & is_flesh(dp, p.material) & ~member
    return flesh & (p.radius < dp.hole_radius) & ~in_chute(p.pos, dp.dims), flesh


def _flux_terms(system: System, state: State, band_width):
    """(sliding flux kg/s, weights m_i f_i of the candidates (N,), band s (N,), flesh mass inside)."""
    dp = device_params_of(system)
    dims = dp.dims
    p = state.particles
    cand, flesh = _candidates(system, state)
    wgt = jnp.where(cand, p.mass * free_factor(system, state), 0.0)
    s = screen_band(dp, p, band_width)
    cell = dims.circumferential_pitch * dims.row_pitch
    lam = dims.hole_diameter * sliding_speed(p) / cell
    return jnp.sum(wgt * s * lam), wgt, s, jnp.sum(jnp.where(flesh, p.mass, 0.0))


def window_system(system: System, design: Design, bond_smooth: float) -> System:
    """``system`` with the design set and, for bond_smooth > 0, the bonds' smooth damage."""
    system = set_design(system, design)
    bp = mixture_mod.bonds_params(system)
    if bp is not None and bond_smooth > 0:
        system = modules.with_params(system, bonds_mod.MODULE, replace(bp, smooth=float(bond_smooth)))
    return system


def reclock(state: State, speed_from, speed_to) -> State:
    """The clock rule (module docstring): t' = t A_from / A_to keeps the blade phase omega t."""
    return replace(state, time=state.time * (speed_from / speed_to))


def window_rates(system: System, step_fn, state: State, config: WindowConfig, checkpoint: bool = False) -> dict:
    """Run H = ``config.horizon`` steps of ``step_fn`` from ``state`` on ``system`` (design and
    window bonds already set: :func:`window_system`) and return the window's rates (module
    docstring): k (1/s), flux (kg/s), flesh_mass (kg, mean inside), hazard_rate (B,) 1/s,
    seed_weight (B,) kg, hard_rate (1/s: flesh mass the hard sieve took over the window per
    second and per kg inside, for comparison), error (the final state's error bits)."""
    H = int(config.horizon)
    dt = system.dt
    phi = device_params_of(system).dims.open_area
    _, _, s0, m0 = _flux_terms(system, state, config.band_width)
    hz0 = seed_hazard(system, state)
    juice0 = device_state(system, state).juice_m[1]
    zero = jnp.zeros((), state.particles.pos.dtype)

    def step(sys_, carry):
        st, s_prev, flux, mass = carry
        st = step_fn(sys_, st)
        slide, wgt, s, m_in = _flux_terms(sys_, st, config.band_width)
        arrive = phi * jnp.sum(wgt * jax.nn.relu(s - s_prev))
        return st, s, flux + slide * dt + arrive, mass + m_in

    (final, _, flux_mass, mass_sum), _ = rollout(system, (state, s0, zero, zero), H,
                                                 segment=config.checkpoint_segment, checkpoint=checkpoint,
                                                 step_fn=step)
    span = H * dt
    flux = flux_mass / span
    mbar = mass_sum / H
    k = flux / jnp.where(mbar > 0, mbar, 1.0)
    hz = seed_hazard(system, final)
    hard = (device_state(system, final).juice_m[1] - juice0) / span / jnp.where(m0 > 0, m0, 1.0)
    return {"k": k, "flux": flux, "flesh_mass": mbar, "hazard_rate": (hz - hz0) / span,
            "seed_weight": _seed_weight(system, state), "hard_rate": hard, "error": final.error}


def _one_window(system: System, step_fn, snap: Snapshots, x, config: WindowConfig, checkpoint: bool) -> dict:
    """The rates of one snapshot (unstacked) at coded x: :func:`window_rates` after the clock
    rule and :func:`window_system`, plus hbar, the seeds' mass-weighted mean hazard rate."""
    design = design_from_coded(x)
    sys_w = window_system(system, design, config.bond_smooth)
    state = reclock(snap.states, snap.speed, design.speed)
    r = window_rates(sys_w, step_fn, state, config, checkpoint)
    w = r["seed_weight"]
    r["hbar"] = (jnp.sum(w * r["hazard_rate"]) / jnp.where(jnp.sum(w) > 0, jnp.sum(w), 1.0) if w.shape[0]
                 else jnp.zeros_like(r["k"]))
    return r


def mean_responses(rates: dict, protocol: Protocol):
    """ybar (2,) = the model at the K-mean rates (k, and each seed's hazard rate and weight):
    the snapshots are instants of one run, so the protocol's rate is their time average."""
    return surrogate_responses(rates["k"].mean(0), rates["hazard_rate"].mean(0), rates["seed_weight"].mean(0),
                               protocol)


def delta_pseudo_values(rates: dict, protocol: Protocol):
    """(K, 2) ybar + dy/dr (r_k - rbar): each sample's first-order share of ybar (delta method),
    whose spread over the samples gives the standard errors of ybar."""
    keys = ("k", "hazard_rate", "seed_weight")
    mean = {q: rates[q].mean(0) for q in keys}
    g = lambda m: surrogate_responses(m["k"], m["hazard_rate"], m["seed_weight"], protocol)
    ybar = g(mean)

    def one(rk):
        return ybar + jax.jvp(g, (mean,), ({q: rk[q] - mean[q] for q in keys},))[1]

    return jax.vmap(one)({q: rates[q] for q in keys})


def scale_rates(rates: dict, scales) -> dict:
    """The anchored rates (module docstring, "Anchor"): k -> c_k k and every seed's hazard rate
    (and hbar) -> c_h h, scales = (c_k, c_h); the window's own values stay as k_window,
    hbar_window."""
    out = dict(rates)
    out["k_window"], out["hbar_window"] = rates["k"], rates["hbar"]
    out["k"] = scales[0] * rates["k"]
    out["hazard_rate"] = scales[1] * rates["hazard_rate"]
    out["hbar"] = scales[1] * rates["hbar"]
    return out


def _solve_log_scale(fn, target: float, what: str, lo: float = -12.0, hi: float = 12.0) -> float:
    """c = exp(u) with fn(c) = target, fn monotone in c: Brent's method on u in [lo, hi]
    (``scipy.optimize.brentq``); ConfigError when the target is outside fn's range there."""
    from scipy.optimize import brentq
    f = lambda u: fn(math.exp(u)) - target
    f_lo, f_hi = f(lo), f(hi)
    if not (np.isfinite(f_lo) and np.isfinite(f_hi)) or f_lo * f_hi > 0:
        raise ConfigError(f"anchor: no scale in [e^{lo:g}, e^{hi:g}] brings the surrogate {what} to {target:g} "
                          f"(it spans {f_lo + target:.4g} to {f_hi + target:.4g})")
    return math.exp(brentq(f, lo, hi, xtol=1e-14, rtol=1e-14))


def solve_scales(rates: dict, protocol: Protocol, targets) -> tuple[float, float]:
    """(c_k, c_h) with model(c_k kbar, c_h h) = targets (G1 %, G2 %), from the K-sample window
    rates (k (K,), hazard_rate (K, B), seed_weight (K, B)) at the anchoring design: the surrogate
    anchored to the hard outcomes there (module docstring, "Anchor"). G1 falls and G2 rises
    monotonically with its scale, so each is a 1-D root. ConfigError when a target is out of
    reach (e.g. no seed hazard at all in the windows: G2 is 0 at every scale)."""
    k = float(np.mean(np.asarray(rates["k"])))
    h = np.asarray(rates["hazard_rate"], float).mean(0)
    w = np.asarray(rates["seed_weight"], float).mean(0)
    t1, t2 = (float(v) for v in targets)
    for name, t in (("G1", t1), ("G2", t2)):
        if not (math.isfinite(t) and 0 < t < 100):
            raise ConfigError(f"anchor: target {name} must lie in (0, 100) %, got {t}")

    def g(ck, ch):
        return np.asarray(surrogate_responses(jnp.asarray(ck * k), jnp.asarray(ch * h), jnp.asarray(w), protocol))

    ck = _solve_log_scale(lambda c: float(g(c, 0.0)[0]), t1, "G1")
    ch = _solve_log_scale(lambda c: float(g(ck, c)[1]), t2, "G2")
    return ck, ch


# ---------------------------------------------------------------- snapshots

def _stack(states):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states)


def common_neighbours(system: System, states: list, headroom: float = 0.25, min_width: int = 0,
                      min_cell_capacity: int = 0) -> list:
    """The states with one neighbour-list layout (so they stack): a list allocated from the
    state with the widest list with ``headroom`` x its width extra (at least 8 slots; room for
    the window, which cannot reallocate), at least ``min_width`` wide and with a cell capacity of
    at least ``min_cell_capacity``, rebuilt for every state's positions
    (``NeighborList.update``) and the pair history moved onto it (``remap_history``)."""
    from ..engine import reallocate
    from ..neighbours import remap_history, search_positions
    widest = max(states, key=lambda s: s.nbrs.idx.shape[1])
    k = widest.nbrs.idx.shape[1]
    template = reallocate(system, widest, extra_capacity=max(8, int(headroom * k)), min_width=min_width).nbrs
    if template.cell_list_capacity is not None and template.cell_list_capacity < min_cell_capacity:
        template = template.set(cell_list_capacity=int(min_cell_capacity))
    out = []
    for s in states:
        p = s.particles
        nbrs = template.update(search_positions(p.pos, p.active, system.lo, system.park))
        if bool(nbrs.did_buffer_overflow):
            raise SimulationError("snapshots: a common neighbour list overflows; raise headroom")
        out.append(replace(s, nbrs=nbrs, pair_hist=remap_history(s.nbrs.idx, nbrs.idx, s.pair_hist)))
    return out


def collect_snapshots(sep: Separator, count: int, warmup: int, spacing: int, state: State | None = None) -> Snapshots:
    """Run ``sep`` forward ``warmup`` steps (rounded up to whole ``spacing`` segments), then save
    ``count`` states ``spacing`` steps apart (``engine.run`` with ``Separator.hooks``: retries on neighbour overflow,
    SimulationError on lost particles or a broken balance), on one neighbour-list layout with
    headroom (:func:`common_neighbours`)."""
    for name, v, lo in (("count", count, 1), ("warmup", warmup, 0), ("spacing", spacing, 1)):
        if not (isinstance(v, (int, np.integer)) and v >= lo):
            raise ConfigError(f"{name}: must be an integer >= {lo}, got {v!r}")
    dt = float(sep.system.dt)
    st = sep.state if state is None else state
    n_warm = int(math.ceil(warmup / spacing)) * spacing
    if n_warm:
        st, _ = engine_run(sep.system, st, n_warm, spacing, sep.hooks)
    snaps = []
    for _ in range(count):
        st, _ = engine_run(sep.system, st, spacing, spacing, sep.hooks)
        snaps.append(st)
    speed = float(device_params_of(sep.system).design.speed)
    dtype = sep.system.dt.dtype
    t = jnp.asarray([float(s.time) for s in snaps], dtype)
    return Snapshots(states=_stack(common_neighbours(sep.system, snaps)), speed=jnp.full((count,), speed, dtype),
                     machine_time=t)


# ---------------------------------------------------------------- the window objective

def _check_errors(err, what: str) -> None:
    """SimulationError naming ``what`` when a window or re-warming overflowed its neighbour list
    (it cannot reallocate inside the compiled function) or lost a particle. Non-finite values
    are left to the caller (the optimiser names the iteration and the window)."""
    err = np.atleast_1d(np.asarray(err))
    bad = [int(e) for e in err if int(e) & (errors_mod.NEIGHBOUR_OVERFLOW | errors_mod.ESCAPED)]
    if not bad:
        return
    hint = ("collect the snapshots with more neighbour-list headroom (common_neighbours)"
            if bad[0] & errors_mod.NEIGHBOUR_OVERFLOW else "a sphere left the device during the window")
    raise SimulationError(f"{what}: {errors_mod.describe(bad[0])} (error bits {bad}): {hint}")


class DeviceWindow:
    """The device window objective on one built case (module docstring).

    ``sep``: the case (its system and production step); ``snapshots``; ``protocol``;
    ``config``; ``plans`` K <= S; ``scalarisation`` (``design.optimise``; default Derringer
    desirability on the reference RSM's bounds, ``design.optimise.reference_goals``). ``value(x, key)``, ``value_and_grad(x, key)``,
    ``rewarm(x)``, ``sample_jacobians(x, key)`` (each sample's y (K, 2) and Jacobian) and
    ``objective()`` (the :class:`design.optimise.DesignObjective`). ``traces`` counts how often
    each jitted function was traced (1 each when nothing recompiles)."""

    def __init__(self, sep: Separator, snapshots: Snapshots, protocol: Protocol, config: WindowConfig = WindowConfig(),
                 plans: int = 3, scalarisation=None, name: str = "device", scales=(1.0, 1.0)):
        from design.optimise import desirability_scalarisation
        config.check()
        protocol.check()
        if not (isinstance(plans, (int, np.integer)) and 1 <= plans <= snapshots.count):
            raise ConfigError(f"plans: must be an integer in [1, {snapshots.count}] (the snapshots), got {plans!r}")
        self.sep, self.protocol, self.config, self.plans = sep, protocol, config, int(plans)
        self.snapshots = self.base = snapshots
        self.scalarisation = desirability_scalarisation() if scalarisation is None else scalarisation
        if tuple(self.scalarisation.names) != RESPONSES:
            raise ConfigError(f"scalarisation: responses must be {RESPONSES}, got {tuple(self.scalarisation.names)}")
        self.name = name
        self.setup_steps = 0        # steps simulated to collect the snapshots (make_window sets it)
        self.scales = self._scales(scales)
        self.moves = 0
        self.traces = {"window": 0, "rewarm": 0}
        self.relayouts: list = []   # re-warms re-run on a wider neighbour-list layout (rewarm)
        self.timings: dict = {}
        self._build()

    # -- jitted pieces (traced once each)
    def _build(self):
        system, step_fn, cfg, proto, K = self.sep.system, self.sep.step, self.config, self.protocol, self.plans
        f = self.scalarisation.value
        S = self.snapshots.count

        def samples(x, key, snaps, scales, checkpoint):
            self.traces["window"] += 1          # runs only while tracing
            idx = jax.random.permutation(key, S)[:K]
            r = lax.map(lambda s: _one_window(system, step_fn, s, x, cfg, checkpoint), snaps.take(idx))
            return scale_rates(r, scales)

        def stats(rates):
            """se(ybar_i) and se(f) from the delta-method pseudo-values (ddof 1)."""
            ybar = lax.stop_gradient(mean_responses(rates, proto))
            if K == 1:
                return jnp.full_like(ybar, jnp.nan), jnp.nan
            ys = lax.stop_gradient(delta_pseudo_values(rates, proto))
            dev = ys - ys.mean(axis=0)
            cov = dev.T @ dev / (K - 1)
            gy = jax.grad(f)(ybar)
            return jnp.sqrt(jnp.diagonal(cov) / K), jnp.sqrt(jnp.maximum(gy @ cov @ gy, 0.0) / K)

        def summary(rates):
            return {q: rates[q] for q in ("k", "hbar", "k_window", "hbar_window", "flux", "hard_rate", "error")}

        def finish(v, g, ybar, rates):
            rates = jax.tree_util.tree_map(lax.stop_gradient, rates)
            se_y, se_v = stats(rates)
            return v, g, ybar, se_y, se_v, self.scalarisation.desirability(ybar), summary(rates)

        def _v(x, key, snaps, scales):
            rates = samples(x, key, snaps, scales, False)
            ybar = mean_responses(rates, proto)
            return finish(f(ybar), jnp.zeros_like(x), ybar, rates)

        def _vg_forward(x, key, snaps, scales):
            def mean_y(x):
                rates = samples(x, key, snaps, scales, False)
                return mean_responses(rates, proto), rates
            J, rates = jax.jacfwd(mean_y, has_aux=True)(x)                  # (2, 3): 3 tangents
            ybar = mean_responses(rates, proto)
            v, gy = jax.value_and_grad(f)(ybar)
            return finish(v, gy @ J, ybar, rates)

        def _vg_reverse(x, key, snaps, scales):
            def total(x):
                rates = samples(x, key, snaps, scales, True)
                ybar = mean_responses(rates, proto)
                return f(ybar), (ybar, rates)
            (v, (ybar, rates)), g = jax.value_and_grad(total, has_aux=True)(x)
            return finish(v, g, ybar, rates)

        def _rates(x, key, snaps, scales):
            r = samples(x, key, snaps, scales, False)
            return {q: r[q] for q in ("k", "hazard_rate", "seed_weight", "error")}

        def _sample_jac(x, key, snaps, scales):
            def per_sample(x):
                r = samples(x, key, snaps, scales, False)
                ys = jax.vmap(lambda k, h, w: surrogate_responses(k, h, w, proto))(r["k"], r["hazard_rate"],
                                                                                  r["seed_weight"])
                out = jnp.concatenate([jnp.stack([r["k"], r["hbar"]], axis=1), ys], axis=1)   # (K, 4)
                return out, (out, r)
            J, (out, r) = jax.jacfwd(per_sample, has_aux=True)(x)           # (K, 4, 3)
            return out, J, summary(r)

        def _advance(x, snaps):
            self.traces["rewarm"] += 1
            design = design_from_coded(x)
            sys_d = set_design(system, design)
            W = int(cfg.rewarm_steps)

            def one(s):
                st = reclock(s.states, s.speed, design.speed)
                if W:
                    st = lax.scan(lambda c, _: (step_fn(sys_d, c), None), st, None, length=W)[0]
                return st

            states = lax.map(one, snaps)
            return Snapshots(states=states, speed=jnp.full_like(snaps.speed, design.speed),
                             machine_time=snaps.machine_time + W * system.dt)

        self._jit = {"value": jax.jit(_v), "forward": jax.jit(_vg_forward), "reverse": jax.jit(_vg_reverse),
                     "samples": jax.jit(_sample_jac), "rates": jax.jit(_rates), "rewarm": jax.jit(_advance)}
        self._compiled: dict = {}

    def _call(self, name: str, *args):
        """Run the jitted function ``name``, compiled ahead of time at its first call and kept
        (so its memory analysis is at hand, and a changed argument structure is an error, not
        a silent recompilation)."""
        exe = self._compiled.get(name)
        if exe is None:
            t0 = time.perf_counter()
            exe = self._compiled[name] = self._jit[name].lower(*args).compile()
            self.timings[f"compile_{name}_s"] = time.perf_counter() - t0
        return exe(*args)

    def _scales(self, scales):
        sc = np.asarray(scales, float)
        if sc.shape != (2,) or not np.all(np.isfinite(sc) & (sc > 0)):
            raise ConfigError(f"scales: need (c_k, c_h), both finite and > 0, got {scales!r}")
        return jnp.asarray(sc, dtype=self.sep.system.dt.dtype)

    def anchor(self, x, key, targets) -> dict:
        """Set the scales (c_k, c_h) so that the surrogate at coded x equals ``targets``
        (G1, G2 in %, the hard outcomes of full runs there; module docstring, "Anchor").
        Returns the scales and the window's unscaled responses. Nothing recompiles (the scales
        are an argument of the compiled functions)."""
        one = jnp.ones(2, self.sep.system.dt.dtype)
        r = self._call("rates", self._x(x), key, self.snapshots, one)
        _check_errors(r["error"], f"window {self.window_name!r}")
        raw = np.asarray(mean_responses(r, self.protocol))
        ck, ch = solve_scales(r, self.protocol, targets)
        self.scales = self._scales((ck, ch))
        return {"scales": [ck, ch], "targets": [float(t) for t in targets], "window_responses": raw.tolist(),
                "k_window": np.asarray(r["k"]).tolist()}

    def _x(self, x):
        return jnp.asarray(np.asarray(x, float), dtype=self.sep.system.dt.dtype)

    def memory(self, name: str) -> dict | None:
        """XLA's memory analysis (bytes) of the compiled function ``name`` (None before its first call)."""
        exe = self._compiled.get(name)
        if exe is None:
            return None
        m = exe.memory_analysis()
        keys = ("temp_size_in_bytes", "argument_size_in_bytes", "output_size_in_bytes", "generated_code_size_in_bytes")
        return {k: int(getattr(m, k)) for k in keys if hasattr(m, k)}

    # -- host side
    def _aux(self, ybar, se_y, se_v, D, info):
        ybar, se_y = np.asarray(ybar), np.asarray(se_y)
        K = self.plans
        _check_errors(info["error"], f"window {self.window_name!r}")
        return {"responses": {n: float(ybar[i]) for i, n in enumerate(RESPONSES)},
                "responses_se": {n: (float(se_y[i]) if K > 1 else None) for i, n in enumerate(RESPONSES)},
                "desirability": float(D), "value_se": float(se_v) if K > 1 else None,
                "forward_steps": K * int(self.config.horizon), "window": self.window_name,
                "rates": {q: np.asarray(info[q]).tolist()
                          for q in ("k", "hbar", "k_window", "hbar_window", "flux", "hard_rate")},
                "scales": np.asarray(self.scales).tolist()}

    @property
    def window_name(self) -> str:
        t = np.asarray(self.snapshots.machine_time)
        return (f"{self.name} H={self.config.horizon} K={self.plans}/{self.snapshots.count} move {self.moves} "
                f"t={t.min():.4f}-{t.max():.4f}s")

    def value(self, x, key):
        v, _, ybar, se_y, se_v, D, info = self._call("value", self._x(x), key, self.snapshots, self.scales)
        return v, self._aux(ybar, se_y, se_v, D, info)

    def value_and_grad(self, x, key, mode: str | None = None):
        mode = self.config.mode if mode is None else mode
        if mode not in ("forward", "reverse"):
            raise ConfigError(f"mode: must be 'forward' or 'reverse', got {mode!r}")
        v, g, ybar, se_y, se_v, D, info = self._call(mode, self._x(x), key, self.snapshots, self.scales)
        return v, g, self._aux(ybar, se_y, se_v, D, info)

    def sample_jacobians(self, x, key):
        """Per sample (forward mode), for the statistics of the gradient over snapshots:
        out (K, 4) = (k, hbar, G1_k, G2_k) with G_k the model at sample k's own rates, J (K, 4, 3)
        their derivatives in coded x, and the rate summary."""
        ys, J, info = self._call("samples", self._x(x), key, self.snapshots, self.scales)
        _check_errors(info["error"], f"window {self.window_name!r}")
        return ys, J, info

    def rewarm(self, x, max_retries: int = 3) -> dict:
        """Advance every snapshot W steps at coded x (the rule of the module docstring). A re-warm
        whose neighbour list overflows (the states moved further from the snapshots' layout than
        its headroom) is re-run from the same states on a wider layout (:meth:`relayout`), up to
        ``max_retries`` times; each is recorded in ``relayouts`` and recompiles the window."""
        for attempt in range(int(max_retries) + 1):
            src = self.base if self.config.anchor == "base" else self.snapshots
            new = self._call("rewarm", self._x(x), src)
            over = np.atleast_1d(np.asarray(new.states.error)) & errors_mod.NEIGHBOUR_OVERFLOW
            if not over.any() or attempt == max_retries:
                break
            self.relayout(8 * 2 ** attempt)
        _check_errors(new.states.error, f"rewarm of {self.window_name!r}")
        if not np.all(np.isfinite(np.asarray(new.states.particles.pos))):
            raise SimulationError(f"rewarm of {self.window_name!r}: non-finite positions")
        self.snapshots = new
        self.moves += 1
        return {"forward_steps": self.snapshots.count * int(self.config.rewarm_steps)}

    def relayout(self, extra: int) -> dict:
        """Lay the base and the current snapshots on one wider neighbour-list layout
        (:func:`common_neighbours`): ``extra`` more slots per row and a quarter more cell
        capacity (at least one), so a re-warm that overflowed can be re-run. The compiled
        functions are dropped (the shapes change). Returns the event, also appended to
        ``relayouts``."""
        system = self.sep.system
        groups = [self.base] if self.snapshots is self.base else [self.base, self.snapshots]
        states = [jax.tree_util.tree_map(lambda a, i=i: a[i], g.states) for g in groups for i in range(g.count)]
        nb = self.base.states.nbrs
        width, cap = int(nb.idx.shape[-1]), int(nb.cell_list_capacity or 0)
        laid = common_neighbours(system, states, min_width=width + int(extra),
                                 min_cell_capacity=max(cap + 1, -(-5 * cap // 4)) if cap else 0)
        S = self.base.count
        same = self.snapshots is self.base
        self.base = replace(self.base, states=_stack(laid[:S]))
        self.snapshots = self.base if same else replace(self.snapshots, states=_stack(laid[S:]))
        self._compiled.clear()
        new = self.base.states.nbrs
        event = {"move": self.moves, "width": [width, int(new.idx.shape[-1])],
                 "cell_capacity": [cap, int(new.cell_list_capacity or 0)]}
        self.relayouts.append(event)
        return event

    def measure(self, x, key, modes=("forward",), repeats: int = 1) -> dict:
        """Wall times (s, the fastest of ``repeats`` calls after compilation) of one value call
        and one value-and-gradient call per mode, their ratios (``<mode>_ratio``), the compile
        times and XLA's temporary memory (bytes). Stored in ``timings``."""
        x = self._x(x)
        out = {}

        def timed(name):
            jax.block_until_ready(self._call(name, x, key, self.snapshots, self.scales))       # compiles at the first call
            best = math.inf
            for _ in range(max(1, int(repeats))):
                t0 = time.perf_counter()
                jax.block_until_ready(self._call(name, x, key, self.snapshots, self.scales))
                best = min(best, time.perf_counter() - t0)
            out[f"compile_{name}_s"] = self.timings.get(f"compile_{name}_s")
            out[f"{name}_s"] = best
            out[f"{name}_temp_bytes"] = (self.memory(name) or {}).get("temp_size_in_bytes")

        timed("value")
        for m in modes:
            timed(m)
            out[f"{m}_ratio"] = out[f"{m}_s"] / out["value_s"]
        self.timings.update(out)
        return out

    def full_run_steps(self) -> int:
        """Time steps of one full production run of the protocol (the cost unit)."""
        return int(math.ceil(round(self.protocol.machine_time / float(self.sep.system.dt), 6)))

    def objective(self, grad_cost: float | None = None):
        """The :class:`design.optimise.DesignObjective` of this window; ``grad_cost`` defaults to
        the measured ratio (``measure``) of the configured mode, else 4 (3 tangents + primal)."""
        from design.optimise import DesignObjective
        gc = grad_cost if grad_cost is not None else self.timings.get(f"{self.config.mode}_ratio", 4.0)
        return DesignObjective(self.value_and_grad, self.value, self.rewarm, self.full_run_steps(), float(gc),
                               int(self.setup_steps))


# ---------------------------------------------------------------- studies

def _finite_or_none(v):
    v = float(v)
    return v if math.isfinite(v) else None


def gradient_statistics(window: DeviceWindow, x, key, fd_step: float | None = 1e-4) -> dict:
    """The gradient of one window length over its snapshots, as strict-JSON lists.

    Per snapshot (forward mode): q = (k, hbar, G1_k, G2_k) and dq/dx_coded (``sample_jacobians``);
    their mean and standard deviation over the snapshots (ddof 1), and the spread of the
    gradient relative to its mean, sd / |mean|. With ``fd_step``: the objective's AD gradient
    against central finite differences on the same window and snapshots (common random numbers;
    ``design.gradcheck``), rel_err per coordinate. Wall times of the calls."""
    from design.gradcheck import gradcheck
    t0 = time.perf_counter()
    q, J, info = window.sample_jacobians(x, key)
    t_jac = time.perf_counter() - t0
    q, J = np.asarray(q), np.asarray(J)
    names = ("k", "hbar", "G1", "G2")
    S = q.shape[0]
    mean, sd = J.mean(0), (J.std(0, ddof=1) if S > 1 else np.full(J.shape[1:], np.nan))
    out = {"horizon": int(window.config.horizon), "snapshots": S, "quantities": list(names),
           "values": q.tolist(), "jacobians": J.tolist(),
           "mean": mean.tolist(), "sd": [[_finite_or_none(v) for v in row] for row in sd],
           "relative_sd": [[_finite_or_none(sd[i, j] / abs(mean[i, j])) if mean[i, j] != 0 else None
                            for j in range(J.shape[2])] for i in range(J.shape[1])],
           "hard_rate": np.asarray(info["hard_rate"]).tolist(), "sample_jacobians_s": t_jac}
    if fd_step:
        t0 = time.perf_counter()
        gc = gradcheck(window.objective(grad_cost=1.0), x, key, step=fd_step)
        out["gradcheck"] = {"ad": gc.ad.tolist(), "fd": gc.fd.tolist(), "rel_err": gc.rel_err.tolist(),
                            "objective": gc.objective, "step": gc.step, "ok": gc.ok, "wall_s": time.perf_counter() - t0}
    return out


def horizon_study(sep: Separator, snapshots: Snapshots, protocol: Protocol, horizons, x, key, *,
                  config: WindowConfig = WindowConfig(), scalarisation=None, fd_step: float | None = 1e-4,
                  cost_horizon: int | None = None, repeats: int = 1) -> dict:
    """:func:`gradient_statistics` for each window length in ``horizons`` from the same
    snapshots (one :class:`DeviceWindow` each, all snapshots as samples), and at
    ``cost_horizon`` the costs of both gradient modes (``DeviceWindow.measure``: value,
    forward and reverse wall times, their ratios, compile times, XLA temporaries)."""
    from design.optimise import weighted_sum_scalarisation
    scal = weighted_sum_scalarisation() if scalarisation is None else scalarisation
    rows, cost = [], None
    for H in horizons:
        cfg = dataclasses.replace(config, horizon=int(H), segment=None)
        win = DeviceWindow(sep, snapshots, protocol, cfg, plans=snapshots.count, scalarisation=scal,
                           name=f"study H={H}")
        rows.append(gradient_statistics(win, x, key, fd_step))
        if cost_horizon is not None and int(H) == int(cost_horizon):
            cost = {"horizon": int(H), "samples": snapshots.count, **win.measure(x, key, ("forward", "reverse"), repeats),
                    "memory": {m: win.memory(m) for m in ("value", "forward", "reverse")}}
    return {"horizons": [int(h) for h in horizons], "rows": rows, "cost": cost,
            "snapshot_time_s": np.asarray(snapshots.machine_time).tolist(), "dt_s": float(sep.system.dt)}


def _natural(xc) -> list:
    """The natural design (r/min, mm, deg) of a coded x (3,), on the host (``design_from_coded``'s map)."""
    return (0.5 * (_CODED_LO + _CODED_HI) + np.asarray(xc, float) * 0.5 * (_CODED_HI - _CODED_LO)).tolist()


def rewarm_drift(win: DeviceWindow, x, key, moves: int) -> dict:
    """The optimiser's re-warming at a fixed design (issue 12, section 4: design moves re-warm the
    snapshots). At coded ``x``, the anchored surrogate after m = 0 .. ``moves`` re-warms
    (``DeviceWindow.rewarm(x)``; with ``anchor="latest"`` each advances every snapshot's machine
    time by W dt, W = ``rewarm_steps``): per m the objective f = 1 - D, G1, G2 (the K-mean model,
    same key: the same snapshots) and the snapshots' mean machine time. ``slope``: the
    least-squares change of f, G1 and G2 per move with its se (ddof 2; None under 3 rows). A
    design's effect on f along an optimiser's path is read against this drift, which the path
    carries whatever the design does. Leaves ``win`` re-warmed ``moves`` times."""
    if not (isinstance(moves, (int, np.integer)) and moves >= 1):
        raise ConfigError(f"moves: must be a positive integer, got {moves!r}")
    rows = []
    for m in range(int(moves) + 1):
        if m:
            win.rewarm(x)
        v, aux = win.value(x, key)
        rows.append({"move": m, "machine_time_s": float(np.mean(np.asarray(win.snapshots.machine_time))),
                     "objective": float(v), "G1": aux["responses"]["G1"], "G2": aux["responses"]["G2"],
                     "desirability": aux["desirability"]})
    mv = np.array([r["move"] for r in rows], float)
    slope = {}
    for q in ("objective", "G1", "G2"):
        y = np.array([r[q] for r in rows], float)
        b, a = np.polyfit(mv, y, 1)
        res = y - (a + b * mv)
        se = (float(np.sqrt(res @ res / (len(y) - 2) / np.sum((mv - mv.mean()) ** 2))) if len(y) > 2 else None)
        slope[q] = {"per_move": float(b), "se": se}
    xc = np.asarray(x, float)
    return {"design": _natural(xc),
            "x_coded": xc.tolist(), "moves": int(moves), "rewarm_steps": int(win.config.rewarm_steps),
            "anchor": win.config.anchor, "dt_s": float(win.sep.system.dt), "rows": rows, "slope": slope}


#: The window rates whose logs ``relaxation`` differences besides G1, G2: the flesh sieving rate
#: constant k and the seeds' mean hazard rate hbar (both anchored, 1/s).
RATES = ("k", "hbar")


def relaxation(win: DeviceWindow, x, key, moves: int, steps=None, factors=None) -> dict:
    """How long the bed takes to carry a design change into the window's rates: central
    differences of the anchored surrogate across states re-warmed at x +- step (one factor at a
    time), against the re-warming time.

    For each factor i (``factors``: indices into (A, B, C), default all) and each side s = +1, -1,
    the snapshots are reset to the ones first collected (``win.base``) and re-warmed ``moves``
    times at x + s step_i e_i (``DeviceWindow.rewarm``, which needs ``anchor="latest"`` so the
    re-warms chain: after m of them each state has m W steps of the moved design behind it,
    W = ``rewarm_steps``); after each m = 0 .. moves the surrogate (G1, G2, the K-mean model, same
    key) is evaluated there. Per m,
        fd_m = (y(x + step e_i; m) - y(x - step e_i; m)) / (2 step)      per coded unit,
    with se from the two sides' delta-method se (independent once the chains decorrelate; an
    overestimate at small m, where they share the snapshots); likewise the logs of the K-mean
    rates k and hbar (``RATES``; se from the samples' spread), which the protocol model maps to G1
    and G2 but which do not saturate where G1 does (the bed's flesh sieving fast enough that the
    model's G1 is near 0). m = 0 is the window's direct
    effect on the same states (what the AD gradient measures); as m grows the states carry the
    design's effect on the bed, which full runs see and the window's gradient does not (module
    docstring). ``steps``: natural units (default ``SIGN_STEPS``, the full-run sign check's
    10 r/min, 0.5 mm, 2 deg). Leaves ``win.snapshots`` at the base snapshots."""
    from design.optimise import RANGES
    if not (isinstance(moves, (int, np.integer)) and moves >= 1):
        raise ConfigError(f"moves: must be a positive integer, got {moves!r}")
    if win.config.anchor != "latest":
        raise ConfigError(f"anchor: relaxation chains re-warms and needs 'latest', got {win.config.anchor!r}")
    steps = SIGN_STEPS if steps is None else tuple(float(s) for s in steps)
    half = np.array([(hi - lo) / 2 for lo, hi in RANGES.values()])
    if len(steps) != 3 or not all(math.isfinite(s) and s > 0 for s in steps):
        raise ConfigError(f"steps: need three finite steps > 0 (r/min, mm, deg), got {steps!r}")
    factors = tuple(range(3)) if factors is None else tuple(int(i) for i in factors)
    if not factors or any(i not in (0, 1, 2) for i in factors):
        raise ConfigError(f"factors: indices into (A, B, C) = 0, 1, 2, got {factors!r}")
    x0 = np.asarray(x, float)
    out = {"design": _natural(x0),
           "x_coded": x0.tolist(), "moves": int(moves), "rewarm_steps": int(win.config.rewarm_steps),
           "dt_s": float(win.sep.system.dt), "plans": win.plans, "horizon": int(win.config.horizon),
           "scales": np.asarray(win.scales).tolist(), "steps": list(steps), "factors": {}}
    names = tuple(RANGES)
    for i in factors:
        h = steps[i] / half[i]
        sides = {}
        for s in (1, -1):
            xs = x0.copy()
            xs[i] += s * h
            win.snapshots = win.base
            rows = []
            for m in range(int(moves) + 1):
                if m:
                    win.rewarm(xs)
                _, aux = win.value(xs, key)
                row = {"move": m, "rewarm_s": m * int(win.config.rewarm_steps) * float(win.sep.system.dt),
                       "machine_time_s": float(np.mean(np.asarray(win.snapshots.machine_time))),
                       **{q: aux["responses"][q] for q in RESPONSES},
                       **{f"{q}_se": aux["responses_se"][q] for q in RESPONSES}}
                for q in RATES:
                    # the rate's log, which does not saturate where the protocol model's G1 does
                    v = np.asarray(aux["rates"][q], float)
                    ok = v.size > 0 and np.all(v > 0)
                    row[f"ln_{q}"] = float(np.log(v.mean())) if ok else None
                    row[f"ln_{q}_se"] = (float(v.std(ddof=1) / math.sqrt(v.size) / v.mean())
                                         if ok and v.size > 1 else None)
                rows.append(row)
            sides["plus" if s > 0 else "minus"] = rows
        fd = []
        for rp, rm in zip(sides["plus"], sides["minus"]):
            row = {"move": rp["move"], "rewarm_s": rp["rewarm_s"]}
            for q in RESPONSES + tuple(f"ln_{r}" for r in RATES):
                if rp[q] is None or rm[q] is None:
                    row[q] = row[f"{q}_se"] = None
                    continue
                row[q] = (rp[q] - rm[q]) / (2 * h)
                sp, sm = rp[f"{q}_se"], rm[f"{q}_se"]
                row[f"{q}_se"] = None if sp is None or sm is None else math.hypot(sp, sm) / (2 * h)
            fd.append(row)
        out["factors"][names[i]] = {"step_coded": h, **sides, "fd": fd}
    win.snapshots = win.base
    out["relayouts"] = list(win.relayouts)
    return out


#: What ``relaxation_summary`` judges each differenced quantity against: the full-run outcome and
#: the sign the physics gives the pair (a faster sieving rate k lowers G1; a higher hazard raises G2).
RELAXATION_REFERENCES = {"G1": ("G1", 1), "G2": ("G2", 1), "ln_k": ("G1", -1), "ln_hbar": ("G2", 1)}


def relaxation_summary(records, sign=None) -> dict:
    """The :func:`relaxation` records of several warm-ups (mixture plans) at one design, moves and
    re-warm length combined: per factor, response and m, the mean fd over the records that have
    the factor (``seeds_by_factor``) with se = sd / sqrt(records) (ddof 1; with one record the
    delta-method se of that record), and, where
    ``sign`` (:func:`sign_agreement`'s output at that design) is given, the verdict of each m's
    fd against the full-run FD (``sign_verdict``, names ("re-warmed window", "full runs"); G2
    against G2_expected where the full runs record it, the like-for-like quantity; ln k against
    minus G1's and ln hbar against G2's, ``RELAXATION_REFERENCES``). A quantity some record lacks
    is left out."""
    records = [records] if isinstance(records, Mapping) else list(records)
    if not records:
        raise ConfigError("records: need at least one relaxation record")
    r0 = records[0]
    for r in records[1:]:
        if (not np.allclose(r["design"], r0["design"]) or r["moves"] != r0["moves"]
                or r["rewarm_steps"] != r0["rewarm_steps"]):
            raise ConfigError("records: need one design, moves and rewarm_steps, got "
                              f"{[(r['design'], r['moves'], r['rewarm_steps']) for r in records]}")
    out = {"design": r0["design"], "records": len(records), "seeds": [r.get("seed") for r in records],
           "rewarm_steps": r0["rewarm_steps"], "dt_s": r0["dt_s"], "moves": r0["moves"], "factors": {},
           "seeds_by_factor": {}}
    names = list(dict.fromkeys(f for r in records for f in r["factors"]))
    for f in names:
        have = [r for r in records if f in r["factors"]]        # a campaign adds warm-ups factor by factor
        out["seeds_by_factor"][f] = [r.get("seed") for r in have]
        rows = []
        for m in range(r0["moves"] + 1):
            row = {"move": m, "rewarm_s": have[0]["factors"][f]["fd"][m]["rewarm_s"]}
            for q, (target, sgn) in RELAXATION_REFERENCES.items():
                got = [r["factors"][f]["fd"][m].get(q) for r in have]
                if any(v is None for v in got):
                    continue                    # not recorded by every warm-up (an earlier record)
                v = np.array(got, float)
                if len(v) > 1:
                    se = float(v.std(ddof=1) / math.sqrt(len(v)))
                else:
                    se = have[0]["factors"][f]["fd"][m][f"{q}_se"]
                row[q], row[f"{q}_se"] = float(v.mean()), se
                if sign is not None and f in sign.get("factors", {}):
                    ref = "G2_expected" if target == "G2" and "G2_expected" in sign["factors"][f] else target
                    cell = sign["factors"][f].get(ref)
                    if cell is not None and cell.get("fd") is not None:
                        row[f"{q}_verdict"] = sign_verdict(sgn * row[q], se, cell["fd"], cell["fd_se"],
                                                           ("re-warmed window", "full runs"))
                        row[f"{q}_reference"] = ref if sgn > 0 else f"-{ref}"
            rows.append(row)
        out["factors"][f] = rows
    return out


# ---------------------------------------------------------------- anchor data

#: The committed anchor (``experiments/window_production.py`` writes it): {"scales": [c_k, c_h], ...}.
ANCHOR_PATH = Path(__file__).resolve().parents[2] / "experiments" / "results" / "window" / "anchor.json"
#: The committed device report (hard G1, G2 of every run at the calibrated model, ``rsm.table``).
REPORT_DATA_PATH = Path(__file__).resolve().parents[2] / "experiments" / "results" / "device" / "report_data.json"


#: Sections of report_data.json with an RSM surface (``hard_outcomes(surface=...)``).
SURFACES = ("rsm", "drain_model", "scratch_measures")


def hard_outcomes(design, path: str | Path | None = None, atol: float = 1e-6, surface: str | None = None) -> dict:
    """The hard G1 (product basis) and G2 (the adopted scratch rule at its calibrated scale) of
    jaxdem's full 1 s runs of the adopted model at ``design`` (A, B, C; each within ``atol`` in
    natural units) from the committed report: the reference surface's table (Table 8's settings;
    ``report.reference_rsm``, the surface of ``rsm_optimum.json``) and its checks (runs elsewhere,
    those with both outcomes): per plan, mean and sd (ddof 1; None with one plan). ``surface``:
    another section's surface ("rsm": the fixed drain depth; "drain_model"; "scratch_measures"),
    for the studies made with an earlier model. ConfigError naming ``design`` when there is no run
    there, naming ``surface`` when that section has no surface. ``G2_expected`` likewise (the
    scratch rule's expected G2 given each run's loads, without the Bernoulli draw's noise) where
    every run at ``design`` records it."""
    from .report import reference_rsm
    p = REPORT_DATA_PATH if path is None else Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"hard outcomes: cannot read {p}: {exc}") from None
    if surface is not None and surface not in SURFACES:
        raise ConfigError(f"surface: must be one of {', '.join(SURFACES)}, got {surface!r}")
    if surface not in (None, "rsm") and not (data.get(surface) or {}).get("rsm"):
        raise ConfigError(f"surface: {p} has no {surface} surface")
    try:
        rsm = reference_rsm(data, surface)
        table = rsm["table"] + [r for r in rsm.get("checks", []) if r.get("G1") is not None
                                and r.get("G2") is not None]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"hard outcomes: cannot read rsm.table from {p}: {exc}") from None
    want = [float(v) for v in design]
    rows = [r for r in table if np.allclose(r["design"], want, rtol=0, atol=atol)]
    if not rows:
        raise ConfigError(f"design: no full run at {want} in {p}")
    out = {"design": want, "plans": [int(r["plan"]) for r in rows], "n": len(rows)}
    # G2_expected (the rule's expected G2, no draw noise) where every run there records it
    qs = ("G1", "G2") + (("G2_expected",) if all(r.get("G2_expected") is not None for r in rows) else ())
    for q in qs:
        v = np.array([float(r[q]) for r in rows])
        out[q] = v.tolist()
        out[f"{q}_mean"] = float(v.mean())
        out[f"{q}_sd"] = float(v.std(ddof=1)) if len(v) > 1 else None
    return out


def load_scales(path: str | Path | None = None) -> tuple[tuple[float, float], str]:
    """((c_k, c_h), source): the committed anchor's scales, or (1, 1) with the reason when the
    default file is missing. An explicit path that is missing or malformed raises ConfigError
    naming ``anchor``."""
    explicit = path is not None
    p = ANCHOR_PATH if path is None else Path(path)
    if not p.exists() and not explicit:
        return (1.0, 1.0), f"no anchor ({p.name} is missing): the window's own level"
    try:
        sc = [float(v) for v in json.loads(p.read_text())["scales"]]
        if len(sc) != 2 or not all(math.isfinite(v) and v > 0 for v in sc):
            raise ValueError(f"need two finite positive scales, got {sc}")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"anchor: cannot read scales [c_k, c_h] from {p}: {exc}") from None
    return (sc[0], sc[1]), str(p.name)


def tracking(results, centre=(110.0, 3.0, 5.0)) -> dict:
    """Issue 12 section 2: does the anchored surrogate's change with the design track the hard
    G1, G2 of full runs? ``results``: the ``experiments.window_production`` records (one per
    design, each with its own warm-up at that design, and ``hard`` the full runs there). Per
    point: surrogate G1, G2 (with the delta-method se over the snapshots) and hard G1, G2 (plan
    mean, n). Main effects (``report.EFFECTS``, the +-1 contrasts over the points that have
    them, centre excluded), for the surrogate with se from the points' se, for the hard outcomes
    with se from the centre plans' sd (the per-run scatter, as the device report does). A pair of
    effects is compared only where both exceed 2 se: "same sign" or "opposite"; else
    "unresolved" (naming which side)."""
    from design.doe import natural_to_coded
    from design.optimise import RANGES
    from .report import EFFECTS, _effect
    pts = []
    for r in results:
        if r.get("hard") is None:
            continue
        sur = r["surrogate"]
        pts.append({"design": r["design"], "coded": natural_to_coded(r["design"], list(RANGES.values())).tolist(),
                    "surrogate_G1": sur["responses"]["G1"], "surrogate_G2": sur["responses"]["G2"],
                    "surrogate_G1_se": sur["responses_se"]["G1"], "surrogate_G2_se": sur["responses_se"]["G2"],
                    "hard_G1": r["hard"]["G1_mean"], "hard_G2": r["hard"]["G2_mean"], "n": r["hard"]["n"],
                    "hard_G1_sd": r["hard"]["G1_sd"], "hard_G2_sd": r["hard"]["G2_sd"],
                    "plans": r["hard"]["plans"], "scales": r["scales"]})
    c = next((p for p in pts if np.allclose(p["design"], centre)), None)
    sd = {q: None if c is None else c[f"hard_{q}_sd"] for q in ("G1", "G2")}
    edge = [p for p in pts if c is None or p is not c]
    effects = {}
    for q in ("G1", "G2"):
        for name, contrast in EFFECTS.items():
            hard = _effect([{**p, "v": p[f"hard_{q}"], "n": p["n"]} for p in edge], "v", contrast)
            hi = [p for p in edge if contrast(p["coded"]) > 0]
            lo = [p for p in edge if contrast(p["coded"]) < 0]
            if hard is None or not hi or not lo:
                continue
            e_s = np.mean([p[f"surrogate_{q}"] for p in hi]) - np.mean([p[f"surrogate_{q}"] for p in lo])
            ses = [p[f"surrogate_{q}_se"] for p in hi + lo]
            se_s = (None if any(v is None for v in ses) else float(np.sqrt(
                sum(p[f"surrogate_{q}_se"] ** 2 for p in hi) / len(hi) ** 2
                + sum(p[f"surrogate_{q}_se"] ** 2 for p in lo) / len(lo) ** 2)))
            e_h, f_h = hard
            se_h = None if sd[q] is None else sd[q] * f_h
            effects[f"{q}_{name}"] = {"surrogate": float(e_s), "surrogate_se": se_s, "hard": float(e_h),
                                      "hard_se": se_h, "pairs": [len(hi), len(lo)],
                                      "verdict": sign_verdict(e_s, se_s, e_h, se_h)}
    return {"points": pts, "hard_sd_centre": sd, "effects": effects}


def sign_verdict(a, se_a, b, se_b, names=("surrogate", "full runs")) -> str:
    """Compare the signs of two estimates only where both exceed twice their se: "same sign" or
    "opposite"; else "unresolved (...)" naming the side(s) inside their scatter (a missing se
    counts as unresolved)."""
    res = [se is not None and abs(v) > 2 * se for v, se in ((a, se_a), (b, se_b))]
    if all(res):
        return "same sign" if np.sign(a) == np.sign(b) else "opposite"
    return "unresolved (" + " and ".join(w for w, ok in zip(names, res) if not ok) + ")"


def late_sieving_rate(run: Mapping, t0: float) -> float | None:
    """The full run's own sieving rate constant after ``t0`` (1/s), the quantity the window's k
    estimates: k_late = ln(M(t0) / M(T)) / (T - t0), M(t) = flesh fed by t - flesh sieved by t
    (kg, the product basis' remainder), from ``run["series"]`` (``fed_kg`` times the run's final
    flesh share, ``juice_flesh_kg``). None where t0 is before the feed is 99.9 % in or at the
    run's end, or where nothing is left to sieve."""
    t, m, i_fed = _remainder(run)
    i = int(np.searchsorted(t, t0))
    if i >= len(t) - 1 or i < i_fed:
        return None
    m0, m1 = m[i], m[-1]
    if not (m0 > 0 and m1 > 0):
        return None
    return float(np.log(m0 / m1) / (t[-1] - t[i]))


def _remainder(run: Mapping):
    """(t (T,), M (T,)) of a full run: M(t) = flesh fed by t - flesh sieved by t (kg), from
    ``run["series"]`` (``late_sieving_rate``'s M), and the first index with the feed 99.9 % in."""
    t = np.asarray(run["series"]["time"], float)
    fed = np.asarray(run["series"]["fed_kg"], float)
    juice = np.asarray(run["series"]["juice_flesh_kg"], float)
    fk = run["fed_kg"]
    share = fk["flesh"] / (fk["seed"] + fk["flesh"])
    return t, fed * share - juice, int(np.argmax(fed >= 0.999 * fed[-1]))


def remainder_difference(runs, plus, minus, times=None) -> dict:
    """When a design step acts on G1 over a full run: the flesh fed and not yet sieved, M(t)
    (``_remainder``, grams), at ``plus`` minus at ``minus``, paired by mixture plan (common random
    numbers: the same feed), at each of ``times`` (s; default every 50 ms from the end of the feed
    and the runs' common end, M interpolated in the 5 ms series). G1 is M(T) over the product, so the
    difference at T carries the step's effect on G1; earlier times show whether the step's effect
    on the bulk's sieving (what a window's rate sees) has the same sign.

    ``runs``: full-run records (``design``: speed_rpm, gap_mm, angle_deg, plan; ``series``), the
    designs matched to 1e-6. Returns {"plus", "minus", "plans": [common plans], "rows": [{"t",
    "mean", "se" (sd / sqrt(plans), ddof 1), "positive" (plans with a positive difference)}],
    "final_sign", "settled_s"}: ``settled_s`` the earliest row time from which every later row's
    mean has the final row's sign beyond 2 se (None where the final row is inside its scatter).
    ConfigError with fewer than 3 common plans."""
    from .report import design_of
    at = lambda d: {int(r["design"]["plan"]): r for r in runs if np.allclose(design_of(r), d, atol=1e-6)}
    hp, hm = at(plus), at(minus)
    common = sorted(set(hp) & set(hm))
    if len(common) < 3:
        raise ConfigError(f"runs: need >= 3 common plans at {list(plus)} and {list(minus)}, got {common}")
    series = [(_remainder(hp[p]), _remainder(hm[p])) for p in common]
    if times is None:
        t_in = max(max(a[0][a[2]], b[0][b[2]]) for a, b in series)
        t_end = min(min(a[0][-1], b[0][-1]) for a, b in series)
        times = np.arange(np.ceil(t_in / 0.05) * 0.05, t_end + 1e-9, 0.05)
        if times[-1] < t_end - 1e-6:
            times = np.append(times, t_end)           # the runs' (common) end: G1's own time
    times = np.asarray(times, float)
    D = np.array([1e3 * (np.interp(times, a[0], a[1]) - np.interp(times, b[0], b[1])) for a, b in series])
    mean, se = D.mean(0), D.std(0, ddof=1) / math.sqrt(len(common))
    rows = [{"t": float(t), "mean": float(m), "se": float(e), "positive": int((D[:, i] > 0).sum())}
            for i, (t, m, e) in enumerate(zip(times, mean, se))]
    sign = float(np.sign(mean[-1])) if abs(mean[-1]) > 2 * se[-1] else 0.0
    settled = None
    if sign:
        ok = (np.sign(mean) == sign) & (np.abs(mean) > 2 * se)
        i = len(ok)
        while i > 0 and ok[i - 1]:
            i -= 1
        settled = float(times[i])
    return {"plus": [float(v) for v in plus], "minus": [float(v) for v in minus], "plans": common, "rows": rows,
            "final_sign": sign, "settled_s": settled}


#: window lengths (s) of ``window_length_check``: from the full runs' series spacing (5 ms) up
WINDOW_LENGTHS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.2)


def window_length_check(runs, lengths=WINDOW_LENGTHS, t0: float = 0.45, counts=(1, 3, 12, 48), draws: int = 200,
                        seed: int = 0) -> dict:
    """How long a sieving-rate window must be for its rate to order the designs' hard G1 (issue 12
    section 2), from the full runs alone (no surrogate, no gradient).

    Every window [t, t + L] of the run's series after ``t0`` and after the feed is 99.9 % in gives
    k = ln(M(t) / M(t + L)) / L (M as in ``late_sieving_rate``). Per length L: Spearman's rank
    correlation over the designs of the mean hard G1 (key ``G1``, mean over plans) with (a) the
    mean k over all windows and plans ("many windows"), and (b) one window per design, all at
    the same start t: the median and the 10th-90th percentile over the start times; beside them
    the within-run coefficient of variation of single-window k (sd / mean over windows, mean
    over runs) and the share of windows with k below a tenth of the run's mean (sieving comes in
    bursts); and (c) for n in ``counts``, n windows per design at start times drawn at random
    (uniform over that design's windows, ``draws`` draws, numpy seed ``seed``): the median and
    10th-90th percentile of rho over the draws. Tracking is rho near -1. ``runs``: full-run records of one model
    (``report._at_model``); designs are grouped by ``report.design_of``."""
    from scipy.stats import spearmanr
    from .report import design_of
    by = {}
    for r in runs:
        if r.get("series") and r.get("G1") is not None:
            by.setdefault(tuple(design_of(r)), []).append(r)
    designs = sorted(by)
    g1 = [float(np.mean([r["G1"] for r in by[d]])) for d in designs]
    rows = []
    for L in lengths:
        per_design, cvs, low, singles = [], [], [], []
        for d in designs:
            ks_d, starts_d = [], []
            for r in by[d]:
                t, m, i_fed = _remainder(r)
                dt = float(np.median(np.diff(t)))
                w = max(1, int(round(L / dt)))
                i0 = max(i_fed, int(np.searchsorted(t, t0)))
                idx = np.arange(i0, len(t) - w)
                ok = (m[idx] > 0) & (m[idx + w] > 0)
                idx = idx[ok]
                k = np.log(m[idx] / m[idx + w]) / (t[idx + w] - t[idx])
                if k.size > 1 and k.mean() > 0:
                    cvs.append(float(k.std(ddof=1) / k.mean()))
                    low.append(float(np.mean(k < 0.1 * k.mean())))
                ks_d.append(k)
                starts_d.append(np.round(t[idx], 6))
            per_design.append(float(np.mean(np.concatenate(ks_d))) if any(k.size for k in ks_d) else None)
            # one window per design at each start time: the plans' mean k there
            singles.append({s: float(np.mean([k[np.flatnonzero(st == s)[0]] for k, st in zip(ks_d, starts_d)
                                               if np.any(st == s)]))
                            for s in set(np.concatenate(starts_d).tolist())} if starts_d else {})
        common = sorted(set.intersection(*[set(x) for x in singles])) if singles and all(singles) else []
        rhos = [spearmanr([x[s] for x in singles], g1).statistic for s in common]
        rhos = [v for v in rhos if np.isfinite(v)]
        ok = [i for i, v in enumerate(per_design) if v is not None]
        rho_many = (_finite_or_none(spearmanr([per_design[i] for i in ok], [g1[i] for i in ok]).statistic)
                    if len(ok) >= 3 else None)
        rng = np.random.default_rng(seed)
        pools = [np.asarray(list(x.values()), float) for x in singles]  # per design: k at each start
        spread = {}
        if all(p.size for p in pools):
            for n in counts:
                rr = [spearmanr([rng.choice(p, size=n).mean() for p in pools], g1).statistic for _ in range(draws)]
                rr = [v for v in rr if np.isfinite(v)]
                spread[str(n)] = ({"median": float(np.median(rr)), "p10": float(np.percentile(rr, 10)),
                                   "p90": float(np.percentile(rr, 90))} if rr else None)
        rows.append({"length_s": L, "rho_many_windows": rho_many, "rho_n_windows": spread,
                     "rho_one_window_median": float(np.median(rhos)) if rhos else None,
                     "rho_one_window_p10": float(np.percentile(rhos, 10)) if rhos else None,
                     "rho_one_window_p90": float(np.percentile(rhos, 90)) if rhos else None,
                     "start_times": len(common), "cv_single_window": _mean_or_none(cvs),
                     "share_below_tenth": _mean_or_none(low)})
    return {"designs": [list(d) for d in designs], "plans": [len(by[d]) for d in designs], "hard_G1": g1,
            "t0_s": t0, "rows": rows}


def replicate_reliability(runs) -> dict:
    """How well any surrogate could track the full runs: ``design.replicates.reliability`` of the
    hard G1 and G2 over the designs that have 2 or more plans (``runs``: full-run records of one
    model, grouped by ``report.design_of``; plans in plan order), with the ceiling for a mean of
    ``k`` = the median plans per design. A tracking rho measured against the plan means cannot
    exceed the ceiling (in Pearson terms) whatever the surrogate; the split-half rho is what a
    second, independent set of plans reproduces of the designs' ordering."""
    from design.replicates import reliability
    from .report import design_of
    by = {}
    for r in runs:
        if r.get("G1") is not None and r.get("G2") is not None:
            by.setdefault(tuple(design_of(r)), []).append(r)
    out = {}
    for key in ("G1", "G2"):
        groups = [[r[key] for r in sorted(v, key=lambda r: r["design"]["plan"])] for v in by.values() if len(v) >= 2]
        out[key] = reliability(groups) if len(groups) >= 2 else None
    return out


def _concentration(run, scale, measure=damage_mod.PEAK_FORCE):
    """``outcomes.g2_concentration`` of a full run on ``measure`` at ``scale``; None without either
    (or where the run does not carry the measure)."""
    from . import calibration as cal_mod
    from .outcomes import g2_concentration
    if scale is None or not cal_mod.has_measure(run, measure):
        return None
    loads, modulus = cal_mod._loads(run, measure)
    return g2_concentration(loads, scale, modulus=modulus, measure=measure)


def _mean_or_none(vals):
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else None


def sieving_rate_check(results, runs, scale: float | None = None, measure=damage_mod.PEAK_FORCE) -> dict:
    """Where G1's tracking fails (issue 12 section 2): per design, the window's sieving rate k
    (anchored, per snapshot, and the unscaled ``k_window``) against the full runs' own late rate
    (``late_sieving_rate`` after the first snapshot's time, per plan) and their hard G1, with
    Spearman's rank correlation over the designs of hard G1 against each rate (G1 falls as k
    rises, so tracking means rho near -1). Beside them the window's hard-sieve rate per snapshot
    and, for G2, the anchored mean seed hazard per snapshot with its spread in decades
    (log10 max / min), and with ``scale`` (in ``measure``'s unit: F0 in N for the peak-force sum,
    J for the energies) the share of the full runs' smooth G2 that their 10 most-loaded seeds
    carry (``outcomes.g2_concentration`` on ``measure``, mean over plans).
    ``results``: ``experiments.window_production`` records; ``runs``: the full-run records of the production model (``report._at_model``)."""
    from scipy.stats import spearmanr
    from .report import design_of
    rows = []
    for r in results:
        if r.get("hard") is None:
            continue
        t0 = float(np.min(r["snapshot_time_s"]))
        mine = [x for x in runs if np.allclose(design_of(x), r["design"])]
        late = [late_sieving_rate(x, t0) for x in mine]
        late = [v for v in late if v is not None]
        k = np.atleast_1d(np.asarray(r["surrogate"]["rates"]["k"], float))
        kw = np.atleast_1d(np.asarray(r["surrogate"]["rates"].get("k_window", k), float))
        hb = np.atleast_1d(np.asarray(r["surrogate"]["rates"]["hbar"], float))
        hr = np.atleast_1d(np.asarray(r["surrogate"]["rates"].get("hard_rate", []), float))
        rows.append({"design": r["design"], "t0_s": t0, "k_window": kw.tolist(), "k_anchored": k.tolist(),
                     "hard_rate_window": hr.tolist(), "hbar_anchored": hb.tolist(),
                     "hbar_decades": (float(np.log10(hb.max() / hb.min())) if hb.size > 1 and hb.min() > 0 else None),
                     "k_anchored_mean": float(k.mean()),
                     "k_anchored_se": _finite_or_none(k.std(ddof=1) / math.sqrt(len(k))) if len(k) > 1 else None,
                     "k_late": late, "k_late_mean": float(np.mean(late)) if late else None,
                     "hard_G1": r["hard"]["G1_mean"], "plans": len(late),
                     "g2_top10_share": _mean_or_none([_concentration(x, scale, measure) for x in mine]),
                     "seeds_fed": _mean_or_none([float(np.sum(x["seed_loads"]["fed"])) for x in mine if x.get("seed_loads")])})
    ok = [x for x in rows if x["k_late_mean"] is not None]
    out = {"rows": rows, "rho_late": None, "rho_window": None, "designs": len(ok)}
    if len(ok) >= 3:
        g1 = [x["hard_G1"] for x in ok]
        out["rho_late"] = _finite_or_none(spearmanr([x["k_late_mean"] for x in ok], g1).statistic)
        out["rho_window"] = _finite_or_none(spearmanr([x["k_anchored_mean"] for x in ok], g1).statistic)
    return out


#: Issue 12 section 3: the full-run central-difference steps (r/min, mm, deg).
#: the full runs' designs along each factor through the centre (the sign check's and Table 8's levels)
PROFILE_LEVELS = {"A": (70.0, 100.0, 110.0, 120.0, 150.0), "B": (1.0, 2.5, 3.0, 3.5, 5.0), "C": (0.0, 3.0, 5.0, 7.0, 10.0)}


def factor_profiles(hard_at=hard_outcomes, centre=(110.0, 3.0, 5.0), levels=PROFILE_LEVELS) -> dict:
    """The full runs' G1, G2 (and G2_expected where recorded) along each factor through ``centre``,
    the others held: {factor: [{"design", "plans", q: mean, q + "_se": sd / sqrt(plans) (None with
    one plan)}]} over the ``levels`` that have runs (``hard_at(design)``; a design without runs is
    left out). What the sign check's central differences sit on: whether the response is monotone
    between the FD points and Table 8's ends."""
    out = {}
    for j, f in enumerate(levels):
        rows = []
        for v in levels[f]:
            d = [float(c) for c in centre]
            d[j] = float(v)
            try:
                h = hard_at(d)
            except ConfigError:
                continue
            row = {"design": d, "plans": int(h["n"])}
            for q in SIGN_OUTCOMES:
                if f"{q}_mean" in h:
                    sd = h.get(f"{q}_sd")
                    row[q] = h[f"{q}_mean"]
                    row[q + "_se"] = None if sd is None else float(sd / np.sqrt(h["n"]))
            rows.append(row)
        out[f] = rows
    return out


def _pool_warm_ups(per) -> tuple:
    """Per-snapshot arrays of several warm-ups, [(S_i, ...)], pooled as the sign check does: with
    >= 3 warm-ups the mean of their means, se = sd / sqrt(warm-ups) (snapshots of one warm-up lie
    within one blade interval and are not independent); with fewer the mean over all snapshots,
    se = sd / sqrt(snapshots) (NaN with one). Returns (mean, se, basis, snapshots)."""
    S = sum(len(p) for p in per)
    if len(per) >= 3:
        means = np.stack([p.mean(0) for p in per])
        return means.mean(0), means.std(0, ddof=1) / math.sqrt(len(per)), "warm-ups", S
    allp = np.concatenate(per)
    m = allp.mean(0)
    return m, (allp.std(0, ddof=1) / math.sqrt(S) if S > 1 else np.full(m.shape, np.nan)), "snapshots", S


def _horizon_row(record: Mapping, H: int) -> dict:
    """The record's horizon-study row at H with per-snapshot jacobians; ConfigError naming the seed."""
    row = next((h for h in record.get("horizons") or [] if int(h["horizon"]) == H), None)
    if row is None or not row.get("jacobians"):
        raise ConfigError(f"record: no horizon study with jacobians at H = {H} for {record.get('design')} "
                          f"(seed {record.get('seed')})")
    return row


SIGN_STEPS = (10.0, 0.5, 2.0)


#: The full-run outcomes of ``sign_agreement``: the hard G1 and G2 and, where the runs record it,
#: the scratch rule's expected G2 (the surrogate's G2 is an expected value too; the hard count adds
#: the Bernoulli draw's noise, about sqrt(G2 (1 - G2) / seeds)).
SIGN_OUTCOMES = ("G1", "G2", "G2_expected")


def sign_agreement(records, hard_at=hard_outcomes, steps=SIGN_STEPS) -> dict:
    """Issue 12 section 3: the window gradient's sign against central finite differences of the
    hard G1, G2 over full 1 s runs at the records' design +- ``steps`` (one factor at a time).

    ``records``: one ``experiments.window_production`` record or several at the same design and
    horizon, each from its own warm-up (mixture plan). The AD gradient is the per-snapshot
    forward-mode Jacobian of the anchored G1, G2 at the optimiser's horizon (``record["horizon"]``,
    the row's ``jacobians``), per coded unit: with >= 3 records the mean of the records' snapshot
    means, se from their sd / sqrt(records) (snapshots of one warm-up lie within one blade
    interval and are not independent); with fewer, the mean over all snapshots, se = sd /
    sqrt(snapshots). ``hard_at(design)`` gives the full runs (``hard_outcomes``; ConfigError where
    none). Full-run FD per coded unit, fd = (mean(+) - mean(-)) / (2 step) * half_range, with the
    Welch se of the two plan means (``design.compare.difference``: the verdict's; each side >= 3
    plans, else None: unresolved)
    and the paired se over the plans run at both designs (common random numbers: same mixture
    plan; reported, not used for the verdict). Verdicts by :func:`sign_verdict`, names ("AD",
    "full runs")."""
    from design.compare import difference
    from design.optimise import RANGES
    records = [records] if isinstance(records, Mapping) else list(records)
    x0 = np.asarray(records[0]["design"], float)
    H = int(records[0]["horizon"])
    if any(not np.allclose(r["design"], x0) or int(r["horizon"]) != H for r in records):
        raise ConfigError(f"records: need one design and horizon, got {[(r['design'], r['horizon']) for r in records]}")
    jac, names = [], None
    for r in records:
        row = _horizon_row(r, H)
        jac.append(np.asarray(row["jacobians"], float))                 # (S, quantities, 3)
        names = list(row["quantities"])
    ad_all, ad_se_all, se_basis, S = _pool_warm_ups(jac)
    out = {"design": x0.tolist(), "horizon": H, "records": len(jac), "snapshots": S, "ad_se_basis": se_basis,
           "seeds": [r.get("seed") for r in records], "steps": [float(v) for v in steps], "factors": {}}
    for i, (f, (lo, hi)) in enumerate(RANGES.items()):
        half = (hi - lo) / 2
        plus, minus = x0.copy(), x0.copy()
        plus[i] += steps[i]
        minus[i] -= steps[i]
        try:
            hp, hm = hard_at(plus.tolist()), hard_at(minus.tolist())
        except ConfigError:
            hp = hm = None
        fac = {"plus": plus.tolist(), "minus": minus.tolist(), "runs": None if hp is None else [hp["n"], hm["n"]]}
        for q in SIGN_OUTCOMES:
            j = names.index(q.split("_")[0])           # G2_expected is checked against the AD of G2
            if q not in ("G1", "G2") and hp is not None and (q not in hp or q not in hm):
                continue
            ad = float(ad_all[j, i])
            ad_se = _finite_or_none(ad_se_all[j, i])
            cell = {"ad": ad, "ad_se": ad_se, "fd": None, "fd_se": None, "fd_se_paired": None,
                    "verdict": "not run (full runs missing)"}
            if hp is not None:
                k = half / (2 * steps[i])
                vp, vm = np.asarray(hp[q], float), np.asarray(hm[q], float)
                cell["fd"] = float((vp.mean() - vm.mean()) * k)
                welch = difference(hp, hm, q)
                if welch is not None:
                    cell["fd_se"] = welch["se"] * k
                common = sorted(set(hp["plans"]) & set(hm["plans"]))
                if len(common) >= 3:
                    d = np.array([vp[hp["plans"].index(p)] - vm[hm["plans"].index(p)] for p in common]) * k
                    cell["fd_se_paired"] = float(d.std(ddof=1) / math.sqrt(len(d)))
                cell["verdict"] = sign_verdict(ad, ad_se, cell["fd"], cell["fd_se"], ("AD", "full runs"))
            fac[q] = cell
        out["factors"][f] = fac
    return out


def log_rate_gradients(records) -> dict:
    """The window's direct effect on the logs of its rates, d ln k / dx and d ln hbar / dx per
    coded unit, from :func:`gradient_statistics` rows (``experiments.window_production`` records
    at one design and horizon, each its own warm-up; ``quantities`` k, hbar first): per snapshot
    J_q / q, averaged over each record's snapshots; with >= 3 records the mean of the record
    means, se = sd / sqrt(records) (ddof 1), else the mean over all snapshots with se = sd /
    sqrt(snapshots). The log does not saturate where the protocol model's G1 does (a window late
    in a run, most flesh gone). Returns {"design", "horizon", "records", "snapshots", "se_basis",
    "snapshot_time_s": [min, max] over the records, "factors": {f: {"ln_k", "ln_k_se", "ln_hbar",
    "ln_hbar_se"}}}."""
    from design.optimise import RANGES
    records = [records] if isinstance(records, Mapping) else list(records)
    if not records:
        raise ConfigError("records: need at least one window_production record")
    x0, H = records[0]["design"], int(records[0]["horizon"])
    per = []
    for r in records:
        if not np.allclose(r["design"], x0) or int(r["horizon"]) != H:
            raise ConfigError(f"records: need one design and horizon, got {r['design']}, {r['horizon']} and {x0}, {H}")
        row = _horizon_row(r, H)
        q, J = np.asarray(row["values"], float), np.asarray(row["jacobians"], float)   # (S, 4), (S, 4, 3)
        per.append(J[:, :2, :] / q[:, :2, None])                                        # (S, 2, 3)
    m, se, basis, S = _pool_warm_ups(per)
    times = [t for r in records for t in r.get("snapshot_time_s") or []]
    return {"design": list(x0), "horizon": H, "records": len(per), "snapshots": S, "se_basis": basis,
            "seeds": [r.get("seed") for r in records],
            "snapshot_time_s": [float(min(times)), float(max(times))] if times else None,
            "factors": {f: {"ln_k": float(m[0, i]), "ln_k_se": _finite_or_none(se[0, i]),
                            "ln_hbar": float(m[1, i]), "ln_hbar_se": _finite_or_none(se[1, i])}
                        for i, f in enumerate(RANGES)}}


def tail_layer(doc: Mapping, t_min: float = 0.85) -> dict:
    """Where the run's last flesh is, per design: ``experiments.screen_layer`` output ``doc``
    ({run: {"design", "snapshots": [io.screen_layer], "bed": [io.bed_distribution with the
    roller's omega]}}) over the snapshots at t >= ``t_min`` (s), mean over the snapshots of each
    run, then mean and se (sd / sqrt(runs), ddof 1; None with one run) over the runs of a design:
    flesh spheres left, their depth inside the screen (p10, p50, p90, mm), the share of them
    within 10 mm of the screen, the share turning with the roller, and the seeds' share turning
    with it, and the pulp drain depth the runs sieved with (``design["pulp_drain_depth_m"]``, mm).
    A snapshot without flesh adds nothing to the flesh's means. Returns {"t_min", "designs":
    [{"design": [A, B, C], "runs", "plans", "drain_depth_mm", q: mean, q + "_se": se}]}."""
    from .report import design_of
    groups: dict = {}
    for name, run in doc.items():
        d = run["design"]
        key = tuple(float(v) for v in design_of(run))
        rows = []
        for lay, bed in zip(run["snapshots"], run["bed"]):
            if lay["time_s"] < t_min - 1e-9:
                continue
            f, sd = bed["flesh"], bed["seed"]
            if "co_rotating_share" not in f:
                raise ConfigError(f"doc: run {name} has no co_rotating_share (re-run experiments.screen_layer)")
            rows.append({"flesh_left": float(f["count"]),
                         "flesh_depth_p10_mm": f["depth_p10_mm"], "flesh_depth_p50_mm": f["depth_p50_mm"],
                         "flesh_depth_p90_mm": f["depth_p90_mm"],
                         "flesh_within_10mm_share": (lay["flesh_within_10mm"] / f["count"]) if f["count"] else None,
                         "flesh_co_rotating_share": f["co_rotating_share"],
                         "seed_co_rotating_share": sd["co_rotating_share"]})
        if not rows:
            continue
        per = {q: _mean_or_none([r[q] for r in rows]) for q in rows[0]}
        groups.setdefault(key, []).append((int(d.get("plan", -1)), per, d.get("pulp_drain_depth_m")))
    out = []
    for key, runs in sorted(groups.items()):
        drain = [dd for _, _, dd in runs if dd is not None]
        row = {"design": list(key), "runs": len(runs), "plans": sorted(p for p, _, _ in runs),
               "drain_depth_mm": 1e3 * float(np.mean(drain)) if drain else None}
        for q in runs[0][1]:
            v = np.array([r[q] for _, r, _ in runs if r[q] is not None], float)
            row[q] = float(v.mean()) if len(v) else None
            row[q + "_se"] = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else None
        out.append(row)
    return {"t_min": float(t_min), "designs": out}


def rsm_gradient_check(table, sign, relaxed=None) -> dict:
    """The window's direct effect (AD), the full runs' local central differences and, optionally,
    the re-warmed differences, each against the gradient of the full runs' own quadratic RSM at
    ``sign``'s design, per coded unit: the scale the RSM optimum (what the optimiser is checked
    against) sees, next to the sign check's +-10 r/min, +-0.5 mm, +-2 deg.

    ``table``: the RSM's runs ({"coded": [3] or "design": [3] natural, q: value} for q in
    ``SIGN_OUTCOMES``; a quantity some run lacks is left out), the full quadratic fitted on each
    (``design.rsm.fit_rsm``) and differentiated at the design (``RSMModel.gradient``, se from the
    coefficients' covariance, ``df`` residual degrees of freedom; ``lack_of_fit`` {q: {"F", "p",
    "df"}} from the replicated settings, None without them). ``sign``: :func:`sign_agreement`'s output. ``relaxed``:
    {factor: row of :func:`relaxation_summary`} (its last move, say): its G2 is judged against
    the RSM's G2_expected where fitted, its ln k against minus G1's. Verdicts by
    :func:`sign_verdict` (2 se on both sides). Returns {"design", "coded", "runs", "df",
    "factors": {f: {q: {"rsm", "rsm_se", "ad", "ad_se", "ad_verdict", "fd", "fd_se",
    "fd_verdict", ["relaxed", "relaxed_se", "relaxed_verdict", "relaxed_quantity"]}}}}."""
    from design.optimise import RANGES
    from design.rsm import fit_rsm
    rows = list(table)
    if len(rows) < 11:
        raise ConfigError(f"table: a full quadratic in 3 factors needs more than 10 runs, got {len(rows)}")
    names = list(RANGES)
    lo, hi = np.array([v[0] for v in RANGES.values()]), np.array([v[1] for v in RANGES.values()])
    coded = lambda d: (2 * np.asarray(d, float) - (lo + hi)) / (hi - lo)
    x = np.array([r["coded"] if "coded" in r else coded(r["design"]) for r in rows], float)
    x0 = coded(sign["design"])
    out = {"design": list(sign["design"]), "coded": x0.tolist(), "runs": len(rows),
           "settings": len({tuple(np.round(v, 9)) for v in x}), "df": None, "lack_of_fit": {}, "factors": {}}
    fits = {}
    for q in SIGN_OUTCOMES:
        if any(r.get(q) is None for r in rows):
            continue
        m = fit_rsm(x, np.array([r[q] for r in rows], float), names, response=q)
        fits[q] = m.gradient(x0)
        out["df"] = int(m.anova["residual"]["df"])
        lof = m.anova.get("lack_of_fit")
        out["lack_of_fit"][q] = None if lof is None else {"F": lof["F"], "p": lof["p"], "df": lof["df"]}
    for i, f in enumerate(names):
        fac = {}
        cells = sign["factors"].get(f, {})
        for q, (g, se) in fits.items():
            c = cells.get(q) or {}
            cell = {"rsm": float(g[i]), "rsm_se": float(se[i]), "ad": c.get("ad"), "ad_se": c.get("ad_se"),
                    "fd": c.get("fd"), "fd_se": c.get("fd_se")}
            cell["ad_verdict"] = sign_verdict(cell["ad"], cell["ad_se"], cell["rsm"], cell["rsm_se"], ("AD", "RSM"))
            cell["fd_verdict"] = (sign_verdict(cell["fd"], cell["fd_se"], cell["rsm"], cell["rsm_se"],
                                               ("full-run FD", "RSM")) if cell["fd"] is not None else "no full runs")
            fac[q] = cell
        row = (relaxed or {}).get(f)
        if row is not None:
            for q, key, sgn in (("G1", "ln_k", -1), ("G2_expected" if "G2_expected" in fits else "G2", "G2", 1)):
                if q in fac and key in row:
                    fac[q].update(relaxed=float(sgn * row[key]), relaxed_se=row[f"{key}_se"],
                                  relaxed_quantity=("-" if sgn < 0 else "") + key,
                                  relaxed_verdict=sign_verdict(sgn * row[key], row[f"{key}_se"], fac[q]["rsm"],
                                                               fac[q]["rsm_se"], ("re-warmed window", "RSM")))
        out["factors"][f] = fac
    return out


# ---------------------------------------------------------------- cases and the CLI's objective

def bottom_case(feed_mass: float = 0.01, plan: int = 0, design=(110.0, 3.0, 5.0), config: SeparatorConfig = SLICE,
                flesh_options: dict | None = None, dtype=None) -> tuple[Separator, Protocol]:
    """A small case of ``config``'s device: ``feed_mass`` kg of the mixture (seed clumps and
    bonded flesh cubes, ``factory.mixture``, aligned, at once) placed just above the bottom of
    the screen, ahead of the blade that sweeps the bottom first: at 110 r/min the bed has landed
    by about 0.05 s, while that blade sweeps it (it leaves the bed at about 0.1 s). Its protocol: the configuration's machine time with everything present from
    the start (T_f = 0) and the case's own seed and flesh mass."""
    from .. import factory as factory_mod
    from ..materials import paper_materials
    from .geometry import device_walls, make_design
    from .separator import build_from_mixture
    dtype = jnp.result_type(float) if dtype is None else dtype
    if not (math.isfinite(feed_mass) and 0 < feed_mass <= 0.05):
        raise ConfigError(f"feed_mass: must lie in (0, 0.05] kg for a small case, got {feed_mass}")
    dims = config.dims
    x_hi = dims.length - 2e-3 if dims.periodic else min(dims.length - 2e-3, 0.06)
    region = ((2e-3, -0.02, -0.13), (x_hi, 0.055, -0.095))
    mats = paper_materials(dtype=dtype)
    mix = factory_mod.mixture(mats, feed_mass, config.seed_fraction, region, plan=plan, orientation="aligned",
                              flesh_options=flesh_options, dtype=dtype)
    d = make_design(*design, dims, dtype)
    walls = device_walls(d, dims, mats, pad_material=config.pad_material, dtype=dtype)
    sep = build_from_mixture(config, d, mix, mats, walls, dtype, plan=plan)
    p = sep.state.particles
    seed = np.asarray(p.material) == mats.index("seed")
    m = np.asarray(p.mass)
    proto = Protocol(config.machine_time, 0.0, float(m[seed].sum()), float(m[~seed].sum())).check()
    return sep, proto


def make_window(sep: Separator, protocol: Protocol, *, snapshots: int, warmup: int, spacing: int, plans: int | None = None,
                config: WindowConfig = WindowConfig(), scalarisation=None, name: str = "device",
                scales=(1.0, 1.0)) -> DeviceWindow:
    """Collect the snapshots of ``sep`` and build its :class:`DeviceWindow`."""
    config.check()
    snaps = collect_snapshots(sep, snapshots, warmup, spacing)
    win = DeviceWindow(sep, snaps, protocol, config, plans=snapshots if plans is None else plans,
                       scalarisation=scalarisation, name=name, scales=scales)
    win.setup_steps = int(math.ceil(warmup / spacing)) * spacing + snapshots * spacing   # as collect_snapshots runs
    return win


def make_objective(start=(110.0, 3.0, 5.0), horizon: int | None = None, plans: int | None = None, seed: int = 0,
                   **options):
    """The device objective of ``python -m design.optimise --objective device``: the
    :class:`design.optimise.DesignObjective` of :func:`device_window` (same arguments)."""
    return device_window(start, horizon, plans, seed, **options).objective()


def device_window(start=(110.0, 3.0, 5.0), horizon: int | None = None, plans: int | None = None, seed: int = 0, *,
                   case: str = "slice", snapshots: int | None = None, warmup_time: float | None = None,
                   spacing_time: float | None = None, config: WindowConfig | None = None, scalarisation=None,
                   measure_cost: bool = True, feed_mass: float | None = None, flesh_strength: float | None = None,
                   scales=None):
    """The device window behind ``python -m design.optimise --objective device`` (module docstring).

    ``case``: "slice" (the production model, ``separator.PRODUCTION`` with the adopted calibration's
    strength, pulp, drainage depth and F0, ``calibration.calibrated_model``, fed by mixture plan ``seed``; warm-up
    ``warmup_time`` s, default the feed time + 0.05 s, then S = ``snapshots`` (default K)
    snapshots ``spacing_time`` apart, default the blade interval 60 / (3 A) s over S, so the
    snapshots spread over the blade phase) or "small" (:func:`bottom_case`, ``feed_mass`` default 0.01 kg,
    warm-up 0.05 s, spacing 0.0065 s: the bed has landed and the first blade sweeps it). ``flesh_strength`` (Pa): the flesh bonds' sigma_c = tau_c
    (default: the calibrated model's for "slice", ``bodies.FLESH_STRENGTH`` for "small"). At the production size the warm-up is ~1.8e4 steps of the
    full slice (minutes to tens of minutes on a CPU). ``measure_cost``: time one value and one
    value-and-gradient call (``DeviceWindow.measure``) for ``grad_cost``. ``scales`` (c_k, c_h):
    the anchor (module docstring); None reads the committed one (:func:`load_scales`; (1, 1)
    where there is none). Returns the :class:`DeviceWindow` (cost measured when ``measure_cost``)."""
    from design.optimise import DEFAULT_HORIZON, DEFAULT_PLANS, RANGES
    H = DEFAULT_HORIZON if horizon is None else horizon
    K = DEFAULT_PLANS if plans is None else plans
    for name, v in (("horizon", H), ("plans", K)):
        if not (isinstance(v, (int, np.integer)) and v >= 1):
            raise ConfigError(f"{name}: must be a positive integer, got {v!r}")
    try:
        a, b, c = (float(v) for v in start)
    except (TypeError, ValueError):
        raise ConfigError(f"start: expected three numbers A, B, C, got {start!r}") from None
    for (f, (lo, hi)), v in zip(RANGES.items(), (a, b, c)):
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ConfigError(f"start: {f} = {v} is outside [{lo:g}, {hi:g}]")
    S = K if snapshots is None else int(snapshots)
    cfg = dataclasses.replace(config or WindowConfig(), horizon=int(H))
    if config is None or config.segment is None:
        cfg = dataclasses.replace(cfg, segment=None)
    cfg.check()
    dtype = jnp.result_type(float)
    from .runner import flesh_options
    fo = flesh_options(flesh_strength)
    if case == "slice":
        from .calibration import calibrated_model
        from .separator import PRODUCTION, build_separator
        m = calibrated_model()
        prod = dataclasses.replace(PRODUCTION, pulp_cohesion=m.pulp_cohesion, pulp_drain=m.pulp_drain,
                                   pulp_drain_exponent=m.pulp_drain_exponent,
                                   scratch_scale=m.scratch_scale, scratch_measure=m.scratch_measure)
        fo = flesh_options(m.flesh_strength if flesh_strength is None else flesh_strength)
        sep = build_separator(prod, a, b, c, plan=seed, dtype=dtype, feed_mass=feed_mass, flesh_options=fo)
        protocol = Protocol.from_config(prod, feed_mass)
        dt = float(sep.system.dt)
        warm = prod.feed_time + 0.05 if warmup_time is None else float(warmup_time)
        blade = 60.0 / (3.0 * a)
        spacing = blade / S if spacing_time is None else float(spacing_time)
    elif case == "small":
        sep, protocol = bottom_case(0.01 if feed_mass is None else feed_mass, plan=seed, design=(a, b, c), dtype=dtype,
                                    flesh_options=fo)
        dt = float(sep.system.dt)
        warm = 0.05 if warmup_time is None else float(warmup_time)
        spacing = 0.0065 if spacing_time is None else float(spacing_time)
    else:
        raise ConfigError(f"case: must be 'slice' or 'small', got {case!r}")
    if not (math.isfinite(warm) and warm >= 0 and math.isfinite(spacing) and spacing > 0):
        raise ConfigError(f"warmup_time/spacing_time: need warmup >= 0 and spacing > 0 s, got {warm}, {spacing}")
    sc = load_scales()[0] if scales is None else scales
    win = make_window(sep, protocol, snapshots=S, warmup=int(round(warm / dt)), spacing=max(1, int(round(spacing / dt))),
                      plans=K, config=cfg, scalarisation=scalarisation, name=f"device-{case} plan {seed}", scales=sc)
    if measure_cost:
        from design.optimise import natural_to_coded
        x0 = jnp.asarray(natural_to_coded([a, b, c], list(RANGES.values())), dtype)
        win.measure(x0, jax.random.PRNGKey(seed), modes=(cfg.mode,))
    return win
