"""Rolling friction, EDEM "type A" (constant directional torque; LIGGGHTS ``rolling_friction cdt``).

    tau_i = -mu_r * F_n * R_i * w_hat,    tau_j = +mu_r * F_n * R_j * w_hat,
with F_n the normal load of the contact (``Accum.load``), R_i, R_j the radii (distance of the
contact point from the centres) and w_hat the unit vector of the relative angular velocity
w_i - w_j (for a wall, w_j is the wall's angular velocity). Source: EDEM Theory Reference Guide,
"Rolling friction, type A"; Ai, Chen, Rotter & Ooi (2011), model A.

w_hat is discontinuous at w = 0 (a resting sphere chatters at +-dt*tau/I about zero spin). With
``smooth = s > 0`` (rad/s) w_hat = w / sqrt(|w|^2 + s^2), continuous and differentiable.
"""
from __future__ import annotations

import jax.numpy as jnp

from ..pytree import pytree_dataclass, static_field
from .base import ROLLING, Accum, ContactHistory, ContactInput, safe_norm


@pytree_dataclass
class RollingTypeA:
    """The type A torque pair of the module docstring; ``smooth`` (rad/s, static) > 0 rounds
    w_hat near zero spin. Shapes: one contact, scalars and (3,) vectors."""

    smooth: float = static_field(default=0.0)
    stage: int = static_field(default=ROLLING)

    def __call__(self, ci: ContactInput, acc: Accum, history: ContactHistory):
        w = ci.omega_rel
        if self.smooth > 0:
            w_hat = w / jnp.sqrt(jnp.sum(w * w) + self.smooth ** 2)
        else:
            mag = safe_norm(w)
            w_hat = jnp.where(mag > 0, w / jnp.where(mag > 0, mag, 1.0), 0.0)
        tau = ci.rolling_friction * acc.load * w_hat
        rj = jnp.where(jnp.isfinite(ci.radius_j), ci.radius_j, 0.0)
        return acc._replace(torque_i=acc.torque_i - ci.radius_i * tau,
                            torque_j=acc.torque_j + rj * tau), history
