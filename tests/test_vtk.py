"""jaxdem.vtk: the .vtu files read back by an independent parser (XML header + raw appended
binary blocks decoded with numpy) equal the state; the .pvd lists the frames with their times."""
import os
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from jaxdem import vtk
from jaxdem.io import load_sample
from jaxdem.laws import parallel_bond
from jaxdem.state import make_particles

SAMPLE = Path(__file__).parent / "data" / "cube_N300_seed0.h5"
VTK_TYPES = {"Float32": "f4", "Float64": "f8", "Int8": "i1", "UInt8": "u1", "Int16": "i2", "UInt16": "u2",
             "Int32": "i4", "UInt32": "u4", "Int64": "i8", "UInt64": "u8"}


def read_vtu(path):
    """{'points': (N, 3), 'connectivity', 'offsets', 'types', 'point': {name: array}, 'cell': {...}}."""
    raw = Path(path).read_bytes()
    head, sep, rest = raw.partition(b'<AppendedData encoding="raw">')
    assert sep, "no raw appended data block"
    start = rest.index(b"_") + 1
    blob = rest[start:]
    root = ET.fromstring(head + b"</VTKFile>")
    assert root.get("type") == "UnstructuredGrid" and root.get("header_type") == "UInt64"
    order = "<" if root.get("byte_order") == "LittleEndian" else ">"
    piece = root.find("UnstructuredGrid/Piece")
    n_points, n_cells = int(piece.get("NumberOfPoints")), int(piece.get("NumberOfCells"))

    def decode(el):
        off = int(el.get("offset"))
        size = int(np.frombuffer(blob[off:off + 8], order + "u8")[0])
        a = np.frombuffer(blob[off + 8:off + 8 + size], order + VTK_TYPES[el.get("type")])
        ncomp = int(el.get("NumberOfComponents", "1"))
        return a.reshape(-1, ncomp) if ncomp > 1 else a

    out = {"points": decode(piece.find("Points/DataArray"))}
    for el in piece.findall("Cells/DataArray"):
        out[el.get("Name")] = decode(el)
    for kind, tag in (("point", "PointData"), ("cell", "CellData")):
        out[kind] = {el.get("Name"): decode(el) for el in piece.findall(f"{tag}/DataArray")}
    assert out["points"].shape == (n_points, 3) and out["types"].shape == (n_cells,)
    return out


def _state(sample, bonded=True):
    """A state of the sample's particles and bonds, in the engine's own types (jaxdem.state,
    parallel_bond) without the neighbour-list build of genesis.to_state."""
    p = make_particles(sample.pos, sample.radius)
    nb = sample.n_bonds if bonded else 0
    bonds = SimpleNamespace(i=sample.bond_i[:nb], j=sample.bond_j[:nb], history=parallel_bond.init_history(nb, tensile_strength=4e6, cohesion=4e6))
    return SimpleNamespace(particles=p, bonds=bonds)


@pytest.fixture(scope="module")
def state():
    st = _state(load_sample(SAMPLE))
    rng = np.random.default_rng(0)
    n, nb = st.particles.pos.shape[0], st.bonds.i.shape[0]
    # Non-trivial velocities and bond histories, so every field is checked against distinct values.
    particles = st.particles.replace(vel=rng.standard_normal((n, 3)), omega=rng.standard_normal((n, 3)))
    mode = rng.integers(0, 3, nb).astype(np.int8)
    history = SimpleNamespace(intact=np.where(mode > 0, 0.0, 1.0), break_mode=mode,
                              normal_force=rng.standard_normal(nb), shear_force=rng.standard_normal((nb, 3)))
    return SimpleNamespace(particles=particles, bonds=SimpleNamespace(i=st.bonds.i, j=st.bonds.j, history=history))


def test_particles_read_back_equal_the_state(state, tmp_path):
    p = state.particles
    n = np.asarray(p.pos).shape[0]
    temp = np.linspace(0.0, 1.0, n)
    fields = {"temperature": temp, "flag": np.arange(n) % 2 == 0, "cluster": np.arange(n, dtype=np.int32) // 7}
    path = vtk.write_particles(tmp_path / "a", state, fields=fields)
    assert path == tmp_path / "a.vtu" and path.is_file()
    r = read_vtu(path)
    assert r["points"].dtype == np.float64  # positions exact; fields float32 by default
    np.testing.assert_array_equal(r["points"], np.asarray(p.pos))
    f32 = lambda a: np.asarray(a).astype(np.float32)  # noqa: E731
    for name, a in (("radius", p.radius), ("velocity", p.vel), ("angular_velocity", p.omega), ("temperature", temp)):
        assert r["point"][name].dtype == np.float32, name
        np.testing.assert_array_equal(r["point"][name], f32(a))
    np.testing.assert_array_equal(r["point"]["flag"], np.arange(n) % 2 == 0)
    assert r["point"]["cluster"].dtype == np.int32
    np.testing.assert_array_equal(r["point"]["cluster"], np.arange(n) // 7)
    # field_dtype=None keeps the state's precision.
    r = read_vtu(vtk.write_particles(tmp_path / "exact", state, fields=fields, field_dtype=None))
    for name, a in (("radius", p.radius), ("velocity", p.vel), ("angular_velocity", p.omega), ("temperature", temp)):
        assert r["point"][name].dtype == np.float64, name
        np.testing.assert_array_equal(r["point"][name], np.asarray(a))
    np.testing.assert_array_equal(r["connectivity"], np.arange(n))
    np.testing.assert_array_equal(r["offsets"], np.arange(1, n + 1))
    assert np.all(r["types"] == 1)  # VTK_VERTEX
    assert not list(tmp_path.glob(".*")), "temporary file left behind"


def test_bonds_read_back_equal_the_state(state, tmp_path):
    b = state.bonds
    r = read_vtu(vtk.write_bonds(tmp_path / "b.vtu", state))
    bi, bj = np.asarray(b.i), np.asarray(b.j)
    assert bi.size > 100
    np.testing.assert_array_equal(r["points"], np.asarray(state.particles.pos))
    np.testing.assert_array_equal(r["connectivity"].reshape(-1, 2), np.stack([bi, bj], axis=1))
    np.testing.assert_array_equal(r["offsets"], 2 * np.arange(1, bi.size + 1))
    assert np.all(r["types"] == 3)  # VTK_LINE
    c = r["cell"]
    np.testing.assert_array_equal(c["intact"], b.history.intact)  # 0 and 1: exact in float32
    np.testing.assert_array_equal(c["break_mode"], b.history.break_mode)
    assert c["break_mode"].dtype == np.int8 and set(np.unique(c["break_mode"])) == {0, 1, 2}
    np.testing.assert_array_equal(c["normal_force"], b.history.normal_force.astype(np.float32))
    np.testing.assert_array_equal(c["shear_force"], b.history.shear_force.astype(np.float32))
    c = read_vtu(vtk.write_bonds(tmp_path / "exact", state, field_dtype=None))["cell"]
    np.testing.assert_array_equal(c["normal_force"], b.history.normal_force)
    np.testing.assert_array_equal(c["shear_force"], b.history.shear_force)


def test_a_fresh_state_and_no_bonds(tmp_path):
    st = _state(load_sample(SAMPLE), bonded=False)  # empty bond arrays
    for k, s in enumerate((st, SimpleNamespace(particles=st.particles, bonds=None))):
        fp, fb = vtk.write_frame(tmp_path / f"f{k}", s)
        assert (fp.name, fb.name) == (f"f{k}_particles.vtu", f"f{k}_bonds.vtu")
        r = read_vtu(fp)
        np.testing.assert_array_equal(r["points"], np.asarray(st.particles.pos))
        np.testing.assert_array_equal(r["point"]["velocity"], 0.0)
        np.testing.assert_array_equal(r["point"]["radius"], np.asarray(st.particles.radius, np.float32))
        rb = read_vtu(fb)
        assert rb["types"].size == 0 and rb["cell"]["intact"].size == 0 and rb["cell"]["break_mode"].size == 0


def test_bad_fields(state, tmp_path):
    with pytest.raises(ValueError, match=r"field 'x' must have shape \(300,\) or \(300, 3\)"):
        vtk.write_particles(tmp_path / "a", state, fields={"x": np.zeros(7)})
    with pytest.raises(ValueError, match="would replace the particles' own 'radius'"):
        vtk.write_particles(tmp_path / "a", state, fields={"radius": np.zeros(300)})
    with pytest.raises(ValueError, match="neither a number nor a bool"):
        vtk.write_particles(tmp_path / "a", state, fields={"s": np.array(["x"] * 300)})
    bad = SimpleNamespace(particles=state.particles, bonds=SimpleNamespace(**{**vars(state.bonds), "j": state.bonds.j + 300}))
    with pytest.raises(ValueError, match=r"bond indices must lie in 0..299"):
        vtk.write_bonds(tmp_path / "b", bad)
    assert not list(tmp_path.iterdir())  # nothing written, no temporary files left


def _pvd(path):
    root = ET.parse(path).getroot()
    assert root.get("type") == "Collection"
    return [(float(d.get("timestep")), d.get("part"), d.get("name"), d.get("file")) for d in root.iter("DataSet")]


def test_series_lists_every_frame_with_its_time_after_every_frame(state, tmp_path):
    s = vtk.Series(tmp_path / "run")
    times = [0.0, 1e-4, 2.5e-4]
    for k, t in enumerate(times):
        moved = SimpleNamespace(particles=state.particles.replace(pos=state.particles.pos + k), bonds=state.bonds)
        s.write(moved, t)
        rows = _pvd(tmp_path / "run.pvd")  # valid, complete XML after each frame
        assert [r[0] for r in rows] == [u for u in times[:k + 1] for _ in range(2)]
        assert [r[2] for r in rows] == ["particles", "bonds"] * (k + 1)
        for _, _, _, f in rows:
            assert not os.path.isabs(f) and (tmp_path / f).is_file()
    last = read_vtu(tmp_path / rows[-2][3])
    np.testing.assert_array_equal(last["points"], np.asarray(state.particles.pos) + 2)
    assert rows[0][3] == "run/frame_000000_particles.vtu"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "run.pvd"]  # no temporary files left
    with pytest.raises(ValueError, match="must be later than the last frame's"):
        s.write(state, 2.5e-4)
    assert len(_pvd(tmp_path / "run.pvd")) == 6
