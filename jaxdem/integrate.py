"""Leapfrog (central-difference) integration with PFC's local non-viscous damping."""
from __future__ import annotations

import jax.numpy as jnp

from jaxdem.state import Particles


def local_damping(force: jnp.ndarray, vel: jnp.ndarray, alpha) -> jnp.ndarray:
    """PFC local damping on each degree of freedom: F - alpha |F| sign(v).

    force, vel: (N, 3); alpha dimensionless in [0, 1). Returns the damped force.
    The damping force opposes the motion and is proportional to the unbalanced force,
    so it vanishes in equilibrium and needs no velocity scale.
    """
    return force - alpha * jnp.abs(force) * jnp.sign(vel)


def leapfrog(p: Particles, force: jnp.ndarray, moment: jnp.ndarray, dt, alpha) -> Particles:
    """Advance velocities by a full step and positions by dt (velocities at half steps).

    force (N, 3) N and moment (N, 3) N m are the undamped sums over contacts.
    Spheres have isotropic inertia, so no gyroscopic term appears.
    """
    f = local_damping(force, p.vel, alpha)
    m = local_damping(moment, p.omega, alpha)
    vel = p.vel + f * (dt / p.mass)[:, None]
    omega = p.omega + m * (dt / p.inertia)[:, None]
    return p.replace(pos=p.pos + vel * dt, vel=vel, omega=omega)
