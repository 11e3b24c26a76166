"""Strength data files: round trips and every validation error naming file, row and column."""
import numpy as np
import pytest

from criteria import data as cd

HEADER = "sigma1_MPa,sigma2_MPa,sigma3_MPa,sigma_I_MPa,sigma_c_MPa,F11,F22,F33,system"
GOOD = ["6.0,1.0,0.5,8.0,5.64,3.3,0.18,0.06,030/15", "7.5,2.0,1.0,9.5,5.64,1.8,1.4,0.46,030/45"]


def _write(tmp_path, lines, name="d.csv"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return str(p)


def _sample():
    return cd.make(np.array([6.0, 7.5, 9.0]) * 1e6, np.array([1.0, 2.0, 9.0]) * 1e6, np.array([0.5, 1.0, 2.0]) * 1e6,
                   np.array([8.0, 9.5, 12.0]) * 1e6, 5.64e6, [3.3, 1.8, 0.0], [0.18, 1.4, 0.0], [0.06, 0.46, 0.0],
                   system=["030/15", "030/45", ""])


@pytest.mark.parametrize("ext", [".csv", ".h5", ".hdf5"])
def test_round_trip(tmp_path, ext):
    d = _sample()
    path = str(tmp_path / ("x" + ext))
    cd.save(d, path)
    e = cd.load(path)
    for f in ("sigma1", "sigma2", "sigma3", "sigma_I", "sigma_c", "F11", "F22", "F33"):
        np.testing.assert_allclose(np.asarray(getattr(e, f)), np.asarray(getattr(d, f)), rtol=1e-15)
    assert e.system == d.system and e.source == path and e.n == 3


def test_csv_units_and_biaxial_rows(tmp_path):
    d = cd.load(_write(tmp_path, [HEADER, *GOOD, "5.0,5.0,1.0,6.0,5.64,0,0,0,"]))
    assert float(d.sigma1[0]) == 6.0e6 and float(d.F22[1]) == 1.4 and d.system[2] == ""


def test_intact_files_need_only_the_stresses(tmp_path):
    d = cd.load(_write(tmp_path, ["sigma1_MPa,sigma2_MPa,sigma3_MPa", "6,0,0", "9,2,1"]), intact=True)
    np.testing.assert_array_equal(np.asarray(d.sigma_I), np.asarray(d.sigma1))
    with pytest.raises(ValueError, match="missing column sigma_I_MPa"):
        cd.load(_write(tmp_path, ["sigma1_MPa,sigma2_MPa,sigma3_MPa", "6,0,0"]))


@pytest.mark.parametrize("row,match", [
    ("x,1.0,0.5,8.0,5.64,3.3,0.18,0.06,a", r"row 2, column sigma1_MPa: 'x' is not a number"),
    ("nan,1.0,0.5,8.0,5.64,3.3,0.18,0.06,a", r"row 2, column sigma1_MPa: value nan is not a finite number"),
    ("6.0,inf,0.5,8.0,5.64,3.3,0.18,0.06,a", r"row 2, column sigma2_MPa: value inf is not a finite number"),
    ("6.0,7.0,0.5,8.0,5.64,3.3,0.18,0.06,a", r"row 2, column sigma2_MPa: value 7 exceeds sigma1_MPa"),
    ("6.0,1.0,1.5,8.0,5.64,3.3,0.18,0.06,a", r"row 2, column sigma3_MPa: value 1.5 exceeds sigma2_MPa"),
    ("6.0,1.0,-0.5,8.0,5.64,3.3,0.18,0.06,a", r"row 2, column sigma3_MPa: value -0.5 is negative"),
    ("6.0,1.0,0.5,0,5.64,3.3,0.18,0.06,a", r"row 2, column sigma_I_MPa: value 0 must be > 0"),
    ("6.0,1.0,0.5,8.0,-1,3.3,0.18,0.06,a", r"row 2, column sigma_c_MPa: value -1 must be > 0"),
    ("6.0,1.0,0.5,8.0,5.64,3.3,-0.1,0.06,a", r"row 2, column F22: value -0.1 must be >= 0"),
    ("6.0,1.0,0.5,8.0,5.64,3.3,0.18", r"row 2: has 7 fields, the header has 9"),
])
def test_validation_names_file_row_and_column(tmp_path, row, match):
    path = _write(tmp_path, [HEADER, GOOD[0], row])
    with pytest.raises(ValueError, match=match) as e:
        cd.load(path)
    assert str(e.value).startswith(path + ": ")


def test_blank_lines_do_not_shift_row_numbers(tmp_path):
    path = _write(tmp_path, [HEADER, GOOD[0], "", "6.0,7.0,0.5,8.0,5.64,3.3,0.18,0.06,a"])
    with pytest.raises(ValueError, match="row 3, column sigma2_MPa"):
        cd.load(path)


def test_file_level_errors(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        cd.load(tmp_path / "missing.csv")
    with pytest.raises(ValueError, match="unknown extension '.txt'"):
        cd.load(_write(tmp_path, [HEADER], "a.txt"))
    (tmp_path / "e.csv").write_text("")
    with pytest.raises(ValueError, match="empty file"):
        cd.load(tmp_path / "e.csv")
    with pytest.raises(ValueError, match="no data rows"):
        cd.load(_write(tmp_path, [HEADER], "h.csv"))
    with pytest.raises(ValueError, match="missing column F33"):
        cd.load(_write(tmp_path, [HEADER.replace(",F33", ""), "6,1,0.5,8,5.64,3.3,0.18,a"], "m.csv"))
    (tmp_path / "bad.h5").write_bytes(b"not hdf5")
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        cd.load(tmp_path / "bad.h5")


def test_hdf5_validation_names_row_and_column(tmp_path):
    import h5py

    path = str(tmp_path / "v.h5")
    d = _sample()
    cd.save(d, path)
    with h5py.File(path, "r+") as fh:
        fh["sigma_I_MPa"][1] = -2.0
    with pytest.raises(ValueError, match=r"v.h5: row 2, column sigma_I_MPa: value -2 must be > 0"):
        cd.load(path)
    with h5py.File(path, "r+") as fh:
        del fh["F11"]
    with pytest.raises(ValueError, match="missing dataset F11"):
        cd.load(path)


def test_make_validates_in_memory_arrays():
    with pytest.raises(ValueError, match=r"<memory>: row 1, column sigma2_MPa"):
        cd.make([1e6], [2e6], [0.0])


def test_campaign_rows_not_done_or_without_their_peak_are_left_out(tmp_path):
    """A campaign table's rows whose status is not done, or whose test ended before its
    peak (peak_reached false: sigma_1 is not a strength), are left out and listed."""
    from criteria import data as cdata
    head = "sigma1_MPa,sigma2_MPa,sigma3_MPa,sigma_I_MPa,sigma_c_MPa,F11,F22,F33,system,status,peak_reached\n"
    rows = ["6.0,1.0,1.0,6.0,5.0,0,0,0,,done,true", "0.27,0.27,0.0,6.2,5.0,3.3,0.18,0.06,030/15,done,false",
            "4.0,1.0,1.0,6.0,5.0,1,1,1,030/45,done,true", ",,1.0,,5.0,,,,030/45,failed,"]
    path = tmp_path / "t.csv"
    path.write_text(head + "\n".join(rows) + "\n")
    d = cdata.load(path)
    assert d.n == 2 and d.left_out == (2, 4)
    assert list(d.system) == ["", "030/45"]
