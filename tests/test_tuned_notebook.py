"""notebooks/02_brachiation.ipynb executes from top to bottom: a 5-cycle run with the per-grasp
table and the embedded animation."""

from pathlib import Path


def test_notebook_02_executes(run_notebook, tmp_path: Path) -> None:
    outputs = run_notebook("02_brachiation.ipynb", timeout=300)
    tables = [o["data"]["text/markdown"] for o in outputs if "text/markdown" in o.get("data", {})]
    assert tables
    grasp_rows = [row for row in tables[0].splitlines()[2:] if row.startswith("| ")]
    assert len(grasp_rows) == 5  # five transfers, each meeting the criteria
    assert all(row.rstrip().endswith("| yes |") for row in grasp_rows), tables[0]
    assert any("image/png" in o.get("data", {}) for o in outputs)  # the time plots
    assert any("image/gif" in o.get("data", {}) for o in outputs)
    assert not list(tmp_path.iterdir())  # nothing left in the folder it ran in
