"""Joint micro-parameters: the [joint] TOML section, validation, and what reaches the law."""
import numpy as np
import pytest

import jaxdem  # noqa: F401
from jaxdem.params import MicroParams, dump_toml, load_toml


def test_joint_defaults_are_the_papers_modified_smooth_joint():
    # docs/model.md §10: mu_J = 0.5, k_s = 1.0 GPa/m, k_n,min = 4.0 GPa/m, B = 31.0 1/mm.
    j = MicroParams().model(1e-6).joint
    assert float(j.friction) == 0.5
    assert float(j.k_s) == 1.0e9 and float(j.k_n) == 4.0e9
    assert float(j.B) == pytest.approx(31.0e3)


def test_joint_section_in_user_units_round_trips(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[rock]\nE_c_GPa = 2.0\n[joint]\nfriction = 0.7\nk_n_GPa_per_m = 8\nk_s_GPa_per_m = 29\n"
                 "B_per_mm = 0.6\ndilation_deg = 5\n")
    p = load_toml(f)
    assert p.E_c == 2.0e9 and p.joint_friction == 0.7
    assert p.joint_k_n == 8e9 and p.joint_k_s == 29e9 and p.joint_dilation_deg == 5.0
    np.testing.assert_allclose(p.joint_B, 600.0)  # 1/mm -> 1/m
    m = p.model(1e-6).joint
    np.testing.assert_allclose([float(m.k_s), float(m.B), float(m.dilation_deg)], [29e9, 600.0, 5.0])
    g = tmp_path / "q.toml"
    g.write_text(dump_toml(p))
    assert load_toml(g) == p


@pytest.mark.parametrize("text, message", [
    ("[joint]\nk_n_GPa_per_m = -1\n", "joint_k_n must be positive"),
    ("[joint]\nk_s_GPa_per_m = 0\n", "joint_k_s must be positive"),
    ("[joint]\nfriction = -0.1\n", "joint_friction must be >= 0"),
    ("[joint]\nB_per_mm = -3\n", "joint_B must be >= 0"),
    ("[joint]\ndilation_deg = 95\n", r"joint_dilation_deg must be in \[0, 90\)"),
    ("[joint]\nspacing = 3\n", "unknown key joint.spacing"),
    ("[joint]\nfriction = 'high'\n", "joint.friction must be a number"),
    ("joint = 3\n", "joint must be a table"),
    ("[joints]\nfriction = 0.5\n", "unknown section"),
])
def test_bad_joint_values_name_file_and_key(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=rf"bad.toml: .*{message}"):
        load_toml(f)
