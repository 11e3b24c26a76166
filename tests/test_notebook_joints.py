"""Execute notebooks/jointed_rock.ipynb on the 300-particle test sample (about 30-60 s).

The kernel is a fresh process: it compiles again every program the suite already compiled.
When the suite runs with JAX's persistent compilation cache (``JAXDEM_TEST_XLA_CACHE``,
tests/conftest.py) the kernel is pointed at the same cache, so the programs it shares
with the tests before it (the same sample, joint set and tests) load instead.
"""
import os

import jax
import nbformat
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_jointed_rock_notebook_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXDEM_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("JAXDEM_NOTEBOOK_SAMPLE", os.path.join(ROOT, "tests", "data", "cube_N300_seed0.h5"))
    cache = jax.config.jax_compilation_cache_dir
    if cache:
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", cache)
        monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
        monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "-1")
    path = os.path.join(ROOT, "notebooks", "jointed_rock.ipynb")
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "commit the notebook with outputs cleared"
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "bonds removed" in text and "slip across each joint" in text and "jointed: peak sigma_1" in text
    images = sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert images == 2
