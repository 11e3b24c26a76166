"""The run's data, as pytrees: particles, bonds, the model and the whole simulation state.

* ``Particles``: N rigid spheres with 3 translational and 3 rotational degrees of freedom.
* ``Bonds``: the parallel bonds installed at genesis, with their history.
* ``Model``: micro-parameters and numerics of a run (its leaves are differentiable).
* ``SimState``: everything that evolves during a run (particles, walls, neighbour list,
  histories, bonds, joints, grips).
* ``StepInfo``: the diagnostics of one step.

The types of the parts (walls, neighbour list, laws' histories, joints, grips) are named
for annotations only, so this module imports none of the engine: every module may use it.
Assembly on the host (``init_state`` ...) is in ``jaxdem.scene``, the timestep in
``jaxdem.step``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem._pytree import pytree_dataclass, static_field

if TYPE_CHECKING:  # annotations only: these modules import this one
    from jaxdem.grips import Grips
    from jaxdem.joints import Joints
    from jaxdem.laws import linear_contact, parallel_bond, smooth_joint
    from jaxdem.neighbours import NeighbourList
    from jaxdem.walls import Walls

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


@pytree_dataclass
class Bonds:
    """Parallel bonds installed at genesis: a fixed list of B pairs (i < j) with their history.

    A bonded pair keeps its slot for the whole run, broken or not, and its linear contact
    (acting in parallel with the bond, and alone after the break) is evaluated there:
    the neighbour list excludes the bonded pairs (``NeighbourList.exclude``), so one
    geometry and one scatter row serve both laws of the pair.

    i, j:    (B,) int32 particle indices
    history: parallel_bond.History (B)
    contact: linear_contact.History (B), the contact's shear history (None: zero, filled
             in by ``scene.init_state``)
    """

    i: jnp.ndarray
    j: jnp.ndarray
    history: parallel_bond.History
    contact: linear_contact.History | None = None


@pytree_dataclass
class Model:
    """Micro-parameters and numerics of a run (a pytree: differentiable leaves).

    contact:      linear contact between spheres (docs/model.md §4)
    wall_contact: linear contact between spheres and walls
    bond:         linear parallel bond (docs/model.md §5)
    joint:        (modified) smooth joint (docs/model.md §6), used where the state has joints
    damping:      () local damping coefficient alpha (0.7 for quasi-static tests)
    dt:           () s timestep
    damping_smoothing: static kappa of ``integrate.local_damping`` (0: PFC's sign(v);
                  > 0 for reverse-mode gradients, see ``jaxdem.grad``)
    """

    contact: linear_contact.Params
    wall_contact: linear_contact.Params
    bond: parallel_bond.Params
    damping: jnp.ndarray
    dt: jnp.ndarray
    joint: smooth_joint.Params | None = None
    damping_smoothing: float = static_field(default=0.0)


@pytree_dataclass
class SimState:
    """Everything that evolves during a run.

    particles:     Particles (N)
    walls:         Walls (6), with their candidate spheres and sphere-wall shear history
    nlist:         NeighbourList (capacity P) of the unbonded pairs
    contacts:      linear_contact.History (P), keyed by the neighbour-list pair
    bonds:         Bonds (B)
    step:          () int32 number of steps taken
    time:          () s
    joints:        Joints or None (no joints: none of the joint code is traced)
    grips:         Grips or None (rigid groups of particles, e.g. shear boxes)
    """

    particles: Particles
    walls: Walls
    nlist: NeighbourList
    contacts: linear_contact.History
    bonds: Bonds
    step: jnp.ndarray
    time: jnp.ndarray
    joints: Joints | None = None
    grips: Grips | None = None


@pytree_dataclass
class StepInfo:
    """Diagnostics of one step (SI units).

    kinetic_energy:   () J   translational + rotational
    contact_energy:   () J   strain energy in sphere-sphere (rock and joint) and sphere-wall contacts
    bond_energy:      () J   strain energy in the parallel bonds
    unbalanced_ratio: ()     mean |net force| / mean |contact force| (PFC's equilibrium measure)
    max_step_disp:    () m   largest particle displacement in this step
    finite:           () bool every position and velocity finite
    """

    kinetic_energy: jnp.ndarray
    contact_energy: jnp.ndarray
    bond_energy: jnp.ndarray
    unbalanced_ratio: jnp.ndarray
    max_step_disp: jnp.ndarray
    finite: jnp.ndarray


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
    def f(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(f, tree)
