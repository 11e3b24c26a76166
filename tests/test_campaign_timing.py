"""benchmarks/campaign_timing.py on hand-made result files: the medians, the resumed test left
out of the per-test times, the total as steps x median time per step."""
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import campaign_timing  # noqa: E402


def _write(folder, key, block, steps, wall, status="done"):
    summary = {"steps": steps, "wall_s": wall} if status == "done" else None
    (folder / f"{key}.json").write_text(json.dumps({"key": key, "status": status, "spec": {"block": block},
                                                    "summary": summary}))


def test_timing_of_hand_made_results(tmp_path, capsys):
    res = tmp_path / "results"
    res.mkdir()
    _write(res, "a", "", 10_000, 50.0)          # 5 ms a step
    _write(res, "b", "030/15", 20_000, 120.0)   # 6 ms
    _write(res, "c", "030/15", 40_000, 280.0)   # 7 ms
    _write(res, "d", "030/45", 30_000, 30.0)    # 1 ms: resumed, left out of the times
    _write(res, "e", "030/45", 0, 0.0, status="failed")
    s = campaign_timing.summarise(campaign_timing.load(tmp_path))
    assert (s["tests_ended"], s["done"], s["failed"], s["possibly_resumed"]) == (5, 4, 1, 1)  # 1 < 5.5 / 2
    assert s["ms_per_step_median"] == pytest.approx(6.0)  # of the timed 5, 6, 7
    assert s["wall_h_sum"] == pytest.approx(480.0 / 3600)  # measured, every done test
    j = s["kinds"]["jointed"]
    assert (j["tests"], j["timed"]) == (3, 2) and j["steps_median"] == 30_000 and j["wall_s_median"] == pytest.approx(200.0)
    assert s["kinds"]["intact"]["wall_s_median"] == pytest.approx(50.0)
    assert s["total_steps"] == 100_000 and s["worker_hours_estimate"] == pytest.approx(100_000 * 6e-3 / 3600)
    assert s["speedup_per_test"] == pytest.approx(2 * 86400 / 120.0)  # median wall of a, b, c
    assert campaign_timing.main([str(tmp_path)]) == 0 and "1 failed" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no results"):
        campaign_timing.load(tmp_path / "results")
