"""Joint sides checking (docs/model.md §6, JSC; Bahaaddini et al. 2013), as pure functions.

Joint geometry has one definition, ``criteria.joints`` (``JointSet``, ``joint_planes``);
this module only turns it into planes for the engine and tells, for each pair, which
joint it crosses:

* ``planes_for(joint_sets, lo, hi)``: every plane of every set, (normals (J, 3), points (J, 3)).
* ``sides(pos, planes)``: at joint insertion, the side of each plane each particle lies
  on, (N, J) int8 +1 / -1. Record it once and keep it for the whole run.
* ``pair_joint(i, j, sides)``: for each pair of a (re)built list, the joint it crosses
  (its two particles have opposite sides), -1 if none. Calling it on every new list with
  the insertion-time sides gives contacts that form late in the run (blocks sliding)
  the joint law too, and is also how the genesis leaves out bonds across joints.
* ``pair_normal(joint, normals)``: the (P, 3) joint normal per pair for
  ``smooth_joint.History.normal`` (zero rows where joint = -1).
* ``Joints``: the planes, the insertion sides and the joint history a ``SimState`` carries;
  ``jaxdem.scene.install_joints`` inserts them into a state (host side, once).

A pair that crosses two joints (its particles lie near the intersection line of two
planes, within a particle diameter) gets the FIRST of them in the order of
``planes_for`` (sets in the order given, then the joints of a set). The choice is a pure
function of the two particles' insertion sides, so a contact keeps its joint across
neighbour-list rebuilds however far the blocks slide (a rule that used current
positions, such as the plane nearest the contact point, could switch a live contact's
normal mid-run); near the intersection either plane is an equally local approximation,
and the user sets the priority by the order of the sets.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp

from criteria.joints import JointSet, joint_planes
from jaxdem._pytree import pytree_dataclass, static_field
from jaxdem.laws import smooth_joint


@pytree_dataclass
class Joints:
    """Joint planes inserted into a sample (docs/model.md §6), J planes, P pair slots.

    normals:  (J, 3)  unit normals of the planes (``jaxdem.joints.planes_for``)
    sides:    (N, J) int8 side of each plane of every particle, recorded at insertion
    history:  smooth_joint.History (P), keyed by the neighbour-list pair like ``contacts``
    checking: static; True (joint sides checking, JSC): every step, every pair whose two
              particles have opposite insertion sides gets the joint law (contacts that
              form late included). False (PFC without JSC): only pairs in the list at
              insertion keep the joint law; pairs that meet later get the rock contact
              and interlock (the artefact JSC cures; kept to show it).
    """

    normals: jnp.ndarray
    sides: jnp.ndarray
    history: smooth_joint.History
    checking: bool = static_field(default=True)


def as_joint_sets(joint_sets) -> tuple[JointSet, ...]:
    """Validated ``JointSet`` tuple from JointSet items or mappings of their fields (as read
    from a TOML table or JSON). A label string such as '030/45' is refused with a pointer to
    ``criteria.joints.parse_system`` (it would otherwise be iterated character by character)."""
    if isinstance(joint_sets, (str, bytes)):
        raise ValueError(f"joint sets {joint_sets!r} is a string; build them with "
                         "criteria.joints.parse_system(label, spacing_m, count)")
    if isinstance(joint_sets, (JointSet, Mapping)):
        joint_sets = (joint_sets,)
    out = []
    for k, js in enumerate(joint_sets):
        if isinstance(js, Mapping):
            js = JointSet(**js)
        elif not isinstance(js, JointSet):
            raise ValueError(f"joint set {k} is {js!r}, not a JointSet or a mapping of its fields")
        out.append(js)
    return tuple(out)


def planes_for(joint_sets: Sequence[JointSet | Mapping], lo, hi) -> tuple[jax.Array, jax.Array]:
    """All joint planes of ``joint_sets`` in the box [lo, hi] (m).

    Each item is a ``criteria.joints.JointSet`` or a mapping of its fields (as read from
    a TOML table), validated by ``JointSet`` (its ValueError names the bad value).
    Only persistent joints are supported (disc joints raise ValueError).
    Returns (normals (J, 3), points (J, 3)), J the total number of joints.
    """
    normals, points = [], []
    for k, js in enumerate(as_joint_sets(joint_sets)):
        if not js.persistent:
            raise ValueError(f"planes_for: joint set {k} ({js.label}) has disc radius {js.radius_m} m; "
                             "joint sides checking supports persistent joints only")
        n, p = joint_planes(js, lo, hi)
        normals.append(n)
        points.append(p)
    if not normals:
        return jnp.zeros((0, 3)), jnp.zeros((0, 3))
    return jnp.concatenate(normals), jnp.concatenate(points)


@jax.jit
def sides(pos: jax.Array, planes: tuple[jax.Array, jax.Array]) -> jax.Array:
    """Side of each plane for each particle centre: sign((x - x0) . n), (N, J) int8.

    pos: (N, 3) m; planes: (normals (J, 3), points (J, 3)). A centre exactly on a plane
    counts as +1, so every particle has a side.
    """
    normals, points = planes
    d = pos @ normals.T - jnp.sum(points * normals, axis=-1)
    return jnp.where(d < 0, -1, 1).astype(jnp.int8)


@jax.jit
def pair_joint(i: jax.Array, j: jax.Array, sides: jax.Array) -> jax.Array:
    """Index (P,) int32 of the joint each pair (i, j) crosses, -1 if none; the first joint
    where a pair crosses several (see the module docstring). Padded slots (i = j) give -1."""
    if sides.shape[1] == 0:
        return jnp.full(i.shape, -1, jnp.int32)
    cross = sides[i] != sides[j]
    return jnp.where(jnp.any(cross, axis=-1), jnp.argmax(cross, axis=-1), -1).astype(jnp.int32)


@jax.jit
def pair_normal(joint: jax.Array, normals: jax.Array) -> jax.Array:
    """Joint unit normal (P, 3) of each pair, zero where ``joint`` is -1."""
    if normals.shape[0] == 0:
        return jnp.zeros(joint.shape + (3,), normals.dtype)
    return jnp.where((joint >= 0)[:, None], normals[jnp.maximum(joint, 0)], 0.0)
