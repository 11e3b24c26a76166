"""One DEM timestep as a visible pipeline (collider, geometry, laws, walls, integrator).

    nlist, hist = neighbours.update(...)        # unbonded candidate pairs: fixed capacity, overflow
                                                # flag, history remapped by key
    slots       = neighbours.contact_slots(...) # the candidates that touch (no joints)
    geom        = geometry.of_pairs(...)        # those slots (with joints: every slot)
    f_contact   = linear_contact.forces(...)    # every touching pair not across a joint
    f_joint     = smooth_joint.forces(...)      # pairs across a joint (joint sides checking)
    geom_b      = geometry.of_pairs(...)        # the bonded pairs (fixed slots, for the whole run)
    f_contact_b = linear_contact.forces(...)    # their contact, in parallel with the bond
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
    """Parallel bonds installed at genesis: a fixed list of B pairs (i < j) with their history.

    A bonded pair keeps its slot for the whole run, broken or not, and its linear contact
    (acting in parallel with the bond, and alone after the break) is evaluated there:
    the neighbour list excludes the bonded pairs (``NeighbourList.exclude``), so one
    geometry and one scatter row serve both laws of the pair.

    i, j:    (B,) int32 particle indices
    history: parallel_bond.History (B)
    contact: linear_contact.History (B), the contact's shear history (None: zero, filled
             in by ``init_state``)
    """

    i: jnp.ndarray
    j: jnp.ndarray
    history: parallel_bond.History
    contact: linear_contact.History | None = None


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
    walls:         Walls (6), with their candidate spheres and sphere-wall shear history
    nlist:         NeighbourList (capacity P) of the unbonded pairs
    contacts:      linear_contact.History (P), keyed by the neighbour-list pair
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
    would be counted twice. ``check_exclusion`` compares the pairs themselves (host side).
    """
    if bonds.contact is None:
        raise ValueError("Bonds.contact is None: build the state with init_state (it fills the bonded "
                         "pairs' contact history)")
    if bonds.i.shape[0] and nlist.exclude.shape[1] == 0:
        raise ValueError(f"the neighbour list excludes no pairs but the state has {bonds.i.shape[0]} bonds: "
                         "allocate it with exclude=(bonds.i, bonds.j)")


def check_exclusion(state: SimState) -> None:
    """Host-side check that the neighbour list excludes exactly the bonded pairs (ValueError)."""
    b = state.bonds
    want = neighbours.exclusion_table(state.particles.n, np.asarray(b.i), np.asarray(b.j))
    got = np.asarray(state.nlist.exclude)
    width = max(want.shape[1], got.shape[1])

    def canonical(t):  # rows sorted, padding last, same width
        t = np.sort(np.where(t < 0, np.iinfo(np.int32).max, t), axis=1)
        return np.pad(t, ((0, 0), (0, width - t.shape[1])), constant_values=np.iinfo(np.int32).max)

    if got.shape[0] != want.shape[0] or not np.array_equal(canonical(got), canonical(want)):
        raise ValueError("the neighbour list's excluded pairs are not the state's bonded pairs: rebuild it "
                         "with neighbours.allocate(..., exclude=(bonds.i, bonds.j)) or init_state")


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
    if joints is None and nlist.contact_capacity < nlist.capacity:
        g, f_c, contact_hist, nlist = touching_contacts(nlist, p, carried, model.contact, dt)
    elif joints is None:
        g = geometry.of_pairs(p.pos, p.vel, p.omega, p.radius, nlist.i, nlist.j, nlist.valid, dt)
        f_c, contact_hist = linear_contact.forces(g, carried, model.contact)
    else:
        # Every slot: the joint law acts short of touching (its gap tolerance) and keeps
        # assignment data in slots that are apart.
        g = geometry.of_pairs(p.pos, p.vel, p.omega, p.radius, nlist.i, nlist.j, nlist.valid, dt)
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
    check_bonds_excluded(b, state.nlist)
    g_b = geometry.of_pairs(p.pos, p.vel, p.omega, p.radius, b.i, b.j, jnp.ones(b.i.shape, bool), dt)
    f_bc, bond_contact_hist = linear_contact.forces(g_b, b.contact, model.contact)
    f_b, bond_hist = parallel_bond.forces(g_b, b.history, model.bond, step=state.step)
    # Both laws of a bonded pair act at the same contact point: one row each in the scatter.
    f_pair = f_b.replace(force=f_b.force + f_bc.force)

    # Wall candidates are reselected with the neighbour list (and when a wall has moved).
    walls = walls_mod.refresh(state.walls, p, state.nlist.skin, neighbours.needs_rebuild(state.nlist, p.pos, p.radius))
    g_w = walls_mod.of_spheres(p, walls, dt)
    f_w, w_hist = linear_contact.forces(g_w, walls_mod.shear_history(walls), model.wall_contact)
    k_w = linear_contact.stiffness(g_w, w_hist, model.wall_contact).translational
    walls = walls.replace(shear=w_hist.shear)

    force, moment = accumulate(n, [(g, f_c), (g_b, f_pair)], p.pos)
    fw, mw = wall_accumulate(n, g_w, f_w, p.pos)
    force, moment = force + fw, moment + mw

    new_p = integrate.leapfrog(p, force, moment, dt, model.damping, model.damping_smoothing)
    grips = state.grips
    if grips is not None:
        new_p, grips = grips_mod.advance(grips, p, new_p, force, dt, model.damping)
    wall_force = walls_mod.reaction(g_w, f_w.force, n)
    wall_k = jax.ops.segment_sum(k_w, g_w.i, num_segments=6)
    new_w = walls_mod.advance(walls, wall_force, wall_k, dt)

    # Diagnostics (cheap reductions over N and P).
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
    info = StepInfo(
        kinetic_energy=ke,
        contact_energy=jnp.sum(f_c.energy) + jnp.sum(f_bc.energy) + jnp.sum(f_w.energy),
        bond_energy=jnp.sum(f_b.energy),
        unbalanced_ratio=mean_net / jnp.maximum(mean_contact, 1e-300),
        max_step_disp=jnp.max(geometry.safe_norm(new_p.pos - p.pos)),
        finite=jnp.all(jnp.isfinite(new_p.pos)) & jnp.all(jnp.isfinite(new_p.vel)),
    )
    new_state = state.replace(
        particles=new_p, walls=new_w, nlist=nlist, contacts=contact_hist,
        bonds=b.replace(history=bond_hist, contact=bond_contact_hist), step=state.step + 1, time=state.time + dt,
        joints=joints, grips=grips,
    )
    return new_state, info


def with_bonds(state: SimState, bonds: Bonds, capacity_factor: float = 1.5) -> SimState:
    """The state with another set of bonds (host side, e.g. after removing the bonds that
    cross a joint): a new neighbour list that excludes exactly these pairs, and the contact
    shear history of every pair, bonded or not, carried over by pair key."""
    p = state.particles
    n = p.n
    nl, b = state.nlist, state.bonds
    key = lambda i, j: neighbours.pair_key(np.asarray(i), np.asarray(j), n)
    valid = np.asarray(nl.valid)
    src = np.concatenate([key(nl.i, nl.j)[valid], key(b.i, b.j)])
    order = np.argsort(src, kind="stable")
    src_hist = jax.tree_util.tree_map(lambda a, c: jnp.concatenate([a[valid], c])[order], state.contacts, b.contact)
    src = jnp.asarray(src[order])
    if bonds.i.shape[0] and not np.all(np.asarray(bonds.i) < np.asarray(bonds.j)):
        raise ValueError("with_bonds: bonded pairs must have i < j")
    new_nl = neighbours.allocate(p.pos, p.radius, float(nl.skin), state.walls.position[0::2],
                                 state.walls.position[1::2], capacity_factor=capacity_factor,
                                 exclude=(np.asarray(bonds.i), np.asarray(bonds.j)))
    bk = jnp.asarray(key(bonds.i, bonds.j))
    bonds = bonds.replace(contact=neighbours.history_by_key(src, src_hist, bk, jnp.ones(bk.shape, bool)))
    contacts = neighbours.history_by_key(src, src_hist, neighbours.pair_keys(new_nl), new_nl.valid)
    return state.replace(nlist=new_nl, contacts=contacts, bonds=bonds)


def init_state(
    particles: Particles,
    walls: walls_mod.Walls,
    bonds: Bonds | None = None,
    skin: float | None = None,
    capacity_factor: float = 1.5,
) -> SimState:
    """Assemble a SimState on the host: allocates the neighbour list of the unbonded pairs
    (skin defaults to 0.2 x the smallest radius), zero contact history (also for the
    bonded pairs, if ``bonds.contact`` is None) and fits the walls' candidate capacity
    (``walls.fit_capacity``)."""
    dtype = particles.pos.dtype
    rmin = float(jnp.min(particles.radius))
    skin = 0.2 * rmin if skin is None else float(skin)
    if not skin > 0:
        raise ValueError(f"neighbour skin must be positive, got {skin} m")
    walls = walls_mod.fit_capacity(walls, particles, skin)
    lo = walls.position[0::2]
    hi = walls.position[1::2]
    if bonds is None:
        empty = jnp.zeros((0,), jnp.int32)
        bonds = Bonds(i=empty, j=empty, history=parallel_bond.init_history(
            0, dtype, jnp.zeros((0,), dtype), jnp.zeros((0,), dtype)))
    if bonds.contact is None:
        bonds = bonds.replace(contact=linear_contact.init_history(bonds.i.shape[0], dtype))
    nl = neighbours.allocate(particles.pos, particles.radius, skin, lo, hi, capacity_factor=capacity_factor,
                             exclude=(np.asarray(bonds.i), np.asarray(bonds.j)))
    return SimState(
        particles=particles, walls=walls, nlist=nl,
        contacts=linear_contact.init_history(nl.i.shape[0], dtype),
        bonds=bonds, step=jnp.zeros((), jnp.int32), time=jnp.zeros((), dtype),
    )
