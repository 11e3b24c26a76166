"""The synthetic test plan (docs/model.md §9) and biaxial strengths used by the demo and tests."""
import numpy as np

from criteria import synthetic
from criteria.intact import mohr_coulomb, mohr_coulomb_C0


def test_loading_plan_follows_spec_section_3():
    sc = 5.0
    s2, s3, biax = synthetic.loading_plan([0.0, 1.0], [2.1, 2.0], sc)
    # sigma_3 = 0: sigma_2 = 0, 1, 2 (< 2.1), then the biaxial test at 2.1; sigma_3 = 1: 1 (< 2.0), then 2.0.
    np.testing.assert_allclose(s2, [0.0, 1.0, 2.0, 2.1, 1.0, 2.0])
    np.testing.assert_allclose(s3, [0.0, 0.0, 0.0, 0.0, 1.0, 1.0])
    assert biax.tolist() == [False, False, False, True, False, True]


def test_biaxial_strength_of_mohr_coulomb_is_its_sigma_1():
    # Mohr-Coulomb has no sigma_2 effect, so the biaxial strength is C0 + q sigma_3 itself.
    c, phi = 2e6, np.radians(22.0)
    s3 = np.array([0.0, 1e6, 3e6])
    sb = synthetic.biaxial_strength(lambda a, b: mohr_coulomb(a, b, c, phi), s3, 1e9)
    np.testing.assert_allclose(sb, np.asarray(mohr_coulomb(0.0, s3, c, phi)), rtol=1e-12)
    assert abs(float(mohr_coulomb_C0(c, phi)) - sb[0]) < 1e-12 * sb[0]


def test_paper_database_shapes_and_truth():
    F = synthetic.paper_tensors()
    assert F.shape == (12, 3) and np.all(F > 0)
    db = synthetic.jointed_database(systems=synthetic.PAPER_SYSTEMS[:2], noise=0.0)
    assert set(db.system) == set(synthetic.PAPER_SYSTEMS[:2])
    s1, s2 = np.asarray(db.sigma1), np.asarray(db.sigma2)
    assert np.all(s1 >= s2) and np.any(s1 == s2)  # the biaxial tests
