"""Engine speed benchmark: a bonded cube under uniaxial loading (``python -m jaxdem bench``).

The scene: N bonded spheres in a cube, lateral faces free, top and bottom platens moving
towards each other at ``platen_velocity`` (m/s) each, local damping 0.7, the paper's
micro-parameters. One compiled run of ``steps`` steps is timed after a warm-up run of the
same length (which includes compilation). Both runs pass the checks every run makes
(``run.check_timestep``-style refusal of a dt above the critical one, ``run.check_stability``
on the records, neighbour-list overflow): an exploded sample is an error, not a speed.
"""
from __future__ import annotations

import platform
import zipfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import genesis
from jaxdem import walls as walls_mod
from jaxdem.lab.samples import cached_sample
from jaxdem.params import MicroParams
from jaxdem.run import InstabilityError, _to_history, check_stability, simulate_jit
from jaxdem.sample import Sample
from jaxdem.state import SimState
from jaxdem.timestep import critical_timestep


def uniaxial_platens(state: SimState, platen_velocity: float) -> SimState:
    """Free lateral faces, z platens closing at ``platen_velocity`` m/s each."""
    w = state.walls
    dtype = w.position.dtype
    active = jnp.array([False, False, False, False, True, True])
    vel = jnp.array([0, 0, 0, 0, platen_velocity, -platen_velocity], dtype)
    w = w.replace(active=active, servo=jnp.zeros(6, bool), velocity=vel, initial=w.position)
    return state.replace(walls=walls_mod.fit_capacity(w, state.particles, float(state.nlist.skin)))


def sample_from_packing(path) -> Sample:
    """A sample from an .npz packing (``pos`` (N, 3) m, ``radius`` (N,) m, optional
    ``box_lo``/``box_hi``, ``bond_gap``): bonds on pairs closer than bond_gap. A file that
    is not such a packing: ValueError naming it."""
    try:
        d = np.load(path, allow_pickle=False)
        pos, r = np.asarray(d["pos"], float), np.asarray(d["radius"], float)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, TypeError, AttributeError) as e:
        why = getattr(e, "strerror", None) or " ".join(str(e).split())
        raise ValueError(f"--packing {path}: not an .npz packing with pos (N, 3) and radius (N,) ({why})") from None
    if pos.ndim != 2 or pos.shape[1:] != (3,) or r.shape != pos.shape[:1] or not pos.shape[0]:
        raise ValueError(f"--packing {path}: pos {pos.shape} and radius {r.shape} must be (N, 3) and (N,), N >= 1")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(r)) and np.all(r > 0)):
        raise ValueError(f"--packing {path}: pos and radius must be finite and radius > 0")
    lo = d["box_lo"] if "box_lo" in d else pos.min(0) - r.max()
    hi = d["box_hi"] if "box_hi" in d else pos.max(0) + r.max()
    gap = float(d["bond_gap"]) if "bond_gap" in d else 0.01 * float(r.min())
    bi, bj = genesis.bond_pairs(pos, r, gap)
    return Sample(pos=pos, radius=r, box_lo=np.asarray(lo), box_hi=np.asarray(hi), bond_i=bi, bond_j=bj,
                  bond_score=np.zeros(bi.size), seed=0, report={"packing": str(path)},
                  bond_score_cohesion=np.zeros(bi.size))


def bench(
    n_particles: int = 8000, steps: int = 1000, dtype: str = "float64", packing=None,
    dt: float | None = None, platen_velocity: float = 0.05, seed: int = 0, record_every: int = 100,
) -> dict:
    dt_type = {"float64": jnp.float64, "float32": jnp.float32}[dtype]
    sample = sample_from_packing(packing) if packing else cached_sample(n_particles, seed)
    params = MicroParams()
    state = uniaxial_platens(genesis.to_state(sample, params, dt_type), platen_velocity)
    dt_crit = critical_timestep(state, params.model(1.0, dt_type))
    if dt is None:
        dt = 0.8 * dt_crit
    elif not dt <= dt_crit:
        raise ValueError(f"--dt {dt:g} s is above the critical timestep {dt_crit:.4g} s of the sample "
                         f"(ratio {dt / dt_crit:.3g}): give --dt below it, or leave it out (0.8 x critical)")
    model = params.model(dt, dt_type)
    min_radius = float(jnp.min(state.particles.radius))
    record_every = min(record_every, steps)
    n_rec = max(1, steps // record_every)
    t0 = time.perf_counter()
    warm, rec_warm = simulate_jit(state, model, n_rec, record_every)
    jax.block_until_ready(warm)
    compile_s = time.perf_counter() - t0
    check_stability(_to_history(rec_warm), min_radius)
    t0 = time.perf_counter()
    out, rec = simulate_jit(warm, model, n_rec, record_every)
    jax.block_until_ready(out)
    run_s = time.perf_counter() - t0
    check_stability(_to_history(rec), min_radius)
    if bool(out.nlist.overflow):
        raise InstabilityError(f"the neighbour list overflowed during the {steps} timed steps: the sample "
                               f"deformed past the list's capacity (a timestep or platen velocity too large)")
    n_steps = n_rec * record_every
    contacts = int(np.sum(np.asarray(out.nlist.valid)))
    return {
        "particles": sample.n_particles,
        "contacts": contacts,
        "bonds": sample.n_bonds,
        "steps": n_steps,
        "dt_s": float(dt),
        "compile_s": compile_s,
        "run_s": run_s,
        "particle_steps_per_s": sample.n_particles * n_steps / run_s,
        "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind} ({platform.processor() or platform.machine()})",
        "dtype": dtype,
        "overflow": bool(out.nlist.overflow),
    }
