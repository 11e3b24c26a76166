"""The criteria CLI: outputs against the library, and every bad-input path (status 2, one line)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from criteria import cli, synthetic
from criteria import data as cd
from criteria.fracture_tensor import fracture_tensor, principal_components
from criteria.joints import parse_system

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    db = synthetic.jointed_database(systems=("030/15", "030/45+075/45"), seed=3)
    cd.save(db, str(d / "jointed.csv"))
    cd.save(db, str(d / "jointed.h5"))
    intact = synthetic.intact_database(seed=4)
    cd.save(intact, str(d / "intact.csv"))
    lines = (d / "jointed.csv").read_text().splitlines()
    bad = lines[:3] + [lines[3].replace(lines[3].split(",")[1], "99.0", 1)] + lines[4:]
    (d / "bad_row.csv").write_text("\n".join(bad) + "\n")
    (d / "few.csv").write_text("\n".join(lines[:3]) + "\n")
    (d / "data.txt").write_text("x\n")
    (d / "stresses_only.csv").write_text("sigma1_MPa,sigma2_MPa,sigma3_MPa\n6,0,0\n9,2,1\n12,4,2\n11,6,2\n")
    return d


def _run(argv, capsys):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_tensor_json_matches_the_library(capsys):
    code, out, _ = _run(["tensor", "--set", "030/15", "--set", "075/45", "--json"], capsys)
    assert code == 0
    obj = json.loads(out)
    F = np.asarray(fracture_tensor(parse_system("030/15+075/45", 0.042, 3), np.zeros(3), np.full(3, 0.16)))
    np.testing.assert_allclose(obj["F"], F, rtol=1e-12)
    assert [obj["F11"], obj["F22"], obj["F33"]] == pytest.approx([float(x) for x in principal_components(F)])


def test_tensor_options_and_text_output(capsys):
    code, out, _ = _run(["tensor", "--set", "000/00", "--count", "1", "--edge", "100", "--json"], capsys)
    assert code == 0 and json.loads(out)["F11"] == pytest.approx(2 / np.sqrt(np.pi))
    code, out, _ = _run(["tensor", "--set", "000/00", "--count", "1", "--radius", "20", "--json"], capsys)
    assert json.loads(out)["F11"] == pytest.approx(2 * np.pi * 0.02**3 / 0.16**3)
    code, out, _ = _run(["tensor", "--set", "030/15"], capsys)
    assert code == 0 and "F11 (sigma_1, z)" in out


def test_fit_json_both(files, capsys):
    # 10^5 grid points instead of the default 10^6: two refinements make the cell far finer than the
    # 1e-6 agreement in R^2 needs either way (test_criteria_fit::test_gradient_descent_and_grid_search_agree).
    code, out, _ = _run(["fit", str(files / "jointed.h5"), "--criterion", "eq14", "--method", "both", "--json",
                         "--grid-points", "100000"], capsys)
    assert code == 0
    obj = json.loads(out)
    for k in ("gd", "grid"):
        assert obj[k]["criterion"] == "eq14" and obj[k]["method"] == k and obj[k]["m"] == 2
        assert set(obj[k]["params"]) == {"a", "b"} and obj[k]["r2"] > 0.9 and obj[k]["rmse_MPa"] > 0
    assert obj["grid"]["grid_points"] == 316**2
    assert abs(obj["difference"]["r2"]) < 1e-6


def test_intact_fit_json(files, capsys):
    # Modified Lade, the criterion the synthetic intact tests come from (and the demo's fit of
    # the same configuration and table length: one compiled program for both).
    code, out, _ = _run(["intact-fit", str(files / "intact.csv"), "--criterion", "lade", "--json"], capsys)
    assert code == 0
    obj = json.loads(out)
    assert obj["criterion"] == "lade" and set(obj["params"]) == {"S0_MPa", "phi_deg"}
    assert obj["n"] == 39 and obj["m"] == 2 and 0.9 < obj["r2"] <= 1
    # The truth within three standard errors (2 % noise on sigma_1).
    truth = {"S0_MPa": synthetic.PAPER_COHESION / 1e6, "phi_deg": np.degrees(synthetic.PAPER_PHI)}
    for k, v in truth.items():
        assert abs(obj["params"][k] - v) < 3 * obj["stderr"][k], (k, obj["params"][k], v)


def test_intact_fit_of_a_campaign_table_uses_its_intact_rows_only(files, capsys, tmp_path):
    """A table of intact and jointed rows (a campaign's): the intact criterion is fitted to
    the intact rows alone (the jointed strengths are not the intact rock's), the same fit as
    on those rows by themselves, and the output says how many jointed rows it left out; a
    table of jointed rows only is refused, one line."""
    intact_lines = (files / "intact.csv").read_text().splitlines()
    jointed_lines = (files / "jointed.csv").read_text().splitlines()
    assert intact_lines[0] == jointed_lines[0]
    (tmp_path / "mixed.csv").write_text("\n".join(jointed_lines[:5] + intact_lines[1:] + jointed_lines[5:]) + "\n")
    args = ["--criterion", "mogi", "--json", "--starts", "2"]
    code, out, _ = _run(["intact-fit", str(tmp_path / "mixed.csv"), *args], capsys)
    mixed = json.loads(out)
    code2, out2, _ = _run(["intact-fit", str(files / "intact.csv"), *args], capsys)
    alone = json.loads(out2)
    assert code == code2 == 0 and mixed["n"] == alone["n"] == len(intact_lines) - 1
    assert mixed["jointed_rows_left_out"] == len(jointed_lines) - 1 and alone["jointed_rows_left_out"] == 0
    assert mixed["params"] == pytest.approx(alone["params"], rel=1e-9)
    code, out, err = _run(["intact-fit", str(files / "jointed.csv"), "--criterion", "mogi"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "no intact rows" in err


BAD = [
    ([], "required"),
    (["nonsense"], "invalid choice"),
    (["tensor"], "--set"),
    (["tensor", "--set", "30-15"], "--set: joint orientation '30-15'"),
    (["tensor", "--set", "030/95"], "dip 95 deg is outside 0-90"),
    (["tensor", "--set", "400/10"], "dip direction 400 deg is outside 0-360"),
    (["tensor", "--set", "030/15", "--spacing", "0"], "--spacing: '0' must be > 0"),
    (["tensor", "--set", "030/15", "--spacing", "abc"], "--spacing: 'abc' is not a number"),
    (["tensor", "--set", "030/15", "--count", "0"], "--count: '0' must be > 0"),
    (["tensor", "--set", "030/15", "--count", "2.5"], "--count: '2.5' is not a whole number"),
    (["tensor", "--set", "030/15", "--edge", "-160"], "--edge: '-160' must be > 0"),
    (["tensor", "--set", "030/15", "--radius", "nan"], "--radius: 'nan' must be > 0"),
    (["fit", "{d}/missing.csv", "--criterion", "eq13"], "missing.csv: no such file"),
    (["fit", "{d}/data.txt", "--criterion", "eq13"], "unknown extension '.txt'"),
    (["fit", "{d}/jointed.csv", "--criterion", "eq99"], "invalid choice: 'eq99'"),
    (["fit", "{d}/jointed.csv", "--criterion", "eq13", "--method", "sgd"], "invalid choice: 'sgd'"),
    (["fit", "{d}/jointed.csv", "--criterion", "eq13", "--starts", "0"], "--starts: '0' must be > 0"),
    (["fit", "{d}/jointed.csv", "--criterion", "eq13", "--grid-points", "1e5"], "--grid-points: '1e5' is not a whole number"),
    (["fit", "{d}/bad_row.csv", "--criterion", "eq13"], "bad_row.csv: row 3, column sigma2_MPa"),
    (["fit", "{d}/few.csv", "--criterion", "eq13"], "too few to fit 3 coefficients"),
    (["fit", "{d}/stresses_only.csv", "--criterion", "eq13"], "missing column sigma_I_MPa"),
    (["intact-fit", "{d}/intact.csv", "--criterion", "eq13"], "invalid choice: 'eq13'"),
    (["fit"], "required: DATA"),
    (["demo", "--noise", "2"], "--noise 2 must be in [0, 1)"),
]


@pytest.mark.parametrize("argv,message", BAD, ids=[" ".join(a) or "empty" for a, _ in BAD])
def test_bad_input_exits_2_with_one_line(files, capsys, argv, message):
    argv = [a.format(d=files) for a in argv]
    code, out, err = _run(argv, capsys)
    assert code == 2
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("criteria: error: ") and message in err, err
    assert "Traceback" not in err and out == ""


def test_bad_input_through_python_m(files):
    # One real process: ``python -m criteria`` exits 2 with one line, no traceback (the other bad
    # inputs are the same main() called in-process above).
    argv = ["fit", str(files / "bad_row.csv"), "--criterion", "eq13"]
    p = subprocess.run([sys.executable, "-m", "criteria", *argv], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("criteria: error: ") and "Traceback" not in p.stderr
    assert "bad_row.csv: row 3, column sigma2_MPa" in p.stderr
