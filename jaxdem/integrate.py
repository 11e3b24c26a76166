"""Leapfrog (central-difference) integration with PFC's local non-viscous damping."""
from __future__ import annotations

import jax.numpy as jnp

from jaxdem.state import Particles


def local_damping(force: jnp.ndarray, vel: jnp.ndarray, alpha, inertia=None, dt=None,
                  smoothing: float = 0.0) -> jnp.ndarray:
    """PFC local damping on each degree of freedom: F - alpha |F| sign(v).

    force, vel: (N, 3); alpha dimensionless in [0, 1). Returns the damped force.
    The damping force opposes the motion and is proportional to the unbalanced force,
    so it vanishes in equilibrium and needs no velocity scale.

    ``smoothing`` = kappa > 0 (needs ``inertia`` (N,) kg or kg m^2 and ``dt`` s) replaces
    sign(v) by x / sqrt(F^2 + x^2), x = inertia v / (kappa dt), the force that stops the
    degree of freedom in kappa steps. It differs from sign(v) only while |v| is within
    about kappa steps' worth of velocity change of zero (a reversal), where it acts as a
    viscous term. Reverse-mode gradients need it: sign(v) has zero derivative, so the
    tangent dynamics misses the jump at each reversal and grows exponentially (a
    parametric instability of the linearised damping). Use kappa >= alpha / 2 (the
    viscous rate alpha / kappa per step must stay below 2); kappa -> 0 is PFC's law.
    """
    if not smoothing:
        return force - alpha * jnp.abs(force) * jnp.sign(vel)
    a = jnp.abs(force)
    x = vel * (inertia / (smoothing * dt))[:, None]
    r2 = a * a + x * x
    ok = r2 > 0
    # |g| <= |F| and both partial derivatives of g are bounded by 1 (finite at F = v = 0).
    g = jnp.where(ok, a * x / jnp.sqrt(jnp.where(ok, r2, 1.0)), 0.0)
    return force - alpha * g


def leapfrog(p: Particles, force: jnp.ndarray, moment: jnp.ndarray, dt, alpha,
             smoothing: float = 0.0) -> Particles:
    """Advance velocities by a full step and positions by dt (velocities at half steps).

    force (N, 3) N and moment (N, 3) N m are the undamped sums over contacts.
    Spheres have isotropic inertia, so no gyroscopic term appears. ``smoothing``: see
    ``local_damping`` (0: PFC's law).
    """
    f = local_damping(force, p.vel, alpha, p.mass, dt, smoothing)
    m = local_damping(moment, p.omega, alpha, p.inertia, dt, smoothing)
    vel = p.vel + f * (dt / p.mass)[:, None]
    omega = p.omega + m * (dt / p.inertia)[:, None]
    return p.replace(pos=p.pos + vel * dt, vel=vel, omega=omega)
