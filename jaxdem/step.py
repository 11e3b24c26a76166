"""One DEM timestep, ``step(state, model)``, as a list of stages (YADE's engine list).

Each line of ``step`` is one stage, a function of this module:

    rebuild          = neighbours.needs_rebuild(...)  # the collider's trigger (the list and the walls)
    nlist, carried   = collide(...)                   # unbonded candidate pairs: fixed capacity,
                                                      # overflow flag, per-pair history remapped by key
    spheres          = sphere_pairs(...)              # rock contact on the touching slots; with joints:
                                                      # rock contact or smooth joint on every slot
    bonded           = bonded_pairs(...)              # parallel bonds and their contact (fixed slots)
    wall             = wall_pairs(...)                # sphere-wall contacts of the refreshed candidates
    force, moment    = accumulate_forces(...)         # one chain of scatter-adds per quantity
    particles, grips = integrate_particles(...)       # leapfrog, local damping; rigid grips override
    walls            = advance_walls(...)             # wall reactions, servo, motion
    info             = diagnostics(...)               # energies, unbalanced ratio, largest displacement

The data types are in ``jaxdem.state``, the host-side assembly of a state in
``jaxdem.scene``, runs of many steps in ``jaxdem.run``.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxdem import geometry, integrate, neighbours
from jaxdem import grips as grips_mod
from jaxdem import joints as joints_mod
from jaxdem import walls as walls_mod
from jaxdem.geometry import PairGeometry
from jaxdem.grips import Grips
from jaxdem.joints import Joints
from jaxdem.laws import linear_contact, parallel_bond, smooth_joint
from jaxdem.laws.base import PairForces
from jaxdem.state import Bonds, Model, Particles, SimState, StepInfo


class SpherePairs(NamedTuple):
    """The unbonded sphere pairs of a step: geometry and forces (rock contact and joint law
    in one row per slot, the other law zero), new histories and the updated list."""

    geom: PairGeometry
    forces: PairForces
    contacts: linear_contact.History
    joints: Joints | None
    nlist: neighbours.NeighbourList


class BondedPairs(NamedTuple):
    """The bonded pairs of a step: one geometry, the contact and the bond forces, new bonds."""

    geom: PairGeometry
    contact: PairForces
    bond: PairForces
    bonds: Bonds


class WallPairs(NamedTuple):
    """The sphere-wall pairs of a step: geometry, forces, normal stiffness (K,), the walls
    with refreshed candidates and new shear history (not yet moved)."""

    geom: PairGeometry
    forces: PairForces
    stiffness: jnp.ndarray
    walls: walls_mod.Walls


def step(state: SimState, model: Model, rebuild: jnp.ndarray | None = None) -> tuple[SimState, StepInfo]:
    """Advance the whole system by one timestep ``model.dt``. Pure and jit-able.
    ``rebuild``: () bool, rebuild the neighbour list in this step whatever
    ``needs_rebuild`` says (a batch rebuilds its members together, ``jaxdem.batch``)."""
    p = state.particles
    if rebuild is None:
        rebuild = neighbours.needs_rebuild(state.nlist, p.pos, p.radius)
    nlist, carried = collide(state, rebuild)
    spheres = sphere_pairs(state, model, nlist, carried)
    bonded = bonded_pairs(state, model)
    wall = wall_pairs(state, model, rebuild)
    force, moment = accumulate_forces(p, spheres, bonded, wall)
    new_p, grips = integrate_particles(state, model, force, moment)
    walls = advance_walls(wall, p.n, model.dt)
    info = diagnostics(p, new_p, force, spheres, bonded, wall)
    return state.replace(
        particles=new_p, walls=walls, nlist=spheres.nlist, contacts=spheres.contacts, bonds=bonded.bonds,
        step=state.step + 1, time=state.time + model.dt, joints=spheres.joints, grips=grips,
    ), info


# ------------------------------------------------------------------ stages


def collide(state: SimState, rebuild: jnp.ndarray):
    """The neighbour list, rebuilt if ``rebuild``, and the per-pair history it carries by key:
    the contact history, with joints (contact history, joint history) (same pair keys).
    Returns (nlist, carried)."""
    p, joints = state.particles, state.joints
    carried = state.contacts if joints is None else (state.contacts, joints.history)
    return neighbours.update(state.nlist, p.pos, p.radius, carried, rebuild=rebuild)


def sphere_pairs(state: SimState, model: Model, nlist: neighbours.NeighbourList, carried) -> SpherePairs:
    """Forces of the unbonded pairs of ``nlist``, whose history ``carried`` comes from ``collide``.

    No joints: the linear contact on the touching slots only (``touching_contacts``), or on
    every slot where the list's contact capacity is its capacity. Joints: every slot (the
    joint law acts short of touching, within its gap tolerance, and keeps assignment data in
    slots that are apart); with joint sides checking the joint normal of every pair is
    recomputed from the insertion sides; each slot gets the rock contact or the joint law.
    """
    p, dt, joints = state.particles, model.dt, state.joints
    if joints is not None and model.joint is None:
        raise ValueError("the state has joints but model.joint is None (MicroParams.model sets it)")
    if joints is None and nlist.contact_capacity < nlist.capacity:
        g, f_c, contact_hist, nlist = touching_contacts(nlist, p, carried, model.contact, dt)
        return SpherePairs(g, f_c, contact_hist, None, nlist)
    g = geometry.of_pairs(p.pos, p.vel, p.omega, p.radius, nlist.i, nlist.j, nlist.valid, dt)
    if joints is None:
        f_c, contact_hist = linear_contact.forces(g, carried, model.contact)
        return SpherePairs(g, f_c, contact_hist, None, nlist)
    contact_hist, joint_hist = carried
    if joints.checking:
        joint_hist = joint_hist.replace(normal=joints_mod.pair_normal(
            joints_mod.pair_joint(nlist.i, nlist.j, joints.sides), joints.normals))
    g_rock = g.replace(valid=g.valid & ~smooth_joint.assigned(joint_hist))
    f_c, contact_hist = linear_contact.forces(g_rock, contact_hist, model.contact)
    f_j, joint_hist = smooth_joint.forces(g, joint_hist, model.joint)
    # One scatter for both laws: each slot carries one of them (the other is zero).
    f_c = f_c.replace(force=f_c.force + f_j.force, energy=f_c.energy + f_j.energy)
    return SpherePairs(g, f_c, contact_hist, joints.replace(history=joint_hist), nlist)


def bonded_pairs(state: SimState, model: Model) -> BondedPairs:
    """Forces of the bonded pairs: the parallel bond and, in parallel with it (alone after the
    break), the pair's linear contact, both on one geometry in the bond's fixed slot."""
    p, dt, b = state.particles, model.dt, state.bonds
    check_bonds_excluded(b, state.nlist)
    g_b = geometry.of_pairs(p.pos, p.vel, p.omega, p.radius, b.i, b.j, jnp.ones(b.i.shape, bool), dt)
    f_bc, bond_contact_hist = linear_contact.forces(g_b, b.contact, model.contact)
    f_b, bond_hist = parallel_bond.forces(g_b, b.history, model.bond, step=state.step)
    return BondedPairs(g_b, f_bc, f_b, b.replace(history=bond_hist, contact=bond_contact_hist))


def wall_pairs(state: SimState, model: Model, rebuild: jnp.ndarray) -> WallPairs:
    """Forces of the sphere-wall pairs. The wall candidates are reselected with the neighbour
    list (``rebuild``) and when a wall has moved or was switched (``walls.refresh``)."""
    p = state.particles
    walls = walls_mod.refresh(state.walls, p, state.nlist.skin, rebuild)
    g_w = walls_mod.of_spheres(p, walls, model.dt)
    f_w, w_hist = linear_contact.forces(g_w, walls_mod.shear_history(walls), model.wall_contact)
    k_w = linear_contact.stiffness(g_w, w_hist, model.wall_contact).translational
    return WallPairs(g_w, f_w, k_w, walls.replace(shear=w_hist.shear))


def accumulate_forces(p: Particles, spheres: SpherePairs, bonded: BondedPairs, wall: WallPairs):
    """Net contact force (N, 3) N and moment (N, 3) N m on every particle (undamped)."""
    # Both laws of a bonded pair act at the same contact point: one row each in the scatter.
    f_pair = bonded.bond.replace(force=bonded.bond.force + bonded.contact.force)
    force, moment = accumulate(p.n, [(spheres.geom, spheres.forces), (bonded.geom, f_pair)], p.pos)
    fw, mw = wall_accumulate(p.n, wall.geom, wall.forces, p.pos)
    return force + fw, moment + mw


def integrate_particles(state: SimState, model: Model, force, moment) -> tuple[Particles, Grips | None]:
    """Leapfrog with local damping; the members of rigid grips then follow their grip."""
    p, dt = state.particles, model.dt
    new_p = integrate.leapfrog(p, force, moment, dt, model.damping, model.damping_smoothing)
    grips = state.grips
    if grips is not None:
        new_p, grips = grips_mod.advance(grips, p, new_p, force, dt, model.damping)
    return new_p, grips


def advance_walls(wall: WallPairs, n: int, dt) -> walls_mod.Walls:
    """The walls' reactions and stiffness from their contacts, then servo and motion."""
    wall_force = walls_mod.reaction(wall.geom, wall.forces.force, n)
    wall_k = jax.ops.segment_sum(wall.stiffness, wall.geom.i, num_segments=6)
    return walls_mod.advance(wall.walls, wall_force, wall_k, dt)


def diagnostics(p: Particles, new_p: Particles, force, spheres: SpherePairs, bonded: BondedPairs,
                wall: WallPairs) -> StepInfo:
    """The step's ``StepInfo`` (cheap reductions over N and P)."""
    f_c, f_bc, f_b, f_w = spheres.forces, bonded.contact, bonded.bond, wall.forces
    v_mid = 0.5 * (p.vel + new_p.vel)
    w_mid = 0.5 * (p.omega + new_p.omega)
    ke = 0.5 * jnp.sum(p.mass * jnp.sum(v_mid**2, -1)) + 0.5 * jnp.sum(p.inertia * jnp.sum(w_mid**2, -1))
    contact_mag = (
        jnp.sum(geometry.safe_norm(f_c.force)) * 2 + jnp.sum(geometry.safe_norm(f_bc.force)) * 2
        + jnp.sum(geometry.safe_norm(f_b.force)) * 2 + jnp.sum(geometry.safe_norm(f_w.force))
    )
    n_contacts = (2 * jnp.sum(f_c.energy > 0) + 2 * jnp.sum(f_bc.energy > 0) + 2 * jnp.sum(f_b.energy > 0)
                  + jnp.sum(f_w.energy > 0))
    mean_contact = contact_mag / jnp.maximum(n_contacts, 1)
    mean_net = jnp.mean(geometry.safe_norm(force))
    return StepInfo(
        kinetic_energy=ke,
        contact_energy=jnp.sum(f_c.energy) + jnp.sum(f_bc.energy) + jnp.sum(f_w.energy),
        bond_energy=jnp.sum(f_b.energy),
        unbalanced_ratio=mean_net / jnp.maximum(mean_contact, 1e-300),
        max_step_disp=jnp.max(geometry.safe_norm(new_p.pos - p.pos)),
        finite=jnp.all(jnp.isfinite(new_p.pos)) & jnp.all(jnp.isfinite(new_p.vel)),
    )


# ------------------------------------------------------------------ helpers of the stages


def accumulate(n: int, pairs: list[tuple[PairGeometry, PairForces]], pos: jnp.ndarray):
    """Sum pair forces and moments onto bodies: j gets (f, m + (c - x_j) x f), i the opposite.

    Returns force (N, 3) N, moment (N, 3) N m. Padded slots carry zero force.
    """
    dtype = pos.dtype
    force = jnp.zeros((n, 3), dtype)
    moment = jnp.zeros((n, 3), dtype)
    # Separate (P, 3) scatter-adds chained on two buffers: a concatenation of the rows would
    # become one branchy loop over every source that XLA's CPU backend cannot vectorise.
    for g, f in pairs:
        f = f.replace(force=geometry.materialize(f.force), moment=geometry.materialize(f.moment))
        if g.arm is not None:  # c on the line of centres: one cross product, no position gathers
            nxf = jnp.cross(g.normal, f.force)
            torque_j, torque_i = (g.arm - g.distance)[:, None] * nxf, g.arm[:, None] * nxf
        else:
            torque_j = jnp.cross(g.contact_point - pos[g.j], f.force)
            torque_i = jnp.cross(g.contact_point - pos[g.i], f.force)
        force = force.at[g.j].add(f.force).at[g.i].add(-f.force)
        moment = moment.at[g.j].add(f.moment + torque_j).at[g.i].add(-f.moment - torque_i)
    return force, moment


def wall_accumulate(n: int, g: PairGeometry, f: PairForces, pos: jnp.ndarray):
    """Sphere side of sphere-wall forces: (N, 3) force and moment on the spheres."""
    lever = g.contact_point - pos[g.j]
    force = jax.ops.segment_sum(f.force, g.j, num_segments=n)
    moment = jax.ops.segment_sum(f.moment + jnp.cross(lever, f.force), g.j, num_segments=n)
    return force, moment


def touching_contacts(nlist: neighbours.NeighbourList, p: Particles, history: linear_contact.History,
                      params: linear_contact.Params, dt):
    """The linear contact on the list's touching slots only (``neighbours.contact_slots``).

    Returns (geometry (C), forces (C), the new contact history (P), nlist with its
    touching count checked). The law zeroes the shear of every slot that does not touch,
    so the slots not picked get zero history: the result equals the law on all P slots.
    """
    slots, picked, nlist = neighbours.contact_slots(nlist, p.pos, p.radius)
    at = jnp.minimum(slots, nlist.capacity - 1)
    g = geometry.of_pairs(p.pos, p.vel, p.omega, p.radius, nlist.i[at], nlist.j[at], picked, dt)
    f, h = linear_contact.forces(g, jax.tree_util.tree_map(lambda a: a[at], history), params)
    # slots are increasing and distinct (the unused ones out of range, dropped).
    put = lambda a, b: jnp.zeros_like(a).at[slots].set(b, mode="drop", unique_indices=True,  # noqa: E731
                                                       indices_are_sorted=True)
    return g, f, jax.tree_util.tree_map(put, history, h), nlist


def check_bonds_excluded(bonds: Bonds, nlist: neighbours.NeighbourList) -> None:
    """Raise ValueError unless the list can exclude the bonded pairs (trace time, shapes only).

    A list made without ``exclude`` would also hold the bonded pairs and their contact
    would be counted twice. ``jaxdem.scene.check_exclusion`` compares the pairs themselves
    (host side).
    """
    if bonds.contact is None:
        raise ValueError("Bonds.contact is None: build the state with scene.init_state (it fills the bonded "
                         "pairs' contact history)")
    if bonds.i.shape[0] and nlist.exclude.shape[1] == 0:
        raise ValueError(f"the neighbour list excludes no pairs but the state has {bonds.i.shape[0]} bonds: "
                         "allocate it with exclude=(bonds.i, bonds.j)")
