"""Sample genesis: PFC's bonded-particle recipe (docs/model.md §8), reproducible from a seed.

1. Radii uniform in [R_min, ratio R_min]; centres uniform at random in the box at about
   a quarter of the final radii (loose, few overlaps).
2. Radius expansion in increments inside fixed frictionless walls up to a packing of
   porosity ``porosity_target`` (overlapping: jammed uniformly in space); relax after
   each increment, velocities zeroed.
3. Servo all six walls to a small isotropic stress (by default 0.056 MPa, 1 % of the
   paper's model UCS of 5.64 MPa, not of this sample's) and
   remove floaters (fewer than 3 contacts) by enlarging them slightly, relaxing again.
4. Parallel bonds on every pair with a gap below ``bond_gap`` (m); bond strengths are
   stored as standard-normal scores (tensile strength and cohesion, independent) so one
   sample serves any strength mean, spread and correlation (``bond_strengths``).
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from jaxdem import joints, neighbours, walls as walls_mod
from jaxdem.laws import linear_contact, parallel_bond
from jaxdem.params import MicroParams
from jaxdem.run import run
from jaxdem.sample import Sample
from jaxdem.scene import init_state, install_joints
from jaxdem.state import Bonds, SimState, make_particles
from jaxdem.timestep import critical_timestep


def select(sample: Sample, keep, box_lo, box_hi, **report) -> Sample:
    """The particles of ``sample`` where ``keep`` (N,) bool, the bonds between two kept
    particles (renumbered), in the box [box_lo, box_hi] (m); ``report`` items are added to
    the sample's report. Carving discs and cylinders out of a cube uses it."""
    keep = np.asarray(keep, bool)
    if keep.shape != (sample.n_particles,) or not keep.any():
        raise ValueError(f"select: keep must be a non-empty (N,) mask for {sample.n_particles} particles")
    new_index = -np.ones(sample.n_particles, np.int64)
    new_index[keep] = np.arange(int(keep.sum()))
    b = keep[sample.bond_i] & keep[sample.bond_j]
    return sample.with_bonds(b, pos=sample.pos[keep], radius=sample.radius[keep], box_lo=np.asarray(box_lo, float),
                             box_hi=np.asarray(box_hi, float), bond_i=new_index[sample.bond_i[b]].astype(np.int32),
                             bond_j=new_index[sample.bond_j[b]].astype(np.int32), report={**sample.report, **report})


BOND_STRENGTH_FLOOR = 0.01  # strengths are floored (clipped) at 1 % of the mean: no bond is born broken


def bond_strengths(sample: Sample, params: MicroParams,
                   floor_fraction: float = BOND_STRENGTH_FLOOR) -> tuple[np.ndarray, np.ndarray]:
    """(tensile strength, cohesion) per bond, (B,) each (Pa): mean + std x score, each
    floored at ``floor_fraction`` x mean, the cohesion then x ``bond_cohesion_ratio``
    (docs/model.md §8).

    The tensile score is the sample's ``bond_score`` z_t; the cohesion's is
    rho z_t + sqrt(1 - rho^2) z_c with z_c the independent ``bond_score_cohesion`` and
    rho = ``params.bond_strength_correlation``: 0 (default) draws the two independently
    (PFC, Potyondy and Cundall 2004), 1 gives each bond one draw (tensile = cohesion)."""
    rho = params.bond_strength_correlation
    z_c = rho * sample.bond_score + np.sqrt(1 - rho**2) * sample.bond_score_cohesion
    floor = floor_fraction * params.bond_strength_mean
    t, c = (np.maximum(params.bond_strength_mean + params.bond_strength_std * z, floor)
            for z in (sample.bond_score, z_c))
    return t, c * params.bond_cohesion_ratio


def to_state(
    sample: Sample, params: MicroParams, dtype=jnp.float64, bonded: bool = True, skin: float | None = None,
    joint_sets=(), joint_sides_checking: bool = True,
) -> SimState:
    """A SimState of the sample at rest inside fixed walls, bonds installed with zero force
    (in ``neighbours.pair_key`` order, not the sample's).

    joint_sets: ``criteria.joints.JointSet`` items (or mappings of their fields) placed in
    the sample's box; their planes are inserted (``jaxdem.scene.install_joints``): no bond
    crosses a plane, pairs across a plane get the smooth-joint law, with joint sides
    checking unless ``joint_sides_checking`` is False.
    """
    p = make_particles(sample.pos, sample.radius, params.density, dtype)
    w = walls_mod.box_walls(sample.box_lo, sample.box_hi, dtype)
    bonds = None
    if bonded and sample.n_bonds:
        # The state's bonds are the sample's in pair-key order (neighbours.pair_key: consecutive
        # bonds share no particle, which the force scatter needs to run at full speed).
        order = np.argsort(neighbours.pair_key(sample.bond_i, sample.bond_j, sample.n_particles), kind="stable")
        st, coh = (jnp.asarray(s[order], dtype) for s in bond_strengths(sample, params))
        bonds = Bonds(
            i=jnp.asarray(sample.bond_i[order], jnp.int32), j=jnp.asarray(sample.bond_j[order], jnp.int32),
            history=parallel_bond.init_history(sample.n_bonds, dtype, st, coh),
        )
    state = init_state(p, w, bonds, skin=skin)
    joint_sets = list(joint_sets)
    if joint_sets:
        planes = joints.planes_for(joint_sets, sample.box_lo, sample.box_hi)
        state, _ = install_joints(state, planes, checking=joint_sides_checking)
    return state


def radii_for(n_particles: int | None, d_min: float | None, edge, ratio: float, porosity: float, rng):
    """Radii (N,) m uniform in [R_min, ratio R_min] that fill (1 - porosity) of the box
    (``edge``: the cube's edge, m, or the box's three edges (3,) m)."""
    if (n_particles is None) == (d_min is None):
        raise ValueError("give exactly one of n_particles and d_min")
    if not ratio >= 1:
        raise ValueError(f"size ratio D_max/D_min must be >= 1, got {ratio}")
    if not 0 < porosity < 1:
        raise ValueError(f"porosity must be in (0, 1), got {porosity}")
    volume = edge**3 if np.ndim(edge) == 0 else float(np.prod(np.asarray(edge, float)))
    solid = (1 - porosity) * volume
    # Mean of r^3 for r uniform in [a, ratio a]: a^3 (ratio^4 - 1) / (4 (ratio - 1)) (ratio > 1).
    m3 = (ratio**4 - 1) / (4 * (ratio - 1)) if ratio > 1 else 1.0
    if d_min is not None:
        if not d_min > 0:
            raise ValueError(f"D_min must be positive, got {d_min} m")
        a = d_min / 2
        n_particles = int(round(solid / (4 / 3 * math.pi * a**3 * m3)))
    if n_particles < 2:
        raise ValueError(f"need at least 2 particles, got {n_particles}")
    u = rng.uniform(1.0, ratio, n_particles)
    scale = (solid / (4 / 3 * math.pi * np.sum(u**3))) ** (1 / 3)
    return u * scale


def bond_pairs(pos, radius, gap_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) int32 arrays of all pairs (i < j) whose gap d - R_i - R_j is below ``gap_tol`` m
    (touching pairs included), found with the engine's neighbour list, sorted by (i, j)."""
    if not gap_tol >= 0:
        raise ValueError(f"bond_gap must be >= 0, got {gap_tol} m")
    pos = np.asarray(pos, np.float64)
    r = np.asarray(radius, np.float64)
    skin = max(gap_tol, 1e-3 * float(r.min()))
    nl = neighbours.allocate(jnp.asarray(pos), jnp.asarray(r), skin, pos.min(0), pos.max(0))
    valid = np.asarray(nl.valid)
    i, j = np.asarray(nl.i)[valid], np.asarray(nl.j)[valid]
    gap = np.linalg.norm(pos[j] - pos[i], axis=1) - r[i] - r[j]
    keep = gap < gap_tol
    # Sorted by (i, j), whatever the list's slot order: per-bond random draws (strength
    # scores) must not depend on it, so a seed gives the same sample in every version.
    i, j = i[keep], j[keep]
    o = np.lexsort((j, i))
    return i[o].astype(np.int32), j[o].astype(np.int32)


def _touching_pairs(pos, r) -> int:
    i, j = bond_pairs(pos, r, 0.0)
    return int(i.size)


def _enlarge_floaters(state: SimState, floaters: np.ndarray, max_growth: float) -> np.ndarray:
    """Radii with each floater grown just enough to touch its third-nearest neighbour
    (spheres and walls), as in PFC's floater elimination, by at most ``max_growth`` x."""
    pos = np.asarray(state.particles.pos)
    r = np.asarray(state.particles.radius).copy()
    idx = np.nonzero(floaters)[0]
    i, j = bond_pairs(pos, r, gap_tol=float(r.max()))
    gap = np.linalg.norm(pos[j] - pos[i], axis=1) - r[i] - r[j]
    wpos = np.asarray(state.walls.position)
    for k in idx:
        g = np.concatenate([gap[i == k], gap[j == k],
                            [walls_mod.INWARD[w] * (pos[k, walls_mod.AXIS[w]] - wpos[w]) - r[k] for w in range(6)]])
        g = np.sort(g)
        need = max(g[2], 0.0) * 1.001 + 1e-4 * r[k] if g.size >= 3 else (max_growth - 1) * r[k]
        r[k] = min(r[k] + need, max_growth * r[k])
    return r


def _contact_counts(state: SimState) -> np.ndarray:
    p = state.particles
    nl = state.nlist
    pos = np.asarray(p.pos)
    r = np.asarray(p.radius)
    i, j = np.asarray(nl.i)[np.asarray(nl.valid)], np.asarray(nl.j)[np.asarray(nl.valid)]
    touching = np.linalg.norm(pos[j] - pos[i], axis=1) < r[i] + r[j]
    counts = np.bincount(i[touching], minlength=p.n) + np.bincount(j[touching], minlength=p.n)
    wpos = np.asarray(state.walls.position)
    for w in range(6):
        d = walls_mod.INWARD[w] * (pos[:, walls_mod.AXIS[w]] - wpos[w])
        counts += d < r
    return counts


def _with_radius(state: SimState, radius, density: float, mass_radius=None) -> SimState:
    """Same state with new radii. Masses are those of spheres of ``mass_radius`` (default:
    the new radii); during radius expansion the final masses keep the timestep of the
    final packing valid throughout (a density scaling). The neighbour list keeps its
    shapes (allocated for the final radii, so nothing recompiles) and rebuilds itself at
    the next step, as its update accounts for radius growth."""
    p = state.particles
    r = jnp.asarray(radius, p.radius.dtype)
    rm = r if mass_radius is None else jnp.asarray(mass_radius, r.dtype)
    mass = density * 4.0 / 3.0 * jnp.pi * rm**3
    # Velocities are zeroed: particles out of contact feel no local damping and would
    # otherwise keep flying, and their collisions read as a spurious (kinetic) stress.
    z = jnp.zeros_like(p.vel)
    return state.replace(particles=p.replace(radius=r, mass=mass, inertia=0.4 * mass * rm**2, vel=z, omega=z))


def generate(
    n_particles: int | None = None,
    d_min: float | None = None,
    edge: float = 0.16,
    size: tuple[float, float, float] | None = None,
    size_ratio: float = 1.66,
    seed: int = 0,
    params: MicroParams = MicroParams(),
    porosity_target: float = 0.37,
    iso_stress: float = 0.056e6,
    bond_gap: float | None = None,
    growth_increments: int = 12,
    relax_steps: int = 400,
    servo_max_steps: int = 20000,
    floater_rounds: int = 6,
    floater_max_growth: float = 1.25,
    dtype=jnp.float64,
    verbose: bool = False,
) -> Sample:
    """Make a dense bonded cube of edge ``edge`` (m), or a box of edges ``size`` = (x, y, z)
    (m; replaces ``edge``), by particle count or by D_min (m).

    bond_gap defaults to 1 % of the smallest radius. Frictionless packing (dense), then
    bonds; the returned Sample holds a report with porosity, coordination number, bond
    count, floaters remaining and the steps spent.
    """
    if size is None:
        if not edge > 0:
            raise ValueError(f"sample edge must be positive, got {edge} m")
        dims = np.full(3, float(edge))
    else:
        dims = np.asarray(size, float)
        if dims.shape != (3,) or not np.all(np.isfinite(dims) & (dims > 0)):
            raise ValueError(f"sample size must be three positive edges (x, y, z) in m, got {size!r}")
    rng = np.random.default_rng(seed)
    r_final = radii_for(n_particles, d_min, edge if size is None else dims, size_ratio, porosity_target, rng)
    n = r_final.size
    lo = np.zeros(3)
    hi = dims.copy()
    start = 0.25
    pos = rng.uniform(lo + r_final[:, None] * start, hi - r_final[:, None] * start, size=(n, 3))
    packing = MicroParams(**{**vars(params), "friction": 0.0, "wall_friction": 0.0})
    # Critical timestep estimate for a dense packing (coordination ~12, equal spheres):
    # dt = R sqrt(2 rho / (9 E)); run at half of it.
    dt = 0.5 * float(np.min(r_final)) * math.sqrt(2 * params.density / (9 * params.E_c))
    model = packing.model(dt, dtype)
    p = make_particles(pos, r_final * start, params.density, dtype)
    walls = walls_mod.box_walls(lo, hi, dtype)
    skin = 0.2 * float(np.min(r_final))
    # One list for the whole genesis: cells sized for the final radii (floaters may grow
    # ~15 %), room for a dense packing's pairs; overflow still grows it in run().
    nl = neighbours.allocate(p.pos, p.radius, skin, lo, hi, max_radius=1.15 * float(np.max(r_final)),
                             pair_capacity=8 * n, contact_capacity=8 * n)  # all pairs touch: every slot
    state = init_state(p, walls, skin=skin)
    # The spheres grow into the walls: room for a full layer on every face from the start.
    state = state.replace(nlist=nl, contacts=linear_contact.init_history(nl.i.shape[0], dtype),
                          walls=walls_mod.with_capacity(state.walls, walls_mod.layer_capacity(walls, r_final)))
    total = 0

    def relax(st, f):
        st = _with_radius(st, r_final * f, params.density, mass_radius=r_final)
        st, h = run(st, model, relax_steps, record_every=relax_steps // 4, chunk_records=4)
        return st, float(np.mean(h["wall_stress"][-1]))

    # Radius expansion in equal increments up to the radii of ``porosity_target`` (PFC's
    # recipe: dense and overlapping, jammed uniformly in space), relaxing after each.
    for k in range(1, growth_increments + 1):
        state, _ = relax(state, start + (1 - start) * k / growth_increments)
        total += relax_steps
    # Isotropic servo stage to iso_stress.
    dt_crit = critical_timestep(state, model)
    if dt > 0.9 * dt_crit:
        dt = 0.5 * dt_crit
        model = model.replace(dt=jnp.asarray(dt, dtype))
    # Walls may move 1.5e-5 x the smallest radius per step: the packing must follow the
    # walls quasi-statically as its locked-in stress is released, or it unjams (a faster
    # cap leaves a low coordination number and many floaters).
    w = state.walls.replace(servo=jnp.ones(6, bool), target_stress=jnp.full(6, iso_stress, dtype),
                            max_speed=jnp.asarray(1.5e-5 * float(np.min(r_final)) / dt, dtype))
    state = state.replace(walls=w)

    def settled(s, h):
        # Rattlers (no contacts, hence no local damping) keep the unbalanced ratio noisy
        # (~0.1 at this stress), so equilibrium is judged on the wall stresses over the
        # last three records, within the +-5 % they fluctuate in small samples.
        sig = h["wall_stress"][-3:]
        return bool(np.all(np.abs(sig - iso_stress) < 0.05 * iso_stress))

    for rounds in range(floater_rounds):
        state, h = run(state, model, servo_max_steps, record_every=100, chunk_records=10, callback=settled)
        total += int(len(h) * 100)
        if verbose:
            print(f"servo round {rounds}: {len(h) * 100} steps, unbalanced {h['unbalanced_ratio'][-1]:.2e}")
        counts = _contact_counts(state)
        floaters = counts < 3
        if verbose:
            print(f"genesis round {rounds}: floaters {int(floaters.sum())}, stress {np.asarray(h['wall_stress'][-1])}")
        if not floaters.any() or rounds == floater_rounds - 1:
            break
        r = _enlarge_floaters(state, floaters, max_growth=floater_max_growth)
        state = _with_radius(state, r, params.density)
    counts = _contact_counts(state)
    pos = np.asarray(state.particles.pos)
    r = np.asarray(state.particles.radius)
    gap_tol = 0.01 * float(r.min()) if bond_gap is None else float(bond_gap)
    bi, bj = bond_pairs(pos, r, gap_tol)
    wpos = np.asarray(state.walls.position)
    box_lo, box_hi = wpos[0::2].copy(), wpos[1::2].copy()
    vol = float(np.prod(box_hi - box_lo))
    touching = _touching_pairs(pos, r)
    report = {
        "particles": int(n),
        "porosity": float(1 - np.sum(4 / 3 * np.pi * r**3) / vol),
        "coordination_number": float(2 * touching / n),
        "bonds": int(bi.size),
        "floaters": int((counts < 3).sum()),
        "d_min_m": float(2 * r.min()),
        "d_max_m": float(2 * r.max()),
        "iso_stress_Pa": float(iso_stress),
        "steps": int(total),
        "edge_m": [float(x) for x in box_hi - box_lo],
    }
    score = np.random.default_rng(seed + 1).standard_normal(bi.size)
    return Sample(pos=pos, radius=r, box_lo=box_lo, box_hi=box_hi, bond_i=bi, bond_j=bj,
                  bond_score=score, seed=seed, report=report)
