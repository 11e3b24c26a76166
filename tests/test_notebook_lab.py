"""Execute notebooks/lab_tests.ipynb on the 300-particle test sample."""
import os

import nbformat
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_lab_notebook_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXDEM_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("JAXDEM_NOTEBOOK_SAMPLE", os.path.join(ROOT, "tests", "data", "cube_N300_seed0.h5"))
    nb = nbformat.read(os.path.join(ROOT, "notebooks", "lab_tests.ipynb"), as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "stresses when axial loading starts" in text and "peak sigma_1" in text
    images = sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert images == 2
