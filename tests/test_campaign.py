"""The database campaign (jaxdem.campaign) on a tiny plan: the intact block and one joint
system, the UCS test and sigma_3 = 0.2 UCS, sigma_2 steps of 1 UCS, 300 particles, a
strain rate of 1 /s (fast, not converged: these tests check the plan, the Dask
dependencies, resume and the table, not strengths), on a LocalCluster of threads of
this process (processes=False: the compiled programs are shared). The campaign takes its
sample from the cache folder results/samples under the cwd: the module runs in a folder
whose cache holds the suite's 300-particle cube (tests/data; conftest.cube_cache_cwd), so
that its runs compile the shapes the other lab tests compile."""
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jaxlib
import numpy as np
import pytest

import jaxdem  # noqa: F401  (float64; first, so its XLA flags precede the backend that criteria's imports start)
from criteria import data as cdata
from criteria.cli import main as criteria_main
from criteria.plan import SIGMA2_STEP, SIGMA3_FRACTIONS
from criteria.fracture_tensor import fracture_tensor, principal_components
from criteria.joints import parse_system
from criteria.synthetic import PAPER_SYSTEMS
from jaxdem.campaign import manifest, table
from jaxdem.campaign.plan import INTACT, PAPER_PLAN, load_plan
from jaxdem.campaign.runner import BIAXIAL, FailOn, run_campaign
from jaxdem.io import load_sample
from jaxdem.cli import main as jaxdem_main
from jaxdem.params import MicroParams
from jaxdem.provenance import run_key

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data" / "cube_N300_seed0.h5"
SYSTEM = "030/45+075/60"  # and record_every = 40: the programs test_stress_control and test_lab compile
STEP = 1.0  # sigma_2 step / UCS
pytestmark = pytest.mark.usefixtures("cube_cache_cwd")
TINY = f"""[plan]
sigma3_fractions = [0.2]
sigma2_step_fraction = {STEP}
max_sigma2_steps = 3
[blocks]
systems = ["{SYSTEM}"]
[loading]
particles = 300
strain_rate_per_s = 1.0
record_every = 40
"""


@pytest.fixture(scope="module")
def client():
    from dask.distributed import Client

    from jaxdem.campaign.runner import local_cluster

    with local_cluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        with Client(cluster) as c:
            yield c


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, client, cube_cache_cwd):
    d = tmp_path_factory.mktemp("campaign")
    (d / "tiny.toml").write_text(TINY)
    plan = load_plan(d / "tiny.toml")
    r = run_campaign(plan, MicroParams(), d / "run", client, progress=False)
    return plan, d, r


def _rows(path):
    return table.read(path)


def _f(x):
    return float(x) if x != "" else None


def test_worker_processes_compute_in_float64():
    """LocalCluster worker processes start by spawn (JAX is not fork-safe) and import
    jaxdem with the campaign's functions, so they compute in float64, and a result's
    ``environment`` is the worker's: it inherits this process's XLA_FLAGS."""
    from dask.distributed import Client, LocalCluster

    from jaxdem.campaign.runner import check_workers

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster) as c:
            assert list(check_workers(c).values()) == ["float64"]
            assert c.submit(os.getpid).result() != os.getpid()
            from jaxdem.provenance import environment
            assert list(c.run(environment).values()) == [environment()]


def test_the_default_plan_is_the_papers():
    p = load_plan()
    assert p.source == str(PAPER_PLAN) and p.systems == PAPER_SYSTEMS and p.sigma3_fractions == SIGMA3_FRACTIONS
    assert p.sigma2_step_fraction == SIGMA2_STEP == 0.2 and p.joint_spacing_m == 0.042 and p.joints_per_set == 3
    assert p.blocks[0] == INTACT and len(p.blocks) == 13


def test_tiny_plan_table_rows_schema_and_biaxial_gate(tiny):
    plan, d, r = tiny
    rows = _rows(r.table)
    assert tuple(rows[0]) == table.HEADER and table.HEADER[:8] == cdata.COLUMNS
    assert r.counts == {"done": len(rows), "failed": 0, "blocked": 0, "capped": 0}
    ucs = _f(rows[0]["sigma1_MPa"])
    assert rows[0]["system"] == INTACT and rows[0]["test"] == "uniaxial" and _f(rows[0]["sigma3_MPa"]) == 0
    s3 = 0.2 * ucs
    assert (plan.particles, plan.seed) == (300, 0)
    box = load_sample(DATA)
    F = [float(x) for x in principal_components(fracture_tensor(parse_system(SYSTEM, 0.042, 3), box.box_lo, box.box_hi))]
    for block in (INTACT, SYSTEM):
        mine = [w for w in rows if w["system"] == block and w["sigma3_MPa"] != "0.0"]
        assert all(_f(w["sigma3_MPa"]) == pytest.approx(s3, rel=1e-15) for w in mine)
        biax = [w for w in mine if w["test"] == "biaxial"]
        assert len(biax) == 1 and biax[0]["sigma1_MPa"] == biax[0]["sigma2_MPa"]  # sigma_2 follows sigma_1
        sb = _f(biax[0]["sigma1_MPa"])
        # The gate, counted here step by step: sigma_2 = sigma_3 + k UCS while below sigma_b.
        expect, k = [], 0
        while s3 + k * STEP * ucs < sb:
            expect.append(s3 + k * STEP * ucs)
            k += 1
        got = [_f(w["sigma2_MPa"]) for w in mine if w["test"] != "biaxial"]
        assert got == pytest.approx(expect, rel=1e-15) and len(got) >= 1
        assert [w["test"] for w in mine] == ["triaxial"] + ["polyaxial"] * (len(expect) - 1) + ["biaxial"]
        for w in mine + (rows[:1] if block == INTACT else []):
            assert _f(w["sigma_c_MPa"]) == ucs and w["status"] == "done" and w["peak_reached"] == "true"
            assert [_f(w[c]) for c in ("F11", "F22", "F33")] == (
                pytest.approx(F, rel=1e-9) if block else [0.0, 0.0, 0.0])
    intact = {(w["sigma2_MPa"], w["sigma3_MPa"]): w for w in rows if w["system"] == INTACT}
    for w in rows:
        if w["system"] == INTACT:
            assert w["sigma_I_MPa"] == w["sigma1_MPa"] and w["sigma_I_source"] == "self"
        elif w["test"] != "biaxial":  # the intact test at the same (sigma_2, sigma_3)
            assert w["sigma_I_MPa"] == intact[(w["sigma2_MPa"], w["sigma3_MPa"])]["sigma1_MPa"]
            assert w["sigma_I_source"] == "test"
        else:  # sigma_2 = its own strength: between the intact tests at its sigma_3 that bracket it
            pts = sorted((_f(v["sigma2_MPa"]), _f(v["sigma1_MPa"])) for v in intact.values()
                         if v["sigma3_MPa"] == w["sigma3_MPa"])
            s2 = _f(w["sigma2_MPa"])
            (x0, y0), (x1, y1) = next((a, b) for a, b in zip(pts, pts[1:]) if a[0] <= s2 <= b[0])
            assert w["sigma_I_source"] == "interpolated"
            assert _f(w["sigma_I_MPa"]) == pytest.approx(y0 + (y1 - y0) * (s2 - x0) / (x1 - x0), rel=1e-12)
    # One result file per row, keyed by the run key of its settings; the manifest indexes them all.
    m = json.loads(r.manifest.read_text())
    assert sorted(m["tests"]) == sorted(w["key"] for w in rows) and len({w["key"] for w in rows}) == len(rows)
    for w in rows:
        res = json.loads((r.table.parent / w["result_file"]).read_text())
        assert res["key"] == w["key"] == run_key(res["settings"]) and res["attempts"] == 1
        assert res["summary"]["peak_MPa"] == _f(w["sigma1_MPa"])
        # What computed it (the workers are threads of this process: its environment).
        assert res["environment"] == {"jax": jax.__version__, "jaxlib": jaxlib.__version__,
                                      "xla_flags": os.environ.get("XLA_FLAGS", "")}


def test_the_manifest_key_changes_with_every_setting_that_decides_a_result(tiny):
    plan, *_ = tiny
    spec = manifest.TestSpec(SYSTEM, "triaxial", 0.7, 0.7, 0, 0)
    base = manifest.key(spec, plan, MicroParams())
    assert base == manifest.key(dataclasses.replace(spec), dataclasses.replace(plan), MicroParams())
    changed = [manifest.key(spec, plan, MicroParams(friction=0.61)),
               manifest.key(spec, plan, MicroParams(joint_B=30e3)),
               manifest.key(dataclasses.replace(spec, sigma3_MPa=0.7000001), plan, MicroParams()),
               manifest.key(dataclasses.replace(spec, block="030/30"), plan, MicroParams()),
               manifest.key(spec, dataclasses.replace(plan, particles=1000), MicroParams()),
               manifest.key(spec, dataclasses.replace(plan, seed=1), MicroParams()),
               manifest.key(spec, dataclasses.replace(plan, strain_rate_per_s=0.1), MicroParams()),
               manifest.key(spec, dataclasses.replace(plan, joint_spacing_m=0.04), MicroParams()),
               manifest.key(spec, dataclasses.replace(plan, record_every=20), MicroParams()),
               manifest.key(spec, dataclasses.replace(plan, rate_schedule_fast=3.0), MicroParams())]
    assert len({base, *changed}) == 1 + len(changed)
    # Every field decides the key, but those added after results were keyed (ADDED_LATER)
    # are left out at the value that reproduces those results, so that their keys stay valid.
    from jaxdem.params import ADDED_LATER
    assert set(manifest.settings(spec, plan, MicroParams())["params"]) == {
        f.name for f in dataclasses.fields(MicroParams)} - set(ADDED_LATER)
    later = {n: manifest.key(spec, plan, MicroParams(**{n: 0.9 * v})) for n, v in ADDED_LATER.items()}
    assert len({base, *changed, *later.values()}) == 1 + len(changed) + len(later)


def test_an_intact_tests_key_leaves_out_the_joint_and_nothing_else(tiny):
    plan, *_ = tiny
    intact = manifest.TestSpec(INTACT, "triaxial", 0.7, 0.7, 0, 0)
    jointed = dataclasses.replace(intact, block=SYSTEM)
    joint = MicroParams(joint_B=30e3, joint_k_n=1e9, joint_k_s=2e9, joint_friction=0.4, joint_dilation_deg=5.0,
                        joint_radius_multiplier=0.9)
    assert manifest.key(intact, plan, joint) == manifest.key(intact, plan, MicroParams())
    assert manifest.key(jointed, plan, joint) != manifest.key(jointed, plan, MicroParams())
    assert manifest.key(intact, plan, MicroParams(friction=0.61)) != manifest.key(intact, plan, MicroParams())
    kept = set(manifest.settings(intact, plan, MicroParams())["params"])
    from jaxdem.params import ADDED_LATER
    assert kept == {f.name for f in dataclasses.fields(MicroParams) if not f.name.startswith("joint_")} - set(ADDED_LATER)


def test_the_table_round_trips_into_criteria(tiny, capsys):
    _, _, r = tiny
    rows = _rows(r.table)
    data = cdata.load(r.table)
    assert data.n == len(rows) and data.left_out == () and data.system == tuple(w["system"] for w in rows)
    for col, field in zip(cdata.COLUMNS, ("sigma1", "sigma2", "sigma3", "sigma_I", "sigma_c", "F11", "F22", "F33")):
        scale = 1e6 if col.endswith("_MPa") else 1.0
        np.testing.assert_allclose(np.asarray(getattr(data, field)) / scale, [float(w[col]) for w in rows], rtol=1e-15)
    # The fits take the jointed rows (intact ones have F = 0): 2 here, too few for any criterion,
    # which `fit --criterion all` says per criterion and one criterion's fit refuses in one line.
    jointed = sum(w["system"] != "" for w in rows)
    assert criteria_main(["fit", str(r.table), "--criterion", "all", "--json"]) == 0
    fitted = json.loads(capsys.readouterr().out)
    assert fitted["n_jointed"] == jointed == 2 and all(f["n"] == jointed for f in fitted["fits"].values())
    assert all(not f["determined"] and "too few" in f["reason"] for f in fitted["fits"].values())
    assert criteria_main(["fit", str(r.table), "--criterion", "eq14", "--method", "gd", "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "2 tests are too few to fit 2 coefficients of eq14" in err[0]


def test_resume_after_sigkill_loses_and_duplicates_nothing(tiny, client, cube_cache_cwd):
    plan, d, r = tiny
    out = d / "killed"
    cmd = [sys.executable, "-m", "jaxdem", "campaign", str(d / "tiny.toml"), "--in-process", "--workers", "1",
           "--threads-per-worker", "1", "--out", str(out), "--json"]
    p = subprocess.Popen(cmd, cwd=cube_cache_cwd, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        # Killed once two tests have ended: the rest (4 of the 6) are cut short or not started.
        while len(list((out / manifest.RESULTS).glob("*.json"))) < 2 and time.monotonic() < deadline \
                and p.poll() is None:
            time.sleep(0.05)
        assert p.poll() is None, "the campaign ended before it could be killed"
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
    finally:
        if p.poll() is None:
            p.kill()
    before = {f.name: f.read_bytes() for f in (out / manifest.RESULTS).glob("*.json")}
    total = len(_rows(r.table))
    assert 2 <= len(before) < total and not (out / table.TABLE).exists()
    resumed = run_campaign(plan, MicroParams(), out, client, progress=False)
    assert resumed.table.read_text() == r.table.read_text()  # the same table as the uninterrupted run
    assert resumed.resumed == len(before)  # read, not run (and left out of the progress bar's rate)
    after = {f.name: f.read_bytes() for f in (out / manifest.RESULTS).glob("*.json")}
    assert len(after) == total and all(after[k] == v for k, v in before.items())  # finished ones not rerun
    assert not list((out / manifest.RESULTS).glob(".*.tmp"))


def test_table_so_far_of_a_campaign_still_running(tiny, tmp_path, capsys):
    """--table-so-far runs nothing: on a finished campaign it writes the campaign's own table;
    with the jointed block's biaxial result gone (the gate not ended yet) that block's rows
    are left out, even those whose results exist (their stresses wait on the gate), and
    counted pending; the intact rows stay as they were. With the intact gate gone as well,
    the jointed tests that ended wait for sigma_I. No campaign there, or the options of
    another campaign: one line, exit 2."""
    from jaxdem.campaign.runner import results_so_far

    plan, d, r = tiny
    full = r.table.read_text()
    assert table.write(tmp_path / "all.csv", table.build(results_so_far(plan, MicroParams(), r.table.parent),
                                                         plan)).read_text() == full
    out = tmp_path / "running"
    shutil.copytree(r.table.parent / manifest.RESULTS, out / manifest.RESULTS)
    rows = _rows(r.table)
    gate = next(w for w in rows if w["system"] == SYSTEM and w["test"] == "biaxial")
    (out / gate["result_file"]).unlink()
    args = ["campaign", str(d / "tiny.toml"), "--out", str(out), "--table-so-far", "--json"]
    assert jaxdem_main(args) == 0
    res = json.loads(capsys.readouterr().out)
    intact = [w for w in rows if w["system"] == INTACT]
    assert res["counts"] == {"done": len(intact), "failed": 0, "blocked": 0, "capped": 0, "waiting": 0, "pending": 2}
    assert _rows(Path(res["table"])) == intact and Path(res["table"]).name == table.TABLE_SO_FAR
    assert len(list((out / manifest.RESULTS).glob("*.json"))) == len(rows) - 1  # nothing run
    assert jaxdem_main(["campaign", str(d / "tiny.toml"), "--out", str(tmp_path / "none"), "--table-so-far"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none: no campaign results there" in err[0]
    # The intact biaxial result gone too: only the UCS test is an intact test ended, so the
    # jointed rows, whose sigma_I needs the intact tests, have ended but wait for it.
    out2 = tmp_path / "intact_gate_running"
    shutil.copytree(r.table.parent / manifest.RESULTS, out2 / manifest.RESULTS)
    ibx = next(w for w in rows if w["system"] == INTACT and w["test"] == "biaxial")
    (out2 / ibx["result_file"]).unlink()
    assert jaxdem_main(["campaign", str(d / "tiny.toml"), "--out", str(out2), "--table-so-far", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    got = _rows(Path(res["table"]))
    assert [(w["system"], w["test"], w["status"]) for w in got] == [(INTACT, "uniaxial", "done")] + [
        (SYSTEM, w["test"], "waiting") for w in rows if w["system"] == SYSTEM]
    assert res["counts"]["pending"] == 2 and res["counts"]["failed"] == 0
    # Another resolution than the campaign's: its keys match nothing; said, not an empty table.
    assert jaxdem_main(["campaign", str(d / "tiny.toml"), "--particles", "500", "--out", str(out),
                        "--table-so-far"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none of its results is this plan's UCS test" in err[0] and "500 particles" in err[0]


def test_a_failed_test_is_retried_once_reported_and_kept_in_the_table(tiny, client):
    plan, d, r = tiny
    out = d / "failing"
    shutil.copytree(r.table.parent / manifest.RESULTS, out / manifest.RESULTS)
    rows = _rows(r.table)
    tri = next(w for w in rows if w["system"] == SYSTEM and w["test"] == "triaxial")
    (out / tri["result_file"]).unlink()
    failed = run_campaign(plan, MicroParams(), out, client, progress=False, fail=FailOn(f"{SYSTEM} triaxial"))
    frows = _rows(failed.table)
    assert failed.counts == {"done": len(rows) - 1, "failed": 1, "blocked": 0, "capped": 0} and len(frows) == len(rows)
    bad = next(w for w in frows if w["key"] == tri["key"])
    assert bad["status"] == "failed" and "InjectedFailure" in bad["cause"] and "attempt 2" in bad["cause"]
    assert bad["sigma1_MPa"] == "" and bad["sigma3_MPa"] == tri["sigma3_MPa"]
    res = json.loads((out / bad["result_file"]).read_text())
    assert res["attempts"] == 2 and len(res["causes"]) == 2 and "attempt 1" in res["causes"][0]
    data = cdata.load(failed.table)  # criteria leaves the failed row out and says which
    assert data.n == len(rows) - 1 and data.left_out == (frows.index(bad) + 1,)
    # A rerun keeps the failure; --retry-failed runs it again, retried once after a first failure.
    again = run_campaign(plan, MicroParams(), out, client, progress=False)
    assert again.table.read_text() == failed.table.read_text()
    fixed = run_campaign(plan, MicroParams(), out, client, progress=False, retry_failed=True,
                         fail=FailOn(f"{SYSTEM} triaxial", times=1))
    assert fixed.table.read_text() == r.table.read_text()
    assert json.loads((out / bad["result_file"]).read_text())["attempts"] == 2


def test_sigma_I_between_intact_tests_not_bridged_nor_extrapolated(tiny):
    """sigma_I between the two intact tests at the row's sigma_3 that bracket its sigma_2,
    on their straight line, only when they are at most a plan step apart (a missing test is
    not bridged) and only inside their range; a jointed biaxial row stronger than the intact
    biaxial test (outside the range) gets Modified Lade instead."""
    rows = [{"sigma3_MPa": 1.0, "sigma2_MPa": x, "sigma1_MPa": y} for x, y in ((1.0, 5.0), (3.0, 7.0), (3.5, 3.5))]
    at = table._interpolator(rows, step_MPa=2.0)
    assert at(2.0, 1.0) == 6.0 and at(3.25, 1.0) == 5.25 and at(1.0, 1.0) == 5.0
    assert at(0.5, 1.0) is None and at(3.6, 1.0) is None and at(2.0, 2.0) is None  # outside, or another sigma_3
    dup = table._interpolator(rows[:1] + rows, step_MPa=2.0)  # two tests at one sigma_2: no line through them
    assert dup(1.0, 1.0) is None and dup(2.0, 1.0) == 6.0
    assert table._interpolator(rows, step_MPa=1.5)(2.0, 1.0) is None and table._interpolator(rows, 1.5)(3.2, 1.0) == pytest.approx(5.6)
    plan, d, r = tiny
    results = [json.loads(f.read_text()) for f in sorted((r.table.parent / manifest.RESULTS).glob("*.json"))]
    intact_biax = next(x for x in results if x["spec"]["block"] == INTACT and x["spec"]["kind"] == "biaxial")
    j = next(n for n, x in enumerate(results) if x["spec"]["block"] == SYSTEM and x["spec"]["kind"] == "biaxial")
    stronger = dict(results[j], summary={**results[j]["summary"], "peak_MPa": intact_biax["summary"]["peak_MPa"] * 1.01})
    w = next(w for w in table.build(results[:j] + [stronger] + results[j + 1:], plan) if w["key"] == stronger["key"])
    assert w["sigma_I_source"] == "lade" and w["sigma_I_MPa"] > w["sigma2_MPa"]
    # Only intact strengths serve: with the intact polyaxial tests not at their peak, 3 are left
    # (the UCS, triaxial and biaxial tests), too few for Lade (4: more than its 2 coefficients
    # + 1): that row fails, said, and nothing crashes.
    def changed(x):
        if x["key"] == stronger["key"]:
            return stronger
        if x["spec"]["block"] == INTACT and x["spec"]["kind"] == "polyaxial":
            return dict(x, summary={**x["summary"], "peak_reached": False})
        return x
    rows = table.build([changed(x) for x in results], plan)
    assert sum(w["system"] == INTACT and w["peak_reached"] is not False for w in rows) == 3
    w = next(w for w in rows if w["key"] == stronger["key"])
    assert w["status"] == "failed" and "fewer than 4 intact tests" in w["cause"]


def test_a_peak_below_sigma2_is_a_failed_row_not_a_broken_table(tiny, tmp_path):
    """A done test whose peak sigma_1 is below its sigma_2 (a block with no strength left
    above sigma_2) is no strength datum: its row says failed with the cause, and the table
    still loads into criteria (which refuses sigma_1 < sigma_2) with that row left out."""
    plan, d, r = tiny
    results = [json.loads(f.read_text()) for f in sorted((r.table.parent / manifest.RESULTS).glob("*.json"))]
    j = next(n for n, x in enumerate(results) if x["spec"]["block"] == SYSTEM and x["spec"]["kind"] == "triaxial")
    weak = dict(results[j], summary={**results[j]["summary"], "peak_MPa": results[j]["spec"]["sigma2_MPa"] * 0.99})
    b = next(n for n, x in enumerate(results) if x["spec"]["block"] == SYSTEM and x["spec"]["kind"] == "biaxial")
    weak_b = dict(results[b], summary={**results[b]["summary"], "peak_MPa": results[b]["spec"]["sigma3_MPa"] * 0.99})
    changed = {j: weak, b: weak_b}
    rows = table.build([changed.get(n, x) for n, x in enumerate(results)], plan)
    for bad, name in ((weak, "below sigma_2"), (weak_b, "below sigma_3")):
        w = next(w for w in rows if w["key"] == bad["key"])
        assert w["status"] == "failed" and w["sigma1_MPa"] == "" and name in w["cause"], w
    data = cdata.load(table.write(tmp_path / "t.csv", rows))
    assert data.n == len(rows) - 2 and len(data.left_out) == 2


def test_capped_and_blocked_rows_stay_in_the_table_with_their_cause(tiny, tmp_path):
    """A plan whose max_sigma2_steps cuts the sigma_2 tests gets a capped row; a test its
    failed gate left undecided a blocked row; criteria leaves both out and says which."""
    plan, d, r = tiny
    results = [json.loads(f.read_text()) for f in sorted((r.table.parent / manifest.RESULTS).glob("*.json"))]
    blocked = {"status": "blocked", "block": SYSTEM, "sigma3_index": 0, "step": 1, "cause": "not run: the gate failed"}
    rows = table.build(results + [blocked], dataclasses.replace(plan, max_sigma2_steps=1))
    n_intact = sum(w["system"] == INTACT and w["test"] in ("triaxial", "polyaxial") for w in _rows(r.table))
    capped = [w for w in rows if w["status"] == "capped"]
    assert [w["system"] for w in capped] == [INTACT] and f"{n_intact} tests lie under" in capped[0]["cause"]
    assert [w["cause"] for w in rows if w["status"] == "blocked"] == [blocked["cause"]]
    assert len(rows) == len(results) + 2
    path = table.write(tmp_path / "t.csv", rows)
    data = cdata.load(path)
    assert data.n == len(results) and len(data.left_out) == 2


def test_a_failed_gate_blocks_its_tests_with_one_row_per_sigma3(tmp_path):
    """The sigma_2 tests of a failed biaxial test say so once (their first step; the intact
    block's is k = 1 at sigma_3 = 0, its k = 0 being the UCS test); a failed UCS test blocks
    every biaxial test. Nothing runs (no result file)."""
    from jaxdem.campaign.plan import Plan
    from jaxdem.campaign.runner import campaign_test

    plan, kw = Plan(systems=(SYSTEM,)), dict(params=MicroParams(), out=str(tmp_path))
    ucs, bad = {"status": "done", "summary": {"peak_MPa": 4.0}}, {"status": "failed", "label": "x", "cause": "boom"}
    status = {(b, i, k): campaign_test(b, i, k, plan, ucs=ucs, gate=bad, **kw)["status"]
              for b in (INTACT, SYSTEM) for i in (0, 1) for k in range(3)
              if (b, i, k) != (INTACT, 0, 0)}  # the UCS test's slot: run_campaign submits no task there
    assert [key for key, v in status.items() if v == "blocked"] == [(INTACT, 0, 1), (INTACT, 1, 0), (SYSTEM, 0, 0),
                                                                    (SYSTEM, 1, 0)]
    assert set(status.values()) == {"blocked", "not planned"}
    r = campaign_test(SYSTEM, 2, -1, plan, ucs=bad, **kw)
    assert r["status"] == "blocked" and "UCS test" in r["cause"] and "boom" in r["cause"]
    assert not list(tmp_path.rglob("*.json"))


@pytest.mark.parametrize("text, where", [
    ("[plan]\nsigma3_fraction = [0.0]\n", "unknown key plan.sigma3_fraction"),
    ("[plan]\nsigma3_fractions = [0.0, 1.2]\n", "plan.sigma3_fractions[1] must be a number >= 0 and < 1, got 1.2"),
    ("[plan]\nsigma2_step_fraction = 0\n", "plan.sigma2_step_fraction must be a number > 0, got 0"),
    ("[blocks]\nsystems = [\"030/95\"]\n", "blocks.systems[0] '030/95'"),
    ("[loading]\nparticles = 2.5\n", "loading.particles must be a whole number >= 1, got 2.5"),
    ("[loading]\nstrain_rate_per_s = \"fast\"\n", "loading.strain_rate_per_s must be a number > 0, got 'fast'"),
    ("[loading]\nrate_schedule_fast = 0.5\n", "loading.rate_schedule_fast must be a number >= 1, got 0.5"),
    ("[loadng]\nseed = 1\n", "unknown section [loadng]"),
    ("[plan\n", "not valid TOML"),
])
def test_bad_plan_files_get_one_line_naming_file_and_key(tmp_path, capsys, text, where):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert jaxdem_main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"jaxdem: error: {path}: ") and where in err and "\n" not in err
    assert not (tmp_path / "out").exists()


def test_the_manifest_names_its_plan_and_parameters_so_that_another_checkout_reads_them(tmp_path):
    from jaxdem.params import params_path
    from jaxdem.provenance import shown_path

    assert shown_path(params_path("database-4000")) == "jaxdem/data/params/database-4000.toml"
    outside = tmp_path / "p.toml"
    outside.write_text("")
    assert shown_path(outside) == str(outside.resolve()) and shown_path("<defaults>") == "<defaults>"
    plan = dataclasses.replace(load_plan(None), particles=300)
    m = json.loads(manifest.write_manifest(tmp_path, plan, shown_path(params_path("database-4000")), {}, None, None).read_text())
    assert m["plan"] == "jaxdem/campaign/paper.toml" and m["params_fingerprint"] is None
    assert (ROOT / m["params"]).is_file() and (ROOT / m["plan"]).is_file()


def test_every_biaxial_test_starts_before_any_gated_test():
    """The paper's plan (13 blocks x 4 sigma_3: 52 biaxial tests; 3 gated tests each)
    submitted as the campaign
    submits it, each task recording when it starts, on ``local_cluster`` (one worker, one
    thread): the biaxial tests, priority 10, all start before the first gated test. On a
    scheduler with Dask's default worker-saturation the 52 form a root-ish group, wait in
    its queue and start after the gated tests of the first gates (docs/database.md)."""
    from dask.distributed import Client, Event, wait

    from jaxdem.campaign.runner import local_cluster, scheduler_queues, submit_plan

    def task(block, i, step, ucs=None, gate=None):  # (kind, when it started)
        if ucs is None:  # the UCS test waits until every task is submitted, as minutes-long tests do
            Event("submitted").wait(60)
        t = time.perf_counter()
        time.sleep(0.02)
        return "ucs" if ucs is None else "biaxial" if step == BIAXIAL else "gated", t

    plan = dataclasses.replace(load_plan(None), max_sigma2_steps=3)
    with local_cluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster:
        with Client(cluster) as c:
            assert not scheduler_queues(c)
            _, slots = submit_plan(c, plan, task)
            Event("submitted").set()
            wait(list(slots))
            started = [kind for kind, _ in sorted((f.result() for f in slots), key=lambda r: r[1])]
    biaxial = [n for n, kind in enumerate(started) if kind == "biaxial"]
    gated = [n for n, kind in enumerate(started) if kind == "gated"]
    assert started[0] == "ucs" and len(biaxial) == len(plan.blocks) * len(plan.sigma3_fractions) == 52
    assert len(started) == len(slots) and max(biaxial) < min(gated)


def test_a_folder_of_other_micro_parameters_is_refused(tiny, tmp_path, capsys):
    """The manifest records the parameters' fingerprint: the same folder with other
    parameters (here the rock's friction; an intact-only check would miss a joint's) is
    refused, one line, exit 2, before anything runs; its own parameters pass; a manifest
    written before fingerprints is not checked."""
    plan, d, r = tiny
    out = tmp_path / "camp"
    shutil.copytree(r.table.parent, out)
    m = json.loads((out / manifest.MANIFEST).read_text())
    assert m["params_fingerprint"] == manifest.params_fingerprint(MicroParams())
    for section, line in (("rock", "friction = 0.61"), ("joint", "k_s_GPa_per_m = 29.0")):
        other = tmp_path / f"{section}.toml"
        other.write_text(f"[{section}]\n{line}\n")
        for extra in (["--table-so-far"], ["--in-process", "--workers", "1"]):
            args = ["campaign", str(d / "tiny.toml"), "--out", str(out), "--params", str(other), *extra]
            assert jaxdem_main(args) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and "records other micro-parameters" in err[0], err
    assert jaxdem_main(["campaign", str(d / "tiny.toml"), "--out", str(out), "--table-so-far", "--json"]) == 0
    capsys.readouterr()
    del m["params_fingerprint"]
    (out / manifest.MANIFEST).write_text(json.dumps(m))
    assert jaxdem_main(["campaign", str(d / "tiny.toml"), "--out", str(out), "--params", str(other),
                        "--table-so-far", "--json"]) == 0


def test_a_rerun_that_reads_every_result_shows_no_rate(tiny, client, capsys, tmp_path):
    """Every test read from the earlier run's files: all counted as read, none in the
    progress bar's rate (tqdm shows '?' where a rate of file reads would have been)."""
    plan, _, r = tiny
    out = tmp_path / "again"
    shutil.copytree(r.table.parent / manifest.RESULTS, out / manifest.RESULTS)
    again = run_campaign(plan, MicroParams(), out, client, progress=True)
    bar = capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]
    assert again.resumed == len(_rows(r.table)) and again.table.read_text() == r.table.read_text()
    assert f"{again.resumed}/{again.resumed}" in bar and "?test/s" in bar, bar


def test_a_folder_computed_in_another_environment_is_refused_unless_mixed(tiny, client, tmp_path, capsys):
    """The manifest records the environment (jax, jaxlib, XLA_FLAGS) its results were
    computed in. A rerun whose workers have another (here other XLA_FLAGS: another code
    generator rounds differently) is refused, one line naming both values, before any test
    is read or run (the CLI: before a cluster starts); the same flags in another order are
    the same environment. --mix-environments runs it; a folder of several environments
    (the manifest says None, the results say which) then needs it every time. A manifest
    written before environments falls back to its results'; workers that differ among
    themselves are refused."""
    from jaxdem.provenance import environment

    plan, d, r = tiny
    here = environment()
    other = {**here, "xla_flags": here["xla_flags"] + " --xla_cpu_use_thunk_runtime=false"}
    out = tmp_path / "camp"
    shutil.copytree(r.table.parent, out)
    m = json.loads((out / manifest.MANIFEST).read_text())
    assert m["environment"] == here
    two, reordered = ({**here, "xla_flags": f} for f in ("--xla_a=1 --xla_b", "--xla_b=true  --xla_a=1"))
    (out / manifest.MANIFEST).write_text(json.dumps({**m, "environment": two}))
    assert manifest.check_environment(out, {"w": reordered}) == reordered  # the same flags in another order
    with pytest.raises(ValueError, match="computed in another environment"):
        manifest.check_environment(out, {"w": {**here, "xla_flags": "--xla_a=2 --xla_b"}})
    (out / manifest.MANIFEST).write_text(json.dumps({**m, "environment": other}))
    with pytest.raises(ValueError, match="computed in another environment") as e:
        run_campaign(plan, MicroParams(), out, client, progress=False)
    assert repr(other["xla_flags"]) in str(e.value) and repr(here["xla_flags"]) in str(e.value)
    assert json.loads((out / manifest.MANIFEST).read_text())["environment"] == other  # untouched
    args = ["campaign", str(d / "tiny.toml"), "--out", str(out), "--in-process", "--workers", "1"]
    assert jaxdem_main(args) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "computed in another environment" in err
    assert "--mix-environments" in err and "Dask dashboard" not in err, err  # before a cluster starts
    mixed = run_campaign(plan, MicroParams(), out, client, progress=False, mix_environments=True)
    assert mixed.resumed == len(_rows(r.table)) and mixed.table.read_text() == r.table.read_text()
    # Nothing computed: the manifest still names the environment its results were computed in.
    assert json.loads((out / manifest.MANIFEST).read_text())["environment"] == other
    # An older manifest: the results decide; results of two environments need --mix-environments.
    m = json.loads((out / manifest.MANIFEST).read_text())
    del m["environment"]
    (out / manifest.MANIFEST).write_text(json.dumps(m))
    assert manifest.recorded_environments(out) == [here]
    one = sorted((out / manifest.RESULTS).glob("*.json"))[0]
    one.write_text(json.dumps({**json.loads(one.read_text()), "environment": other}))
    assert len(manifest.recorded_environments(out)) == 2
    with pytest.raises(ValueError, match="computed in 2 environments"):
        run_campaign(plan, MicroParams(), out, client, progress=False)
    assert manifest.check_environment(out, {"w": here}, mix=True) == here
    with pytest.raises(ValueError, match="2 different environments"):
        manifest.check_environment(tmp_path / "empty", {"a": here, "b": other})
    assert manifest.check_environment(tmp_path / "empty", {"a": two, "b": reordered}) in (two, reordered)
