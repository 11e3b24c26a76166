"""criteria.database: the criteria fitted to a campaign table, leave-one-joint-system-out
cross-validation, the figures, the demo's choice of table, and bad input (docs/database.md,
"Fits and cross-validation").

Synthetic tables of 4 of the paper's joint systems, 24 jointed rows each (every table the
same shape, so the compiled fits are shared), strengths from Eq. 13 with the paper's
coefficients and sigma_I from Modified Lade, plus 2 intact rows that the fits must ignore.
"""
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from criteria import cli, data as cdata, database, demo, fit, intact, plots, rockmass, synthetic

SC = synthetic.PAPER_SIGMA_C
SYSTEMS = ("030/15", "030/45", "030/15+075/45", "030/45+075/45")
TRUE13 = np.array(synthetic.PAPER_EQ13)
F = synthetic.paper_tensors(SYSTEMS)


def _lade(s2, s3):
    return np.asarray(intact.modified_lade(s2, s3, synthetic.PAPER_COHESION, synthetic.PAPER_PHI))


def _table(s3_fractions, s2_steps, noise=0.0, seed=0, intact_rows=True):
    """Every system at sigma_3 = f sigma_c and sigma_2 = sigma_3 + k sigma_c; sigma_J from Eq. 13
    (paper's coefficients) times (1 + noise N(0, 1)); two intact rows first (F = 0, sigma_J = sigma_I)."""
    idx, s3, s2 = (np.array(v) for v in zip(*[(i, a * SC, (a + b) * SC) for i in range(len(SYSTEMS))
                                             for a in s3_fractions for b in s2_steps]))
    sI = _lade(s2, s3)
    s1 = np.asarray(rockmass.eq13(F[idx, 1], F[idx, 2], s2, s3, SC, *TRUE13, sigma_I=sI).sigma_J)
    s1 = s1 * (1.0 + noise * np.random.default_rng(seed).standard_normal(s1.shape))
    zero = np.zeros(2)
    i2, i3 = np.array([0.0, 0.2 * SC]), np.array([0.0, 0.2 * SC])
    iI = _lade(i2, i3)
    cat = (lambda a, b: np.concatenate([a, b])) if intact_rows else (lambda a, b: b)
    return cdata.make(cat(iI, s1), cat(i2, s2), cat(i3, s3), cat(iI, sI), SC, cat(zero, F[idx, 0]),
                      cat(zero, F[idx, 1]), cat(zero, F[idx, 2]),
                      system=([""] * 2 if intact_rows else []) + [SYSTEMS[i] for i in idx], source="synthetic")


# A: three sigma_3 levels, two sigma_2 per level; B: one sigma_3 level, six sigma_2 values.
A_PLAN = ((0.0, 0.2, 0.4), (0.0, 0.1))
B_PLAN = ((0.2,), (0.0, 0.05, 0.1, 0.15, 0.2, 0.25))


@pytest.fixture(scope="module")
def table_a():
    return _table(*A_PLAN)


@pytest.fixture(scope="module")
def fits_a(table_a):
    return database.fit_all(table_a, ["eq13", "eq10"])


def _write_csv(d, path, status=None):
    """A campaign-like CSV: the criteria columns, system, status (default all done)."""
    cdata.save(d, path)
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    rows[0].append("status")
    for i, r in enumerate(rows[1:]):
        r.append("done" if status is None else status[i])
    with open(path, "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return str(path)


def test_fit_all_recovers_the_truth_and_ignores_intact_rows(table_a, fits_a):
    jointed = table_a.take(np.arange(2, table_a.n))
    f13 = fits_a["eq13"]
    assert f13.n == jointed.n == 24 and f13.determined and f13.confirmed
    np.testing.assert_allclose(f13.gd.theta, TRUE13, rtol=1e-6)
    # R^2 and RMSE by hand from the fitted coefficients (docs/model.md §13, n = 24, m = 3).
    obs = np.asarray(jointed.sigma1)
    pred = np.asarray(rockmass.eq13(jointed.F22, jointed.F33, jointed.sigma2, jointed.sigma3, SC, *f13.gd.theta,
                                    sigma_I=jointed.sigma_I).sigma_J)
    sse, sst = np.sum((pred - obs) ** 2), np.sum((obs - obs.mean()) ** 2)
    assert f13.gd.r2 == pytest.approx(1 - (sse / 20) / (sst / 23), abs=1e-12)
    assert f13.gd.rmse_MPa == pytest.approx(math.sqrt(sse / 24) / 1e6, abs=1e-12)
    # Eq. 13 is Eq. 10 with equal branches: Eq. 10 recovers both branches.
    f10 = fits_a["eq10"]
    assert f10.determined, f10.reason
    np.testing.assert_allclose(f10.gd.theta, np.concatenate([TRUE13, TRUE13]), rtol=1e-4)
    j = f13.to_json()
    assert j["paper"] == {"params": {"lambda": 0.675, "p": 3.16, "q": 0.6}, "r2": 0.94, "n": 284}
    assert j["params"]["lambda"] == pytest.approx(0.675, rel=1e-6) and j["confirmed"] is True
    assert "paper: lambda = 0.675, p = 3.16, q = 0.6, R^2 = 0.94" in f13.line()


def test_undetermined_sigma3_branch_is_flagged_without_coefficients():
    # One sigma_3 level: Eq. 10's f3 is seen at one stress, so lambda3, p3, q3 collapse to one number.
    b = _table(*B_PLAN)
    fits = database.fit_all(b, ["eq13", "eq10"])
    assert fits["eq13"].determined  # the shared f of Eq. 13 is seen at six sigma_2 values
    np.testing.assert_allclose(fits["eq13"].gd.theta, TRUE13, rtol=1e-5)
    f10 = fits["eq10"]
    assert not f10.determined and f10.condition > fit.FLAT_CONDITION
    assert "not determined" in f10.reason and "3" in f10.reason  # names sigma_3-branch coefficients
    j = f10.to_json()
    assert j["params"] is None and j["stderr"] is None and j["determined"] is False
    assert f10.line().startswith("eq10") and "not determined" in f10.line() and "lambda2 =" not in f10.line()
    assert f10.limiting_form is None and j["limiting_form"] is None  # a flat direction: no form to name
    # Too few tests for the coefficients: said, not fitted.
    few = database.fit_all(b.take(np.arange(2, 8)), ["eq10"])["eq10"]
    assert few.gd is None and "too few" in few.reason


def test_a_fit_at_the_criterions_limiting_form_is_not_determined(tmp_path, capsys):
    # One system with S_r = 0.9 at every stress: the least squares ask for Eq. 13 with p -> 0 or
    # q -> inf (S_r = exp(-lambda (F22 + F33)), the other without effect) and Eq. 14 with b -> 0.
    b = _table(*B_PLAN, intact_rows=False)
    one = b.take(np.array([s == SYSTEMS[0] for s in b.system]))
    flat = cdata.make(0.9 * np.asarray(one.sigma_I), one.sigma2, one.sigma3, one.sigma_I, SC, one.F11, one.F22,
                      one.F33, system=one.system, source="flat")
    fits = database.fit_all(flat, ["eq13", "eq14"])
    for name, coefs in (("eq13", ("p = ", "q without effect")), ("eq14", ("b = ", "b without effect"))):
        f = fits[name]
        assert not f.determined and f.condition == math.inf and f.to_json()["params"] is None
        assert "limiting form" in f.reason and any(c in f.reason for c in coefs), f.reason
        assert f.gd.r2 > 1 - 1e-9  # the limiting form fits S_r = 0.9 exactly: a fit, not a failure
        # ... and its coefficients are said as that form's, in the line and the JSON.
        assert f.limiting_form == f.gd.params and f.to_json()["limiting_form"] == f.gd.params
        assert "the limiting form found: " + ", ".join(f"{k} = {v:.4g}" for k, v in f.gd.params.items()) in f.line()
    # The same rows with Eq. 13's own stress dependence are determined (the bound test is not always on).
    assert database.fit_all(one, ["eq13"])["eq13"].determined
    # `criteria fit TABLE --criterion eq14` (one criterion) follows the same rules: a campaign
    # table's intact rows left out, the limiting form said; Eq. 13's own data are determined.
    with_intact = _table(*B_PLAN)
    keep = np.array([s in ("", SYSTEMS[0]) for s in with_intact.system])
    rows = with_intact.take(keep)
    is_j = np.array([s != "" for s in rows.system])
    s1 = np.where(is_j, 0.9 * np.asarray(rows.sigma_I), np.asarray(rows.sigma1))
    flat_t = cdata.make(s1, rows.sigma2, rows.sigma3, rows.sigma_I, SC, rows.F11, rows.F22, rows.F33,
                        system=rows.system, source="flat")
    for d, name, want in ((flat_t, "flat.csv", False), (rows, "eq13.csv", True)):
        path = _write_csv(d, tmp_path / name)
        assert cli.main(["fit", path, "--criterion", "eq14", "--method", "gd", "--json"]) == 0
        got = json.loads(capsys.readouterr().out)
        assert got["n"] == int(is_j.sum()) and got["intact_rows_left_out"] == 2 and got["determined"] is want, got
        assert (got["reason"] is None) == want and (want or "limiting form" in got["reason"])


def test_crossval_noise_free_recovers_the_truth_in_every_fold(table_a):
    cv = database.crossval(table_a, "eq13")
    assert [f.system for f in cv.folds] == list(SYSTEMS)
    for f in cv.folds:
        assert f.n_train == 18 and f.n_test == 6 and f.determined
        np.testing.assert_allclose(f.theta, TRUE13, rtol=1e-6)
        assert f.rmse_MPa < 1e-6 and f.r2 > 1 - 1e-9
    assert cv.rmse_MPa < 1e-6 and cv.r2 > 1 - 1e-9


def test_crossval_fold_equals_a_direct_fit_on_the_other_systems():
    noisy = _table(*A_PLAN, noise=0.03, seed=5)
    cv = database.crossval(noisy, "eq13")
    c = rockmass.CRITERIA["eq13"]
    jointed = noisy.take(np.arange(2, noisy.n))
    label = np.array(jointed.system)
    obs_all, pred_all = [], []
    for f in cv.folds:
        train, test = jointed.take(label != f.system), jointed.take(label == f.system)
        direct = fit.fit_gd(c, train)  # brute force: the 3-system subset itself
        np.testing.assert_allclose(f.theta, direct.theta, rtol=1e-7)
        assert f.train_r2 == pytest.approx(direct.r2, abs=1e-9)
        pred = np.asarray(c.predict(direct.theta, test))
        obs = np.asarray(test.sigma1)
        assert f.rmse_MPa == pytest.approx(math.sqrt(np.mean((pred - obs) ** 2)) / 1e6, rel=1e-6)
        assert f.r2 == pytest.approx(1 - np.sum((pred - obs) ** 2) / np.sum((obs - obs.mean()) ** 2), abs=1e-6)
        obs_all.append(obs)
        pred_all.append(pred)
    o, p = np.concatenate(obs_all), np.concatenate(pred_all)
    assert cv.rmse_MPa == pytest.approx(math.sqrt(np.mean((p - o) ** 2)) / 1e6, rel=1e-6)
    assert cv.r2 < 1.0 and cv.rmse_MPa > 0.01  # the noise shows


def test_cli_crossval_and_fit_all_match_the_api(table_a, fits_a, tmp_path, capsys, monkeypatch):
    # A failed intact row (left out): the jointed rows keep the shape the fits were compiled for.
    path = _write_csv(table_a, tmp_path / "db.csv", status=["failed"] + ["done"] * (table_a.n - 1))
    assert cli.main(["crossval", path, "--criterion", "eq13", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["left_out_rows"] == [1] and len(out["folds"]) == 4
    direct = database.crossval(cdata.load(path), "eq13")
    assert out["rmse_MPa"] == pytest.approx(direct.rmse_MPa, rel=1e-9)
    assert cli.main(["crossval", path, "--criterion", "eq13"]) == 0
    text = capsys.readouterr().out
    assert "held out 030/45+075/45" in text and "RMSE" in text
    # fit --criterion all: every criterion of CRITERIA_ORDER (here the two compiled above, to stay fast).
    monkeypatch.setattr(database, "CRITERIA_ORDER", ("eq13", "eq10"))
    assert cli.main(["fit", path, "--criterion", "all", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out["fits"]) == ["eq13", "eq10"] and out["n_jointed"] == 24 and out["left_out_rows"] == [1]
    for name, f in out["fits"].items():
        assert f["params"] == pytest.approx(fits_a[name].gd.params, rel=1e-9) and f["confirmed"] is True
    assert cli.main(["fit", path, "--criterion", "all"]) == 0
    text = capsys.readouterr().out
    assert "24 jointed tests" in text and "paper: lambda = 0.675" in text


def test_figures_written_from_a_table(table_a, fits_a, tmp_path):
    cv = database.crossval(table_a, "eq13")
    paths = plots.database_figures(table_a, tmp_path / "fig", fits=fits_a, cvs=[cv])
    assert set(paths) == {"predicted_vs_simulated", "r2_grid_eq13", "strength_vs_sigma2_jointed",
                          "strength_ratio_vs_sigma2", "strength_ratio_vs_fracture_tensor", "crossval_rmse",
                          "intact_strength_vs_sigma2"}
    for p in paths.values():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", p
    assert sorted(x.name for x in (tmp_path / "fig").iterdir()) == sorted(p.name for p in paths.values())


def test_table_info_and_the_demo_on_the_committed_table(table_a, tmp_path, monkeypatch):
    folder = tmp_path / "camp"
    folder.mkdir()
    (folder / "results").mkdir()
    # The two intact rows failed and blocked: the jointed rows keep the shape the fits were compiled for.
    path = _write_csv(table_a, folder / "database.csv", status=["failed", "blocked"] + ["done"] * (table_a.n - 2))
    (folder / "manifest.json").write_text(json.dumps({"params": "calibrated-1000", "code_version": "9.9",
                                                      "plan": "p.toml", "tests": {}}))
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    rows[0].append("result_file")
    for i, r in enumerate(rows[1:]):
        r.append(f"results/k{i}.json")
        (folder / "results" / f"k{i}.json").write_text(json.dumps({"settings": {"particles": 300, "seed": 0}}))
    with open(path, "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    info = database.table_info(path)
    assert (info.rows, info.done, info.done_intact, info.done_jointed) == (26, 24, 0, 24)
    assert info.status == {"done": 24, "failed": 1, "blocked": 1} and info.particles == (300,)
    line = info.line()
    assert "24 rows done of 26" in line and "calibrated-1000" in line and "code version 9.9" in line
    assert demo.committed_table(path) == path
    assert demo.committed_table(tmp_path / "absent.csv") is None
    only_intact = _write_csv(table_a, tmp_path / "intact.csv", status=["done"] * 2 + ["failed"] * (table_a.n - 2))
    assert demo.committed_table(only_intact) is None  # nothing to fit: the demo falls back to synthetic
    # Done jointed rows whose tests ended before their peak are no strengths: nothing to fit either
    # (the database's state when its first jointed test hit the strain limit).
    no_peak = tmp_path / "no_peak.csv"
    with open(_write_csv(table_a, tmp_path / "np.csv"), newline="") as fh:
        rows = list(csv.reader(fh))
    rows[0].append("peak_reached")
    for r in rows[1:]:
        r.append("true" if r[rows[0].index("system")] == "" else "false")
    with open(no_peak, "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    info_np = database.table_info(no_peak)
    assert (info_np.done_jointed, info_np.done_intact, info_np.systems) == (0, 2, ())
    assert demo.committed_table(no_peak) is None
    # The demo fits the committed table (here: this one) and says which, with its provenance.
    monkeypatch.setattr(database, "COMMITTED_TABLE", folder / "database.csv")
    lines = []
    s = demo.main(str(tmp_path / "demo"), log=lines.append)
    assert lines[0].startswith("criteria demo -- SIMULATED DATABASE " + path) and "24 rows done of 26" in lines[0]
    assert s["table"]["code_version"] == "9.9" and list(s["table"]["particles"]) == [300]
    np.testing.assert_allclose(list(s["fits"]["eq13"]["params"].values()), TRUE13, rtol=1e-6)
    assert s["fits"]["eq14"]["paper"]["params"] == {"a": 0.404, "b": 0.972}
    assert len(s["crossval"]["folds"]) == 4
    assert json.loads((tmp_path / "demo" / "summary.json").read_text())["table"]["path"] == path
    assert (tmp_path / "demo" / "predicted_vs_simulated.png").stat().st_size > 0 and s["partial"] is False
    # A campaign still running: no database.csv, its table so far beside it is what the demo fits, and says so.
    from jaxdem.campaign.table import TABLE_SO_FAR
    Path(path).rename(folder / TABLE_SO_FAR)
    assert demo.committed_table() == str(folder / TABLE_SO_FAR)
    lines = []
    s = demo.main(str(tmp_path / "demo_partial"), log=lines.append)
    assert lines[0].startswith("criteria demo -- SIMULATED DATABASE, PARTIAL") and s["partial"] is True
    np.testing.assert_allclose(list(s["fits"]["eq13"]["params"].values()), TRUE13, rtol=1e-6)
    (folder / TABLE_SO_FAR).unlink()
    assert demo.committed_table() is None  # neither: the demo is the synthetic one


def test_bad_input_one_line_exit_2(table_a, tmp_path, capsys):
    path = _write_csv(table_a, tmp_path / "db.csv")
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    one = rows[:3] + [r for r in rows[3:] if r[8] != "030/15"] + [next(r for r in rows[3:] if r[8] == "030/15")]
    one_path = tmp_path / "one.csv"
    with open(one_path, "w", newline="") as fh:
        csv.writer(fh).writerows(one)
    cases = [(["crossval", str(one_path)], f"{one_path}: system 030/15 has 1 row"),
             (["fit", path, "--criterion", "all", "--method", "grid"], "--method grid does not apply"),
             (["crossval", path, "--criterion", "eq99"], "invalid choice: 'eq99'")]
    for argv, msg in cases:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and msg in err, (argv, err)
    missing = tmp_path / "missing.csv"
    missing.write_text("\n".join(",".join(c for j, c in enumerate(r) if j != 3) for r in rows) + "\n")
    r = subprocess.run([sys.executable, "-m", "criteria", "crossval", str(missing)], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert f"{missing}: missing column sigma_I_MPa" in r.stderr


def test_a_near_flat_direction_is_not_determined():
    # The resolution study's 2,000-particle table (9 jointed tests at one sigma_3): Eq. 13 runs off
    # to lambda, p -> inf (lambda = 127 +- 2.4e7, p = 504 +- 9.6e7: only lambda / p counts), short of
    # the 1e10 condition number; Eq. 14 on the same rows is determined.
    table = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "resolution" / "ks29_N2000" / "database.csv"
    fits = database.fit_all(cdata.load(table), ["eq13", "eq14"])
    f13 = fits["eq13"]
    assert not f13.determined and f13.condition < fit.FLAT_CONDITION
    assert "lambda, p not determined" in f13.reason and "standard error above 100" in f13.reason
    assert fits["eq14"].determined, fits["eq14"].reason


def _biaxial_table(s3_fractions=(0.0, 0.2)):
    """Intact tests along each sigma_3 (sigma_2 = sigma_3 + k 0.2 sigma_c below the biaxial
    strength, and the biaxial test), Modified Lade's strengths; per system and sigma_3 two
    polyaxial rows and a biaxial row whose strength s solves s = Eq. 13 (sigma_2 = s,
    sigma_I = the line through the intact tests at s), by bisection on np.interp (the
    independent reference); 24 jointed rows, as the other tables."""
    i1, i2, i3, lines = [], [], [], {}
    for a in s3_fractions:
        s3 = a * SC
        b = float(intact.modified_lade(0.0, s3, synthetic.PAPER_COHESION, synthetic.PAPER_PHI, biaxial=True))
        s2 = [s3 + k * 0.2 * SC for k in range(10) if s3 + k * 0.2 * SC < b] + [b]
        s1 = [float(_lade(x, s3)) for x in s2[:-1]] + [b]
        i1 += s1
        i2 += s2
        i3 += [s3] * len(s2)
        lines[s3] = (np.array(s2), np.array(s1))
    j1, j2, j3, jI, idx = [], [], [], [], []
    for i in range(len(SYSTEMS)):
        for a in s3_fractions:
            s3 = a * SC
            for s2 in (s3, s3 + 0.1 * SC):
                sI = float(_lade(s2, s3))
                j1.append(float(rockmass.eq13(F[i, 1], F[i, 2], s2, s3, SC, *TRUE13, sigma_I=sI).sigma_J))
                j2.append(s2), j3.append(s3), jI.append(sI), idx.append(i)
            xs, ys = lines[s3]

            def h(s):
                return float(rockmass.eq13(F[i, 1], F[i, 2], s, s3, SC, *TRUE13, sigma_I=np.interp(s, xs, ys)).sigma_J) - s
            lo, hi = s3, xs[-1]
            assert h(lo) > 0 > h(hi)
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if h(mid) > 0 else (lo, mid)
            s = 0.5 * (lo + hi)
            j1.append(s), j2.append(s), j3.append(s3), jI.append(float(np.interp(s, xs, ys))), idx.append(i)
    idx = np.array(idx)
    ni = len(i1)
    zero = np.zeros(ni)
    return cdata.make(np.r_[i1, j1], np.r_[i2, j2], np.r_[i3, j3], np.r_[i1, jI], SC, np.r_[zero, F[idx, 0]],
                      np.r_[zero, F[idx, 1]], np.r_[zero, F[idx, 2]],
                      system=[""] * ni + [SYSTEMS[i] for i in idx], source="synthetic biaxial")


def _bisect_biaxial(i, s3, sigma_I):
    """The biaxial strength s of system i at s3: s = Eq. 13 (sigma_2 = s, sigma_I(s)), by bisection."""
    def h(s):
        return float(rockmass.eq13(F[i, 1], F[i, 2], s, s3, SC, *TRUE13, sigma_I=sigma_I(s)).sigma_J) - s
    lo, hi = s3, s3 + 3 * SC
    assert h(lo) > 0 > h(hi)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if h(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def test_a_biaxial_solve_where_no_intact_pair_brackets_goes_through_modified_lade(monkeypatch):
    """Where no two intact tests bracket the strength being solved for (a sigma_3 without intact
    tests; an intact test missing from a line), sigma_I comes from Modified Lade fitted to the
    intact rows (the table's rule), and the solve finds that piecewise sigma_I's root: against
    bisection on the exact Lade strengths inside the gap and np.interp on the line outside it.
    With too few intact tests for Lade the row has no sigma_I: NaN, and crossval falls back to
    the row's measured sigma_2 for it. (The rule's Lade is the exact one here: fitting it to
    these noise-free rows recovers it to 1e-15, tests/test_campaign.py fits it; that fit's
    compilation is not this test's point.)"""
    from jaxdem.campaign import table as ctable

    def exact_lade(rows):  # the table's _lade (MPa), without its fit
        if len(rows) < ctable.lade_min_tests():
            return None
        return lambda s2, s3: float(_lade(s2 * 1e6, s3 * 1e6)) / 1e6
    monkeypatch.setattr(ctable, "_lade", exact_lade)
    d = _biaxial_table()
    c = rockmass.CRITERIA["eq13"]
    bi = np.asarray(database.jointed(d).sigma1) == np.asarray(database.jointed(d).sigma2)
    rows = database.jointed(d).take(bi)
    idx = [SYSTEMS.index(s) for s in rows.system]
    # 1. A sigma_3 (0.4 sigma_c) with no intact test at all: Lade throughout.
    s3 = 0.4 * SC
    at04 = rows.replace(sigma3=np.full(rows.n, s3))
    got = database.solve_biaxial(c, TRUE13, at04, database.intact_strength_of(d))
    want = [_bisect_biaxial(i, s3, lambda s: float(_lade(s, s3))) for i in idx]
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # 2. The intact test at (sigma_2, sigma_3) = (1.0, 0.2) sigma_c removed: a 0.4 sigma_c gap in that
    # line, wider than the plan's step, holds the root of system 030/15+075/45 (1.065 sigma_c).
    s3 = 0.2 * SC
    s2, s3s = np.asarray(d.sigma2), np.asarray(d.sigma3)
    is_intact = ~database.is_jointed(d)
    drop = is_intact & (s3s == s3) & np.isclose(s2, 1.0 * SC, rtol=1e-12)
    assert drop.sum() == 1
    gapped = d.take(~drop)
    line = np.array(sorted(zip(s2[is_intact & ~drop & (s3s == s3)], np.asarray(d.sigma1)[is_intact & ~drop & (s3s == s3)])))

    def sigma_I(s):
        return float(_lade(s, s3)) if 0.8 * SC < s < 1.2 * SC else float(np.interp(s, line[:, 0], line[:, 1]))
    mine = np.asarray(rows.sigma3) == s3
    got = database.solve_biaxial(c, TRUE13, rows, database.intact_strength_of(gapped))
    want = np.where(mine, [_bisect_biaxial(i, s3, sigma_I) if m else 0.0 for i, m in zip(idx, mine)], rows.sigma1)
    np.testing.assert_allclose(got, want, rtol=1e-9)  # the rows at sigma_3 = 0 keep their roots
    in_gap = (want > 0.8 * SC) & (want < 1.2 * SC) & mine
    assert in_gap.sum() == 1  # and that root moved off the line's: Lade is above the chord
    assert np.all(np.isclose(got, np.asarray(rows.sigma1), rtol=1e-9) == ~in_gap)
    # 3. Too few intact tests for Lade (lade_min_tests() - 1: sigma_2 = 0, 0.2, 0.4 sigma_c at sigma_3 = 0):
    # sigma_I is known on that one line only. The two rows whose roots lie on it (0.17 and 0.37 sigma_c)
    # are solved, though the first iterate (the UCS) lies past it; the others are NaN (no root there,
    # or no intact test at their sigma_3), and crossval predicts those at their measured sigma_2.
    from jaxdem.campaign.table import lade_min_tests

    few = np.flatnonzero(is_intact)[:lade_min_tests() - 1]
    sparse = d.take(np.r_[few, np.flatnonzero(~is_intact)])
    rule = database.intact_strength_of(sparse)
    assert rule(0.5 * SC, 0.0) is None and rule(0.3 * SC, 0.0) is not None
    got = database.solve_biaxial(c, TRUE13, rows, rule)
    on_line = (np.asarray(rows.sigma3) == 0) & (np.asarray(rows.sigma1) < 0.4 * SC)
    assert on_line.sum() == 2 and np.all(np.isnan(got[~on_line]))
    np.testing.assert_allclose(got[on_line], np.asarray(rows.sigma1)[on_line], rtol=1e-9)
    cv = database.crossval(sparse, "eq13")
    assert sum(f.n_biaxial for f in cv.folds) == 8 and sum(f.n_biaxial_solved for f in cv.folds) == 2
    np.testing.assert_allclose(np.concatenate([f.predicted_MPa for f in cv.folds]),
                               np.concatenate([f.observed_MPa for f in cv.folds]), rtol=1e-6)


def test_held_out_biaxial_rows_are_predicted_from_sigma3_and_F_alone():
    """The crossval's biaxial rows: their strength solved for (secant, with the table's own
    sigma_I rule over the intact rows) equals the bisection's on noise-free data, whatever
    the rows' measured sigma_1 and sigma_2 say; every fold predicts its held-out system
    exactly either way, and the report counts the rows solved."""
    d = _biaxial_table()
    jointed = database.jointed(d)
    assert jointed.n == 24
    bi = np.asarray(jointed.sigma1) == np.asarray(jointed.sigma2)
    assert bi.sum() == 8
    sigma_I_at = database.intact_strength_of(d)
    rows = jointed.take(bi)
    c = rockmass.CRITERIA["eq13"]
    garbage = rows.replace(sigma1=np.full(8, 1e9), sigma2=np.full(8, 1e9), sigma_I=np.full(8, 1.0))
    got = database.solve_biaxial(c, TRUE13, garbage, sigma_I_at)
    np.testing.assert_allclose(got, np.asarray(rows.sigma1), rtol=1e-9)
    # The measured-sigma_2 prediction differs off the truth: at other coefficients the two disagree.
    off = TRUE13 * np.array([1.1, 0.9, 1.0])
    solved = database.solve_biaxial(c, off, rows, sigma_I_at)
    at_measured = np.asarray(c.predict(off, rows))
    assert np.all(np.isfinite(solved)) and np.max(np.abs(solved - at_measured)) > 1e-3 * SC
    for mode, n_solved in (("solved", 8), ("measured", 0)):
        cv = database.crossval(d, "eq13", biaxial=mode)
        assert sum(f.n_biaxial for f in cv.folds) == 8 and sum(f.n_biaxial_solved for f in cv.folds) == n_solved
        for f in cv.folds:
            np.testing.assert_allclose(f.predicted_MPa, f.observed_MPa, rtol=1e-6)
        assert cv.to_json()["n_biaxial_solved"] == n_solved
    with pytest.raises(ValueError, match="biaxial = 'both'"):
        database.crossval(d, "eq13", biaxial="both")
