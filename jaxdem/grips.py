"""Rigid grips: groups of particles moved together as one rigid body (no rotation).

A grip is what a shear box or a loading cap is to the sample it holds: its member
particles move with one velocity, set per axis either

* prescribed (velocity control, e.g. the shear displacement of a direct shear box), or
* by Newton's law of the whole grip under an external load (force control, e.g. a
  constant normal load: a dead weight): M dv/dt = F_contact + F_load, with PFC's local
  damping on the grip's degree of freedom, so no stiffness estimate is needed (a servo
  would need the joint's stress-dependent stiffness).

The contact force on a grip (its members' summed forces from the rest of the sample
and from each other, the latter cancelling) is recorded every step: it is the
machine's reaction (the shear force, the normal force). Members never rotate.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem._pytree import pytree_dataclass
from jaxdem.integrate import local_damping
from jaxdem.state import Particles


@pytree_dataclass
class Grips:
    """G rigid grips (SI units).

    member:      (N,) int32   grip of each particle, -1 for free particles
    velocity:    (G, 3) m/s   grip velocity (prescribed axes keep it)
    prescribed:  (G, 3) bool  per axis: True = velocity control, False = force control
    load:        (G, 3) N     external force on the grip along force-controlled axes
    mass:        (G,) kg      summed member mass
    force:       (G, 3) N     contact force on the grip at the last step (its members' sum)
    displacement:(G, 3) m     grip displacement since insertion
    """

    member: jnp.ndarray
    velocity: jnp.ndarray
    prescribed: jnp.ndarray
    load: jnp.ndarray
    mass: jnp.ndarray
    force: jnp.ndarray
    displacement: jnp.ndarray


def make_grips(member, mass, velocity=None, prescribed=None, load=None, dtype=jnp.float64) -> Grips:
    """Grips from a member index per particle (N,) int (-1: free) and particle masses (N,) kg.

    velocity (G, 3) m/s, prescribed (G, 3) bool (default: every axis prescribed, at rest),
    load (G, 3) N (default zero). Raises ValueError on an empty grip or bad shapes.
    """
    member = np.asarray(member, np.int64)
    mass = np.asarray(mass, np.float64)
    if member.ndim != 1 or mass.shape != member.shape:
        raise ValueError(f"grips: member {member.shape} and mass {mass.shape} must both be (N,)")
    g = int(member.max()) + 1 if member.size and member.max() >= 0 else 0
    if g == 0:
        raise ValueError("grips: no particle is a member of any grip")
    counts = np.bincount(member[member >= 0], minlength=g)
    if np.any(counts == 0):
        raise ValueError(f"grips: grip {int(np.argmin(counts))} has no members")
    if np.any(member < -1):
        raise ValueError("grips: member indices must be -1 (free) or 0..G-1")

    def arr(x, default, dt):
        a = np.broadcast_to(np.asarray(default if x is None else x), (g, 3))
        return jnp.asarray(a, dt)

    m = np.bincount(member[member >= 0], weights=mass[member >= 0], minlength=g)
    return Grips(
        member=jnp.asarray(member, jnp.int32), velocity=arr(velocity, 0.0, dtype),
        prescribed=arr(prescribed, True, bool), load=arr(load, 0.0, dtype), mass=jnp.asarray(m, dtype),
        force=jnp.zeros((g, 3), dtype), displacement=jnp.zeros((g, 3), dtype),
    )


def advance(grips: Grips, old: Particles, new: Particles, force: jnp.ndarray, dt, alpha) -> tuple[Particles, Grips]:
    """Move the members rigidly: new grip velocities, then members' positions from the
    positions before the step (``old``), overriding the free integrator's result (``new``).

    force (N, 3) N: the undamped contact forces on every particle this step.
    """
    g = grips.mass.shape[0]
    on = grips.member >= 0
    idx = jnp.where(on, grips.member, g)  # free particles go to a dropped segment
    f_grip = jax.ops.segment_sum(force, idx, num_segments=g + 1)[:g]
    total = f_grip + jnp.where(grips.prescribed, 0.0, grips.load)
    damped = local_damping(total, grips.velocity, alpha)  # PFC's law on the grip's degrees of freedom
    v_free = grips.velocity + damped * (dt / grips.mass)[:, None]
    vel_g = jnp.where(grips.prescribed, grips.velocity, v_free)
    v_member = vel_g[jnp.maximum(grips.member, 0)]
    vel = jnp.where(on[:, None], v_member, new.vel)
    pos = jnp.where(on[:, None], old.pos + v_member * dt, new.pos)
    omega = jnp.where(on[:, None], 0.0, new.omega)
    return new.replace(pos=pos, vel=vel, omega=omega), grips.replace(
        velocity=vel_g, force=f_grip, displacement=grips.displacement + vel_g * dt)
