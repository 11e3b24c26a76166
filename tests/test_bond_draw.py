"""Bond strengths: tensile strength and cohesion drawn independently by default, one draw per
bond with ``bond_strength_correlation`` = 1 (docs/model.md §8), against the normal law."""
from __future__ import annotations

import dataclasses
import json
from math import erf, sqrt
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxdem  # noqa: F401  (float64)
from jaxdem import genesis, neighbours
from jaxdem.io import load_sample, save_sample
from jaxdem.lab.samples import disc_sample
from jaxdem.params import MicroParams, dump_toml, load_toml
from jaxdem.sample import Sample, cohesion_scores

DATA = Path(__file__).parent / "data" / "cube_N300_seed0.h5"
N = 40_000  # bonds of the synthetic sample: 4 standard errors of a correlation = 0.02


def _bonds(n: int = N, seed: int = 3) -> Sample:
    """A sample of n bonds between 2 particles (only the bond scores matter here), scores
    as genesis draws them (tensile: default_rng(seed + 1); cohesion: the Sample's)."""
    z = np.random.default_rng(seed + 1).standard_normal(n)
    return Sample(pos=np.zeros((2, 3)), radius=np.ones(2), box_lo=np.zeros(3), box_hi=np.ones(3),
                  bond_i=np.zeros(n, np.int32), bond_j=np.ones(n, np.int32), bond_score=z, seed=seed)


def _phi(x):
    return 0.5 * (1 + erf(x / sqrt(2)))


def test_independent_draws_by_default_one_draw_at_correlation_one():
    s = _bonds()
    mean, std = 4.4e6, 1.1e6
    t, c = genesis.bond_strengths(s, MicroParams())
    se = 4 / np.sqrt(N)
    assert abs(np.corrcoef(t, c)[0, 1]) < se
    for x in (t, c):  # N(4.4, 1.1^2) MPa: the floor at 0.044 MPa is 3.96 std below, never reached here
        assert abs(x.mean() - mean) < 4 * std / np.sqrt(N)
        assert abs(x.std() / std - 1) < 4 / np.sqrt(2 * N)
        for k in (-1, 0, 1):  # the normal CDF at mean + k std
            assert abs(np.mean(x < mean + k * std) - _phi(k)) < 4 * np.sqrt(_phi(k) * (1 - _phi(k)) / N)
    t1, c1 = genesis.bond_strengths(s, MicroParams(bond_strength_correlation=1.0))
    assert np.array_equal(t1, c1) and np.array_equal(t1, t)  # the old draw: tensile = cohesion
    rho = 0.6
    t6, c6 = genesis.bond_strengths(s, MicroParams(bond_strength_correlation=rho))
    assert abs(np.corrcoef(t6, c6)[0, 1] - rho) < 4 * (1 - rho**2) / np.sqrt(N)
    assert abs(c6.std() / std - 1) < 4 / np.sqrt(2 * N)  # still N(mean, std^2)


def test_truncation_clips_at_one_percent_of_the_mean():
    s = _bonds()
    p = MicroParams(bond_strength_mean=4.4e6, bond_strength_std=4.4e6)  # floor 0.99 std below the mean
    for x in genesis.bond_strengths(s, p):
        floor = 0.01 * 4.4e6
        assert x.min() == floor
        q = _phi(-0.99)
        assert abs(np.mean(x == floor) - q) < 4 * np.sqrt(q * (1 - q) / N)
        above = x[x > floor]
        assert above.min() > floor


def test_genesis_sample_scores_are_independent_and_carried_to_the_state_and_the_disc():
    s = load_sample(DATA)
    b = s.n_bonds
    assert np.array_equal(s.bond_score_cohesion, cohesion_scores(s.seed, b))
    assert abs(np.corrcoef(s.bond_score, s.bond_score_cohesion)[0, 1]) < 4 / np.sqrt(b)
    t, c = genesis.bond_strengths(s, MicroParams())
    st = genesis.to_state(s, MicroParams())
    h = st.bonds.history
    # The state holds each bond's own pair of strengths (in pair-key order).
    order = np.argsort(neighbours.pair_key(s.bond_i, s.bond_j, s.n_particles), kind="stable")
    assert np.array_equal(np.asarray(st.bonds.i), s.bond_i[order])
    assert np.array_equal(np.asarray(h.tensile_strength), t[order]) and np.array_equal(np.asarray(h.cohesion), c[order])
    # A carved disc keeps each kept bond's two scores.
    disc, _, _ = disc_sample(s)
    key = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(s.bond_i, s.bond_j))}
    where = {tuple(x): k for k, x in enumerate(s.pos)}  # a disc particle's index in the cube
    cube = [where[tuple(x)] for x in disc.pos]
    ks = [key[(cube[i], cube[j])] for i, j in zip(disc.bond_i, disc.bond_j)]
    assert np.array_equal(disc.bond_score, s.bond_score[ks])
    assert np.array_equal(disc.bond_score_cohesion, s.bond_score_cohesion[ks])


def test_sample_files_keep_the_cohesion_scores_and_old_files_read_the_seeds(tmp_path):
    s = dataclasses.replace(_bonds(50), bond_score_cohesion=np.linspace(-1, 1, 50))
    path = save_sample(tmp_path / "s.h5", s)
    assert np.array_equal(load_sample(path).bond_score_cohesion, s.bond_score_cohesion)
    with h5py.File(path, "a") as f:  # a file written before the field existed
        del f["bonds/score_cohesion"]
    assert np.array_equal(load_sample(path).bond_score_cohesion, cohesion_scores(s.seed, 50))
    with pytest.raises(ValueError, match="bond_score_cohesion"):
        dataclasses.replace(s, bond_score_cohesion=np.zeros(3))


def test_bond_strength_correlation_bad_input_and_toml(tmp_path):
    for bad in (1.5, -1.01, float("nan")):
        with pytest.raises(ValueError, match="bond_strength_correlation"):
            MicroParams(bond_strength_correlation=bad)
    p = MicroParams(bond_strength_correlation=1.0)
    (tmp_path / "p.toml").write_text(dump_toml(p))
    assert load_toml(tmp_path / "p.toml") == p
    (tmp_path / "bad.toml").write_text("[rock]\nbond_strength_correlation = 2.0\n")
    with pytest.raises(ValueError, match="bad.toml.*bond_strength_correlation"):
        load_toml(tmp_path / "bad.toml")


def test_cohesion_ratio_scales_the_cohesion_alone_and_round_trips(tmp_path):
    """PFC's pb_coh / pb_ten: the cohesion of every bond x r (floor included), the tensile
    strength unchanged; the differentiable path recovers the same scores from the state."""
    s = _bonds(2000)
    t1, c1 = genesis.bond_strengths(s, MicroParams())
    t2, c2 = genesis.bond_strengths(s, MicroParams(bond_cohesion_ratio=0.6))
    assert np.array_equal(t1, t2)
    np.testing.assert_allclose(c2, 0.6 * c1, rtol=1e-15)
    from jaxdem import grad
    p = MicroParams(bond_cohesion_ratio=0.6)
    state = genesis.to_state(load_sample(DATA), p)
    z_t, z_c = grad._scores(state, p, ("bond_strength_mean",))
    t, c = genesis.bond_strengths(load_sample(DATA), p)
    h = state.bonds.history  # in pair-key order: compare as sets of values
    np.testing.assert_allclose(np.sort(np.asarray(z_c)), np.sort((c / 0.6 - 4.4e6) / 1.1e6), rtol=1e-12)
    np.testing.assert_allclose(np.sort(np.asarray(h.cohesion)), np.sort(c), rtol=1e-15)
    with pytest.raises(ValueError, match="bond_cohesion_ratio must be positive, got 0"):
        MicroParams(bond_cohesion_ratio=0.0)
    (tmp_path / "p.toml").write_text(dump_toml(p))
    assert load_toml(tmp_path / "p.toml").bond_cohesion_ratio == 0.6


def test_results_keyed_before_the_cohesion_ratio_keep_their_keys():
    """A field added later is left out of the result keys at its old value (the ratio 1):
    the parameter records of results committed before it existed are reproduced exactly,
    and another ratio gives another record."""
    root = Path(__file__).parents[1] / "benchmarks" / "results" / "resolution" / "ks29_N1000" / "results"
    # A jointed test's record (an intact test's leaves out the joint's fields, manifest.settings).
    records = [json.loads(f.read_text())["settings"] for f in sorted(root.glob("*.json"))]
    stored = next(r["params"] for r in records if r["joints"])
    assert "bond_cohesion_ratio" not in stored
    p = MicroParams(**stored)
    assert p.as_settings() == stored
    assert dataclasses.replace(p, bond_cohesion_ratio=0.8).as_settings() == {**stored, "bond_cohesion_ratio": 0.8}
    assert p.settings_repr() == repr(p).replace(", bond_cohesion_ratio=1.0", "")
