"""Critical timestep (docs/model.md §3) and density scaling.

Per particle, dt_i = min(sqrt(m_i / k_i), sqrt(I_i / kr_i)) with k_i the summed
translational stiffness of its touching contacts, joint contacts, bonds and walls, and
kr_i the summed rotational stiffness (PFC's estimate). The critical timestep is the minimum over
particles; runs use ``safety * dt_crit``.

The estimate changes during a run: contacts form, and the modified smooth joint's normal
stiffness grows as B sigma_n (docs/model.md §6). ``TimestepRule`` says what a staged run
does when its timestep passes the limit (``limit_timestep``, checked between chunks).
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import geometry
from jaxdem import walls as walls_mod
from jaxdem.laws import linear_contact, parallel_bond, smooth_joint
from jaxdem.state import Model, SimState


def particle_stiffness(state: SimState, model: Model) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(N,) summed translational (N/m) and rotational (N m/rad) stiffness per particle."""
    p = state.particles
    n = p.n
    nl = state.nlist
    zero_dt = jnp.zeros((), p.pos.dtype)
    g_c = geometry.of_pairs(p.pos, p.vel, p.omega, p.radius, nl.i, nl.j, nl.valid, zero_dt)
    s_c = linear_contact.stiffness(g_c, state.contacts, model.contact)
    if state.joints is not None and model.joint is not None:
        # A pair across a joint carries the joint law instead of the rock contact.
        s_j = smooth_joint.stiffness(g_c, state.joints.history, model.joint)
        across = smooth_joint.assigned(state.joints.history)
        s_c = s_c.replace(translational=jnp.where(across, s_j.translational, s_c.translational),
                          rotational=jnp.where(across, 0.0, s_c.rotational))
    b = state.bonds
    g_b = geometry.of_pairs(p.pos, p.vel, p.omega, p.radius, b.i, b.j, jnp.ones(b.i.shape, bool), zero_dt)
    s_b = parallel_bond.stiffness(g_b, b.history, model.bond)
    # The bonded pairs' own contacts (in parallel with the bond).
    s_bc = linear_contact.stiffness(g_b, b.contact, model.contact)
    s_b = s_b.replace(translational=s_b.translational + s_bc.translational)
    w = walls_mod.refresh(state.walls, p, state.nlist.skin, jnp.array(True))
    g_w = walls_mod.of_spheres(p, w, zero_dt)
    s_w = linear_contact.stiffness(g_w, walls_mod.shear_history(w), model.wall_contact)
    idx = jnp.concatenate([g_c.i, g_c.j, g_b.i, g_b.j, g_w.j])
    kt = jnp.concatenate([s_c.translational] * 2 + [s_b.translational] * 2 + [s_w.translational])
    kr = jnp.concatenate([s_c.rotational] * 2 + [s_b.rotational] * 2 + [s_w.rotational])
    return (jax.ops.segment_sum(kt, idx, num_segments=n), jax.ops.segment_sum(kr, idx, num_segments=n))


@jax.jit
def _per_particle_dt(state: SimState, model: Model) -> jnp.ndarray:
    kt, kr = particle_stiffness(state, model)
    p = state.particles
    big = jnp.asarray(jnp.inf, p.pos.dtype)
    dt_t = jnp.where(kt > 0, jnp.sqrt(p.mass / jnp.where(kt > 0, kt, 1.0)), big)
    dt_r = jnp.where(kr > 0, jnp.sqrt(p.inertia / jnp.where(kr > 0, kr, 1.0)), big)
    return jnp.minimum(dt_t, dt_r)


def critical_timestep(state: SimState, model: Model) -> float:
    """Critical timestep (s) of the current configuration; inf if nothing touches."""
    return float(jnp.min(_per_particle_dt(state, model)))


class TimestepError(RuntimeError):
    """A fixed timestep passed the critical timestep of the current state."""


@dataclass(frozen=True)
class TimestepRule:
    """What a staged run does with its timestep between chunks (docs/model.md §3).

    reduce=True (a timestep from the safety factor): dt follows ``safety`` x the
    critical timestep of the current state down, never up. reduce=False (a timestep the
    user fixed): the run is refused (``TimestepError``) once dt passes ``safety`` x the
    critical timestep (safety 1: the stability limit itself)."""

    safety: float = 0.8
    reduce: bool = True

    def __post_init__(self):
        if not 0 < self.safety <= 1:
            raise ValueError(f"timestep safety factor must be in (0, 1], got {self.safety}")

    @classmethod
    def of_run(cls, dt: float | None, dt_safety: float) -> "TimestepRule":
        """The rule of a lab test: dt from ``dt_safety`` (``dt`` None) follows the critical
        timestep down; a fixed ``dt`` is refused once above the critical timestep."""
        return cls(dt_safety, reduce=True) if dt is None else cls(1.0, reduce=False)


def limit_timestep(state: SimState, model: Model, rule: TimestepRule) -> tuple[Model, float]:
    """(model, dt_crit): ``model`` with its dt within ``rule.safety`` x the critical
    timestep of ``state`` (reduced, or TimestepError, per ``rule``), and that timestep."""
    dt, dt_crit = float(model.dt), critical_timestep(state, model)
    limit = rule.safety * dt_crit
    if dt <= limit:
        return model, dt_crit
    if not rule.reduce:
        raise TimestepError(
            f"the fixed timestep {dt:.4g} s is above {rule.safety:g} x the critical timestep {dt_crit:.4g} s "
            f"of the state at step {int(state.step)} (stiffer contacts under load: joints stiffen as "
            f"B sigma_n); fix a smaller dt or let the safety factor set it")
    return model.replace(dt=jnp.asarray(limit, model.dt.dtype)), dt_crit


def density_scaling(state: SimState, model: Model, dt: float, safety: float = 0.8) -> tuple[SimState, float]:
    """Scale masses and inertias of the particles whose own critical timestep is below
    dt / safety so that ``dt`` runs at the given safety factor. Quasi-static runs only.

    Returns the new state and the mass-weighted mean scaling factor (report it).
    """
    per = np.asarray(_per_particle_dt(state, model))
    need = dt / safety
    factor = np.where(per < need, (need / per) ** 2, 1.0)
    p = state.particles
    f = jnp.asarray(factor, p.mass.dtype)
    mean_factor = float(np.sum(factor * np.asarray(p.mass)) / np.sum(np.asarray(p.mass)))
    return state.replace(particles=p.replace(mass=p.mass * f, inertia=p.inertia * f)), mean_factor
