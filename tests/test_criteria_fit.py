"""Fitting: goodness-of-fit formulas, standard errors, grid search, synthetic recovery, gd vs grid."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from criteria import data as cd
from criteria import fit, rockmass, synthetic
from criteria.criterion import Criterion, Param

TRUE13 = np.array(synthetic.PAPER_EQ13)   # lambda, p, q
TRUE14 = np.array([0.404, 0.972])         # a, b


@pytest.fixture(scope="module")
def db13():
    return synthetic.jointed_database(noise=0.02, seed=1)


@pytest.fixture(scope="module")
def db14():
    return synthetic.jointed_database(criterion="eq14", coefficients=tuple(TRUE14), noise=0.02, seed=2)


def test_adjusted_r2_and_rmse_by_hand():
    obs = np.array([3.0, 5.0, 4.0, 8.0, 7.0, 9.0])
    pred = np.array([3.5, 4.5, 4.2, 7.6, 7.3, 8.8])
    n, m = 6, 2
    se = sum((p - o) ** 2 for p, o in zip(pred, obs)) / (n - m - 1)
    mean = sum(obs) / n
    st = sum((o - mean) ** 2 for o in obs) / (n - 1)
    assert float(fit.adjusted_r2(obs, pred, m)) == pytest.approx(1 - se / st, rel=1e-14)
    assert float(fit.adjusted_r2(jnp.asarray(obs), jnp.asarray(pred), m)) == pytest.approx(1 - se / st, rel=1e-14)
    assert float(fit.rmse(obs, pred)) == pytest.approx(math.sqrt(sum((pred - obs) ** 2) / n), rel=1e-14)
    with pytest.raises(ValueError, match="more than m"):
        fit.adjusted_r2(obs[:3], pred[:3], 2)


def _linear_criterion():
    """sigma_1 = a + b sigma_3: ordinary least squares, with textbook standard errors."""
    return Criterion("linear", (Param("a", "Pa", -math.inf), Param("b", "", -math.inf)),
                     lambda t, d: t[0] + t[1] * d.sigma3,
                     lambda d: (jnp.array([0.0, 0.0]), jnp.array([2e7, 5.0])))


def test_standard_errors_equal_ordinary_least_squares():
    rng = np.random.default_rng(0)
    s3 = np.linspace(0, 4e6, 20)
    s1 = 5e6 + 2.5 * s3 + 0.2e6 * rng.standard_normal(20)
    d = cd.make(s1, s3, s3)
    X = np.column_stack([np.ones(20), s3])
    beta, *_ = np.linalg.lstsq(X, s1, rcond=None)
    s2 = np.sum((s1 - X @ beta) ** 2) / (20 - 2)
    se = np.sqrt(np.diag(s2 * np.linalg.inv(X.T @ X)))
    got, cond = fit.standard_errors(_linear_criterion(), beta, d)
    np.testing.assert_allclose(got, se, rtol=1e-10)
    assert 1 <= cond < 100
    # Gradient descent on the same linear problem lands on the least-squares solution.
    r = fit.fit_gd(_linear_criterion(), d, starts=2, steps=300)
    np.testing.assert_allclose(r.theta, beta, rtol=1e-7)


def test_flat_direction_gives_infinite_standard_errors():
    # Only unconfined tests (sigma_2 = sigma_3 = 0): s^q = 0, so p and q of Eq. 13 do not matter.
    F22 = np.linspace(0.1, 2.0, 12)
    sI = np.full(12, 5.9e6)
    s1 = np.asarray(rockmass.eq13(F22, 0.3, 0.0, 0.0, 5.64e6, *TRUE13, sigma_I=sI).sigma_J)
    d = cd.make(s1, 0.0, 0.0, sI, 5.64e6, 0.0, F22, 0.3)
    se, cond = fit.standard_errors(rockmass.CRITERIA["eq13"], TRUE13, d)
    assert not math.isfinite(cond) or cond > 1e10
    assert np.all(np.isinf(se))


def test_transforms_invert_and_respect_bounds():
    c = Criterion("t", (Param("a"), Param("b", "", 0.0, 2.0), Param("c", "", -math.inf, 1.0),
                        Param("d", "", -math.inf)), lambda t, d: t, lambda d: (None, None))
    theta = jnp.array([[3.0, 0.5, -4.0, -7.0], [1e-3, 1.99, 0.999, 2.0]])
    np.testing.assert_allclose(c.from_unbounded(c.to_unbounded(theta)), theta, rtol=1e-12)
    u = jnp.array([[-20.0, -20.0, 20.0, 3.0], [20.0, 20.0, -20.0, -3.0]])
    t = np.asarray(c.from_unbounded(u))
    assert np.all(t[:, 0] > 0) and np.all((t[:, 1] >= 0) & (t[:, 1] <= 2)) and np.all(t[:, 2] < 1)


def test_tables_of_nearby_sizes_share_one_compiled_fit_and_padding_changes_nothing(db13, monkeypatch):
    """Tables of 33 and 50 tests (both padded to 64 rows) run one compiled gradient descent;
    the padded rows weigh nothing: the loss it minimised is SSE / SST of its own rows, its
    coefficients those of the same fit unpadded (``ROW_BLOCK`` = 1), and its per-row outputs
    have its own n rows."""
    c = rockmass.CRITERIA["eq13"]
    run = fit._gd_runner(c, 300, 20, 0.05, 1e-9)
    before = run.jitted._cache_size()
    tables = {n: db13.take(np.arange(n)) for n in (33, 50)}
    fits = {n: fit.fit_gd(c, d, starts=2, steps=300, polish=20) for n, d in tables.items()}
    assert run.jitted._cache_size() - before == 1
    for n, d in tables.items():
        r = fits[n]
        pred = np.asarray(c.predict(jnp.asarray(r.theta), d))
        obs = np.asarray(d.sigma1)
        sst = float(np.sum((obs - obs.mean()) ** 2))
        conv = r.convergence
        assert conv.final_loss[conv.best_start] == pytest.approx(float(np.sum((pred - obs) ** 2)) / sst, rel=1e-9)
        assert r.sse == pytest.approx(float(np.sum((pred - obs) ** 2)), rel=1e-12)
        assert r.r2 == pytest.approx(float(fit.adjusted_r2(obs, pred, 3)), rel=1e-12)
        assert r.n == n and fit.padded_rows(n) == 64
        jac_pred, J = fit._jacobian_fn(c)(jnp.asarray(r.theta), d)
        assert J.shape == (n, 3)
        np.testing.assert_allclose(np.asarray(jac_pred), pred, rtol=1e-12)
        with monkeypatch.context() as m:
            m.setattr(fit, "ROW_BLOCK", 1)
            assert fit.padded_rows(n) == n
            unpadded = fit.fit_gd(c, d, starts=2, steps=300, polish=20)
        np.testing.assert_allclose(r.theta, unpadded.theta, rtol=1e-6)
    assert [fit.padded_rows(n) for n in (1, 32, 33, 64, 65)] == [32, 32, 64, 64, 96]


def test_grid_search_matches_brute_force_and_is_independent_of_chunking(db13):
    c = rockmass.CRITERIA["eq13"]
    axes = (np.linspace(0.5, 0.8, 7), np.linspace(2.0, 4.0, 5), np.linspace(0.4, 0.8, 6))
    sst = float(np.sum((np.asarray(db13.sigma1) - np.mean(np.asarray(db13.sigma1))) ** 2))
    brute = np.empty((7, 5, 6))
    for i, lam in enumerate(axes[0]):          # plain loops: the independent reference
        for j, p in enumerate(axes[1]):
            for k, q in enumerate(axes[2]):
                pred = np.asarray(c.predict(jnp.array([lam, p, q]), db13))
                brute[i, j, k] = np.sum((pred - np.asarray(db13.sigma1)) ** 2)
    n = db13.n
    r2 = 1 - (brute / (n - 4)) / (sst / (n - 1))
    for chunk in (7, 64, 1000):
        g = fit.fit_grid(c, db13, axes, chunk=chunk)
        np.testing.assert_allclose(g.grid_r2, r2, rtol=1e-10)
        best = np.unravel_index(np.argmin(brute), brute.shape)
        np.testing.assert_array_equal(g.theta, [a[i] for a, i in zip(axes, best)])


def _tolerance_check(r, truth, extra=0.0):
    # Tolerance: the fitted coefficients scatter about the truth with the standard errors from
    # the Jacobian (2 % noise on ~350 tests gives se ~ 0.01 for lambda, 0.07 for p, 0.013 for q),
    # so 4 se bounds the error unless a 1-in-15,000 event happened; the database clips strengths
    # below sigma_2 (a bias far smaller than one se). ``extra`` adds the grid's cell half-width.
    err = np.abs(r.theta - truth)
    assert np.all(np.isfinite(r.stderr))
    assert np.all(err <= 4 * r.stderr + extra), (r.params, r.stderr_params)
    # And the se themselves are small, so the check has teeth: under 3 % of each coefficient.
    assert np.all(r.stderr < 0.03 * truth)


def test_synthetic_recovery_eq13_by_gd_and_grid(db13):
    c = rockmass.CRITERIA["eq13"]
    gd = fit.fit_gd(c, db13)
    _tolerance_check(gd, TRUE13)
    assert gd.r2 > 0.99 and gd.convergence.summary()["converged"]
    # A global grid of 10^5 combinations (46^3; the paper's is 100^3 = 10^6, the same check at a
    # tenth of the cost); the tolerance adds half a grid cell, taken from the grid's own axes.
    grid = fit.fit_grid(c, db13, points=100_000)
    cell = np.array([a[1] - a[0] for a in grid.grid_axes])
    _tolerance_check(grid, TRUE13, extra=0.5 * cell)


def test_synthetic_recovery_eq14_by_gd_and_grid(db14):
    c = rockmass.CRITERIA["eq14"]
    gd = fit.fit_gd(c, db14)
    _tolerance_check(gd, TRUE14)
    grid = fit.fit_grid(c, db14, points=100_000)  # 316^2; tolerance from its cells as above
    cell = np.array([a[1] - a[0] for a in grid.grid_axes])
    _tolerance_check(grid, TRUE14, extra=0.5 * cell)


@pytest.mark.parametrize("name", ["eq13", "eq14"])
def test_gradient_descent_and_grid_search_agree(db13, name):
    c = rockmass.CRITERIA[name]
    gd = fit.fit_gd(c, db13)
    grid = fit.fit_grid(c, db13, points=200_000, refine=2)
    # After two refinements the grid cell is (box / k) / (k/2)^2 per axis; both must sit within a
    # few cells of each other and reach the same R^2 (the loss is quadratic near the optimum, so
    # R^2 differs by far less than the cell size).
    cell = np.array([(hi - lo) for lo, hi in zip(*c.box(db13))]) / (len(grid.grid_axes[0]) - 1) ** 3 * 8
    np.testing.assert_array_less(np.abs(gd.theta - grid.theta), 2 * cell + 1e-12)
    assert abs(gd.r2 - grid.r2) < 1e-6
    assert gd.r2 >= grid.r2 - 1e-12  # the grid only samples what gradient descent optimises
    # Confirmation by a local grid around the gradient-descent optimum finds nothing better.
    conf = fit.confirm_by_grid(gd, db13, points=20)
    diff = fit.compare(gd, conf)
    assert diff["r2"] <= 1e-12 and all(abs(v) < 0.02 for v in diff["params_relative"].values())


def test_multistart_rescues_a_bad_start(db13):
    c = rockmass.CRITERIA["eq13"]
    bad = [50.0, 3.0, 0.6]  # lambda = 50: S_r ~ exp(-50 F), the loss is nearly flat there
    single = fit.fit_gd(c, db13, starts=1, init=bad, steps=200, polish=0)
    multi = fit.fit_gd(c, db13, starts=8, init=bad, steps=200, polish=0)
    assert single.r2 < 0.9 < 0.99 < multi.r2
    assert multi.convergence.best_start != 0
    full = fit.fit_gd(c, db13, starts=8, init=bad)
    assert full.r2 > multi.r2


def test_convergence_report(db13):
    r = fit.fit_gd(rockmass.CRITERIA["eq14"], db13, starts=3, steps=400)
    conv = r.convergence
    assert conv.adam_iterations.shape == (3,) and np.all(conv.adam_iterations <= 400)
    assert len(conv.loss_history) == conv.adam_iterations[conv.best_start] + conv.lbfgs_iterations[conv.best_start]
    assert conv.loss_history[-1] < conv.loss_history[0]
    assert conv.final_grad_norm[conv.best_start] < 1e-6
    js = r.to_json()
    assert set(js) >= {"criterion", "method", "params", "r2", "rmse_MPa", "n", "m"}
    assert js["n"] == db13.n and js["m"] == 2 and set(js["params"]) == {"a", "b"}


def test_jsonable_is_strict_json():
    import json

    obj = {"a": float("inf"), "b": [np.float64(1.5), float("nan")], "c": np.int64(3), "d": "x"}
    assert json.loads(json.dumps(fit.jsonable(obj), allow_nan=False)) == {"a": None, "b": [1.5, None], "c": 3, "d": "x"}


def test_bad_inputs(db13):
    c = rockmass.CRITERIA["eq13"]
    few = db13.take(np.arange(4))
    with pytest.raises(ValueError, match="too few to fit 3 coefficients"):
        fit.fit_gd(c, few)
    with pytest.raises(ValueError, match="too few"):
        fit.fit_grid(c, few)
    with pytest.raises(ValueError, match="outside its bounds"):
        fit.fit_grid(c, db13, (np.array([-1.0, 1.0]), np.array([1.0]), np.array([1.0])))
    with pytest.raises(ValueError, match="need 3 non-empty"):
        fit.fit_grid(c, db13, (np.array([1.0]),))
    with pytest.raises(ValueError, match="starts >= 1"):
        fit.fit_gd(c, db13, starts=0)
    with pytest.raises(ValueError, match="starting value of p"):
        fit.fit_gd(c, db13, init=[0.5, -1.0, 0.5])
    with pytest.raises(ValueError, match="init needs 3 values"):
        fit.fit_gd(c, db13, init=[0.5, 1.0])
    with pytest.raises(ValueError, match=r"start_points must have shape \(starts, 3\)"):
        fit.fit_gd(c, db13, start_points=np.ones((2, 2)))
