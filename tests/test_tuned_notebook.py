"""notebooks/02_brachiation.ipynb executes from top to bottom: a 5-cycle run with the per-grasp
table and the embedded animation."""

from pathlib import Path


def test_notebook_02_executes(run_notebook, tmp_path: Path) -> None:
    outputs = run_notebook("02_brachiation.ipynb", timeout=300)
    tables = [o["data"]["text/markdown"] for o in outputs if "text/markdown" in o.get("data", {})]
    assert tables and tables[0].count("\n| ") >= 2  # header + at least one grasp row
    assert any("image/gif" in o.get("data", {}) for o in outputs)
    assert (tmp_path / "brachiation.gif").stat().st_size > 0
