"""Batched runs (``jaxdem.batch``): a batch of K equals K single runs to round-off,
with the list grown for the batch and an unstable member reported by index."""
from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem  # noqa: F401  (float64)
from jaxdem import batch, neighbours
from jaxdem.bench import uniaxial_platens
from jaxdem.genesis import to_state
from jaxdem.io import load_sample
from jaxdem.params import MicroParams
from jaxdem.run import InstabilityError, run
from jaxdem.timestep import critical_timestep

SAMPLE = Path(__file__).parent / "data" / "cube_N300_seed0.h5"
STEPS, REC, CHUNK = 400, 50, 4


def _member(sample, params, v, contact_capacity):
    s = uniaxial_platens(to_state(sample, params), v)
    p, nl = s.particles, s.nlist
    small = neighbours.allocate(p.pos, p.radius, float(nl.skin), np.asarray(nl.origin),
                                np.asarray(nl.origin) + np.asarray(nl.cell_size) * np.asarray(nl.grid_dims),
                                exclude=nl.exclude, contact_capacity=contact_capacity)
    return s.replace(nlist=small, contacts=neighbours.remap_history(nl, small, s.contacts))


@pytest.mark.skipif(not SAMPLE.is_file(), reason="tests/data/cube_N300_seed0.h5 not present")
def test_batch_equals_single_runs_grows_together_and_reports_an_unstable_member():
    """Two loadings of the 300-particle cube (platens at 0.3 and 1 m/s: bonds break in
    the faster) and a third member kicked to blow up, all starting with 20 touching
    slots (the list overflows once, in the fast member, and grows for the whole batch; from
    8 it grew twice, a third compilation of the batch): the two stable members end
    where their single runs end (positions to 1e-12 of the cube's edge, the same broken
    bonds, the same wall stresses to 1e-9; the single runs with room from the start, as
    growth changes nothing, test_engine), the kicked one is reported by its index."""
    sample = load_sample(SAMPLE)
    params = MicroParams()
    members = [_member(sample, params, v, 20) for v in (0.3, 1.0)]
    model = params.model(1.0)
    model = model.replace(dt=jnp.asarray(0.8 * critical_timestep(members[0], model)))
    kicked = members[0].particles
    kicked = members[0].replace(particles=kicked.replace(vel=kicked.vel.at[7].set(jnp.asarray([1e4, 0.0, 0.0]))))
    b = batch.stack(members[:1] + [kicked] + members[1:])
    out, hist, failed = batch.run_batch(b, model, STEPS, record_every=REC, chunk_records=CHUNK)
    assert list(failed) == [1] and "member 1" in failed[1] and "moved" in failed[1]
    assert out.nlist.contact_capacity > 20  # grew for the whole batch
    edge = float(np.ptp(sample.pos[:, 2]))
    broken = []
    nl0 = batch.unstack(out, 0).nlist
    caps = [getattr(nl0, f) for f in ("candidate_capacity", "capacity", "contact_capacity")]
    for k, m in zip((0, 2), members):
        # The single run that had room from the start (one compilation for both).
        roomy = neighbours.resize(m.nlist, m.particles.pos, m.particles.radius, *caps)
        m = m.replace(nlist=roomy, contacts=neighbours.remap_history(m.nlist, roomy, m.contacts))
        single, h = run(m, model, STEPS, record_every=REC, chunk_records=CHUNK)
        got = batch.unstack(out, k)
        assert np.max(np.abs(np.asarray(got.particles.pos) - np.asarray(single.particles.pos))) < 1e-12 * edge
        assert np.array_equal(np.asarray(got.bonds.history.break_mode), np.asarray(single.bonds.history.break_mode))
        np.testing.assert_allclose(hist[k]["wall_stress"], h["wall_stress"], rtol=1e-9, atol=1e-3)
        broken.append(int(h["broken_tensile"][-1] + h["broken_shear"][-1]))
    assert broken[-1] > 0  # the comparison covers bond breaks
    with pytest.raises(InstabilityError):  # the kicked member alone fails the same way
        run(kicked.replace(nlist=m.nlist, contacts=m.contacts), model, STEPS, record_every=REC, chunk_records=CHUNK)
    # The frozen member stays where the chunk it failed in started.
    assert np.all(np.isfinite(np.asarray(batch.unstack(out, 1).particles.pos)))


def test_stack_refuses_members_of_other_shapes():
    a = load_sample(SAMPLE) if SAMPLE.is_file() else pytest.skip("no sample")
    s = to_state(a, MicroParams())
    other = s.replace(nlist=neighbours.grow(s.nlist, s.particles.pos, s.particles.radius))
    with pytest.raises(ValueError, match="state 1"):
        batch.stack([s, other])
