"""criteria.sliding: the sigma_1 of first slip on a cohesionless plane, against Jaeger's closed
form in 2D, a brute-force scan of tau / sigma_n along the path in 3D, and the symmetries."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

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
@given(a=st.floats(0, 360), d=st.floats(0, 90), s3=st.floats(0, 5), ds2=st.floats(0, 5),
       mu=st.floats(0.1, 1.0), biaxial=st.booleans())
def test_first_slip_against_a_scan_of_tau_over_sigma_n(a, d, s3, ds2, mu, biaxial):
    """Along either path, tau / sigma_n stays below mu before the returned sigma_1 and reaches
    it there (a scan of 20,000 steps of the load from the path's start)."""
    n = np.asarray(joints.unit_normal(a, d))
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
    with pytest.raises(ValueError, match="sigma_3 <= sigma_2"):
        sliding.slip_sigma1(n, 1.0, 2.0, MU)
    with pytest.raises(ValueError, match="'30-45'"):
        sliding.system_slip_sigma1("30-45", 1.0, 0.0, MU)


def test_the_database_check_groups_every_jointed_strength(tmp_path):
    """benchmarks/joint_slip.py on the resolution study's table: every jointed strength in one
    group, each group's rows where their slip sigma_1 puts them, and the JSON says so."""
    import json
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "benchmarks"))
    import joint_slip

    from criteria import data as cdata, database

    table = root / "benchmarks" / "results" / "resolution" / "ks29_N2000" / "database.csv"
    out = tmp_path / "slip.json"
    assert joint_slip.main([str(table), "--json", str(out)]) == 0
    j = json.loads(out.read_text())
    d = database.jointed(cdata.load(table))
    assert j["rows"] == d.n == sum(g["n"] for g in j["groups"].values()) and j["mu"] == 0.5
    slip, group = joint_slip.classify(d, 0.5)
    s1, s2, s3, sI = (np.asarray(x) for x in (d.sigma1, d.sigma2, d.sigma3, d.sigma_I))
    start = np.where(s1 == s2, s3, s2)
    assert np.all((group == 0) == (slip <= start)) and np.all((group == 2) == (slip >= sI))
    for g, name in enumerate(joint_slip.GROUPS):
        assert j["groups"][name]["n"] == int((group == g).sum())
