"""One DEM timestep as a visible pipeline (collider, geometry, laws, walls, integrator).

    nlist, hist = neighbours.update(...)        # fixed capacity, overflow flag, history remapped by key
    geom        = geometry.of_pairs(...)        # every candidate pair of the neighbour list
    f_contact   = linear_contact.forces(...)    # every touching pair not across a joint
    f_joint     = smooth_joint.forces(...)      # pairs across a joint (joint sides checking)
    f_bond      = parallel_bond.forces(...)     # the bonds installed at genesis
    f_wall      = linear_contact.forces(...)    # sphere-wall pairs
    F, M        = accumulate(...)               # one scatter-add per quantity
    particles   = integrate.leapfrog(...)       # local damping inside
    particles   = grips.advance(...)            # rigid grips (direct shear) override their members
    walls       = walls.advance(...)            # wall reactions, servo, motion
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import geometry, integrate, neighbours
from jaxdem import grips as grips_mod
from jaxdem import joints as joints_mod
from jaxdem import walls as walls_mod
from jaxdem._pytree import pytree_dataclass, static_field
from jaxdem.geometry import PairGeometry
from jaxdem.laws import linear_contact, parallel_bond, smooth_joint
from jaxdem.laws.base import PairForces
from jaxdem.state import Particles


@pytree_dataclass
class Bonds:
    """Parallel bonds installed at genesis: a fixed list of B pairs (i < j) with their history."""

    i: jnp.ndarray
    j: jnp.ndarray
    history: parallel_bond.History


@pytree_dataclass
class Joints:
    """Joint planes inserted into a sample (SPEC 6.3), J planes, P pair slots.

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


@pytree_dataclass
class Model:
    """Micro-parameters and numerics of a run (a pytree: differentiable leaves).

    contact:      linear contact between spheres (SPEC 6.1)
    wall_contact: linear contact between spheres and walls
    bond:         linear parallel bond (SPEC 6.2)
    joint:        (modified) smooth joint (SPEC 6.3), used where the state has joints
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
    walls:         Walls (6)
    nlist:         NeighbourList (capacity P)
    contacts:      linear_contact.History (P), keyed by the neighbour-list pair
    wall_contacts: linear_contact.History (6 N), sphere-wall shear history
    bonds:         Bonds (B)
    step:          () int32 number of steps taken
    time:          () s
    joints:        Joints or None (no joints: none of the joint code is traced)
    grips:         grips.Grips or None (rigid groups of particles, e.g. shear boxes)
    """

    particles: Particles
    walls: walls_mod.Walls
    nlist: neighbours.NeighbourList
    contacts: linear_contact.History
    wall_contacts: linear_contact.History
    bonds: Bonds
    step: jnp.ndarray
    time: jnp.ndarray
    joints: Joints | None = None
    grips: grips_mod.Grips | None = None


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


def accumulate(n: int, pairs: list[tuple[PairGeometry, PairForces]], pos: jnp.ndarray):
    """Sum pair forces and moments onto bodies: j gets (f, m + (c - x_j) x f), i the opposite.

    Returns force (N, 3) N, moment (N, 3) N m. Padded slots carry zero force.
    """
    idx, rows = [], []
    for g, f in pairs:
        if g.arm is not None:  # c on the line of centres: one cross product, no position gathers
            nxf = jnp.cross(g.normal, f.force)
            torque_j, torque_i = (g.arm - g.distance)[:, None] * nxf, g.arm[:, None] * nxf
        else:
            torque_j = jnp.cross(g.contact_point - pos[g.j], f.force)
            torque_i = jnp.cross(g.contact_point - pos[g.i], f.force)
        idx += [g.j, g.i]
        rows += [jnp.concatenate([f.force, f.moment + torque_j], axis=1),
                 jnp.concatenate([-f.force, -f.moment - torque_i], axis=1)]
    # One scatter of (force, moment) rows: XLA's CPU scatter costs per row, not per column.
    out = jax.ops.segment_sum(jnp.concatenate(rows), jnp.concatenate(idx), num_segments=n)
    return out[:, :3], out[:, 3:]


def wall_accumulate(n: int, g: PairGeometry, f: PairForces, pos: jnp.ndarray):
    """Sphere side of sphere-wall forces: (N, 3) force and moment on the spheres."""
    lever = g.contact_point - pos[g.j]
    force = jax.ops.segment_sum(f.force, g.j, num_segments=n)
    moment = jax.ops.segment_sum(f.moment + jnp.cross(lever, f.force), g.j, num_segments=n)
    return force, moment


def step(state: SimState, model: Model) -> tuple[SimState, StepInfo]:
    """Advance the whole system by one timestep ``model.dt``. Pure and jit-able."""
    p, dt = state.particles, model.dt
    n = p.n

    joints = state.joints
    if joints is not None and model.joint is None:
        raise ValueError("the state has joints but model.joint is None (MicroParams.model sets it)")
    # Joint history rides with the contact history through rebuilds (same pair keys).
    carried = state.contacts if joints is None else (state.contacts, joints.history)
    nlist, carried = neighbours.update(state.nlist, p.pos, p.radius, carried)
    g = geometry.of_pairs(p.pos, p.vel, p.omega, p.radius, nlist.i, nlist.j, nlist.valid, dt)
    if joints is None:
        f_c, contact_hist = linear_contact.forces(g, carried, model.contact)
    else:
        contact_hist, joint_hist = carried
        if joints.checking:
            joint_hist = joint_hist.replace(normal=joints_mod.pair_normal(
                joints_mod.pair_joint(nlist.i, nlist.j, joints.sides), joints.normals))
        g_rock = g.replace(valid=g.valid & ~smooth_joint.assigned(joint_hist))
        f_c, contact_hist = linear_contact.forces(g_rock, contact_hist, model.contact)
        f_j, joint_hist = smooth_joint.forces(g, joint_hist, model.joint)
        joints = joints.replace(history=joint_hist)
        # One scatter for both laws: each slot carries one of them (the other is zero).
        f_c = f_c.replace(force=f_c.force + f_j.force, energy=f_c.energy + f_j.energy)

    b = state.bonds
    g_b = geometry.of_pairs(p.pos, p.vel, p.omega, p.radius, b.i, b.j, jnp.ones(b.i.shape, bool), dt)
    f_b, bond_hist = parallel_bond.forces(g_b, b.history, model.bond, step=state.step)

    g_w, slot = walls_mod.of_spheres(p, state.walls, dt)
    w_hist = walls_mod.gather_history(state.wall_contacts, slot, g_w.valid)
    f_w, w_hist = linear_contact.forces(g_w, w_hist, model.wall_contact)
    k_w = linear_contact.stiffness(g_w, w_hist, model.wall_contact).translational
    wall_hist = walls_mod.scatter_history(state.wall_contacts, slot, g_w.valid, w_hist)

    force, moment = accumulate(n, [(g, f_c), (g_b, f_b)], p.pos)
    fw, mw = wall_accumulate(n, g_w, f_w, p.pos)
    force, moment = force + fw, moment + mw

    new_p = integrate.leapfrog(p, force, moment, dt, model.damping, model.damping_smoothing)
    grips = state.grips
    if grips is not None:
        new_p, grips = grips_mod.advance(grips, p, new_p, force, dt, model.damping)
    wall_force = walls_mod.reaction(g_w, f_w.force, n)
    wall_k = jax.ops.segment_sum(k_w, g_w.i, num_segments=6)
    new_w = walls_mod.advance(state.walls, wall_force, wall_k, dt)
    new_w = new_w.replace(overflow=new_w.overflow | walls_mod.count_overflow(p, state.walls))

    # Diagnostics (cheap reductions over N and P).
    v_mid = 0.5 * (p.vel + new_p.vel)
    w_mid = 0.5 * (p.omega + new_p.omega)
    ke = 0.5 * jnp.sum(p.mass * jnp.sum(v_mid**2, -1)) + 0.5 * jnp.sum(p.inertia * jnp.sum(w_mid**2, -1))
    contact_mag = (
        jnp.sum(geometry.safe_norm(f_c.force)) * 2 + jnp.sum(geometry.safe_norm(f_b.force)) * 2
        + jnp.sum(geometry.safe_norm(f_w.force))
    )
    n_contacts = 2 * jnp.sum(f_c.energy > 0) + 2 * jnp.sum(f_b.energy > 0) + jnp.sum(f_w.energy > 0)
    mean_contact = contact_mag / jnp.maximum(n_contacts, 1)
    mean_net = jnp.mean(geometry.safe_norm(force))
    info = StepInfo(
        kinetic_energy=ke,
        contact_energy=jnp.sum(f_c.energy) + jnp.sum(f_w.energy),
        bond_energy=jnp.sum(f_b.energy),
        unbalanced_ratio=mean_net / jnp.maximum(mean_contact, 1e-300),
        max_step_disp=jnp.max(geometry.safe_norm(new_p.pos - p.pos)),
        finite=jnp.all(jnp.isfinite(new_p.pos)) & jnp.all(jnp.isfinite(new_p.vel)),
    )
    new_state = state.replace(
        particles=new_p, walls=new_w, nlist=nlist, contacts=contact_hist, wall_contacts=wall_hist,
        bonds=b.replace(history=bond_hist), step=state.step + 1, time=state.time + dt,
        joints=joints, grips=grips,
    )
    return new_state, info


def init_state(
    particles: Particles,
    walls: walls_mod.Walls,
    bonds: Bonds | None = None,
    skin: float | None = None,
    capacity_factor: float = 1.5,
) -> SimState:
    """Assemble a SimState on the host: allocates the neighbour list (skin defaults to
    0.2 x the smallest radius) and zero contact history."""
    dtype = particles.pos.dtype
    # Wall capacity: a face can touch at most area / (pi r_min^2) non-overlapping spheres.
    r = np.asarray(particles.radius)
    edge = np.asarray(walls.position[1::2] - walls.position[0::2])
    layer = int(np.ceil(np.prod(np.sort(edge)[1:]) / (np.pi * r.min() ** 2)))
    walls = walls_mod.with_capacity(walls, min(particles.n, layer + 16))
    rmin = float(jnp.min(particles.radius))
    skin = 0.2 * rmin if skin is None else float(skin)
    if not skin > 0:
        raise ValueError(f"neighbour skin must be positive, got {skin} m")
    lo = walls.position[0::2]
    hi = walls.position[1::2]
    nl = neighbours.allocate(particles.pos, particles.radius, skin, lo, hi, capacity_factor=capacity_factor)
    if bonds is None:
        empty = jnp.zeros((0,), jnp.int32)
        bonds = Bonds(i=empty, j=empty, history=parallel_bond.init_history(
            0, dtype, jnp.zeros((0,), dtype), jnp.zeros((0,), dtype)))
    return SimState(
        particles=particles, walls=walls, nlist=nl,
        contacts=linear_contact.init_history(nl.i.shape[0], dtype),
        wall_contacts=linear_contact.init_history(6 * particles.n, dtype),
        bonds=bonds, step=jnp.zeros((), jnp.int32), time=jnp.zeros((), dtype),
    )
