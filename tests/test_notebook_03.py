"""notebooks/03_controllability.ipynb executes from top to bottom without errors."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
NOTEBOOK = REPO / "notebooks" / "03_controllability.ipynb"


def test_notebook_03_executes(fmu_path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    # The kernel inherits this environment: the session's FMU and the checkout on the path.
    monkeypatch.setenv("BRACHIATION_FMU", str(fmu_path))
    monkeypatch.setenv("PYTHONPATH", str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        notebook, timeout=180, kernel_name="python3", resources={"metadata": {"path": tmp_path}}
    )
    client.execute()
    outputs = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs)
    assert "ctrb rank (ZOH, scaled): 4" in text  # the start pose
    assert "closed-loop co-simulation of preset 'paper'" in text  # not the fallback
    assert "analytic vs FMU directional" in text
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) == 4
