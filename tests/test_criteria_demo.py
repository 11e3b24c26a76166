"""The built-in demo (the README's main job): outputs, the synthetic-data notice, recovered truth."""
import json

import numpy as np

from criteria import demo, synthetic


def test_demo_writes_outputs_and_recovers_the_truth(tmp_path):
    lines = []
    s = demo.run(str(tmp_path / "out"), grid_points=8000, log=lines.append)
    out = tmp_path / "out"
    for name in ("jointed_synthetic.csv", "intact_synthetic.csv", "summary.json", "predicted_vs_measured_eq13.png",
                 "predicted_vs_measured_eq14.png", "r2_grid_eq13.png", "r2_grid_eq14.png",
                 "strength_vs_sigma2_eq13.png", "intact_lade.png", "directional_strength.png"):
        assert (out / name).stat().st_size > 0, name
    assert "SYNTHETIC DATA" in lines[0] and "SYNTHETIC DATA" in json.loads((out / "summary.json").read_text())["note"]
    gd = s["fits"]["eq13"]["gd"]
    truth = dict(zip(("lambda", "p", "q"), synthetic.PAPER_EQ13))
    # Within 4 standard errors of the coefficients that made the data (see test_criteria_fit).
    for k, v in truth.items():
        assert abs(gd["params"][k] - v) < 4 * gd["stderr"][k], (k, gd["params"][k], gd["stderr"][k])
    assert abs(s["fits"]["eq13"]["difference_grid_minus_gd"]["r2"]) < 1e-4  # coarse 20^3 grid + 1 refinement
    assert s["intact"]["params"]["phi_deg"] == np.clip(s["intact"]["params"]["phi_deg"], 21.0, 23.0)
    assert s["directional"]["weakest_MPa"] <= s["directional"]["lab_frame_strength_MPa"]
