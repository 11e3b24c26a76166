"""Run keys and atomic writes (jaxdem.provenance)."""
import json
import os

import numpy as np
import pytest

from jaxdem.params import MicroParams
from jaxdem.provenance import atomic_path, canonical, run_key, write_json_atomic


def test_the_key_is_the_same_for_equal_settings_in_any_order_and_container():
    a = {"test": "uniaxial", "sigma3_MPa": 0.0, "joints": ("030/15",), "params": MicroParams()}
    b = {"params": MicroParams(), "joints": ["030/15"], "sigma3_MPa": np.float64(0.0), "test": "uniaxial"}
    assert run_key(a) == run_key(b)


def test_the_key_changes_with_any_setting_and_with_the_code_version():
    base = {"test": "uniaxial", "seed": 0, "params": MicroParams(), "strain_rate_per_s": 0.1}
    keys = {run_key(base), run_key({**base, "seed": 1}), run_key({**base, "strain_rate_per_s": 0.1000000001}),
            run_key({**base, "params": MicroParams(friction=0.5)}), run_key(base, version="0.0.0")}
    assert len(keys) == 5


def test_non_finite_floats_hash_and_unknown_objects_are_refused():
    assert canonical([float("nan"), float("inf")]) == ["nan", "inf"]
    with pytest.raises(TypeError, match="cannot hash a object"):
        run_key({"x": object()})


def test_an_atomic_write_leaves_the_old_file_when_it_fails(tmp_path):
    p = tmp_path / "s.json"
    write_json_atomic(p, {"a": 1})
    with pytest.raises(ValueError):  # NaN is not JSON: refused before the rename
        write_json_atomic(p, {"a": float("nan")})
    assert json.loads(p.read_text()) == {"a": 1}
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert json.loads(p.read_text()) == {"a": 1} and os.listdir(tmp_path) == ["s.json"]


def test_an_atomic_file_gets_the_mode_a_plain_write_would(tmp_path):
    """Not mkstemp's 0600: results on a shared filesystem stay readable by the group."""
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    write_json_atomic(tmp_path / "a.json", {"a": 1})
    assert (os.stat(tmp_path / "a.json").st_mode & 0o777) == (os.stat(plain).st_mode & 0o777)
