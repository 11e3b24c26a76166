"""Particle state: rigid spheres with 3 translational and 3 rotational degrees of freedom."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxdem._pytree import pytree_dataclass


@pytree_dataclass
class Particles:
    """N rigid spheres (SI units).

    pos:     (N, 3) m        centre positions
    vel:     (N, 3) m/s      velocities (leapfrog: at the half step)
    omega:   (N, 3) rad/s    angular velocities (half step)
    radius:  (N,) m
    mass:    (N,) kg         (density-scaled where density scaling is on)
    inertia: (N,) kg m^2     moment of inertia of a solid sphere, 2/5 m R^2
    """

    pos: jnp.ndarray
    vel: jnp.ndarray
    omega: jnp.ndarray
    radius: jnp.ndarray
    mass: jnp.ndarray
    inertia: jnp.ndarray

    @property
    def n(self) -> int:
        return self.pos.shape[0]


def make_particles(pos, radius, density: float = 2000.0, dtype=jnp.float64) -> Particles:
    """Spheres at rest with the given centres (N, 3) m, radii (N,) m and density (kg/m^3)."""
    pos = np.asarray(pos, dtype=np.float64)
    radius = np.asarray(radius, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos must have shape (N, 3), got {pos.shape}")
    if radius.shape != (pos.shape[0],):
        raise ValueError(f"radius must have shape ({pos.shape[0]},), got {radius.shape}")
    if not np.all(np.isfinite(pos)):
        raise ValueError("pos contains non-finite values")
    if not np.all(radius > 0):
        bad = int(np.argmin(radius))
        raise ValueError(f"radius must be positive, got {radius[bad]!r} for particle {bad}")
    if not density > 0:
        raise ValueError(f"density must be positive, got {density!r} kg/m^3")
    mass = density * 4.0 / 3.0 * np.pi * radius**3
    inertia = 0.4 * mass * radius**2
    z = np.zeros_like(pos)
    return Particles(
        pos=jnp.asarray(pos, dtype), vel=jnp.asarray(z, dtype), omega=jnp.asarray(z, dtype),
        radius=jnp.asarray(radius, dtype), mass=jnp.asarray(mass, dtype), inertia=jnp.asarray(inertia, dtype),
    )


def cast(tree, dtype):
    """Cast every floating leaf of a pytree to ``dtype`` (integers and bools untouched)."""
    import jax

    def f(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(f, tree)
