"""The lab layer's plumbing, without simulations: the buffered result file, the
registry of test kinds and the CLI built from it, the shared rules of measure."""
from __future__ import annotations

import argparse
import json

import h5py
import numpy as np
import pytest

import jaxdem  # noqa: F401  (float64)
from jaxdem import cli
from jaxdem.lab import measure, registry
from jaxdem.lab.options import TEST_OPTIONS
from jaxdem.lab.results import ResultFile, complete_summary
from jaxdem.lab.stages import (AnyOf, Equilibrium, Hold, PostPeak, Progress, Reach, Stage, StageResult, WallMode,
                               end_update)


def test_result_file_buffers_rows_and_writes_them_in_chunks(tmp_path):
    rf = ResultFile(tmp_path / "r.h5", {"test": "x"}, flush_rows=50, flush_s=1e9)
    for k in range(120):
        rf.row("a", {"step": k, "stress_Pa": np.array([1.0, 2.0, 3.0]) * k})
        if k == 60:
            with h5py.File(rf.partial) as f:  # one chunk of 50 written, the rest buffered
                assert f["stages/a/step"].shape == (50,) and not f.attrs["complete"]
    rf.flush()  # what the stage runner does when a stage ends (also by an error)
    assert not rf.path.exists()  # rows go to the partial file until the end
    with h5py.File(rf.partial) as f:
        assert f["stages/a/step"][()].tolist() == list(range(120))
        assert f["stages/a/stress_Pa"].shape == (120, 3) and f["stages/a/step"].dtype == np.int64
    assert complete_summary(rf.partial) is None  # not finished: an interrupted run
    rf.rows("b", {"closure_m": np.arange(3.0)})
    rf.finish({"peak_MPa": 1.5})
    assert complete_summary(rf.path) == {"peak_MPa": 1.5}
    with h5py.File(rf.path) as f:
        assert f.attrs["format"] == "jaxdem-labtest" and json.loads(f.attrs["test"]) == "x"
        assert f["stages/b/closure_m"].shape == (3,)


def test_cli_kinds_and_options_come_from_the_registry():
    assert set(registry.names()) == {"uniaxial", "triaxial", "polyaxial", "biaxial", "brazilian", "direct-shear",
                                     "joint-normal"}
    for t in registry.TESTS.values():
        assert set(t.options) <= set(TEST_OPTIONS) and callable(t.cli)
    with pytest.raises(SystemExit) as e:
        cli.main(["test", "--help"])
    assert e.value.code == 0


def test_options_a_test_does_not_take_are_refused_with_who_takes_them():
    args = argparse.Namespace(**{d: o.default for d, o in TEST_OPTIONS.items()})
    args.kind, args.particles = "uniaxial", None
    registry.check_options("uniaxial", args)  # defaults only: fine
    args.max_stress = 1.0
    with pytest.raises(ValueError, match=r"a uniaxial test takes no --max-stress \(--max-stress works with joint-normal\)"):
        registry.check_options("uniaxial", args)


def test_record_interval_rule():
    assert measure.record_interval(1e6, 200) == 2000
    assert measure.record_interval(100, 200) == 10
    assert measure.record_interval(0.01 / (1.0 * 1e-6), 200) == 50


def test_end_criteria_on_synthetic_rows():
    stage = Stage("s", None)
    info: dict = {}
    rows = [{"f": v, "broken_tensile": 0, "broken_shear": 0} for v in (0.5, 1.0, 1.005, 0.999, 1.0)]
    out = [end_update(Hold("f", 1.0, 0.01, 3), info, stage, None, r)[0] for r in rows]
    assert out == [False, False, False, True, True]
    both = AnyOf((Reach("f", 2.0, "top"), Hold("f", 1.0, 0.01, 2, "held")))
    info = {}
    res = [end_update(both, info, stage, None, r) for r in rows[:3]]
    assert [r[0] for r in res] == [False, False, True] and res[-1][2] == "held" and res[0][1] == 0.25

    class Probe:
        def load_strain(self, row, end):
            return row["f"], row["e"]
    info = {}
    post = PostPeak(drop_to=0.8, strain_limit=1.0, min_peak_Pa=0.0)
    seq = [(1.0, 0.1, 0), (2.0, 0.2, 1), (1.5, 0.3, 2)]
    res = [end_update(post, info, stage, Probe(), {"f": f, "e": e, "broken_tensile": c, "broken_shear": 0})
           for f, e, c in seq]
    assert [r[0] for r in res] == [False, False, True] and res[-1][2] == "failure"


def _post_peak(end, curve, cracks=None):
    """(stop, reason) per row of ``end`` on (load, strain) rows; no cracks unless given."""

    class Probe:
        def load_strain(self, row, end):
            return row["f"], row["e"]
    info: dict = {}
    cracks = [0] * len(curve) if cracks is None else cracks
    row = lambda f, e, c: {"f": f, "e": e, "broken_tensile": c, "broken_shear": 0}  # noqa: E731
    return [end_update(end, info, Stage("s", None), Probe(), row(f, e, c)) for (f, e), c in zip(curve, cracks)]


def test_a_block_that_stops_rising_without_cracks_reaches_its_peak():
    """A block sliding on its joints breaks no bond: its load rises, then stays flat (here
    within 0.5 %); the stage ends by the plateau 0.3 % strain after the last 1 % rise,
    and only then. Without the plateau rule the same rows run to the strain cap."""
    e = np.arange(0, 0.01, 1e-4)
    load = np.where(e < 0.002, e / 0.002, 1.0 + 0.005 * np.sin(e * 3e3))
    end = PostPeak(drop_to=0.8, strain_limit=0.03, min_peak_Pa=0.0, plateau_strain=0.003)
    out = _post_peak(end, list(zip(load, e)))
    k = next(i for i, (stop, _, _) in enumerate(out) if stop)
    # The last 1 % rise is at the row where the load first passed 0.99 / 1.01 of the top.
    rise = np.nonzero(load > 0.99)[0][0]
    assert out[k][2] == "plateau" and e[k] - e[rise] == pytest.approx(0.003, abs=1.5e-4)
    no_plateau = _post_peak(PostPeak(drop_to=0.8, strain_limit=0.03, min_peak_Pa=0.0), list(zip(load, e)))
    assert not any(stop for stop, _, _ in no_plateau)


def test_a_hardening_curve_is_not_a_plateau_and_the_cap_says_no_peak():
    """A load still rising by 2 % per 0.3 % strain never ends by the plateau: the strain cap
    ends the stage with reason "strain_limit", which is not a peak."""
    e = np.arange(0, 0.0105, 1e-4)
    load = 1.0 + 0.02 * e / 0.003
    out = _post_peak(PostPeak(strain_limit=0.01, min_peak_Pa=0.0, plateau_strain=0.003), list(zip(load, e)))
    stops = [i for i, (stop, _, _) in enumerate(out) if stop]
    assert stops and e[stops[0]] > 0.01 and out[stops[0]][2] == "strain_limit"
    assert not StageResult("axial", {}, 0, "criterion", "strain_limit").peak_reached
    assert StageResult("axial", {}, 0, "criterion", "plateau").peak_reached
    assert StageResult("axial", {}, 0, "criterion", "failure").peak_reached
    assert not StageResult("axial", {}, 0, "max_steps", "").peak_reached


def test_equilibrium_holds_follows_and_catches_a_collapsing_sample():
    """Equilibrium: stresses within 1 % and the unbalanced ratio below the tolerance for 2
    rows; a following axis is held to the followed axis's row stress; a wall strain past
    the limit ends the stage as a collapse (the sample failed under the confinement)."""
    S = WallMode.SERVO
    stage = Stage("iso", (S, S, S), target_Pa=(1e6, 2e6, 2e6), follow=(None, 2, None))
    row = lambda sy, ub, ex=0.0: {"stress_Pa": np.array([1e6, sy, 2.5e6]), "unbalanced_ratio": ub,
                                  "wall_strain": np.array([ex, 0.001, 0.002])}
    end, info = Equilibrium(unbalanced=1e-3), {}
    # z is off its 2 MPa target: never in equilibrium however well y follows z.
    assert not end_update(end, info, stage, None, row(2.5e6, 1e-4))[0]
    stage = Stage("iso", (S, S, S), target_Pa=(1e6, 0.0, 2.5e6), follow=(None, 2, None))
    info = {}
    out = [end_update(end, info, stage, None, row(sy, ub)) for sy, ub in
           [(2.5e6, 1e-4), (2.4e6, 1e-4), (2.51e6, 1e-4), (2.5e6, 2e-3), (2.5e6, 1e-4), (2.5e6, 1e-4)]]
    assert [o[0] for o in out] == [False, False, False, False, False, True] and out[-1][2] == "equilibrium"
    assert end_update(end, {}, stage, None, row(2.5e6, 1e-4, ex=-0.21)) == (True, None, "collapse")
    assert end_update(end, {}, stage, None, row(2.5e6, 1e-4, ex=0.19))[2] == "equilibrium"


def test_a_stage_can_follow_only_from_a_servo_axis_to_a_leading_one():
    S, V = WallMode.SERVO, WallMode.VELOCITY
    Stage("axial", (S, S, V), follow=(None, 2, None))
    for modes, follow in [((S, V, V), (None, 2, None)), ((S, S, V), (None, 1, None)),
                          ((S, S, S), (None, 2, 1)), ((S, S, V), (None, 3, None))]:
        with pytest.raises(ValueError, match="cannot follow"):
            Stage("axial", modes, follow=follow)


def test_progress_bar_names_the_stage_and_is_silent_when_disabled(capsys):
    off = Progress(False)
    off.update("axial", 100, 0.5)
    off.close()
    assert capsys.readouterr().err == ""
    on = Progress(True)
    on.update("isotropic", 10, None)
    on.update("axial", 2000, 0.5)
    on.close()
    err = capsys.readouterr().err
    assert "isotropic" in err and "axial" in err and "50%" in err and "2000 steps" in err
