"""criteria.sliding: the sigma_1 of first slip on a cohesionless plane, against Jaeger's closed
form in 2D, a brute-force scan of tau / sigma_n along the path in 3D, and the symmetries."""
import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

from criteria import joints, sliding

MU = 0.5


def _ratio(n, s1, s2, s3):
    """tau / sigma_n on the plane of normal n under diag(s3, s2, s1), directly (broadcasts over s1, s2)."""
    s1, s2 = np.broadcast_arrays(np.asarray(s1, float), np.asarray(s2, float))
    t = np.stack([np.full_like(s1, s3), s2, s1], -1) * n
    sn = t @ n
    return np.sqrt(np.maximum(np.einsum("...i,...i", t, t) - sn * sn, 0.0)) / sn


@pytest.mark.parametrize("beta", [5.0, 20.0, 26.0, 27.0, 35.0, 45.0, 60.0, 75.0, 89.0, 90.0])
def test_jaeger_single_plane_of_weakness_in_2d(beta):
    """n in the x-z plane at beta from sigma_1: sigma_1 = sigma_3 + 2 mu sigma_3 / ((1 - mu cot beta) sin 2 beta)
    where tan beta > mu, never otherwise; sigma_2 (along y, in the plane) only starts the path
    (sigma_1 >= sigma_2: a plane that slides below sigma_2 slides as sigma_1 reaches it)."""
    b = np.deg2rad(beta)
    n = np.array([np.sin(b), 0.0, np.cos(b)]) if beta < 90 else np.array([1.0, 0.0, 0.0])
    s3 = np.array([0.5, 1.0, 3.0])
    s2 = np.array([2.0, 1.0, 9.0])
    got = sliding.slip_sigma1(n, s2, s3, MU)
    slides = np.tan(b) > MU and beta < 90.0
    jaeger = s3 + 2 * MU * s3 / ((1 - MU / np.tan(b)) * np.sin(2 * b)) if slides else np.full(3, np.inf)
    want = np.maximum(jaeger, s2)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    if beta == 90:  # cos(pi / 2) = 6e-17: a vertical plane's round-off slips at ~1e15 x the stresses
        assert np.all(sliding.slip_sigma1(np.array([np.sin(b), 0.0, np.cos(b)]), s2, s3, MU) > 1e12 * s2)
    # Uniaxial: it slides as soon as it is loaded, or never.
    assert sliding.slip_sigma1(n, 0.0, 0.0, MU) == (0.0 if slides else np.inf)


@settings(max_examples=60, deadline=None)
@given(a=st.floats(0, 360), d=st.floats(0, 90), s3=st.one_of(st.just(0.0), st.floats(1e-3, 5)),
       ds2=st.one_of(st.just(0.0), st.floats(1e-3, 5)), mu=st.floats(0.1, 1.0), biaxial=st.booleans())
def test_first_slip_against_a_scan_of_tau_over_sigma_n(a, d, s3, ds2, mu, biaxial):
    """Along either path, tau / sigma_n stays below mu before the returned sigma_1 and reaches
    it there (a scan of 20,000 steps of the load from the path's start). Left out: a plane at
    limiting equilibrium under the load alone (tau / sigma_n = mu to 1e-9: slip is undecided)."""
    n = np.asarray(joints.unit_normal(a, d))
    assume(abs(_ratio(n, 1.0, 1.0 if biaxial else 0.0, 0.0) - mu) > 1e-9)
    s2 = s3 + ds2
    got = float(sliding.slip_sigma1(n, s2, s3, mu, biaxial))
    start = s3 if biaxial else s2
    s = start + np.linspace(0.0, 100.0, 20001)[1:]
    r = _ratio(n, s, s if biaxial else s2, s3)
    slid = r >= mu
    if not slid.any():
        assert got == np.inf or got > s[-1]
        return
    first = s[np.argmax(slid)]
    step = s[1] - s[0]
    assert got <= first + 1e-9 and (got >= first - step - 1e-9 or got == start)
    if got > start:
        assert _ratio(n, got * (1 + 1e-9), got if biaxial else s2, s3) >= mu * (1 - 1e-6)
    elif start > 0:  # slides under the confinement alone
        assert _ratio(n, start, start, s3) >= mu * (1 - 1e-9)
    else:  # unloaded start: slides at the first load
        assert _ratio(n, 1.0, 1.0 if biaxial else 0.0, 0.0) > mu


def test_mirror_symmetries_and_the_system_takes_its_first_slip():
    """Mirroring a plane in the x-z or y-z plane changes no stress on it: dip directions a,
    180 - a, 180 + a, 360 - a slip at the same sigma_1; a system slips at its first set's."""
    s2, s3, bi = np.array([2.0, 3.0, 0.0]), np.array([0.0, 1.0, 1.0]), np.array([False, False, True])
    for a, d in ((30.0, 45.0), (75.0, 30.0), (10.0, 60.0)):
        ref = sliding.slip_sigma1(np.asarray(joints.unit_normal(a, d)), s2, s3, MU, bi)
        for m in (180.0 - a, 180.0 + a, 360.0 - a):
            np.testing.assert_allclose(sliding.slip_sigma1(np.asarray(joints.unit_normal(m, d)), s2, s3, MU, bi),
                                       ref, rtol=1e-12)
    one = [sliding.system_slip_sigma1(p, s2, s3, MU, bi) for p in ("030/45", "075/30")]
    np.testing.assert_array_equal(sliding.system_slip_sigma1("030/45+075/30", s2, s3, MU, bi), np.minimum(*one))
    # The database's free slides: at sigma_3 = 0, 075/30 (tau / sigma_n = 0.55 on the biaxial path) and
    # 030/30 (tan 30 = 0.58 uniaxially) slide at once; 030/15 never does in either.
    assert sliding.system_slip_sigma1("075/30", 0.0, 0.0, MU, True) == 0.0
    assert sliding.system_slip_sigma1("030/30", 0.0, 0.0, MU) == 0.0
    assert sliding.system_slip_sigma1("030/15", [0.0, 0.0], 0.0, MU, [False, True]).tolist() == [np.inf, np.inf]


def test_bad_input_names_the_value():
    n = np.array([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="mu = -0.1"):
        sliding.slip_sigma1(n, 1.0, 0.0, -0.1)
    with pytest.raises(ValueError, match="mu = 0"):
        sliding.slip_sigma1(n, 1.0, 0.0, 0)
    with pytest.raises(ValueError, match=r"sigma_3 = 2, sigma_2 = 1: .*sigma_3 <= sigma_2"):
        sliding.slip_sigma1(n, [3.0, 1.0], 2.0, MU)
    with pytest.raises(ValueError, match="sigma_3 = nan"):
        sliding.slip_sigma1(n, 1.0, np.nan, MU)
    with pytest.raises(ValueError, match=r"\|n\| = 2"):
        sliding.slip_sigma1(2 * n, 1.0, 0.0, MU)
    with pytest.raises(ValueError, match="'30-45'"):
        sliding.system_slip_sigma1("30-45", 1.0, 0.0, MU)


def test_the_database_check_puts_each_row_in_its_group(tmp_path, monkeypatch):
    """benchmarks/joint_slip.py on a hand-made table whose groups follow from tan(dip) and
    tau / sigma_n by hand: 030/45 and 030/15 uniaxially (tan 45 = 1 > 0.5: free slide; tan 15 =
    0.27: no slip), 075/45 biaxial at sigma_3 = 0 (tau / sigma_n = 0.94: free slide), 030/45
    at sigma_3 = 1, sigma_2 = 2 MPa, whose slip sigma_1 (the scan's) is below a sigma_I of
    10 MPa (slip first) and above one of 4 (no slip); the CLI's JSON counts them."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import joint_slip

    from criteria import data as cdata

    mpa = 1e6
    rows = [("030/45", 0.02, 0.0, 0.0, 5.76), ("030/15", 5.2, 0.0, 0.0, 5.76), ("075/45", 0.3, 0.3, 0.0, 6.0),
            ("030/45", 4.0, 2.0, 1.0, 10.0), ("030/45", 3.9, 2.0, 1.0, 4.0)]
    system, s1, s2, s3, sI = (list(c) for c in zip(*rows))
    d = cdata.make(np.array(s1) * mpa, np.array(s2) * mpa, np.array(s3) * mpa, np.array(sI) * mpa, 5.76 * mpa,
                   1.0, 1.0, 1.0, system=system, source="hand-made")
    slip, group = joint_slip.classify(d, MU)
    assert group.tolist() == [0, 2, 0, 1, 2]
    n = np.asarray(joints.unit_normal(30.0, 45.0))
    s = np.linspace(2.0, 12.0, 100001)
    first = s[np.argmax(_ratio(n, s, 2.0, 1.0) >= MU)]
    assert abs(slip[3] / mpa - first) < 1e-4 and 4.0 < first < 10.0
    path = tmp_path / "hand.csv"
    cdata.save(d, path)
    out = tmp_path / "slip.json"
    # --fit hands database.fit_all every row, then the rows without the free slides (fit_all's
    # own fits are tested in test_database_fits.py; a stand-in here spares the compilation).
    from criteria import database

    seen = []

    class Fit:
        def __init__(self, rows):
            self.rows = rows

        def to_json(self):
            return {"n": self.rows.n, "systems": list(self.rows.system)}

        def line(self):
            return f"{self.rows.n} rows"
    monkeypatch.setattr(database, "fit_all", lambda rows, names: seen.append(names) or {n: Fit(rows) for n in names})
    assert joint_slip.main([str(path), "--json", str(out), "--figure", str(tmp_path / "slip.png"),
                            "--fit", "eq13,eq14"]) == 0
    j = json.loads(out.read_text())
    assert j["mu"] == 0.5 and [j["groups"][g]["n"] for g in joint_slip.GROUPS] == [2, 1, 2]
    assert seen == [("eq13", "eq14")] * 2 and j["fits"]["all"]["eq14"]["n"] == 5
    assert j["fits"]["without free slides"]["eq13"]["systems"] == ["030/15", "030/45", "030/45"]
    assert (tmp_path / "slip.png").stat().st_size > 0


def test_the_tables_joint_friction_comes_from_its_parameter_file(tmp_path, monkeypatch):
    """TableInfo.joint_friction: the manifest's parameter file, found as recorded (absolute, or
    relative to the working folder) or from the repository's root (the committed database's
    relative path, read from another folder); None without a manifest."""
    import dataclasses
    import json
    from pathlib import Path

    from criteria import database
    from jaxdem import params as jparams

    table = tmp_path / "db" / "database.csv"
    table.parent.mkdir()
    table.write_text("sigma1_MPa,sigma2_MPa,sigma3_MPa\n1,0,0\n")
    assert database.table_info(table).joint_friction() is None
    toml = tmp_path / "mine.toml"
    toml.write_text(jparams.dump_toml(dataclasses.replace(jparams.MicroParams(), joint_friction=0.3)))
    (table.parent / "manifest.json").write_text(json.dumps({"params": str(toml)}))
    assert database.table_info(table).joint_friction() == 0.3
    monkeypatch.chdir(tmp_path)
    (table.parent / "manifest.json").write_text(json.dumps({"params": "mine.toml"}))
    assert database.table_info(table).joint_friction() == 0.3
    root = Path(__file__).resolve().parents[1]
    shipped = jparams.load_toml(root / "jaxdem" / "data" / "params" / "database-4000.toml").joint_friction
    (table.parent / "manifest.json").write_text(json.dumps({"params": "jaxdem/data/params/database-4000.toml"}))
    assert database.table_info(table).joint_friction() == shipped
