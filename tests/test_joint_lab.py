"""Joint lab tests: direct shear and joint normal stiffness on jointed
cylinders, their fits and their CLI.

References: Coulomb's law on the joint (at full slip the shear/normal force ratio is
mu_J exactly: every joint contact carries |F_s| = mu_J F_n along the slip, JSC keeps
every pair across the plane on the joint law); PFC's dilation rule (under a dead load
the closure stays put, so the upper block rises tan(psi) per unit slip); exact
synthetic data for the fits. Sample: tests/data/box_50x50x50mm_dmin5.5mm_seed0.h5
(362 particles, D_min 5.4 mm; the 50 x 50 mm cylinder keeps 192).
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxdem  # noqa: F401  (float64)
from jaxdem import cli
from jaxdem.io import load_sample
from jaxdem.lab import direct_shear as ds
from jaxdem.lab import measure
from jaxdem.lab.compression import cli_joint_sets, intact_peak
from jaxdem.lab.direct_shear import direct_shear
from jaxdem.lab.joint_normal import closure_curve, joint_normal
from jaxdem.lab.samples import cylinder_sample
from jaxdem.params import MicroParams

BOX = Path(__file__).parent / "data" / "box_50x50x50mm_dmin5.5mm_seed0.h5"


@pytest.fixture(scope="module")
def cylinder():
    return cylinder_sample(load_sample(BOX), 0.05)


# --- fits on exact synthetic data -------------------------------------------------------

def test_friction_fit_recovers_phi_and_cohesion():
    s = np.array([0.5, 1.0, 2.0, 3.0])
    fit = measure.fit_friction(s, 0.3 + np.tan(np.radians(31.0)) * s)
    assert fit["friction_deg"] == pytest.approx(31.0, abs=1e-9)
    assert fit["cohesion_MPa"] == pytest.approx(0.3, abs=1e-12) and fit["r2"] == pytest.approx(1.0)
    one = measure.fit_friction([2.0], [1.0])  # one normal stress: the secant angle, said so
    assert one["friction_deg"] == pytest.approx(math.degrees(math.atan(0.5)), abs=1e-12)
    assert "secant" in one["friction_method"]
    with pytest.raises(ValueError, match="normal stresses must be finite and > 0"):
        measure.fit_friction([-1.0, 1.0], [0.5, 0.5])


def test_B_fit_and_closure_curve_from_the_exact_law():
    # The modified smooth joint above sigma*: sigma = sigma* exp(B c - 1); the intact rock
    # linear; the jointed platen displacement = rock + joint closure at equal stress.
    B, s_star, k_rock = 31e3, 0.13e6, 5e9
    sig = np.linspace(0.01e6, 3e6, 4000)
    c = (1 + np.log(sig / s_star)) / B
    intact = {"axial_stress_Pa": sig, "axial_displacement_m": sig / k_rock}
    jointed = {"axial_stress_Pa": sig, "axial_displacement_m": sig / k_rock + c}
    grid, closure = closure_curve(intact, jointed)
    exact = (1 + np.log(grid / s_star)) / B
    # Linear interpolation of the log curve: error h^2 |c''| / 8 < 3e-10 m above 0.1 MPa.
    use = grid > 0.1e6
    assert np.allclose(closure[use], exact[use], rtol=0, atol=1e-9)
    fit = measure.fit_B(grid, closure, 0.3e6, 3e6)
    assert fit["B_per_mm"] == pytest.approx(31.0, rel=1e-4) and fit["r2"] > 0.99999


# --- direct shear (simulation, ~200 particles) -----------------------------------------

@pytest.fixture(scope="module")
def sheared(cylinder, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    # A row every 80 steps (~50 rows over 1 mm): the host work per row, not the steps,
    # dominates runs this small.
    r0 = direct_shear(cylinder, MicroParams(), 0.2, shear_displacement_m=1.0e-3, record_every=80, out=out)
    p10 = dataclasses.replace(MicroParams(), joint_dilation_deg=10.0)
    r10 = direct_shear(cylinder, p10, 0.2, shear_displacement_m=1.0e-3, record_every=80)
    return r0, r10


def test_direct_shear_follows_coulomb_on_the_joint(sheared):
    r0, _ = sheared
    sh = r0.rows["shear"]
    late = sh["shear_displacement_m"] > 0.5e-3  # every contact slips by then (K_s ~ 0.5 GPa/m)
    ratio = sh["shear_force_N"][late] / sh["normal_force_N"][late]
    # mu_J = 0.5; measured median 0.5000 (rows 0.488-0.506: contacts renew as the halves slide).
    assert np.median(ratio) == pytest.approx(0.5, abs=0.01)
    # The peak is the largest row, start-of-shear noise included (measured 0.520).
    assert r0.summary["peak_ratio"] == pytest.approx(0.5, abs=0.05)
    assert abs(r0.summary["normal_MPa"] - np.mean(sh["normal_stress_Pa"][late]) / 1e6) < 0.01 * 0.2
    with h5py.File(r0.path) as f:  # the result file is complete and holds the rows
        assert f.attrs["complete"] and "shear_stress_Pa" in f["stages/shear"]
        assert f["stages/shear/shear_stress_Pa"].shape[0] == sh["step"].size


def test_dilation_angle_lifts_the_upper_block_by_tan_psi(sheared):
    r0, r10 = sheared
    def rate(r):
        sh = r.rows["shear"]
        late = sh["shear_displacement_m"] > 0.5e-3
        return np.polyfit(sh["shear_displacement_m"][late], sh["normal_displacement_m"][late], 1)[0]
    # psi = 0: no dilation beyond the contacts' renewal (measured slope -0.003); psi = 10 deg:
    # tan(psi) = 0.176 per unit slip, less what the renewing contacts take (measured 0.157).
    assert abs(rate(r0)) < 0.03
    assert rate(r10) == pytest.approx(math.tan(math.radians(10.0)), rel=0.25)


def test_interrupted_direct_shear_leaves_a_valid_partial_file(cylinder, sheared, tmp_path):
    # record_every = 80 as in ``sheared`` (the compiled step is reused); one row, then stop.
    with pytest.raises(RuntimeError, match="normal load did not settle in 80 steps"):
        direct_shear(cylinder, MicroParams(), 0.2, shear_displacement_m=1e-3, record_every=80,
                        normal_max_steps=80, out=tmp_path)
    (path,) = tmp_path.glob("direct-shear_*.h5")
    with h5py.File(path) as f:
        assert not f.attrs["complete"] and f["stages/normal/normal_stress_Pa"].shape == (1,)


# --- joint normal stiffness (simulation) ----------------------------------------------

def test_joint_normal_gives_log_linear_closure(cylinder):
    # 50 mm high cylinder, to 0.6 MPa at 1/s (quick; the 100 mm one to 1.2 MPa at 0.2/s
    # gives 32.5 /mm, docs/joints.md). Every joint contact follows sigma* exp(B c - 1), so
    # the cylinder's ln(sigma)-closure slope is the contact law's B = 31 /mm (measured 30.8).
    r = joint_normal(cylinder, MicroParams(), max_stress_MPa=0.6, strain_rate=1.0, record_every=50)
    s = r.summary
    assert s["B_per_mm"] == pytest.approx(31.0, rel=0.2) and s["r2"] > 0.999
    assert s["closure_at_top_mm"] > 0 and s["intact_ended_by"] == s["jointed_ended_by"] == "max_stress"


def test_calibration_objective_measures_B_and_its_derivatives(cylinder):
    """The calibration's B path (``calibrate.objective.LabMeasure``) on the same cylinder
    and settings as above (one compiled program). Above sigma* = k_n,min / B^J every joint
    contact follows sigma* exp(B^J c - 1), so the macro B is B^J: the objective's
    d ln B / d ln B^J (the calibration's 3 % forward difference) is 1 and B does not
    depend on k_n,min^J (measured 1.02 and -0.013, per unit ln p). A soft joint (B^J = 1 /mm,
    k_n,min 0.2 GPa/m: closure of 2 mm) is measured with the calibration's 10 % strain limit;
    at the test's own 2 % the jointed run stops short, where the fit is a floor of the
    test whatever the joint: unmeasured (NaN), not a B."""
    from calibrate.jacobian import SecantJacobian
    from calibrate.objective import LabMeasure, Objective
    from calibrate.space import Space
    from calibrate.targets import target
    kw = dict(max_stress_MPa=0.6, strain_rate=1.0, record_every=50)
    m = LabMeasure(["B_per_mm"], cylinders={"joint_normal": [cylinder]}, joint_kw=kw)
    obj = Objective((target("B_per_mm"),), Space(("joint_B", "joint_k_n"), MicroParams()), m)
    ev = obj(obj.space.u0())
    jac = SecantJacobian(obj, h=0.03)
    jac.estimate(ev)
    d = jac.property_derivatives(ev)["B_per_mm"]
    B = ev.properties[0]
    assert B == pytest.approx(31.0, rel=0.2)
    assert d["joint_B"] / B == pytest.approx(1.0, abs=0.1) and abs(d["joint_k_n"] / B) < 0.05
    # A soft joint: B^J = 1 /mm, k_n,min 0.2 GPa/m closes by ~2.1 mm up to 0.6 MPa (1 mm
    # on the linear branch up to sigma* = k_n,min / B^J = 0.2 MPa, ln(3) / B^J above), past
    # the test's own 2 % of the cylinder's height.
    soft_joint = dataclasses.replace(MicroParams(), joint_B=1000.0, joint_k_n=0.2e9)
    soft = m(soft_joint, 0).properties["B_per_mm"]
    # With the calibration's 10 % limit it is measured: the fit over 0.18-0.6 MPa lies on
    # the log-linear branch (slope B^J) but for its lowest part, where the linear branch's
    # d ln sigma / dc = k_n,min / sigma <= 0.2 GPa/m / 0.18 MPa = 1.11 /mm; the macro B
    # follows B^J to a few % (31 /mm: 30.8-33), hence 10 % either way.
    assert 0.9 * 1.0 <= soft <= 1.1 * 0.2e9 / 0.18e6 / 1e3
    short = LabMeasure(["B_per_mm"], cylinders={"joint_normal": [cylinder]}, joint_kw=kw,
                       joint_normal_strain_limit=0.02)
    assert math.isnan(short(soft_joint, 0).properties["B_per_mm"])


# --- CLI --------------------------------------------------------------------------------

@pytest.mark.parametrize("args, needle", [
    (["test", "direct-shear", "--normal", "-1"], "--normal must be a finite number > 0"),
    (["test", "direct-shear"], "direct-shear needs --normal"),
    (["test", "triaxial", "--s3", "1", "--joints", "030/95"], "dip 95 deg is outside 0-90"),
    (["test", "triaxial", "--s3", "1", "--joints", "030/15", "--spacing", "0"], "--spacing must be a finite number > 0"),
    (["test", "triaxial", "--s3", "1", "--joints", "030-15"], "not of the form 'dip direction/dip'"),
    (["test", "polyaxial", "--s3", "1", "--joints", "030/15,"], "not of the form 'ddd/dd"),
    (["test", "joint-normal", "--normal", "1"], "takes no --normal (--normal works with direct-shear)"),
    (["test", "brazilian", "--joints", "030/15"], "--joints works with"),
    (["test", "triaxial", "--s3", "1", "--no-jsc"], "--no-jsc needs joints"),
])
def test_cli_bad_input_exits_2_with_one_line(args, needle, tmp_path, capsys):
    try:
        rc = cli.main([*args, "--out", str(tmp_path)])
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and needle in lines[0], err


def test_cli_joints_parse_with_commas_and_plus():
    class A:
        joints, spacing, count = "030/15,075/45", 42.0, 3
    sets = cli_joint_sets(A)
    assert [(s.dip_direction_deg, s.dip_deg, s.spacing_m, s.count) for s in sets] == [
        (30.0, 15.0, 0.042, 3), (75.0, 45.0, 0.042, 3)]
    A.joints = "030/15+075/45"
    assert cli_joint_sets(A) == sets


def test_cli_direct_shear_json(tmp_path, monkeypatch, capsys, sheared):
    monkeypatch.chdir(tmp_path)  # the CLI's sample cache is results/samples under the cwd
    cache = tmp_path / "results" / "samples"
    cache.mkdir(parents=True)
    shutil.copy(BOX, cache / BOX.name)
    # Rows every 80 steps as in ``sheared``: the compiled step is reused.
    monkeypatch.setattr(ds, "direct_shear", functools.partial(direct_shear, record_every=80))
    rc = cli.main(["test", "direct-shear", "--normal", "0.2", "--displacement", "0.3", "--json", "--out", "o"])
    out, err = capsys.readouterr()
    assert rc == 0 and err == ""  # --json: no progress bar
    res = json.loads(out)
    for k in ("friction_deg", "friction_method", "peak_shear_MPa", "shear_stiffness_GPa_per_m", "result_file"):
        assert k in res
    assert "secant" in res["friction_method"]
    with h5py.File(tmp_path / res["result_file"][0]) as f:
        assert f.attrs["complete"]


def test_cli_intact_peak_reads_only_the_complete_file_of_the_same_settings(tmp_path):
    from jaxdem.lab.compression import result_path, run_settings

    s = load_sample(Path(__file__).parent / "data" / "cube_N300_seed0.h5")  # any sample: only its settings count
    js = cli_joint_sets(argparse.Namespace(joints="030/15", spacing=42.0, count=3))
    jointed = run_settings("triaxial", s, MicroParams(), 1.0, 1.0, 0.1, js, True)
    f = result_path(tmp_path, run_settings("triaxial", s, MicroParams(), 1.0, 1.0, 0.1))
    assert intact_peak(tmp_path, jointed) is None  # no file
    with h5py.File(f, "w") as h:
        h.attrs["complete"] = False
        h.attrs["summary"] = json.dumps({"peak_MPa": 7.5})
    assert intact_peak(tmp_path, jointed) is None  # interrupted run
    with h5py.File(f, "a") as h:
        h.attrs["complete"] = True
    assert intact_peak(tmp_path, jointed) == 7.5
    assert "_j030-15_" in result_path(tmp_path, jointed).name and result_path(tmp_path, jointed) != f
    # Other stresses, other parameters, another loading rate: another key, never this file.
    assert intact_peak(tmp_path, run_settings("triaxial", s, MicroParams(), 2.0, 2.0, 0.1, js, True)) is None
    assert intact_peak(tmp_path, run_settings("triaxial", s, MicroParams(friction=0.0), 1.0, 1.0, 0.1, js)) is None
    assert intact_peak(tmp_path, run_settings("triaxial", s, MicroParams(), 1.0, 1.0, 0.2, js, True)) is None


def test_box_radii_fill_the_box_volume_and_bad_sizes_are_refused():
    from jaxdem import genesis

    size = (0.05, 0.05, 0.10)
    r = genesis.radii_for(None, 0.0055, np.asarray(size), 1.66, 0.37, np.random.default_rng(0))
    assert np.sum(4 / 3 * np.pi * r**3) == pytest.approx(0.63 * 0.05 * 0.05 * 0.10, rel=1e-12)
    cube = genesis.radii_for(300, None, 0.16, 1.66, 0.37, np.random.default_rng(0))
    assert np.array_equal(cube, genesis.radii_for(300, None, np.full(3, 0.16), 1.66, 0.37, np.random.default_rng(0)))
    with pytest.raises(ValueError, match="sample size must be three positive edges"):
        genesis.generate(n_particles=10, size=(0.05, -0.05, 0.1))
    box = load_sample(BOX)  # made by generate(size=(0.05, 0.05, 0.05), d_min=5.5 mm)
    assert box.report["d_min_m"] == pytest.approx(0.0054, abs=2e-4)
    assert np.allclose(box.report["edge_m"], 0.0514, atol=5e-4)  # servo to 0.056 MPa expands it 3 %


@pytest.mark.parametrize("limit", [0.0, -0.1, float("nan")])
def test_joint_normal_strain_limit_must_be_positive(cylinder, limit):
    from jaxdem.lab.joint_normal import joint_normal
    with pytest.raises(ValueError, match="strain limit must be"):
        joint_normal(cylinder, strain_limit=limit)


def test_the_calibration_stops_its_joint_normal_test_at_its_own_strain_limit():
    """The objective's joint normal runs stop at JOINT_NORMAL_STRAIN_LIMIT (not the test's
    2 %), and it is part of the problem a history must match to resume."""
    from calibrate.objective import JOINT_NORMAL_STRAIN_LIMIT, LabMeasure
    m = LabMeasure(["B_per_mm"], particles=300)
    assert m.describe()["joint_normal_strain_limit"] == JOINT_NORMAL_STRAIN_LIMIT > 0.02
    assert "joint_normal_strain_limit" not in LabMeasure(["E_GPa"], particles=300).describe()
