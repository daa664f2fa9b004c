"""notebooks/03_controllability.ipynb executes from top to bottom without errors."""


def test_notebook_03_executes(run_notebook, tmp_path) -> None:
    outputs = run_notebook("03_controllability.ipynb", timeout=180)
    text = "".join(o.get("text", "") for o in outputs)
    assert "ctrb rank (ZOH, scaled): 4" in text  # the start pose
    assert "closed-loop co-simulation of preset 'paper'" in text  # not the fallback
    assert "analytic vs FMU directional" in text
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) == 4
    assert not list(tmp_path.iterdir())  # nothing left in the folder it ran in
