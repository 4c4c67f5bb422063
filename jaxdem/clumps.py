"""Rigid multisphere bodies ("clumps"): several spheres moving as one rigid body.

A clump b has its centre of mass X_b, orientation quaternion q_b = (w, x, y, z) (body -> world),
velocity V_b, world-frame angular momentum L_b, mass M_b and principal moments I_b (3,) (the
body frame is the principal frame). Member sphere k of body b sits at the body-frame offset
s_k from the centre of mass, so
    x_k = X_b + R(q_b) s_k,   v_k = V_b + w_b x (R s_k),   w_k = w_b,
    w_b = R diag(1/I_b) R^T L_b.
Members are ordinary spheres for contacts (``Particles.body`` = b, so members of one clump never
touch each other); the loads on the body are the sums over its members (``segment_sum``):
    F_b = sum_k (f_k - m_k g) + M_b g,    T_b = sum_k (t_k + r_k x (f_k - m_k g)),  r_k = x_k - X_b,
gravity acting at the centre of mass (so member mass shares that do not balance about the
centre of mass add no spurious torque).

Integration: velocity Verlet on (V, L) with a second-order rotation update ("implicit
midpoint" in the angular velocity, as Omelyan / Johnson et al. 2008 for quaternions):
    V += dt/2 F/M,  L += dt/2 T;
    X += dt V;  w0 = w(q, L);  q_h = exp(dt/2 w0) q;  w_h = w(q_h, L);  q <- exp(dt w_h) q;
    (forces at the new positions)  V += dt/2 F/M,  L += dt/2 T.
In free flight L is exactly constant and the rotational energy is conserved to O(dt^2).

Mass properties: ``mass_properties`` integrates the union of the member spheres on a voxel
grid (overlapping spheres are counted once), or takes them from an analytic shape the clump
stands for (``ellipsoid_mass_properties``) when the spheres only model the contact surface.

Shapes: N sphere slots, B body slots (static); inactive bodies keep their state. Members of a
body are active together.

In the composed step this is the module ``MODULE`` (``modules``), last in the tuple because it
makes the members follow their bodies and the bodies follow what other modules did to their
members: phase 0 switches on a body whose members were switched on (the factory: at the
members' velocity, no spin), phase 1 kicks and drifts the bodies and places the members,
phase 3b sums the members' loads onto the bodies (``body_loads``), phase 4 kicks and places
again, phase 6 switches off a body none of whose members is active any more (the device's
outlets), with no velocity or angular momentum.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import modules
from .errors import ConfigError
from .pytree import pytree_dataclass, replace


@pytree_dataclass
class ClumpParams:
    """Constant description of the bodies; ``mixture.clumps_params(system)``."""

    body: jnp.ndarray  # (N,) int32 body of each sphere, B for spheres that are not in a clump
    offset: jnp.ndarray  # (N, 3) body-frame offset of each member from its body's centre of mass
    mass: jnp.ndarray  # (B,) kg
    inertia: jnp.ndarray  # (B, 3) principal moments (kg m^2)

    @property
    def count(self) -> int:
        return self.mass.shape[0]


@pytree_dataclass
class ClumpState:
    """Rigid-body state of the bodies; ``mixture.clumps_state(system, state)``."""

    pos: jnp.ndarray  # (B, 3) centre of mass
    quat: jnp.ndarray  # (B, 4) unit quaternion (w, x, y, z), body -> world
    vel: jnp.ndarray  # (B, 3)
    angmom: jnp.ndarray  # (B, 3) angular momentum about the centre of mass, world frame
    force: jnp.ndarray  # (B, 3) total force of the last evaluation (gravity included)
    torque: jnp.ndarray  # (B, 3) torque about the centre of mass of the last evaluation
    active: jnp.ndarray  # (B,) bool


# ---------------------------------------------------------------- quaternions

def quat_multiply(a, b):
    """Hamilton product a b of (..., 4) quaternions (w, x, y, z)."""
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - jnp.sum(av * bv, -1, keepdims=True)
    v = aw * bv + bw * av + jnp.cross(av, bv)
    return jnp.concatenate([w, v], -1)


def quat_to_matrix(q):
    """(..., 3, 3) rotation matrices of unit quaternions (..., 4)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = jnp.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)
    return r.reshape(q.shape[:-1] + (3, 3))


def quat_from_rotvec(v):
    """exp of a rotation vector (..., 3) as a unit quaternion; finite gradient at v = 0."""
    sq = jnp.sum(v * v, -1, keepdims=True)
    small = sq < 1e-24
    th = jnp.sqrt(jnp.where(small, 1.0, sq))
    half = 0.5 * th
    # sin(th/2)/th -> 1/2 - th^2/48 as th -> 0.
    s = jnp.where(small, 0.5 - sq / 48.0, jnp.sin(half) / th)
    c = jnp.where(small, 1.0 - sq / 8.0, jnp.cos(half))
    return jnp.concatenate([c, s * v], -1)


def quat_from_matrix_np(r) -> np.ndarray:
    """Host-side unit quaternion (w, x, y, z) of a proper rotation matrix (Shepperd's method)."""
    r = np.asarray(r, float)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        k = int(np.argmax(np.diag(r)))
        a, b, c = k, (k + 1) % 3, (k + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[a, a] - r[b, b] - r[c, c])
        q = np.zeros(4)
        q[0] = (r[c, b] - r[b, c]) / s
        q[1 + a] = 0.25 * s
        q[1 + b] = (r[a, b] + r[b, a]) / s
        q[1 + c] = (r[a, c] + r[c, a]) / s
    q = np.asarray(q, float)
    return q / np.linalg.norm(q) * (1.0 if q[0] >= 0 else -1.0)


def random_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4) uniformly distributed random orientations (Shoemake 1992)."""
    u1, u2, u3 = rng.random((3, n))
    a, b = np.sqrt(1 - u1), np.sqrt(u1)
    return np.stack([a * np.sin(2 * np.pi * u2), a * np.cos(2 * np.pi * u2), b * np.sin(2 * np.pi * u3),
                     b * np.cos(2 * np.pi * u3)], 1)[:, [3, 0, 1, 2]]


# ---------------------------------------------------------------- mass properties (host side)

def mass_properties(centres, radii, density: float, voxel: float | None = None):
    """Mass, centre of mass (3,) and inertia tensor (3, 3) about it of the UNION of spheres.

    Midpoint-rule integration on a voxel grid of edge ``voxel`` (default min radius / 40): the
    relative error is O((voxel / R)^2) for mass and inertia.
    """
    c = np.asarray(centres, float).reshape(-1, 3)
    r = np.asarray(radii, float).reshape(-1)
    if (r <= 0).any():
        raise ConfigError(f"radii: must be > 0, got {r.min()}")
    h = float(r.min() / 40.0 if voxel is None else voxel)
    lo, hi = (c - r[:, None]).min(0), (c + r[:, None]).max(0)
    axes = [np.arange(l + 0.5 * h, u, h) for l, u in zip(lo, hi)]
    m = 0.0
    s1 = np.zeros(3)
    s2 = np.zeros((3, 3))
    dv = h ** 3
    # Slab by slab in x keeps the memory bounded.
    yy, zz = np.meshgrid(axes[1], axes[2], indexing="ij")
    yz = np.stack([yy.ravel(), zz.ravel()], 1)
    for x in axes[0]:
        inside = np.zeros(len(yz), bool)
        for ck, rk in zip(c, r):
            dx2 = (x - ck[0]) ** 2
            if dx2 > rk * rk:
                continue
            inside |= (yz[:, 0] - ck[1]) ** 2 + (yz[:, 1] - ck[2]) ** 2 <= rk * rk - dx2
        pts = np.column_stack([np.full(inside.sum(), x), yz[inside]])
        m += len(pts)
        s1 += pts.sum(0)
        s2 += pts.T @ pts
    mass = density * m * dv
    com = s1 / m
    second = density * dv * s2 - mass * np.outer(com, com)  # sum rho x x^T about the COM
    inertia = np.trace(second) * np.eye(3) - second
    return mass, com, inertia


def ellipsoid_mass_properties(semi_axes, density: float):
    """Mass and principal moments of a solid ellipsoid with semi-axes (a, b, c):
    M = 4/3 pi a b c rho, I = M/5 (b^2 + c^2, a^2 + c^2, a^2 + b^2)."""
    a, b, c = (float(v) for v in semi_axes)
    mass = density * 4.0 / 3.0 * np.pi * a * b * c
    return mass, mass / 5.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])


def principal_frame(inertia_tensor):
    """Principal moments (3,) ascending and the rotation (3, 3) whose columns are the principal
    axes (det = +1).

    An eigenvector's sign is arbitrary and LAPACK kernels (chosen per CPU) pick it differently,
    so the frame is made canonical: the largest-magnitude component of the first two axes is
    positive and the third is their cross product. Equal moments leave the frame inside their
    eigenspace as arbitrary as any frame is for such a body."""
    w, v = np.linalg.eigh(np.asarray(inertia_tensor, float))
    for k in range(2):
        if v[np.argmax(np.abs(v[:, k])), k] < 0:
            v[:, k] = -v[:, k]
    v[:, 2] = np.cross(v[:, 0], v[:, 1])
    return w, v


# ---------------------------------------------------------------- assembling

def make_clumps(body, offset, mass, inertia, pos, quat, vel=None, angvel=None, active=None, dtype=jnp.float32):
    """``(ClumpParams, ClumpState)`` from per-sphere ``body`` (N,) (-1: not in a clump) and
    body-frame ``offset`` (N, 3), per-body ``mass`` (B,), principal ``inertia`` (B, 3), centre
    ``pos`` (B, 3), ``quat`` (B, 4), world ``vel`` and ``angvel`` (B, 3), ``active`` (B,).

    Raises ConfigError naming the field for body indices outside -1..B-1, a body without
    members, non-positive mass or moments, or a non-unit quaternion.
    """
    mass = np.asarray(mass, float).reshape(-1)
    nb = mass.shape[0]
    body = np.asarray(body, np.int64).reshape(-1)
    n = body.shape[0]
    if ((body < -1) | (body >= nb)).any():
        k = int(np.argmax((body < -1) | (body >= nb)))
        raise ConfigError(f"body: sphere {k} has body {body[k]}, allowed -1..{nb - 1}")
    counts = np.bincount(body[body >= 0], minlength=nb)
    if nb and (counts == 0).any():
        raise ConfigError(f"body: body {int(np.argmax(counts == 0))} has no member spheres")
    inertia = np.asarray(inertia, float).reshape(nb, 3)
    if not (mass > 0).all():
        raise ConfigError(f"mass: must be > 0, body {int(np.argmax(~(mass > 0)))} has {mass[~(mass > 0)][0]}")
    if not (inertia > 0).all():
        raise ConfigError(f"inertia: principal moments must be > 0, body {int(np.argmax(~(inertia > 0).all(1)))}")
    quat = np.asarray(quat, float).reshape(nb, 4)
    if nb and np.abs(np.linalg.norm(quat, axis=1) - 1.0).max() > 1e-6:
        raise ConfigError("quat: orientations must be unit quaternions")
    vel = np.zeros((nb, 3)) if vel is None else np.asarray(vel, float).reshape(nb, 3)
    angvel = np.zeros((nb, 3)) if angvel is None else np.asarray(angvel, float).reshape(nb, 3)
    active = np.ones(nb, bool) if active is None else np.asarray(active, bool).reshape(nb)
    w, x, y, z = quat.T
    rot = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                    2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                    2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(nb, 3, 3)
    # L = R diag(I) R^T w
    angmom = np.einsum("bij,bj,bkj,bk->bi", rot, inertia, rot, angvel) if nb else np.zeros((0, 3))
    f = lambda a: jnp.asarray(a, dtype)
    params = ClumpParams(body=jnp.asarray(np.where(body >= 0, body, nb), jnp.int32),
                         offset=f(np.asarray(offset, float).reshape(n, 3)), mass=f(mass), inertia=f(inertia))
    state = ClumpState(pos=f(np.asarray(pos, float).reshape(nb, 3)), quat=f(quat), vel=f(vel), angmom=f(angmom),
                       force=f(np.zeros((nb, 3))), torque=f(np.zeros((nb, 3))), active=jnp.asarray(active))
    return params, state


# ---------------------------------------------------------------- dynamics (jittable)

def angular_velocity(params: ClumpParams, cs: ClumpState, quat=None):
    """(B, 3) world angular velocity w = R diag(1/I) R^T L."""
    r = quat_to_matrix(cs.quat if quat is None else quat)
    body_l = jnp.einsum("bji,bj->bi", r, cs.angmom)
    return jnp.einsum("bij,bj->bi", r, body_l / params.inertia)


def member_mask(params: ClumpParams) -> jnp.ndarray:
    """(N,) bool, the sphere belongs to a clump."""
    return params.body < params.count


def place_members(params: ClumpParams, cs: ClumpState, p):
    """Particles with every member's position, velocity and spin derived from its body."""
    nb = params.count
    mem = member_mask(params)
    b = jnp.where(mem, params.body, 0)
    if nb == 0:
        return p
    r = quat_to_matrix(cs.quat)[b]
    arm = jnp.einsum("nij,nj->ni", r, params.offset)
    w = angular_velocity(params, cs)[b]
    m = mem[:, None]
    return replace(p, pos=jnp.where(m, cs.pos[b] + arm, p.pos),
                   vel=jnp.where(m, cs.vel[b] + jnp.cross(w, arm), p.vel),
                   angvel=jnp.where(m, w, p.angvel))


def body_loads(params: ClumpParams, cs: ClumpState, p, force, torque, gravity):
    """(F, T) of each body (B, 3) from the members' forces/torques (gravity moved to the COM)."""
    nb = params.count
    mem = member_mask(params) & p.active
    seg = jnp.where(mem, params.body, nb)
    f_contact = force - p.mass[:, None] * gravity
    arm = p.pos - cs.pos[jnp.where(mem, params.body, 0)]
    f_contact = jnp.where(mem[:, None], f_contact, 0.0)
    t = jnp.where(mem[:, None], torque + jnp.cross(arm, f_contact), 0.0)
    fb = jax.ops.segment_sum(f_contact, seg, nb + 1)[:nb] + params.mass[:, None] * gravity
    tb = jax.ops.segment_sum(t, seg, nb + 1)[:nb]
    act = cs.active[:, None]
    return jnp.where(act, fb, 0.0), jnp.where(act, tb, 0.0)


def kick(params: ClumpParams, cs: ClumpState, h) -> ClumpState:
    """V += h F / M, L += h T (h = dt/2) for the active bodies."""
    act = cs.active[:, None]
    return replace(cs, vel=cs.vel + jnp.where(act, h * cs.force / params.mass[:, None], 0.0),
                   angmom=cs.angmom + jnp.where(act, h * cs.torque, 0.0))


def drift(params: ClumpParams, cs: ClumpState, dt) -> ClumpState:
    """X += dt V and the second-order quaternion update (module docstring)."""
    act = cs.active[:, None]
    w0 = angular_velocity(params, cs)
    q_half = quat_multiply(quat_from_rotvec(0.5 * dt * w0), cs.quat)
    w_half = angular_velocity(params, cs, q_half)
    q = quat_multiply(quat_from_rotvec(dt * w_half), cs.quat)
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return replace(cs, pos=jnp.where(act, cs.pos + dt * cs.vel, cs.pos), quat=jnp.where(act, q, cs.quat))


def kinetic_energy(params: ClumpParams, cs: ClumpState) -> jnp.ndarray:
    """Translational + rotational kinetic energy of the active bodies (1/2 M V^2 + 1/2 L.w)."""
    w = angular_velocity(params, cs)
    e = 0.5 * params.mass * jnp.sum(cs.vel ** 2, 1) + 0.5 * jnp.sum(cs.angmom * w, 1)
    return jnp.sum(jnp.where(cs.active, e, 0.0))


def activate(params: ClumpParams, cs: ClumpState, mask, pos, quat, vel):
    """Switch bodies in ``mask`` (B,) on at ``pos``/``quat`` with velocity ``vel`` and no spin."""
    m = mask[:, None]
    return replace(cs, pos=jnp.where(m, pos, cs.pos), quat=jnp.where(m, quat, cs.quat),
                   vel=jnp.where(m, vel, cs.vel), angmom=jnp.where(m, 0.0, cs.angmom),
                   force=jnp.where(m, 0.0, cs.force), torque=jnp.where(m, 0.0, cs.torque),
                   active=cs.active | mask)


# ---------------------------------------------------------------- the module

def members_active(params: ClumpParams, p) -> jnp.ndarray:
    """(B,) bool: some member of the body is active."""
    nb = params.count
    seg = jnp.where(member_mask(params), params.body, nb)
    return jax.ops.segment_max(p.active.astype(jnp.int32), seg, nb + 1)[:nb] > 0


def _init(params: ClumpParams, particles):
    raise ConfigError("clumps: a clump state carries the bodies' orientations, which the particles do not give; "
                      "build it with clumps.make_clumps and pass (MODULE, params, state)")


def _feed(params: ClumpParams, cs: ClumpState, p, ctx):
    if params.count == 0:
        return p, cs
    nb, n = params.count, p.capacity
    new = ~cs.active & members_active(params, p)
    # a member's velocity is its body's: members are inserted with the feed velocity and no spin
    seg = jnp.where(member_mask(params), params.body, nb)
    first = jax.ops.segment_min(jnp.arange(n, dtype=jnp.int32), seg, nb + 1)[:nb]
    first = jnp.clip(first, 0, n - 1)
    vel = p.vel[first]
    # A feeder that put the body in another cell than planned (``factory`` with ``free_cells``)
    # moved its members by whole cells: the body follows its first member. Within 1 um of the
    # planned place the planned state is kept as it is (bit for bit).
    arm = jnp.einsum("bij,bj->bi", quat_to_matrix(cs.quat), params.offset[first])
    moved_to = p.pos[first] - arm
    moved = jnp.max(jnp.abs(moved_to - cs.pos), axis=1) > 1e-6
    pos = jnp.where(moved[:, None], moved_to, cs.pos)
    return p, activate(params, cs, new, pos, cs.quat, vel)


def _drift(params: ClumpParams, cs: ClumpState, p, ctx):
    cs = drift(params, kick(params, cs, 0.5 * ctx.dt), ctx.dt)
    return place_members(params, cs, p), cs


def _loads(params: ClumpParams, cs: ClumpState, p, force, torque, ctx):
    fb, tb = body_loads(params, cs, p, force, torque, ctx.system.gravity)
    return replace(cs, force=fb, torque=tb)


def _kick(params: ClumpParams, cs: ClumpState, p, ctx):
    cs = kick(params, cs, 0.5 * ctx.dt)
    return place_members(params, cs, p), cs


def _after(params: ClumpParams, cs: ClumpState, p, ctx):
    if params.count == 0:
        return p, cs, modules.NO_FLAG
    gone = (cs.active & ~members_active(params, p))[:, None]
    cs = replace(cs, active=cs.active & ~gone[:, 0], vel=jnp.where(gone, 0.0, cs.vel),
                 angmom=jnp.where(gone, 0.0, cs.angmom))
    return p, cs, modules.NO_FLAG


#: The clumps in the composed step (``modules``): parameters ``ClumpParams``, state ``ClumpState``.
MODULE = modules.module(init=_init, feed=_feed, drift=_drift, loads=_loads, kick=_kick, after=_after)
