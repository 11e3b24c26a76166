"""Calibration: a twin experiment on the real model (E and nu from an elastic uniaxial
window on the 300-particle cube), the exact scaling directions and the differenced
Jacobian against central differences, and on a cheap closed-form objective with the
model's similarity: the optimisers, bounds and ties, resume after a kill, bad input."""
from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxdem  # noqa: F401  (float64)
from calibrate import api, optimise
from calibrate.cli import main as cli_main
from calibrate.history import Evaluation, History
from calibrate.jacobian import SecantJacobian, exact_directions
from calibrate.objective import LabMeasure, Measurement, Objective
from calibrate.space import Space, parse_space
from calibrate.targets import load_targets, target
from jaxdem.io import load_sample
from jaxdem.params import MicroParams, load_toml

DATA = Path(__file__).parent / "data" / "cube_N300_seed0.h5"
# The elastic window of tests/test_lab.py (same sample, same compiled run).
ELASTIC_KW = dict(dt=4e-6, strain_rate=1.0, strain_limit=0.002, record_every=20)
UNBREAKABLE = MicroParams(bond_strength_mean=1e9, bond_strength_std=0.0)


@pytest.fixture(scope="module")
def cube():
    return load_sample(DATA)


def _with_moduli(p: MicroParams, E: float, k: float) -> MicroParams:
    """E_c = Ebar_c = E, k_r = kbar_r = k and the density following the moduli (the space's rule)."""
    return dataclasses.replace(p, E_c=E, Ebar_c=E, k_ratio=k, k_ratio_bar=k, density=p.density * E / p.Ebar_c)


# --- the real model -------------------------------------------------------------------

def test_twin_experiment_recovers_moduli_and_stiffness_ratio(cube, tmp_path):
    """Targets made by the model from known (Ebar_c, kbar_r) = (1.8 GPa, 3.2); the
    calibration starts at the paper's (1.25 GPa, 2.5) and must recover them.
    Tolerance: the targets are met to 0.2 %; d ln nu / d ln kbar_r is about 0.46 here, so
    0.2 % in nu is about 0.45 % in kbar_r, and E then fixes Ebar_c to about the same:
    recovered within 1 %. Runs are elastic (unbreakable bonds), so the moduli direction
    is exact: 7 runs measured."""
    true = _with_moduli(UNBREAKABLE, 1.8e9, 3.2)
    measure = LabMeasure(["E_GPa", "nu"], samples=[cube], test_kw=ELASTIC_KW)
    tp = measure(true, 0).properties
    targets = (target("E_GPa", tp["E_GPa"], tolerance_pct=0.2), target("nu", tp["nu"], tolerance_pct=0.2))
    problem = api.Problem(targets, Space(("Ebar_c", "k_ratio_bar"), UNBREAKABLE))
    cal = api.calibrate(problem, "gd", samples=[cube], test_kw=ELASTIC_KW, budget=15, out=tmp_path)
    assert cal.result.stopped == "tolerance" and cal.result.met
    p = cal.params
    assert p.Ebar_c == pytest.approx(1.8e9, rel=0.01)
    assert p.k_ratio_bar == pytest.approx(3.2, rel=0.01)
    assert (p.E_c, p.k_ratio) == (p.Ebar_c, p.k_ratio_bar)  # ties
    assert p.density == pytest.approx(UNBREAKABLE.density * p.Ebar_c / UNBREAKABLE.Ebar_c, rel=1e-12)
    assert cal.report["simulated_tests"] <= 15
    assert load_toml(cal.params_file) == p  # the --params format
    assert "elastic" in cal.result.notes[0]


def test_exact_and_differenced_derivatives_against_central_differences(cube):
    """At the paper's moduli (elastic runs): the exact moduli direction says
    d E / d ln Ebar_c = E and d nu / d ln Ebar_c = 0 (Ebar_c with E_c and the density).
    Each run at +-3 % gives E exp(+-0.03) to within its rounding chaos (measured at
    +-1, +-3, +-10 and +-20 %: up to 4.5e-4 of E with XLA's fusion emitters, 5.7e-4 with the
    older code generator jaxdem uses; bound 1e-3), so their central difference is
    E sinh(0.03) / 0.03 to within 1e-3 coth(0.03) = 3.3 % (measured 0.28 and 0.52 % from E);
    and each gives the same nu to within 1 % (measured up to 0.41 % at +-1 and +-3 %,
    either generator: the sample's rounding chaos). The differenced
    column for kbar_r (forward, 3 %) agrees with a central +-3 % difference within 20 %:
    over a 3 % step nu changes by about 1.4 %, and each run carries the 0.1-0.3 % noise
    (measured: forward 0.105, central 0.093 per unit ln kbar_r, 13 % apart); a
    Gauss-Newton step needs the sign and the size to that order, not more."""
    measure = LabMeasure(["E_GPa", "nu"], samples=[cube], test_kw=ELASTIC_KW)
    targets = (target("E_GPa"), target("nu"))
    space = Space(("Ebar_c", "k_ratio_bar"), UNBREAKABLE)
    obj = Objective(targets, space, measure)
    ev = obj(space.u0())
    assert ev.elastic
    jac = SecantJacobian(obj, h=0.03)
    assert [d.name for d in jac.directions] == ["elastic"]
    jac.estimate(ev)
    assert obj.simulated_tests == 2  # one run for the kbar_r column only
    d = jac.property_derivatives(ev)

    def central(j, h=0.03):
        e = np.zeros(2)
        e[j] = h
        return (obj(ev.u + e).properties - obj(ev.u - e).properties) / (2 * h)

    E, nu = ev.properties
    up, down = (obj(ev.u + np.array([h, 0.0])).properties for h in (0.03, -0.03))
    assert up[0] == pytest.approx(E * math.exp(0.03), rel=1e-3)
    assert down[0] == pytest.approx(E * math.exp(-0.03), rel=1e-3)
    assert up[1] == pytest.approx(nu, rel=1e-2) and down[1] == pytest.approx(nu, rel=1e-2)
    # The same at +-20 % (rounding chaos measured up to 5.7e-4 of E there too): together they
    # pin the exponent of E in Ebar_c, ln(E+ / E-) / 0.4, to 1 within 2e-3 / 0.4 = 0.5 %.
    up20, down20 = (obj(ev.u + np.array([h, 0.0])).properties for h in (0.2, -0.2))
    assert up20[0] == pytest.approx(E * math.exp(0.2), rel=1e-3)
    assert down20[0] == pytest.approx(E * math.exp(-0.2), rel=1e-3)
    fd = central(0)
    assert d["E_GPa"]["Ebar_c"] == pytest.approx(E, rel=1e-12)
    assert fd[0] == pytest.approx(E * math.sinh(0.03) / 0.03, rel=1e-3 / math.tanh(0.03))
    assert d["nu"]["Ebar_c"] == 0.0
    fd = central(1)
    assert d["E_GPa"]["k_ratio_bar"] == pytest.approx(fd[0], rel=0.2)
    assert d["nu"]["k_ratio_bar"] == pytest.approx(fd[1], rel=0.2)
    assert d["nu"]["k_ratio_bar"] > 0 > d["E_GPa"]["k_ratio_bar"]


def test_tensile_strength_is_the_centre_stress_of_a_disc_split_between_60_deg_jaws(monkeypatch):
    """The calibration's tensile_MPa: by default Hondros' centre stress of the Brazilian
    disc between 60 deg jaws (it splits at its centre; the ISRM jaws crush it at these
    resolutions, docs/calibration.md); ``tensile="isrm"`` reads 2 P / (pi D t) with the
    ISRM jaws. A stand-in for macro_properties records what each asks for."""
    from jaxdem.lab import macro
    from jaxdem.lab.results import LabResult
    asked = []

    def fake(sample, params, brazilian=None, **kw):
        asked.append(brazilian)
        uni = LabResult("uniaxial", {"cracks_tensile": 0, "cracks_shear": 0})
        return {"tensile_MPa": 1.28, "tensile_hondros_centre_MPa": 0.875, "UCS_MPa": 5.0}, [uni] * 5

    monkeypatch.setattr(macro, "macro_properties", fake)
    cube = type("Cube", (), {"n_particles": 300})()
    centre = LabMeasure(["tensile_MPa", "UCS_MPa"], samples=[cube])
    assert centre(MicroParams(), 0).properties["tensile_MPa"] == 0.875 and asked[-1] == {"jaw_arc_deg": 60.0}
    isrm = LabMeasure(["tensile_MPa"], samples=[cube], tensile="isrm")
    assert isrm(MicroParams(), 0).properties["tensile_MPa"] == 1.28 and asked[-1] == {}
    assert centre.describe()["tensile"] == "centre" and isrm.describe()["tensile"] == "isrm"
    with pytest.raises(ValueError, match="unknown tensile definition 'hondros'"):
        LabMeasure(["tensile_MPa"], tensile="hondros")


# --- a closed-form objective with the model's similarity ------------------------------

def synthetic(p: MicroParams, k: int, scatter: float = 1e-3) -> Measurement:
    """Stresses homogeneous of degree 1 in (moduli, strengths), nu a function of the
    stiffness ratio only (the structure the exact directions rely on); seed k adds a
    +-``scatter`` deterministic relative scatter to E and UCS."""
    eb, m, s = p.Ebar_c / 1e9, p.bond_strength_mean / 1e6, p.bond_strength_std / 1e6
    noise = 1 + scatter * (-1) ** k
    return Measurement({
        "E_GPa": eb * 0.9 / (1 + 0.1 * (p.k_ratio_bar - 1)) * noise,
        "nu": 0.3 * (p.k_ratio_bar - 1) / (p.k_ratio_bar + 1),
        "UCS_MPa": m ** 0.8 * eb ** 0.2 * (1 + 0.5 * p.friction) * (1 - 0.3 * s / m) * noise,
        "tensile_MPa": 0.3 * m ** 0.9 * eb ** 0.1 * (1 - 0.5 * s / m),
    }, 1, False)


TRUE = _with_moduli(MicroParams(bond_strength_mean=6e6, bond_strength_std=1e6, friction=0.9), 2.0e9, 3.5)
FREE = ("Ebar_c", "k_ratio_bar", "bond_strength_mean", "friction")


def _problem(tol=0.5, free=FREE, bounds=None, params=TRUE):
    tp = synthetic(params, 0).properties
    names = ("E_GPa", "nu", "UCS_MPa", "tensile_MPa")
    return api.Problem(tuple(target(n, tp[n], tolerance_pct=tol) for n in names), Space(free, bounds=bounds or {}))


def _targets_file(path: Path, tol: float, free=FREE) -> Path:
    """A targets file of TRUE's closed-form E, nu, UCS and tensile strength at ``tol`` %."""
    tp = synthetic(TRUE, 0).properties
    path.write_text("[targets]\n" + "".join(f"{n} = {{ value = {tp[n]!r}, tolerance_pct = {tol} }}\n"
                                            for n in ("E_GPa", "nu", "UCS_MPa", "tensile_MPa"))
                    + f"[parameters]\nfree = {list(free)!r}\n".replace("'", '"'))
    return path


def test_similarity_direction_is_exact_on_a_homogeneous_objective():
    prob = _problem(free=FREE + ("bond_strength_std",))
    dirs = exact_directions(prob.space, [t.name for t in prob.targets])
    assert [d.name for d in dirs] == ["similarity", "elastic"]
    sim = dirs[0].vector
    assert sim.tolist() == [1, 0, 1, 0, 1]  # Ebar_c (E_c, density), mean, std
    obj = Objective(prob.targets, prob.space, synthetic)
    ev = obj(prob.space.u0())
    jac = SecantJacobian(obj)
    J = jac.estimate(ev)
    h = 1e-6
    fd = (obj(ev.u + h * sim).residuals - obj(ev.u - h * sim).residuals) / (2 * h)
    np.testing.assert_allclose(J @ sim, fd, rtol=1e-6, atol=1e-9)
    assert obj.simulated_tests == 1 + 4 + 2  # point, 4 differenced columns (not the similarity), 2 checks


@pytest.mark.parametrize("method", ["gd", "adam"])
def test_gradient_methods_reach_the_tolerance(method):
    prob = _problem()
    cal = api.calibrate(prob, method, measure=synthetic, budget=300)
    assert cal.result.stopped == "tolerance"
    assert all(abs(p["error_pct"]) <= 0.5 for p in cal.report["properties"].values())
    if method == "gd":
        assert cal.report["evaluations"] <= 20
        assert cal.report["parameters"]["Ebar_c"]["value_SI"] == pytest.approx(2.0e9, rel=0.02)


@pytest.mark.parametrize("method", ["nelder-mead", "cmaes", "bo"])
def test_baselines_respect_the_budget_and_improve(method):
    pytest.importorskip({"nelder-mead": "scipy", "cmaes": "cma", "bo": "bayes_opt"}[method])
    prob = _problem()
    budget = 8 if method == "bo" else 40
    cal = api.calibrate(prob, method, measure=synthetic, budget=budget, seed=1)
    assert cal.report["simulated_tests"] <= budget
    assert cal.result.stopped in ("budget", "tolerance")
    first = cal.result.evaluations[0]
    assert cal.result.best.cost <= first.cost


def test_bounds_and_ties_are_respected():
    """Targets that need Ebar_c = 2 GPa with Ebar_c bounded at 1.5 GPa: every evaluation
    stays in the box, the result sits on the bound, E_c follows Ebar_c throughout."""
    prob = _problem(bounds={"Ebar_c": (0.5e9, 1.5e9)})
    seen = []

    def spy(p, k):
        seen.append(p)
        return synthetic(p, k)

    cal = api.calibrate(prob, "gd", measure=spy, budget=40)
    assert cal.result.stopped != "tolerance"
    assert all(0.5e9 <= p.Ebar_c <= 1.5e9 and p.E_c == p.Ebar_c and p.k_ratio == p.k_ratio_bar for p in seen)
    assert cal.report["parameters"]["Ebar_c"]["at_bound"]
    assert cal.params.Ebar_c == pytest.approx(1.5e9)


KILL_SCRIPT = textwrap.dedent("""
    import os, signal, sys
    sys.path.insert(0, {tests!r})
    from test_calibrate import _problem, synthetic
    from calibrate import api
    calls = []
    def dying(p, k):
        calls.append(p)
        if len(calls) == 6:
            os.kill(os.getpid(), signal.SIGKILL)  # no cleanup, no flush
        return synthetic(p, k)
    dying.__name__ = "synthetic"
    api.calibrate(_problem(), "gd", measure=dying, budget=100, out={out!r})
""")


def test_resume_after_a_kill(tmp_path):
    out = tmp_path / "run"
    script = KILL_SCRIPT.format(tests=str(Path(__file__).parent), out=str(out))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    r = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == -9, r.stderr[-2000:]
    with h5py.File(out / "history.h5", "r") as f:  # a valid file with the 5 finished evaluations
        assert f["u"].shape[0] == 5 and f["simulated_tests"][-1] == 5
    calls = []

    def counted(p, k):
        calls.append(p)
        return synthetic(p, k)

    counted.__name__ = "synthetic"
    resumed = api.calibrate(_problem(), "gd", measure=counted, budget=100, out=out)
    fresh = api.calibrate(_problem(), "gd", measure=synthetic, budget=100)
    assert resumed.report["replayed_evaluations"] == 5
    assert len(calls) == resumed.report["evaluations"] - 5  # nothing simulated twice
    assert resumed.report["simulated_tests"] == fresh.report["simulated_tests"]
    np.testing.assert_array_equal(resumed.result.best.u, fresh.result.best.u)
    with pytest.raises(ValueError, match="different calibration"):
        api.calibrate(_problem(tol=1.0), "gd", measure=counted, budget=100, out=out)


# --- bad input ------------------------------------------------------------------------

BAD_FILES = [
    ("[targets]\nUCS = 5\n", "targets.UCS: unknown property"),
    ("[targets]\nUCS_MPa = 'a'\n", "targets.UCS_MPa must be a number or a table"),
    ("[targets]\nUCS_MPa = { value = 5, weight = -1 }\n", "targets.UCS_MPa.weight must be a finite number > 0"),
    ("[targets]\nnu = { value = 0 }\n", "targets.nu.value must be a finite number non-zero"),
    ("[targets]\nnu = { tol = 1 }\n", "targets.nu: unknown key(s) ['tol']"),
    ("[targets]\n", "[targets] must be a non-empty table"),
    ("[target]\nnu = 0.2\n", "unknown section [target]"),
    ("[targets\n", "not valid TOML"),
    ("[parameters]\nfree = ['E']\n", "parameters.free: unknown micro-parameter 'E'"),
    ("[parameters]\nfree = ['E_c']\n", "parameters.ties: E_c is free"),
    ("[parameters]\nfree = ['Ebar_c']\n[parameters.bounds]\nEbar_c = [2, 1]\n", "parameters.bounds.Ebar_c: need finite lo < hi"),
    ("[parameters]\nfree = ['Ebar_c']\n[parameters.bounds]\nEbar_c = [2, 3]\n", "start value of Ebar_c"),
    ("[parameters]\nfree = ['Ebar_c']\n[parameters.bounds]\nfriction = [0.1, 1]\n", "not free: ['friction']"),
    ("[parameters]\nfree = ['Ebar_c']\nties = { k_ratio = 'k_ratio_bar', k_ratio_bar = 'friction' }\n", "itself follows"),
    ("[parameters]\nfree = ['density']\n", "density does not set"),
    ("[parameters]\nstart = 'missing.toml'\n", "missing.toml: parameter file not found"),
    ("[parameters]\nfrees = []\n", "unknown key(s) parameters.frees"),
]


@pytest.mark.parametrize("text,needle", BAD_FILES)
def test_bad_calibration_files_name_file_and_key(text, needle, tmp_path):
    path = tmp_path / "t.toml"
    path.write_text(text)
    with pytest.raises(ValueError) as e:
        api.load_problem(path)
    msg = str(e.value)
    assert needle in msg and str(path) in msg and "\n" not in msg


@pytest.mark.parametrize("args,needle", [
    (["run", "missing.toml"], "missing.toml: calibration file not found"),
    (["run", "--budget", "0"], "--budget must be >= 1"),
    (["run", "--particles", "x"], "--particles must be an integer"),
    (["run", "--method", "lbfgs"], "invalid choice: 'lbfgs'"),
    (["run", "--seed", "-1"], "--seed must be an integer >= 0"),
    (["run", "BAD"], "unknown property"),
    (["run", "--difference", "mu"], "difference: 'mu' is not a free parameter"),
])
def test_cli_bad_input_exits_2_with_one_line(args, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "BAD").write_text("[targets]\nfoo = 1\n")
    with pytest.raises(SystemExit) as e:
        sys.exit(cli_main(args))
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and err.startswith("calibrate: error:")


def test_default_targets_are_the_lab_means(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text("[targets]\nE_GPa = { weight = 2 }\nnu = 0.25\n")
    t = {x.name: x for x in load_targets(path)}
    assert (t["E_GPa"].value, t["E_GPa"].weight, t["E_GPa"].tolerance_pct) == (1.07, 2.0, 3.0)
    assert t["nu"].value == 0.25
    prob = api.load_problem(None)
    assert [x.name for x in prob.targets] == ["UCS_MPa", "tensile_MPa", "E_GPa", "nu", "cohesion_MPa", "friction_deg"]
    assert prob.space.ties == {"E_c": "Ebar_c", "k_ratio": "k_ratio_bar"}
    joint = parse_space(None, "x", ["B_per_mm"])
    assert joint.names == ("joint_friction", "joint_k_n", "joint_k_s", "joint_B")


def test_history_rejects_a_non_history_file(tmp_path):
    p = tmp_path / "h.h5"
    with h5py.File(p, "w") as f:
        f.attrs["format"] = "other"
    with pytest.raises(ValueError, match="not a calibration history"):
        History(p, {})


def test_validation_on_unseen_seeds_reports_the_spread():
    cal = api.calibrate(_problem(), "gd", measure=synthetic, seeds=(0,), budget=100, validate_seeds=(5, 6, 7))
    v = cal.report["validation"]["properties"]["E_GPa"]
    # synthetic's seed scatter is +-0.1 % by parity of the index: indices 1, 2, 3 -> -, +, -
    assert v["max"] / v["min"] == pytest.approx((1 + 1e-3) / (1 - 1e-3), rel=1e-12)
    assert v["mean"] == pytest.approx(np.mean(v["values"]))
    # The calibration's seed and the unseen ones together, with their standard error.
    both = np.r_[cal.report["properties"]["E_GPa"]["per_seed"], v["values"]]
    a = v["all_seeds"]
    assert a["seeds"] == [0, 5, 6, 7] and a["mean"] == pytest.approx(both.mean())
    assert a["std_error_pct"] == pytest.approx(100 * both.std(ddof=1) / 2 / both.mean())
    assert cal.report["properties"]["E_GPa"]["std_error_pct"] is None  # one seed: none
    header = api.params_header(cal.report, {"particles": 300, "seeds": [0]})
    assert f"all 4 seeds: E_GPa mean {a['mean']:.4g}" in header
    with pytest.raises(ValueError, match="also calibration seeds"):
        api.calibrate(_problem(), "gd", measure=synthetic, seeds=(0,), validate_seeds=(0,))


def test_cli_run_writes_params_history_and_json(tmp_path, capsys, monkeypatch):
    """The CLI's plumbing, with the lab tests replaced by the closed form (the physics is
    tested above): exit 0, one JSON object, a --params file, a history that resumes."""
    made = []

    class Synthetic:
        def __init__(self, names, particles, seeds, samples=None, test_kw=None, joint_d_min_m=None,
                     tensile="centre", joint_kw=None, store=None):
            self.seeds, self.tensile, self.d_min, self.joint_kw = tuple(seeds), tensile, joint_d_min_m, joint_kw
            made.append(tensile)

        def describe(self):
            return {"synthetic": list(self.seeds), "tensile": self.tensile, "joint_d_min_m": self.d_min,
                    "joint_kw": self.joint_kw}

        def __call__(self, p, k):
            return synthetic(p, k)

    monkeypatch.setattr(api, "LabMeasure", Synthetic)
    toml = _targets_file(tmp_path / "t.toml", 0.5)
    out = tmp_path / "out"
    args = ["run", str(toml), "--budget", "60", "--out", str(out), "--json"]
    assert cli_main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res["properties"]["E_GPa"]) >= {"target", "achieved", "error_pct"}
    assert res["stopped"] == "tolerance" and res["simulated_tests"] == res["evaluations"]
    assert load_toml(res["params_file"]).Ebar_c == pytest.approx(2.0e9, rel=0.02)
    header = [x for x in Path(res["params_file"]).read_text().splitlines() if x.startswith("#")]
    assert "stopped: tolerance" in header[0] and "tensile strength: centre" in header[1]
    for n, p in res["properties"].items():  # each target, achieved and its error recorded in the file
        assert f"#   {n}: {p['target']:g}, {p['achieved']:.4g} ({p['error_pct']:+.2f} %, 0.5 %)" in header
    assert cli_main(args) == 0  # again: everything replayed from the history
    again = json.loads(capsys.readouterr().out)
    assert again["properties"] == res["properties"]
    assert made == ["centre", "centre"]  # the default tensile strength: the disc split at its centre
    capsys.readouterr()
    assert cli_main(args + ["--tensile", "isrm"]) == 2  # another tensile definition: not this history
    assert "history" in capsys.readouterr().err
    assert cli_main(args[:-2] + [str(tmp_path / "isrm"), "--json", "--tensile", "isrm"]) == 0 and made[-1] == "isrm"
    capsys.readouterr()
    assert cli_main(args[:-2] + [str(tmp_path / "fine"), "--json", "--joint-dmin", "2.7"]) == 0
    with h5py.File(tmp_path / "fine" / "history.h5", "r") as f:  # the joint tests' resolution, in mm
        assert json.loads(f.attrs["problem"])["measure"]["joint_d_min_m"] == pytest.approx(0.0027)
    capsys.readouterr()
    assert cli_main(args[:-2] + [str(tmp_path / "fast"), "--json", "--joint-rate", "1"]) == 0
    with h5py.File(tmp_path / "fast" / "history.h5", "r") as f:
        assert json.loads(f.attrs["problem"])["measure"]["joint_kw"] == {"strain_rate": 1.0}
    capsys.readouterr()


def test_parameter_uncertainty_follows_the_seed_scatter():
    """Standard errors from the seed spread, linearised: none with one seed; over seeds
    0 and 1 the +-scatter cancels in the mean, so the calibration takes the same path and
    twice the scatter gives exactly twice the standard error; nu carries no scatter and
    alone fixes kbar_r, whose standard error is then tiny beside Ebar_c's."""
    assert api.calibrate(_problem(), "gd", measure=synthetic, budget=100).result.uncertainty is None
    se = []
    for a in (1e-3, 2e-3):
        f = lambda p, k, a=a: synthetic(p, k, a)  # noqa: E731
        res = api.calibrate(_problem(tol=0.3), "gd", measure=f, seeds=(0, 1), budget=100).result
        se.append(res.uncertainty)
    assert se[0]["Ebar_c"] > 0
    for n in FREE:
        assert se[1][n] / se[0][n] == pytest.approx(2.0, rel=1e-6)
    assert se[0]["k_ratio_bar"] < 0.05 * se[0]["Ebar_c"]


def test_properties_and_derivatives_match_the_closed_form():
    """d y / d ln p of the closed form, analytically: E = c Ebar / (1 + 0.1 (k - 1)) gives
    d E / d ln Ebar = E and d E / d ln k = -0.1 k E / (1 + 0.1 (k - 1)); UCS ~ mean^0.8
    Ebar^0.2 (1 + 0.5 mu) gives d UCS / d ln mean = 0.8 UCS (std 0 here). Exact entries
    to 1e-9, forward differences over 3 % to 3 %."""
    p = dataclasses.replace(TRUE, bond_strength_std=0.0)
    out = api.properties_and_derivatives(_problem(), p, measure=synthetic)
    y, d = out["properties"], out["derivatives"]
    k = p.k_ratio_bar
    assert d["E_GPa"]["Ebar_c"] == pytest.approx(y["E_GPa"], rel=0.03)
    assert d["E_GPa"]["k_ratio_bar"] == pytest.approx(-0.1 * k * y["E_GPa"] / (1 + 0.1 * (k - 1)), rel=0.03)
    assert d["UCS_MPa"]["bond_strength_mean"] == pytest.approx(0.8 * y["UCS_MPa"], rel=0.03)
    assert d["nu"]["Ebar_c"] == pytest.approx(0.0, abs=1e-12)
    assert out["exact"]["similarity"] == ["E_GPa", "nu", "UCS_MPa", "tensile_MPa"]


def test_a_point_that_cannot_be_measured_is_rejected_not_propagated():
    """Runs past Ebar_c = 2.05 GPa 'fail' (NaN, as a test whose E cannot be read; the
    truth is 2.0 GPa, the first step lands at 2.13): the Jacobian stays finite, the
    optimiser backs off and still meets the targets (measured: 4 failed runs of 14)."""
    def failing(p, k):
        m = synthetic(p, k)
        if p.Ebar_c > 2.05e9:
            m.properties["E_GPa"] = float("nan")
        return m

    cal = api.calibrate(_problem(), "gd", measure=failing, budget=100)
    assert sum(not np.isfinite(e.cost) for e in cal.result.evaluations) >= 1
    assert cal.result.stopped == "tolerance"
    assert all(np.isfinite(list(v.values())).all() for v in cal.result.derivatives.values())


def test_shipped_parameter_files_load_by_name(tmp_path, monkeypatch):
    """``--params NAME`` and a calibration's ``start = NAME`` load a shipped file
    (jaxdem.params.SHIPPED_DIR/NAME.toml); a file of that name where it is looked for wins;
    an unknown name fails with one line listing the shipped names. Every file really
    shipped loads and records in its comments how it was made (resolution, seeds) and each
    target's error."""
    import jaxdem.params as jp
    for name, path in jp.shipped_params().items():
        text = path.read_text()
        assert load_toml(name) == load_toml(path)
        assert "# resolution:" in text and "sample seeds" in text and "%" in text
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    (shipped / "calibrated-300.toml").write_text("# resolution: 300 particles\n[rock]\nEbar_c_GPa = 1.9\n")
    monkeypatch.setattr(jp, "SHIPPED_DIR", shipped)
    assert load_toml("calibrated-300").Ebar_c == 1.9e9 and list(jp.shipped_params()) == ["calibrated-300"]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "calibrated-300").write_text("[rock]\nEbar_c_GPa = 2.5\n")  # a local file of that name
    assert load_toml("calibrated-300").Ebar_c == 2.5e9
    with pytest.raises(ValueError, match=r"calibrated-8000: parameter file not found \(shipped names: calibrated-300\)"):
        load_toml("calibrated-8000")
    toml = tmp_path / "sub" / "t.toml"
    toml.parent.mkdir()
    toml.write_text('[targets]\nE_GPa = 1.0\n[parameters]\nfree = ["Ebar_c"]\nstart = "calibrated-300"\n')
    assert api.load_problem(toml).space.start.Ebar_c == 1.9e9  # not in sub/: the shipped one


def test_ship_calibrated_joins_rock_and_joint_and_refuses_an_unmet_calibration(tmp_path, capsys):
    """benchmarks/ship_calibrated.py: [rock] of one file, [joint] of the other, both
    headers kept; a header saying NOT all within tolerance is refused with status 2, unless
    --accept-unmet gives a reason, which heads the shipped file."""
    import importlib.util
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "ship_calibrated.py"
    spec = importlib.util.spec_from_file_location("ship_calibrated", script)
    ship = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ship)
    rock = tmp_path / "rock.toml"
    rock.write_text("# resolution: 2000 particles, sample seeds [0]\n#   E_GPa: 1.07, 1.08 (+0.9 %, 3 %)\n"
                    "[rock]\nEbar_c_GPa = 1.9\n[joint]\nfriction = 0.9\n")
    joint = tmp_path / "joint.toml"
    joint.write_text("# resolution: 2000 particles, sample seeds [0]\n#   B_per_mm: 0.59, 0.58 (-2 %, 5 %)\n"
                     "[rock]\nEbar_c_GPa = 7.0\n[joint]\nfriction = 0.3\nB_per_mm = 0.59\n")
    run = lambda *a: ship.main([*map(str, a), "--out-dir", str(tmp_path)])  # noqa: E731
    assert run(rock, joint, "both") == 0
    p = load_toml(tmp_path / "both.toml")
    assert (p.Ebar_c, p.joint_friction, p.joint_B) == (1.9e9, 0.3, 590.0)
    text = (tmp_path / "both.toml").read_text()
    assert "E_GPa: 1.07" in text and "B_per_mm: 0.59" in text
    rock.write_text("# property: target, achieved (error %, tolerance %)  -- NOT all within tolerance\n[rock]\n")
    capsys.readouterr()
    assert run(rock, joint, "bad") == 2
    assert "not shipped" in capsys.readouterr().err
    assert not (tmp_path / "bad.toml").exists()
    assert run(rock, joint, "bad", "--accept-unmet", " ") == 2  # a reason must be given
    assert run(rock, joint, "accepted", "--accept-unmet", "c +3.4 %:\n within its s.e.") == 0
    head = (tmp_path / "accepted.toml").read_text().splitlines()
    assert head[0] == "# shipped with tolerances unmet: c +3.4 %: within its s.e." and "NOT all within" in head[2]
    assert load_toml(tmp_path / "accepted.toml").joint_B == 590.0


def test_stored_measurements_are_reused_by_another_run_and_its_validation(tmp_path, monkeypatch):
    """LabMeasure(store=): each sample's measurement at given parameters is written once
    and read back by any later run at the same parameters, seed and tests. A two-seed run
    validated on seed 2, then a three-seed run warm-started from it: its start (the first
    run's result) on seeds 0, 1, 2 is read back, no test simulated, the same numbers."""
    calls = []

    class Cheap(LabMeasure):  # the real keying and storage, the closed form instead of the lab tests
        def _measure(self, p, k):
            calls.append(self.seeds[k])
            m = synthetic(p, self.seeds[k])
            # what the macro group adds beside the scalars: the triaxial points and text
            m.properties.update({"triaxial_peak_MPa": [m.properties["UCS_MPa"], 7.5], "confinements": "lab",
                                 "cohesion_MPa": math.nan})
            return m

    monkeypatch.setattr(api, "LabMeasure", Cheap)
    prob, store = _problem(tol=0.2), tmp_path / "measurements"
    first = api.calibrate(prob, "gd", particles=300, seeds=(0, 1), budget=60, out=tmp_path / "a",
                          validate_seeds=(2,), measurements=store)
    assert first.result.stopped == "tolerance" and calls[-1] == 2
    n_files, calls[:] = len(list(store.glob("*.json"))), []
    assert n_files == len(first.result.evaluations) * 2 + 1
    three = api.calibrate(prob, "gd", particles=300, seeds=(0, 1, 2), budget=60, out=tmp_path / "b",
                          warm_start=tmp_path / "a" / "history.h5", measurements=store)
    start = three.result.evaluations[0]
    np.testing.assert_array_equal(start.u, first.result.best.u)
    assert start.simulated_tests == 0  # all three samples read back
    v = first.report["validation"]["properties"]
    for i, t in enumerate(prob.targets):
        assert start.per_seed[i].tolist() == first.report["properties"][t.name]["per_seed"] + v[t.name]["values"]
    assert three.report["simulated_tests"] == len(calls)  # a test counted for each one simulated, none read back
    bad = next(store.glob("*.json"))
    bad.write_text("{")
    with pytest.raises(ValueError, match=r"stored measurement .*json: unreadable .*delete it to measure again"):
        api.calibrate(prob, "gd", particles=300, seeds=(0, 1), budget=60, measurements=store)
    names = [t.name for t in prob.targets]
    fresh, back = Cheap(names, 300, (0,))._measure(TRUE, 0), Cheap(names, 300, (0,), store=store)
    back(TRUE, 0)  # measured and stored
    n_calls = len(calls)
    again = back(TRUE, 0)
    read = again.properties  # read back: lists and text as measured, NaN as NaN
    assert len(calls) == n_calls and again.simulated_tests == 0
    assert read["triaxial_peak_MPa"] == fresh.properties["triaxial_peak_MPa"] and read["confinements"] == "lab"
    assert math.isnan(read["cohesion_MPa"]) and read["UCS_MPa"] == fresh.properties["UCS_MPa"]



def test_validate_best_writes_the_best_evaluation_with_its_unseen_seeds(tmp_path, monkeypatch, capsys):
    """benchmarks/validate_best.py on a run that did not meet its tolerances: the best
    evaluation's parameters, and a header saying so, with its properties on the unseen
    seed and on all seeds; the unseen sample is stored, so a second check simulates
    nothing. A targets file of another problem is one line, exit 2."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import validate_best

    calls = []

    class Cheap(LabMeasure):
        def _measure(self, p, k):
            calls.append(self.seeds[k])
            return synthetic(p, self.seeds[k], scatter=0.02)

    monkeypatch.setattr(api, "LabMeasure", Cheap)
    toml = _targets_file(tmp_path / "t.toml", 0.01)
    prob, store = api.load_problem(toml), tmp_path / "m"
    cal = api.calibrate(prob, "gd", particles=300, seeds=(0, 1), budget=4, out=tmp_path / "a", measurements=store)
    assert not cal.result.met
    hist, out = str(tmp_path / "a" / "history.h5"), tmp_path / "best.toml"
    args = [hist, str(toml), "--particles", "300", "--seeds", "2", "--measurements", str(store), "--params", str(out)]
    calls[:] = []
    assert validate_best.main(args) == 0 and calls == [2]
    assert load_toml(out) == cal.params  # the best evaluation, as the run's own params.toml has it
    head = out.read_text()
    assert "NOT all within tolerance" in head and "unseen seeds [2]: E_GPa" in head and "all 3 seeds: UCS_MPa" in head
    calls[:] = []
    assert validate_best.main(args) == 0 and calls == []  # read back from the store
    capsys.readouterr()
    for other in (_targets_file(tmp_path / "o.toml", 0.01, FREE[:3]), _targets_file(tmp_path / "tol.toml", 3.0)):
        assert validate_best.main([hist, str(other), "--particles", "300", "--seeds", "2"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and other.name in err[0] and "not those of the run" in err[0]
    assert validate_best.main([hist, str(toml), "--particles", "2000", "--seeds", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--particles 2000" in err[0] and "measured 300 particles" in err[0]


# --- warm start: the first Jacobian fitted to an earlier run ----------------------------

def test_regressed_jacobian_of_an_affine_objective_is_exact_and_averages_noise():
    """Residuals affine in u: the weighted least-squares Jacobian equals the true one
    from any spanning set of points; with zero-mean noise on the points it is closer to the
    truth than a forward difference with the same noise."""
    prob = _problem()
    rng = np.random.default_rng(0)
    n, m = len(prob.space.names), len(prob.targets)
    Jtrue, r0 = rng.normal(size=(m, n)), rng.normal(size=m) * 0.1
    u_c = prob.space.u0()

    def affine(u, noise=0.0):
        r = r0 + Jtrue @ (u - u_c) + noise * rng.normal(size=m)
        return Evaluation(u=u, values_SI=u, properties=r, per_seed=r[:, None], residuals=r, simulated_tests=1,
                          wall_s=0.0, elapsed_s=0.0, elastic=False, kind="point")

    class Plain:  # no exact directions: every entry is fitted
        targets, space, names = prob.targets, Space(FREE, scale_density=False), tuple(t.name for t in prob.targets)

    pts = [affine(u_c + 0.1 * rng.normal(size=n)) for _ in range(12)]
    jac = SecantJacobian(Plain, 0.03)
    assert jac.directions == []
    assert not jac.regress(pts, affine(u_c)).any()  # every column determined
    np.testing.assert_allclose(jac.J, Jtrue, atol=1e-10)
    assert SecantJacobian(Plain, 0.03).regress(pts[:n], affine(u_c)).all()  # n points + intercept: too few

    errs_fit, errs_fd = [], []
    for _ in range(20):
        noisy = [affine(u_c + 0.05 * rng.normal(size=n), noise=1e-3) for _ in range(40)]
        jf = SecantJacobian(Plain, 0.03)
        jf.regress(noisy, affine(u_c, 1e-3))
        c = affine(u_c, 1e-3)
        fd = np.column_stack([(affine(u_c + 0.03 * e, 1e-3).residuals - c.residuals) / 0.03 for e in np.eye(n)])
        errs_fit.append(np.abs(jf.J - Jtrue).max())
        errs_fd.append(np.abs(fd - Jtrue).max())
    assert np.median(errs_fit) < 0.5 * np.median(errs_fd)


def test_regressed_jacobian_fits_one_intercept_per_source():
    """Points of two earlier runs at different levels (another resolution: every residual
    shifted) and different places: one intercept per ``source`` recovers the true
    Jacobian exactly; a single intercept is biased by the shift."""
    prob = _problem()
    rng = np.random.default_rng(1)
    n, m = len(prob.space.names), len(prob.targets)
    Jtrue, shift = rng.normal(size=(m, n)), rng.normal(size=m)
    u_c = prob.space.u0()

    def affine(u, source):
        r = Jtrue @ (u - u_c) + (shift if source == "coarse" else 0.0)
        return Evaluation(u=u, values_SI=u, properties=r, per_seed=r[:, None], residuals=r, simulated_tests=1,
                          wall_s=0.0, elapsed_s=0.0, elastic=False, kind="point", source=source)

    class Plain:
        targets, space, names = prob.targets, Space(FREE, scale_density=False), tuple(t.name for t in prob.targets)

    pts = [affine(u_c + 0.1 * rng.normal(size=n) + (0.3 if k % 2 else 0.0), "coarse" if k % 2 else "fine")
           for k in range(16)]
    jac = SecantJacobian(Plain, 0.03)
    assert not jac.regress(pts, affine(u_c, "")).any()
    np.testing.assert_allclose(jac.J, Jtrue, atol=1e-10)
    one = SecantJacobian(Plain, 0.03)
    one.regress([dataclasses.replace(e, source="") for e in pts], affine(u_c, ""))
    assert np.abs(one.J - Jtrue).max() > 0.1


def test_history_prior_accepts_another_resolution_but_not_other_tests(tmp_path):
    """A warm start may come from another resolution or other seeds (they move the
    properties' level, ``MEASURE_LEVEL``) but not from other tests or targets."""
    from calibrate.history import History
    measure = {"particles": 1000, "seeds": [0], "test_kw": {}, "groups": ["macro"], "tensile": "centre"}
    rec = {"targets": [["E_GPa", 1.0, 1.0, 3.0]], "start": "MicroParams(friction=0.5)", "measure": measure}
    History(tmp_path / "h.h5", rec).append(Evaluation(
        u=np.zeros(1), values_SI=np.ones(1), properties=np.ones(1), per_seed=np.ones((1, 1)),
        residuals=np.zeros(1), simulated_tests=1, wall_s=1.0, elapsed_s=1.0, elastic=False))
    finer = {**rec, "start": "MicroParams(friction=0.7)", "measure": {**measure, "particles": 8000, "seeds": [0, 1]}}
    old, evs = History.prior(tmp_path / "h.h5", finer)
    assert old["measure"]["particles"] == 1000 and len(evs) == 1
    with pytest.raises(ValueError, match=r"h.h5: a history of a different calibration \(differs in measure.tensile\)"):
        History.prior(tmp_path / "h.h5", {**finer, "measure": {**finer["measure"], "tensile": "isrm"}})


def test_warm_start_from_another_level_and_start_keeps_this_start_and_fits_the_slopes(tmp_path):
    """An earlier run at another level (its properties 4 % higher, as at another
    resolution) from another start: the new run starts at its own start, not at the
    earlier best, measures it, and fits its first Jacobian to the earlier points (no
    differenced column) with their own intercept; it reaches the tolerance."""
    prob = _problem(tol=0.2)
    coarse_start = dataclasses.replace(prob.space.start, friction=0.75)
    coarse = api.Problem(prob.targets, Space(FREE, coarse_start))

    def shifted(p, k):
        m = synthetic(p, k)
        return Measurement({n: 1.04 * v for n, v in m.properties.items()}, 1, False)

    shifted.__name__ = "synthetic"
    api.calibrate(coarse, "gd", measure=shifted, budget=8, out=tmp_path / "coarse")
    seen = []

    def spy(p, k):
        seen.append(p)
        return synthetic(p, k)

    spy.__name__ = "synthetic"
    fine = api.calibrate(prob, "gd", measure=spy, budget=60, warm_start=tmp_path / "coarse" / "history.h5")
    evs = fine.result.evaluations
    np.testing.assert_array_equal(evs[0].u, prob.space.u0())  # its own start, measured
    assert seen[0].friction == pytest.approx(prob.space.start.friction) != coarse_start.friction
    assert "jacobian" not in [e.kind for e in evs]
    assert fine.result.stopped == "tolerance"


def test_difference_named_columns_measures_them_at_the_start_despite_a_warm_start(tmp_path):
    """An earlier run at another level whose UCS rises twice as steeply with the friction:
    with ``difference=("friction",)`` the new run measures that column once at its start
    (a step h along friction alone) instead of taking the earlier slope, and still meets
    the tolerance; names that are not a column of their own are refused."""
    prob = _problem(tol=0.2)

    def steeper(p, k):
        m = synthetic(p, k)
        return Measurement({**m.properties, "UCS_MPa": m.properties["UCS_MPa"] * (1 + 0.5 * p.friction)}, 1, False)

    steeper.__name__ = "synthetic"
    coarse = api.Problem(prob.targets, Space(FREE, dataclasses.replace(prob.space.start, friction=0.75)))
    api.calibrate(coarse, "gd", measure=steeper, budget=8, out=tmp_path / "coarse")
    warm = tmp_path / "coarse" / "history.h5"
    plain = api.calibrate(prob, "gd", measure=synthetic, budget=60, warm_start=warm)
    assert "jacobian" not in [e.kind for e in plain.result.evaluations]
    cal = api.calibrate(prob, "gd", measure=synthetic, budget=60, warm_start=warm, difference=("friction",), h=0.05)
    evs = cal.result.evaluations
    assert [e.kind for e in evs[:2]] == ["point", "jacobian"] and [e.kind for e in evs].count("jacobian") == 1
    du = evs[1].u - evs[0].u
    j = list(prob.space.names).index("friction")
    assert du[j] == pytest.approx(0.05) and np.count_nonzero(du) == 1
    assert cal.result.stopped == "tolerance"
    with pytest.raises(ValueError, match="difference: 'mu' is not a free parameter"):
        api.calibrate(prob, "gd", measure=synthetic, warm_start=warm, difference=("mu",))
    with pytest.raises(ValueError, match="difference: 'Ebar_c' has no column of its own"):
        api.calibrate(prob, "gd", measure=synthetic, warm_start=warm, difference=("Ebar_c",))


def test_warm_start_continues_from_the_best_earlier_evaluation_without_differences(tmp_path):
    prob = _problem(tol=0.2)
    first = api.calibrate(prob, "gd", measure=synthetic, budget=6, out=tmp_path / "a")
    assert first.result.stopped == "budget"
    best_u = first.result.best.u
    seen = []

    def spy(p, k):
        seen.append(p)
        return synthetic(p, k)

    spy.__name__ = "synthetic"
    warm = api.calibrate(prob, "gd", measure=spy, budget=40, out=tmp_path / "b",
                         warm_start=tmp_path / "a" / "history.h5", refresh_after=0)
    evs = warm.result.evaluations
    np.testing.assert_array_equal(evs[0].u, best_u)  # started where the earlier run was best, for free
    assert warm.report["warm_start_evaluations"] == 6
    assert warm.result.stopped == "tolerance"
    assert [e.kind for e in evs[1:]] == ["point"] * (len(evs) - 1)  # no differenced column
    assert warm.report["simulated_tests"] == len(seen) == len(evs) - 1  # the earlier run's tests are not counted
    with h5py.File(tmp_path / "b" / "history.h5", "r") as f:
        assert json.loads(f.attrs["problem"])["warm_start"]["evaluations"] == 6
    with pytest.raises(ValueError, match="warm start .*differs in targets"):
        api.calibrate(_problem(tol=1.0), "gd", measure=synthetic, warm_start=tmp_path / "a" / "history.h5")
    with pytest.raises(ValueError, match="warm start .*missing.h5: no such history file"):
        api.calibrate(prob, "gd", measure=synthetic, warm_start=tmp_path / "missing.h5")


def test_lm_step_holds_a_coordinate_at_its_bound_and_solves_the_rest_again():
    """Two correlated columns, the second coordinate at its lower bound and the
    unconstrained step pushing it below: the step holds it at the bound and is the
    one-coordinate solution for the first (here the exact Gauss-Newton minimiser along it,
    lambda 0); clipping the unconstrained step instead leaves the first coordinate
    where it was solved to compensate for the forbidden move, and a higher cost."""
    J = np.array([[1.0, 0.9], [0.2, 1.0], [0.5, -0.3]])
    r = np.array([-4.7, -0.4, -2.5])
    u, lo, hi = np.array([0.3, 0.0]), np.array([-10.0, 0.0]), np.array([10.0, 1.0])
    free = -np.linalg.solve(J.T @ J, J.T @ r)
    assert free[1] < 0 and (J.T @ r)[1] < 0  # the step leaves the box, though the gradient alone does not
    step = optimise.lm_step(J, r, 0.0, u, lo, hi)
    assert step[1] == 0.0
    assert step[0] == pytest.approx(-(J[:, 0] @ r) / (J[:, 0] @ J[:, 0]), rel=1e-12)
    cost = lambda s: float(np.sum((r + J @ s) ** 2))  # noqa: E731
    clipped = np.array([free[0], 0.0])
    assert cost(step) < cost(clipped) - 0.1
    # Inside the box nothing is held: the full solution; every coordinate pushed out: no step.
    np.testing.assert_allclose(optimise.lm_step(J, r, 0.0, np.array([0.3, 0.5]), lo, hi), free, rtol=1e-12)
    assert not optimise.lm_step(J, np.ones(3), 0.0, np.array([-10.0, 0.0]), lo, hi).any()


def test_trust_radius_bounds_every_step_and_refresh_zero_never_redifferences():
    prob = _problem(tol=0.05)
    cal = api.calibrate(prob, "gd", measure=synthetic, budget=60, max_step=0.05, refresh_after=0)
    evs = cal.result.evaluations
    kinds = [e.kind for e in evs]
    assert "jacobian" not in kinds[kinds.index("point", 1):]
    points = [e for e in evs if e.kind == "point"]
    accepted, steps = points[0], []
    for p in points[1:]:  # every step starts at the last accepted point
        steps.append(np.abs(p.u - accepted.u).max())
        accepted = p if p.cost < accepted.cost else accepted
    assert len(steps) > 3 and max(steps) <= 0.05 + 1e-12
    assert cal.result.stopped == "tolerance"


def test_warm_start_from_a_run_with_fewer_free_parameters_differences_only_the_new_ones(tmp_path):
    """The earlier run held the contact friction at its start value: its evaluations are
    placed in the larger space, the fitted columns kept, and the friction's column alone
    is differenced (one evaluation)."""
    fewer = _problem(tol=0.2, free=tuple(f for f in FREE if f != "friction"))
    api.calibrate(fewer, "gd", measure=synthetic, budget=8, out=tmp_path / "a")
    full = _problem(tol=0.2)
    warm = api.calibrate(full, "gd", measure=synthetic, budget=40, warm_start=tmp_path / "a" / "history.h5")
    kinds = [e.kind for e in warm.result.evaluations]
    assert kinds.count("jacobian") == 1 and kinds.index("jacobian") == 1
    assert warm.result.stopped == "tolerance"
    with pytest.raises(ValueError, match=r"its free parameters \['friction'\] are not free here"):
        api.calibrate(fewer, "gd", measure=synthetic, warm_start=_history_of(full, tmp_path / "d"))


def _history_of(problem, out):
    api.calibrate(problem, "gd", measure=synthetic, budget=3, out=out)
    return out / "history.h5"


def test_params_header_names_the_joint_tests_resolution():
    rep = {"method": "gd", "evaluations": 1, "simulated_tests": 3, "wall_s": 1.0, "stopped": "tolerance",
           "met": True, "properties": {}}
    joint = api.params_header(rep, {"particles": 2000, "seeds": [0], "groups": ["direct_shear"],
                                    "joint_d_min_m": None})
    assert "joint tests at D_min 5.5 mm" in joint
    assert "D_min 2.7 mm" in api.params_header(rep, {"particles": 2000, "seeds": [0], "groups": ["joint_normal"],
                                                     "joint_d_min_m": 0.0027})
    assert "D_min" not in api.params_header(rep, {"particles": 2000, "seeds": [0], "groups": ["macro"]})


def test_warm_start_from_other_seeds_fits_the_earlier_points_and_measures_the_start_again(tmp_path):
    prob = _problem(tol=0.2)
    api.calibrate(prob, "gd", measure=synthetic, seeds=(0,), budget=6, out=tmp_path / "one")
    seen = []

    def spy(p, k):
        seen.append(k)
        return synthetic(p, k)

    spy.__name__ = "synthetic"
    two = api.calibrate(prob, "gd", measure=spy, seeds=(0, 1), budget=60, out=tmp_path / "two",
                        warm_start=tmp_path / "one" / "history.h5")
    evs = two.result.evaluations
    assert evs[0].per_seed.shape[1] == 2 and seen[:2] == [0, 1]  # the start measured on both seeds
    assert "jacobian" not in [e.kind for e in evs]  # the Jacobian fitted to the one-seed points
    assert two.result.stopped == "tolerance" and two.report["simulated_tests"] == len(seen)
