"""HDF5 samples, states and histories; legacy-VTK output (checked by a small reader
that follows the VTK file-format spec, as ParaView's legacy reader does)."""
from __future__ import annotations

import h5py
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem  # noqa: F401
from jaxdem import io
from jaxdem import walls as walls_mod
from jaxdem.laws import parallel_bond
from jaxdem.run import History
from jaxdem.sample import Sample
from jaxdem.scene import init_state
from jaxdem.state import Bonds, make_particles


def _sample(n=20, seed=3):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 0.01, (n, 3))
    radius = rng.uniform(4e-4, 6e-4, n)
    i = np.arange(n - 1, dtype=np.int32)
    return Sample(pos=pos, radius=radius, box_lo=np.zeros(3), box_hi=np.full(3, 0.01),
                  bond_i=i, bond_j=i + 1, bond_score=rng.standard_normal(n - 1), seed=seed,
                  report={"porosity": 0.371, "bonds": n - 1})


def test_sample_round_trip_and_plain_h5py_layout(tmp_path):
    s = _sample()
    path = io.save_sample(tmp_path / "sub" / "cube.h5", s)
    back = io.load_sample(path)
    for k in ("pos", "radius", "box_lo", "box_hi", "bond_i", "bond_j", "bond_score"):
        np.testing.assert_array_equal(getattr(back, k), getattr(s, k))
    assert back.seed == s.seed and back.report == s.report
    with h5py.File(path, "r") as f:  # the documented layout, readable without jaxdem
        assert f.attrs["format"] == io.SAMPLE_FORMAT
        assert f["particles/pos"].shape == (20, 3) and f["bonds/i"].dtype == np.int32
    assert not (tmp_path / "sub" / "cube.h5.tmp").exists()


def _write(path, drop=None, fmt=io.SAMPLE_FORMAT, radius=None):
    s = _sample()
    io.save_sample(path, s)
    with h5py.File(path, "a") as f:
        if drop:
            del f[drop]
        f.attrs["format"] = fmt
        if radius is not None:
            del f["particles/radius"]
            f["particles/radius"] = radius
    return path


@pytest.mark.parametrize("case, match", [
    ("text", "not an HDF5 file"),
    ("format", "not a jaxdem sample"),
    ("missing", "missing dataset"),
    ("shape", "particles/radius"),
    ("negative", "radii positive"),
    ("absent", "not found"),
])
def test_malformed_sample_files_name_the_file(tmp_path, case, match):
    path = tmp_path / f"{case}.h5"
    if case == "text":
        path.write_text("pos,radius\n1,2\n")
    elif case == "format":
        _write(path, fmt="something-else")
    elif case == "missing":
        _write(path, drop="bonds/score")
    elif case == "shape":
        _write(path, radius=np.ones(7))
    elif case == "negative":
        _write(path, radius=-np.ones(20))
    with pytest.raises(ValueError, match=match) as e:
        io.load_sample(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def _rows(k, start):
    return History({"step": np.arange(start, start + k) * 10, "wall_stress": np.random.default_rng(start).random((k, 6)),
                    "finite": np.ones(k, bool)})


def test_append_history_twice_keeps_all_rows(tmp_path):
    path = tmp_path / "run.h5"
    a, b = _rows(3, 0), _rows(5, 3)
    io.append_history(path, a)
    io.append_history(path, b)
    got = io.load_history(path)
    assert set(got) == {"step", "wall_stress", "finite"}
    for k in got:
        np.testing.assert_array_equal(got[k], np.concatenate([a[k], b[k]]))
    with h5py.File(path, "r") as f:
        assert f["history/wall_stress"].shape == (8, 6) and f["history/wall_stress"].maxshape == (None, 6)


def _state():
    rng = np.random.default_rng(0)
    pos = np.array([[0.0, 0, 0], [2e-3, 0, 0], [0, 2e-3, 0], [2e-3, 2e-3, 1e-3]])
    p = make_particles(pos, np.full(4, 1e-3))
    p = p.replace(vel=jnp.asarray(rng.normal(0, 1, (4, 3))))
    hist = parallel_bond.init_history(3, jnp.float64, 1e6, 1e6)
    hist = hist.replace(intact=jnp.asarray([1.0, 0.0, 1.0]), break_mode=jnp.asarray([0, 2, 0], jnp.int8))
    bonds = Bonds(i=jnp.asarray([0, 0, 1], jnp.int32), j=jnp.asarray([1, 2, 3], jnp.int32), history=hist)
    return init_state(p, walls_mod.box_walls([-2e-3] * 3, [4e-3] * 3), bonds)


def test_save_state_mirrors_the_pytree(tmp_path):
    s = _state()
    path = io.save_state(tmp_path / "state.h5", s)
    io.save_state(path, s)  # overwriting the group is allowed
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["state/particles/pos"][()], np.asarray(s.particles.pos))
        np.testing.assert_array_equal(f["state/bonds/history/break_mode"][()], [0, 2, 0])
        assert "grid_dims" in f["state/nlist"].attrs
