"""notebooks/01_paper_reproduction.ipynb executes from top to bottom without errors."""


def test_notebook_01_executes(run_notebook, tmp_path) -> None:
    outputs = run_notebook("01_paper_reproduction.ipynb", timeout=120)
    text = "".join(o.get("text", "") for o in outputs)
    assert "min distance to target" in text
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) == 3  # the paper's figures 2-4
    assert not list(tmp_path.iterdir())  # nothing left in the folder it ran in
