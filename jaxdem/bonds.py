"""Parallel bonds between sphere pairs (Potyondy & Cundall 2004; EDEM "Hertz-Mindlin with bonding").

A bond glues two spheres i and j with a cylinder of radius R_b = lambda min(R_i, R_j):
    A = pi R_b^2,   I = pi R_b^4 / 4,   J = pi R_b^4 / 2,
normal and shear stiffness per unit area kn, ks (Pa/m). Its force and moment are built
incrementally from the relative motion of the two spheres (Potyondy & Cundall 2004, eqs. 9-12):
    dFn = kn A dUn           (scalar, positive = compressive = pushes i away from j)
    dFs = -ks A dUs          (vector in the bond's tangent plane, force on i)
    dMn = -ks J dTheta_n     (twisting moment about n, on i)
    dMs = -kn I dTheta_s     (bending moment, on i)
with n the unit vector from j to i, dUn = -v_n dt (overlap increment), dUs = v_t dt, the relative
velocity of i with respect to j at the bond point (the point of the centre line dividing it in
the ratio R_i : R_j, as the engine's contact point)
    v_c = (v_i + w_i x (-a_i n)) - (v_j + w_j x (a_j n)),   a_i = d R_i / (R_i + R_j),
and dTheta = (w_i - w_j) dt split into its n part and its tangential part. Before the increment
the stored tangential vectors are carried with the bond: projected onto the new tangent plane
(magnitude kept, as LIGGGHTS does for shear history) and turned about n by the pair's mean spin
0.5 (w_i + w_j).n dt, so a pair turning rigidly keeps its bond loads.
The bond acts on i with  F_i = Fn n + Fs,  T_i = Mn n + Ms + (-a_i n) x Fs;  j receives -F_i and
-(Mn n + Ms) + (-a_j n) x Fs, so linear and angular momentum are conserved exactly.

Dissipation (not in Potyondy & Cundall, who use global local damping): a viscous dashpot
on each of the four bond modes with damping ratio zeta, e.g. F_n^d = -2 zeta sqrt(kn A m*) v_n,
M_n^d = -2 zeta sqrt(ks J I*) w_n (m* and I* the reduced mass and inertia). It does not enter
the breakage stresses (they use the elastic loads only).

Breakage (Potyondy & Cundall 2004, eq. 13): the largest tensile and shear stresses on the bond
cross-section
    sigma_max = -Fn / A + |Ms| R_b / I,      tau_max = |Fs| / A + |Mn| R_b / J;
the bond breaks for good the first step sigma_max >= sigma_c or tau_max >= tau_c. A broken bond
carries nothing; ordinary contact forces between the two spheres take over from the next step
(``exclusions`` lists each intact bond's partners in ``State.exclude`` so the contact law skips
them while the bond holds).

Smooth damage (``BondParams.smooth = w > 0``, a differentiable surrogate for gradient-based
calibration): the bond carries a health h in [0, 1] that scales its force,
    h <- min(h, sigmoid((1 - s) / w)),   s = max(sigma_max / sigma_c, tau_max / tau_c),
monotone (a bond never heals) and differentiable with respect to the strengths; w -> 0 recovers
the hard rule. A bond counts as broken (for contacts, counts and diagnostics) once h < 1/2.
The hard rule (w = 0) is the default.

Shapes: B bonds in fixed-capacity arrays (padding bonds have i = j = N, the sentinel, and are
never intact). All per-bond values are array leaves, so ``jax.grad`` reaches stiffness and
strength. Bonds between inactive slots carry nothing until both spheres are active (a body
inserted later starts with unloaded bonds).

Flesh parameters (choice documented in ``bodies.py``'s module docstring; ``flesh_bond_values``):
kn = E L / A, ks = G L / A with the flesh moduli of the seed paper's Table 2 (E = 4.57 MPa,
G = 1.55 MPa), bond length L and area A, so that a simple-cubic lattice of bonds at spacing L
reproduces E and G of the tissue; sigma_c = tau_c = 0.2 MPa, an assumption (the paper gives no
strength): a failure strain sigma_c / E of about 4 %, within the few-percent range of fruit
parenchyma in compression; damping ratio zeta = 0.1 (``bodies.FLESH_BOND_DAMPING``), assumed:
the paper gives none, and the contacts' rule zeta = -beta(e) from the flesh-flesh restitution
would give 0.59 (``bodies``' module docstring gives the reasons for the smaller value).

In the composed step this is the module ``MODULE`` (``modules``): phase 2 lists the intact
bonds' partners in ``State.exclude`` (``exclusions``), phase 3 adds ``bond_forces`` (not in the
initial evaluation: an unloaded bond state holds no loads).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .contact.base import safe_norm
from . import modules
from .errors import ConfigError
from .pytree import pytree_dataclass, replace, static_field


@pytree_dataclass
class BondParams:
    """Topology and constants of B bonds (shapes (B,)); ``mixture.bonds_params(system)``."""

    i: jnp.ndarray  # (B,) int32 first sphere (sentinel N for padding)
    j: jnp.ndarray  # (B,) int32 second sphere
    slot_i: jnp.ndarray  # (B,) int32 column of State.exclude row i that holds j
    slot_j: jnp.ndarray  # (B,) int32 column of row j that holds i
    radius: jnp.ndarray  # (B,) bond radius R_b (m)
    kn: jnp.ndarray  # (B,) normal stiffness per unit area (Pa/m)
    ks: jnp.ndarray  # (B,) shear stiffness per unit area (Pa/m)
    sigma_c: jnp.ndarray  # (B,) tensile strength (Pa); inf = unbreakable
    tau_c: jnp.ndarray  # (B,) shear strength (Pa); inf = unbreakable
    damping: jnp.ndarray  # (B,) damping ratio zeta of the bond dashpots
    smooth: float = static_field(default=0.0)  # smooth-damage width w; 0 = hard breakage rule

    @property
    def count(self) -> int:
        return self.i.shape[0]


@pytree_dataclass
class BondState:
    """Loads and status of the bonds, plus this step's diagnostics; ``mixture.bonds_state(system, state)``."""

    fn: jnp.ndarray  # (B,) normal force, positive = compression
    fs: jnp.ndarray  # (B, 3) shear force on i
    mn: jnp.ndarray  # (B,) twisting moment on i about n
    ms: jnp.ndarray  # (B, 3) bending moment on i
    normal: jnp.ndarray  # (B, 3) bond direction n at the last update (zero before the first)
    health: jnp.ndarray  # (B,) 1 intact ... 0 broken (only 0/1 under the hard rule)
    broken_step: jnp.ndarray  # (B,) int32 step at which the bond broke (-1: intact)
    n_broken: jnp.ndarray  # () int32 bonds broken so far (Figure 12d of the seed paper)
    n_broken_now: jnp.ndarray  # () int32 bonds broken in the last step
    fn_mean: jnp.ndarray  # () mean |Fn| over loaded intact bonds in the last step (Figure 12b)
    fn_max: jnp.ndarray  # () max |Fn| over loaded intact bonds in the last step

    @property
    def intact(self) -> jnp.ndarray:
        """(B,) bool, the bond still holds (health >= 1/2)."""
        return self.health >= 0.5


def make_bonds(i, j, radius, kn, ks, sigma_c, tau_c, n_particles: int, damping=0.0, smooth: float = 0.0,
               capacity: int | None = None, dtype=jnp.float32):
    """Validated ``(BondParams, BondState, width)`` for bonds (i[b], j[b]).

    ``width`` is the number of exclusion columns the bonds need (largest number of bonds of one
    sphere): pass it to ``engine.build(..., exclusions=width)``. ``capacity`` pads with unused
    bonds. Raises ConfigError naming the field for i == j, indices outside 0..n-1, duplicate
    pairs, non-positive radius/stiffness/strength, negative damping or smooth.
    """
    i = np.asarray(i, np.int64).reshape(-1)
    j = np.asarray(j, np.int64).reshape(-1)
    nb = i.shape[0]
    if j.shape[0] != nb:
        raise ConfigError(f"j: need as many entries as i ({nb}), got {j.shape[0]}")
    n = int(n_particles)
    for name, a in (("i", i), ("j", j)):
        bad = (a < 0) | (a >= n)
        if bad.any():
            k = int(np.argmax(bad))
            raise ConfigError(f"{name}: bond {k} has sphere {a[k]}, allowed 0..{n - 1}")
    if (i == j).any():
        k = int(np.argmax(i == j))
        raise ConfigError(f"j: bond {k} joins sphere {i[k]} to itself")
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    key = lo * n + hi
    if len(np.unique(key)) != nb:
        raise ConfigError("i, j: a pair of spheres is bonded twice")
    vals = {}
    for name, v, allow_inf in (("radius", radius, False), ("kn", kn, False), ("ks", ks, False),
                               ("sigma_c", sigma_c, True), ("tau_c", tau_c, True)):
        a = np.broadcast_to(np.asarray(v, float), (nb,)).copy()
        ok = (a > 0) & (np.isfinite(a) | (allow_inf & np.isposinf(a)))
        if not ok.all():
            k = int(np.argmax(~ok))
            rng = "(0, inf]" if allow_inf else "(0, inf)"
            raise ConfigError(f"{name}: bond {k} has {a[k]}, allowed range {rng}")
        vals[name] = a
    zeta = np.broadcast_to(np.asarray(damping, float), (nb,)).copy()
    if not ((zeta >= 0) & np.isfinite(zeta)).all():
        raise ConfigError(f"damping: must be finite and >= 0, got {zeta[~((zeta >= 0) & np.isfinite(zeta))][0]}")
    if not (smooth >= 0 and np.isfinite(smooth)):
        raise ConfigError(f"smooth: must be finite and >= 0, got {smooth}")
    # Exclusion columns: the k-th bond of a sphere goes to column k of its row.
    ends = np.stack([i, j], 1).ravel()  # bond b's ends at 2b, 2b + 1, in bond order
    order = np.argsort(ends, kind="stable")
    first = np.searchsorted(ends[order], ends[order])  # where each sphere's run starts
    rank = np.empty(2 * nb, np.int64)
    rank[order] = np.arange(2 * nb) - first
    slot_i, slot_j = rank[0::2], rank[1::2]
    width = int(rank.max()) + 1 if nb else 0
    cap = nb if capacity is None else int(capacity)
    if cap < nb:
        raise ConfigError(f"capacity: must be >= number of bonds {nb}, got {cap}")
    pad = cap - nb

    def padded(a, fill, dt):
        return jnp.asarray(np.concatenate([a, np.full(pad, fill)]), dt)

    params = BondParams(i=padded(i, n, jnp.int32), j=padded(j, n, jnp.int32), slot_i=padded(slot_i, 0, jnp.int32),
                        slot_j=padded(slot_j, 0, jnp.int32), radius=padded(vals["radius"], 1.0, dtype),
                        kn=padded(vals["kn"], 1.0, dtype), ks=padded(vals["ks"], 1.0, dtype),
                        sigma_c=padded(vals["sigma_c"], 1.0, dtype), tau_c=padded(vals["tau_c"], 1.0, dtype),
                        damping=padded(zeta, 0.0, dtype), smooth=float(smooth))
    health = np.concatenate([np.ones(nb), np.zeros(pad)])
    return params, initial_bond_state(cap, dtype, health), width


def initial_bond_state(capacity: int, dtype=jnp.float32, health=None) -> BondState:
    """Unloaded bonds (all intact unless ``health`` says otherwise)."""
    z = jnp.zeros((capacity,), dtype)
    z3 = jnp.zeros((capacity, 3), dtype)
    h = jnp.ones((capacity,), dtype) if health is None else jnp.asarray(health, dtype)
    zi = jnp.zeros((), jnp.int32)
    return BondState(fn=z, fs=z3, mn=z, ms=z3, normal=z3, health=h,
                     broken_step=jnp.full((capacity,), -1, jnp.int32), n_broken=zi, n_broken_now=zi,
                     fn_mean=jnp.zeros((), dtype), fn_max=jnp.zeros((), dtype))


def flesh_bond_values(length, area, youngs: float, shear: float, sigma_c: float, tau_c: float):
    """kn = E L / A, ks = G L / A: a simple-cubic lattice of bonds at spacing L (one bond per L^2 of
    cross-section) then has the Young's and shear moduli E and G of the tissue it stands for."""
    length = np.asarray(length, float)
    area = np.asarray(area, float)
    return youngs * length / area, shear * length / area, np.full(length.shape, sigma_c), np.full(length.shape, tau_c)


def critical_time_step(params: BondParams, particles, method: str = "eigen") -> float:
    """Largest stable time step of the bonded spheres (host side, s). Returns inf without bonds.

    ``method='eigen'`` (default): the exact limit of the linearised bonded bodies under this
    integrator. Each connected bonded body (a flesh cube: 8 spheres, 48 degrees of freedom) is
    linearised as in ``bond_update``: with n the unit vector from j to i, a_i, a_j the lever arms
    and N = [n]x, the relative displacement at the bond centre is
    delta = u_i - u_j + a_i N theta_i + a_j N theta_j and the relative rotation
    dtheta = theta_i - theta_j; the stiffness K comes from the energy
    1/2 [kn A delta_n^2 + ks A |delta_t|^2 + ks J dtheta_n^2 + kn I |dtheta_t|^2] and the damping
    matrix C from the dashpots 2 zeta sqrt(k m_red) on the same rates. Undamped, the limit is
    2 / omega_max (largest eigenvalue of M^-1/2 K M^-1/2); damped, the dashpots are fed the
    half-step velocity and the limit is where the amplification map's spectral radius reaches 1
    (bisection, ``_damped_limit``). The dashpots on the shear through the lever arms damp the
    rotational modes far above zeta, so the textbook 2 (sqrt(1 + zeta^2) - zeta) / omega_max is
    not safe here (tests/test_bonds.py checks the limit brackets the observed instability).

    ``method='gershgorin'``: the bound omega^2 <= sum_b k_b (1/m_i + 1/sqrt(m_i m_j)) per sphere
    (translation k_b = (kn + ks) A; rotation kn I + ks J + ks A a_i^2 over the moments of inertia)
    with the textbook damped factor 2 (sqrt(1 + zeta^2) - zeta): no eigen-solve, a safe bound for
    undamped bonds only -- with damping it can exceed the real limit (1.47e-5 s against 1.01e-5 s
    for a cube at zeta = 0.59).
    """
    if method not in ("eigen", "gershgorin"):
        raise ConfigError(f"method: 'eigen' or 'gershgorin', got {method!r}")
    i = np.asarray(params.i)
    j = np.asarray(params.j)
    n = particles.capacity
    real = (i < n) & (j < n)
    if not real.any():
        return float("inf")
    i, j = i[real], j[real]
    rb = np.asarray(params.radius, float)[real]
    kn, ks = np.asarray(params.kn, float)[real], np.asarray(params.ks, float)[real]
    zeta = np.asarray(params.damping, float)[real]
    m = np.asarray(particles.mass, float)
    inertia = np.asarray(particles.inertia, float)
    r = np.asarray(particles.radius, float)
    pos = np.asarray(particles.pos, float)
    d = pos[i] - pos[j]
    dist = np.linalg.norm(d, axis=1)
    area = np.pi * rb ** 2
    ib = 0.25 * np.pi * rb ** 4
    if method == "gershgorin":
        limit = 2.0 * (np.sqrt(1.0 + zeta ** 2) - zeta)
        w2 = np.zeros(n)
        lim = np.full(n, np.inf)
        for a, b in ((i, j), (j, i)):
            arm = dist * r[a] / (r[a] + r[b])
            kt = (kn + ks) * area
            kr = kn * ib + ks * 2.0 * ib + ks * area * arm ** 2
            np.add.at(w2, a, kt * (1.0 / m[a] + 1.0 / np.sqrt(m[a] * m[b])))
            np.add.at(w2, a, kr * (1.0 / inertia[a] + 1.0 / np.sqrt(inertia[a] * inertia[b])))
            np.minimum.at(lim, a, limit)
        ok = w2 > 0
        return float(np.min(lim[ok] / np.sqrt(w2[ok])))
    return _eigen_time_step(i, j, d / dist[:, None], dist * r[i] / (r[i] + r[j]), dist * r[j] / (r[i] + r[j]),
                            kn * area, ks * area, ks * 2.0 * ib, kn * ib, zeta, m[i] * m[j] / (m[i] + m[j]),
                            inertia[i] * inertia[j] / (inertia[i] + inertia[j]), m, inertia)


def _cross_matrix(v):
    """(B, 3, 3) matrices [v]x with [v]x w = v x w."""
    z = np.zeros(v.shape[0])
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1), np.stack([v[:, 2], z, -v[:, 0]], -1),
                     np.stack([-v[:, 1], v[:, 0], z], -1)], 1)


def _eigen_time_step(i, j, nrm, a_i, a_j, k_n, k_s, k_twist, k_bend, zeta, m_red, i_red, m, inertia) -> float:
    """Exact critical step of ``critical_time_step(method='eigen')`` (host, numpy/scipy)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    nb = i.shape[0]
    eye = np.broadcast_to(np.eye(3), (nb, 3, 3))
    nn = nrm[:, :, None] * nrm[:, None, :]
    t3 = lambda a, b: a[:, None, None] * nn + b[:, None, None] * (eye - nn)
    cx = _cross_matrix(nrm)
    # B_u = [I, a_i N, -I, a_j N], B_theta = [0, I, 0, -I] over (u_i, theta_i, u_j, theta_j)
    bu = np.concatenate([eye, a_i[:, None, None] * cx, -eye, a_j[:, None, None] * cx], axis=2)
    bt = np.concatenate([0 * eye, eye, 0 * eye, -eye], axis=2)
    quad = lambda b, k: np.einsum("bki,bkl,blj->bij", b, k, b)
    kloc = quad(bu, t3(k_n, k_s)) + quad(bt, t3(k_twist, k_bend))  # (B, 12, 12)
    c2 = 2.0 * zeta
    cloc = (quad(bu, t3(c2 * np.sqrt(k_n * m_red), c2 * np.sqrt(k_s * m_red)))
            + quad(bt, t3(c2 * np.sqrt(k_twist * i_red), c2 * np.sqrt(k_bend * i_red))))
    nodes = np.unique(np.concatenate([i, j]))
    local = np.full(int(nodes.max()) + 1, -1)
    local[nodes] = np.arange(nodes.size)
    li, lj = local[i], local[j]
    _, label = connected_components(sp.coo_matrix((np.ones(nb), (li, lj)), shape=(nodes.size,) * 2), directed=False)
    mass = np.stack([m[nodes]] * 3 + [inertia[nodes]] * 3, 1).reshape(-1)  # (6 n_nodes,)
    dofs = lambda a: (6 * a[:, None] + np.arange(6)[None, :])
    gdof = np.concatenate([dofs(li), dofs(lj)], 1)  # (B, 12)
    rows = np.repeat(gdof, 12, axis=1).reshape(-1)
    cols = np.tile(gdof, (1, 12)).reshape(-1)
    scale = 1.0 / np.sqrt(mass)
    shape = (mass.size,) * 2
    dyn_k = sp.csr_matrix((kloc.reshape(-1) * scale[rows] * scale[cols], (rows, cols)), shape=shape)
    dyn_c = sp.csr_matrix((cloc.reshape(-1) * scale[rows] * scale[cols], (rows, cols)), shape=shape)
    # Components of equal size are solved as one batch (a mixture holds hundreds of like cubes).
    sizes = np.bincount(label)
    best = np.inf
    for size in np.unique(sizes):
        comps = np.nonzero(sizes == size)[0]
        if size * 6 > 1200:
            raise ConfigError(f"bonds: a bonded body of {size} spheres is too large for the exact time-step "
                              f"solve (at most 200); use critical_time_step(..., method='gershgorin')")
        members = [np.nonzero(label == c)[0] for c in comps]
        idx = [dofs(mb).reshape(-1) for mb in members]
        kk = np.stack([dyn_k[ix][:, ix].toarray() for ix in idx])  # (n_comp, d, d), symmetric
        cc = np.stack([dyn_c[ix][:, ix].toarray() for ix in idx])
        lam = np.linalg.eigvalsh(kk)[:, -1]
        ok = lam > 0
        if not ok.any():
            continue
        kk, cc, lam = kk[ok], cc[ok], lam[ok]
        upper = 2.0 / np.sqrt(lam)  # the undamped limit; damping only lowers it
        if not np.any(cc):
            best = min(best, float(upper.min()))
            continue
        # The members with the lowest undamped limits are bisected; the rest are then checked
        # stable at the result in one pass (any that are not join the bisection).
        order = np.argsort(upper)
        pick = order[:8]
        while True:
            dt = _damped_limit(kk[pick], cc[pick], upper[pick])
            bad = np.nonzero(_spectral_radius(kk, cc, np.full(len(upper), dt)) > 1.0 + _STABLE_TOL)[0]
            bad = np.setdiff1d(bad, pick)
            if bad.size == 0:
                break
            pick = np.concatenate([pick, bad])
        best = min(best, dt)
    return best


_STABLE_TOL = 1e-7  # spectral radius counted as 1 (rigid-body modes give 1 to round-off)


def _spectral_radius(kk, cc, dt):
    """(B,) spectral radii of the leapfrog amplification maps of ``_damped_limit``."""
    d = kk.shape[-1]
    eye = np.broadcast_to(np.eye(d), kk.shape)
    dt = np.asarray(dt)[:, None, None]
    top = np.concatenate([eye, dt * eye], 2)
    bot = np.concatenate([-dt * kk, eye - dt * cc - dt * dt * kk], 2)
    return np.max(np.abs(np.linalg.eigvals(np.concatenate([top, bot], 1))), axis=1)


def _damped_limit(kk, cc, upper) -> float:
    """Largest dt below which every batch member's leapfrog amplification map is stable.

    Velocity Verlet with the dashpot fed the half-step velocity is, in the scaled coordinates
    x = M^1/2 u and y = M^1/2 v_(n+1/2): x' = x + dt y, y' = y - dt (K x' + C y). The largest dt
    with spectral radius <= 1 is found by bisection (each member between 0 and its undamped
    limit 2 / omega_max)."""
    lo, hi = np.zeros_like(upper), upper.copy()
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        stable = _spectral_radius(kk, cc, mid) <= 1.0 + _STABLE_TOL
        lo, hi = np.where(stable, mid, lo), np.where(stable, hi, mid)
    return float(lo.min())


# ---------------------------------------------------------------- one bond

def _carry(v, n_old, n, spin):
    """Tangential vector v carried from the plane normal to n_old to the one normal to n, keeping
    its length, then turned about n by the angle ``spin``."""
    vp = v - jnp.dot(v, n) * n
    m_old, m_new = safe_norm(v), safe_norm(vp)
    vp = jnp.where(m_new > 0, vp * (m_old / jnp.where(m_new > 0, m_new, 1.0)), vp)
    vp = jnp.where(jnp.sum(n_old * n_old) > 0, vp, v - jnp.dot(v, n) * n)
    return vp * jnp.cos(spin) + jnp.cross(n, vp) * jnp.sin(spin)


def bond_update(xi, xj, vi, vj, wi, wj, ri, rj, mi, mj, ii, ij, fn, fs, mn, ms, n_old, health,
                rb, kn, ks, sigma_c, tau_c, zeta, dt, smooth: float = 0.0):
    """One bond, one step: new elastic loads, health, and the force/torques it applies.

    Returns ``(fn, fs, mn, ms, n, health, stress_ratio, force_i, torque_i, torque_j)`` with
    force_j = -force_i. All inputs are per-bond scalars or (3,) vectors.
    """
    d = xi - xj
    dist = safe_norm(d)
    n = jnp.where(dist > 0, d / jnp.where(dist > 0, dist, 1.0)[..., None], 0.0)
    a_i = dist * ri / (ri + rj)
    a_j = dist * rj / (ri + rj)
    vc = (vi + jnp.cross(wi, -a_i * n)) - (vj + jnp.cross(wj, a_j * n))
    vn = jnp.dot(vc, n)
    vt = vc - vn * n
    dw = wi - wj
    dwn = jnp.dot(dw, n)
    dws = dw - dwn * n
    spin = 0.5 * jnp.dot(wi + wj, n) * dt
    fs = _carry(fs, n_old, n, spin)
    ms = _carry(ms, n_old, n, spin)
    area = jnp.pi * rb ** 2
    inertia = 0.25 * jnp.pi * rb ** 4
    polar = 2.0 * inertia
    fn = fn - kn * area * vn * dt
    fs = fs - ks * area * vt * dt
    mn = mn - ks * polar * dwn * dt
    ms = ms - kn * inertia * dws * dt
    sigma = -fn / area + safe_norm(ms) * rb / inertia
    tau = safe_norm(fs) / area + jnp.abs(mn) * rb / polar
    ratio = jnp.maximum(sigma / sigma_c, tau / tau_c)
    if smooth > 0:
        health = jnp.minimum(health, jax.nn.sigmoid((1.0 - ratio) / smooth))
    else:
        health = jnp.where(ratio < 1.0, health, 0.0)
    m_red = mi * mj / (mi + mj)
    i_red = ii * ij / (ii + ij)
    c = 2.0 * zeta
    f_el = fn * n + fs
    f_damp = -c * jnp.sqrt(kn * area * m_red) * vn * n - c * jnp.sqrt(ks * area * m_red) * vt
    m_el = mn * n + ms
    m_damp = -c * jnp.sqrt(ks * polar * i_red) * dwn * n - c * jnp.sqrt(kn * inertia * i_red) * dws
    force_i = health * (f_el + f_damp)
    lever = jnp.cross(-n, force_i)  # only the tangential part has a moment about the centres
    couple = health * (m_el + m_damp)
    torque_i = couple + a_i * lever
    torque_j = -couple + a_j * lever
    return fn, fs, mn, ms, n, health, ratio, force_i, torque_i, torque_j


# ---------------------------------------------------------------- all bonds

def bond_forces(params: BondParams, bstate: BondState, particles, dt, step=None):
    """Forces (N, 3), torques (N, 3) of all bonds on the spheres and the updated ``BondState``.

    Pure and jittable; vmaps ``bond_update`` over bonds and scatters with ``segment_sum``. A bond
    is loaded while it is intact and both spheres are active.
    """
    p = particles
    n = p.capacity
    i, j = params.i, params.j
    real = (i < n) & (j < n)
    ic, jc = jnp.where(real, i, 0), jnp.where(real, j, 0)
    live = real & p.active[ic] & p.active[jc]
    was = bstate.intact
    upd = jax.vmap(lambda *a: bond_update(*a, smooth=params.smooth))
    fn, fs, mn, ms, nrm, health, ratio, f_i, t_i, t_j = upd(
        p.pos[ic], p.pos[jc], p.vel[ic], p.vel[jc], p.angvel[ic], p.angvel[jc], p.radius[ic], p.radius[jc],
        p.mass[ic], p.mass[jc], p.inertia[ic], p.inertia[jc], bstate.fn, bstate.fs, bstate.mn, bstate.ms,
        bstate.normal, bstate.health, params.radius, params.kn, params.ks, params.sigma_c, params.tau_c,
        params.damping, jnp.broadcast_to(dt, i.shape))
    on = live & was
    health = jnp.where(on, health, bstate.health)
    now_intact = health >= 0.5
    keep = on & now_intact
    # A bond keeps its loads only while it holds; a broken one is zeroed for good.
    def z(new, old):
        shape = (-1,) + (1,) * (new.ndim - 1)
        return jnp.where(keep.reshape(shape), new, jnp.where(now_intact.reshape(shape), old, 0.0))

    fn, mn, fs, ms = z(fn, bstate.fn), z(mn, bstate.mn), z(fs, bstate.fs), z(ms, bstate.ms)
    nrm = jnp.where(keep[:, None], nrm, bstate.normal)
    act = on[:, None]
    f_i = jnp.where(act, f_i, 0.0)
    t_i = jnp.where(act, t_i, 0.0)
    t_j = jnp.where(act, t_j, 0.0)
    seg_i = jnp.where(real, i, n)
    seg_j = jnp.where(real, j, n)
    force = (jax.ops.segment_sum(f_i, seg_i, n + 1) - jax.ops.segment_sum(f_i, seg_j, n + 1))[:n]
    torque = (jax.ops.segment_sum(t_i, seg_i, n + 1) + jax.ops.segment_sum(t_j, seg_j, n + 1))[:n]
    broke = real & was & ~now_intact
    n_now = jnp.sum(broke).astype(jnp.int32)
    afn = jnp.abs(fn)
    cnt = jnp.sum(keep)
    fn_mean = jnp.sum(jnp.where(keep, afn, 0.0)) / jnp.maximum(cnt, 1)
    fn_max = jnp.max(jnp.where(keep, afn, 0.0), initial=0.0)
    step_no = jnp.zeros((), jnp.int32) if step is None else step
    new = BondState(fn=fn, fs=fs, mn=mn, ms=ms, normal=nrm, health=health,
                    broken_step=jnp.where(broke, step_no, bstate.broken_step),
                    n_broken=bstate.n_broken + n_now, n_broken_now=n_now, fn_mean=fn_mean, fn_max=fn_max)
    return force, torque, new


def exclusions(params: BondParams, bstate: BondState, n: int, width: int) -> jnp.ndarray:
    """(N, width) int32 partner table for ``State.exclude``: each intact bond's partners, else N."""
    ex = jnp.full((n + 1, max(width, 1)), n, jnp.int32)
    if width == 0:
        return ex[:n, :0]
    ok = bstate.intact & (params.i < n) & (params.j < n)
    ex = ex.at[params.i, params.slot_i].set(jnp.where(ok, params.j, n), mode="drop")
    ex = ex.at[params.j, params.slot_j].set(jnp.where(ok, params.i, n), mode="drop")
    return ex[:n]


def intact_bond_count(params: BondParams, bstate: BondState, n: int) -> jnp.ndarray:
    """(N,) int32 number of intact bonds of each sphere (0: a free sphere, or a seed member)."""
    ok = (bstate.intact & (params.i < n) & (params.j < n)).astype(jnp.int32)
    return (jax.ops.segment_sum(ok, params.i, n + 1) + jax.ops.segment_sum(ok, params.j, n + 1))[:n]


def bond_stresses(params: BondParams, bstate: BondState):
    """(sigma_max, tau_max) of every bond from its stored elastic loads (Pa), shapes (B,)."""
    rb = params.radius
    area, inertia = jnp.pi * rb ** 2, 0.25 * jnp.pi * rb ** 4
    sigma = -bstate.fn / area + safe_norm(bstate.ms) * rb / inertia
    tau = safe_norm(bstate.fs) / area + jnp.abs(bstate.mn) * rb / (2.0 * inertia)
    return sigma, tau


def diagnostics(bstate: BondState) -> dict:
    """The per-step numbers of the seed paper's Figure 12 (b, d) as a dict of scalars."""
    return {"n_broken": bstate.n_broken, "n_broken_now": bstate.n_broken_now, "fn_mean": bstate.fn_mean,
            "fn_max": bstate.fn_max, "n_intact": jnp.sum(bstate.intact)}


def with_values(params: BondParams, **values) -> BondParams:
    """A copy with per-bond arrays replaced (kn, ks, sigma_c, tau_c, radius, damping), broadcast to (B,)."""
    allowed = ("radius", "kn", "ks", "sigma_c", "tau_c", "damping")
    ch = {}
    for k, v in values.items():
        if k not in allowed:
            raise ConfigError(f"{k}: not a bond value; allowed {allowed}")
        old = getattr(params, k)
        ch[k] = jnp.broadcast_to(jnp.asarray(v, old.dtype), old.shape)
    return replace(params, **ch)


def fragment_labels(params: BondParams, bstate: BondState, active, n: int, iterations: int) -> jnp.ndarray:
    """(N,) int32 fragment label of every sphere: the smallest sphere index of its connected
    component in the graph of intact bonds between active spheres. Inactive spheres, and active
    spheres without an intact bond to an active sphere, label themselves.

    Min-label propagation with pointer jumping, static shapes (jittable):
        L_0(v) = v;   L'(v) = min(L(v), min over intact live bonds (v, w) of L(w));   L <- L'[L'].
    Every label is the index of a sphere in the same component (the jump follows such an index,
    whose own label is no larger), and after k passes L(v) is at most the smallest index within
    k bonds of v, so ``iterations`` (static) >= the largest diameter of a component guarantees
    the exact components. A component of k spheres has diameter <= k - 1, so the largest number
    of spheres in one bonded body minus 1 always suffices (7 for the 2x2x2 flesh cube, whose
    broken remains can be an 8-sphere chain); an intact cube has diameter 3.

    Shapes: ``active`` (N,) bool; bonds (B,) with the sentinel N for padding (never intact).
    """
    if int(iterations) < 0:
        raise ConfigError(f"iterations: must be >= 0, got {iterations}")
    i, j = params.i, params.j
    real = (i < n) & (j < n)
    ic, jc = jnp.where(real, i, 0), jnp.where(real, j, 0)
    live = real & bstate.intact & active[ic] & active[jc]
    # Dead bonds scatter into the sentinel row n, dropped below.
    si, sj = jnp.where(live, i, n), jnp.where(live, j, n)
    labels = jnp.arange(n, dtype=jnp.int32)
    for _ in range(int(iterations)):
        li, lj = labels[ic], labels[jc]
        m = jnp.minimum(li, lj)
        # Empty segments give the int32 maximum, which the minimum ignores.
        low = jnp.minimum(jax.ops.segment_min(m, si, n + 1)[:n], jax.ops.segment_min(m, sj, n + 1)[:n])
        new = jnp.minimum(labels, low)
        labels = new[new]
    return labels


# ---------------------------------------------------------------- the module

def _init(params: BondParams, particles) -> BondState:
    """Unloaded bonds, intact except the padding ones (sentinel i = N)."""
    n = particles.capacity
    return initial_bond_state(params.count, particles.pos.dtype, jnp.where(params.i < n, 1.0, 0.0))


def _exclude(params: BondParams, bstate: BondState, exclude, ctx):
    return exclusions(params, bstate, exclude.shape[0], exclude.shape[1])


def _update(params: BondParams, bstate: BondState, particles, ctx):
    if not ctx.advance:  # the initial evaluation: incremental loads start from the stored (unloaded) state
        z = jnp.zeros_like(particles.pos)
        return z, z, bstate
    return bond_forces(params, bstate, particles, ctx.dt, ctx.state.step + 1)


#: The bonds in the composed step (``modules``): parameters ``BondParams``, state ``BondState``.
MODULE = modules.module(init=_init, exclude=_exclude, update=_update)
