"""Execute notebooks/criteria_walkthrough.ipynb on small inputs in a temporary folder."""
import os

import nbformat
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_criteria_walkthrough_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("CRITERIA_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("PYTHONPATH", ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(os.path.join(ROOT, "notebooks", "criteria_walkthrough.ipynb"), as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "jointed_synthetic.csv" in outputs and "exit status 2" in outputs
    assert (tmp_path / "jointed_synthetic.csv").exists()
