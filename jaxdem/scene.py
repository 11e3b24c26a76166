"""Host-side assembly of a run's state (not jitted): what happens once, before the steps.

* ``init_state(particles, walls, bonds)``: a ``SimState`` with its neighbour list of the
  unbonded pairs, zero contact history and the walls' candidate capacity fitted.
* ``with_bonds(state, bonds)``: the state with another set of bonds (a new list that
  excludes exactly them, contact history carried over by pair key).
* ``install_joints(state, planes)``: joint planes inserted (insertion sides recorded, bonds
  across a plane removed, the joint law on the pairs across a plane).
* ``check_exclusion(state)``: the list excludes exactly the bonded pairs (``run`` checks it).

``jaxdem.genesis.to_state`` builds a sample's state with these.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import _host as host
from jaxdem import joints, neighbours
from jaxdem import walls as walls_mod
from jaxdem.laws import linear_contact, parallel_bond, smooth_joint
from jaxdem.state import Bonds, Particles, SimState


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
    rmin = float(np.min(np.asarray(particles.radius)))
    skin = 0.2 * rmin if skin is None else float(skin)
    if not skin > 0:
        raise ValueError(f"neighbour skin must be positive, got {skin} m")
    walls = walls_mod.fit_capacity(walls, particles, skin)
    lo = walls.position[0::2]
    hi = walls.position[1::2]
    if bonds is None:
        empty = host.zeros((0,), np.int32)
        bonds = Bonds(i=empty, j=empty, history=parallel_bond.init_history(
            0, dtype, np.zeros((0,), dtype), np.zeros((0,), dtype)))
    if bonds.contact is None:
        bonds = bonds.replace(contact=linear_contact.init_history(bonds.i.shape[0], dtype))
    nl = neighbours.allocate(particles.pos, particles.radius, skin, lo, hi, capacity_factor=capacity_factor,
                             exclude=(np.asarray(bonds.i), np.asarray(bonds.j)))
    return SimState(
        particles=particles, walls=walls, nlist=nl,
        contacts=linear_contact.init_history(nl.i.shape[0], dtype),
        bonds=bonds, step=host.zeros((), np.int32), time=host.zeros((), dtype),
    )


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
    src_hist = jax.tree_util.tree_map(lambda a, c: np.concatenate([np.asarray(a)[valid], np.asarray(c)])[order],
                                      state.contacts, b.contact)
    src = src[order]
    if bonds.i.shape[0] and not np.all(np.asarray(bonds.i) < np.asarray(bonds.j)):
        raise ValueError("with_bonds: bonded pairs must have i < j")
    new_nl = neighbours.allocate(p.pos, p.radius, float(nl.skin), state.walls.position[0::2],
                                 state.walls.position[1::2], capacity_factor=capacity_factor,
                                 exclude=(np.asarray(bonds.i), np.asarray(bonds.j)))
    # Looked up in numpy: the same rows as the jitted lookup, no compilation per scene size.
    on_host = lambda want, want_valid: jax.tree_util.tree_map(
        jnp.asarray, neighbours.history_by_key(src, src_hist, want, want_valid, np))
    bk = key(bonds.i, bonds.j)
    bonds = bonds.replace(contact=on_host(bk, np.ones(bk.shape, bool)))
    new_valid = np.asarray(new_nl.valid)
    new_keys = np.where(new_valid, key(new_nl.i, new_nl.j), neighbours.pad_key(n))
    contacts = on_host(new_keys, new_valid)
    return state.replace(nlist=new_nl, contacts=contacts, bonds=bonds)


def install_joints(state: SimState, planes: tuple[jax.Array, jax.Array],
                   checking: bool = True) -> tuple[SimState, int]:
    """Insert joint planes into a ``SimState`` (host side, once, before loading).

    Records each particle's side of each plane (docs/model.md §6: at insertion), removes the
    parallel bonds that cross a plane (PFC's genesis leaves them out), and gives every
    pair of the current neighbour list across a plane the joint law. ``checking``: joint
    sides checking for the rest of the run (see ``jaxdem.joints.Joints``).
    Returns (state, number of bonds removed).
    """
    normals, points = planes
    p = state.particles
    dtype = p.pos.dtype
    normals = jnp.asarray(np.asarray(normals, dtype))
    s = joints.sides(p.pos, (normals, jnp.asarray(np.asarray(points, dtype))))
    b = state.bonds
    keep = np.asarray(joints.pair_joint(b.i, b.j, s)) < 0
    removed = int((~keep).sum())
    if removed:
        idx = np.flatnonzero(keep)
        # The freed pairs join the neighbour list (it excludes bonded pairs only).
        state = with_bonds(state, jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a)[idx]), b))
    nl = state.nlist
    on_joint = np.where(np.asarray(nl.valid), np.asarray(joints.pair_joint(nl.i, nl.j, s)), -1).astype(np.int32)
    normal = joints.pair_normal(jnp.asarray(on_joint), normals)
    inserted = joints.Joints(normals=normals, sides=s, checking=bool(checking),
                             history=smooth_joint.init_history(nl.i.shape[0], dtype, normal))
    return state.replace(joints=inserted), removed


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
