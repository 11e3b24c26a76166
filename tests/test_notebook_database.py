"""Execute notebooks/database.ipynb (the committed table, or the resolution-study table
without one) on small settings in a temporary folder."""
import os

import nbformat
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_database_notebook_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("DATABASE_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("PYTHONPATH", ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(os.path.join(ROOT, "notebooks", "database.ipynb"), as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    from criteria import database, demo

    # The committed table grows while the campaign runs: what the notebook says follows from it.
    table = demo.committed_table() or str(database.RESOLUTION_TABLE)
    systems = len(database.table_info(table).systems)
    assert database.table_info(table).line() in outputs
    assert ("PARTIAL" in outputs) == demo.is_partial(table)
    assert "cross-validation: not run in the small run" in outputs  # tests/test_database_fits.py tests it
    assert "leave-one-joint-system-out" not in outputs
    assert (tmp_path / "database_figures" / "database_predicted_vs_simulated.png").stat().st_size > 0
    # The slip groups: as benchmarks/joint_slip.py counts them on the same table.
    import sys

    import numpy as np
    from criteria import data as cdata

    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    import joint_slip

    _, group = joint_slip.classify(database.jointed(cdata.load(table)), 0.5)
    for g, name in enumerate(joint_slip.GROUPS):
        n = int(np.sum(group == g))
        assert (f"{name:10s} {n:3d} rows" in outputs) == (n > 0), name
