"""notebooks/04_slow_grasp.ipynb executes from top to bottom without errors."""


def test_notebook_04_executes(run_notebook, tmp_path) -> None:
    outputs = run_notebook("04_slow_grasp.ipynb", timeout=180)
    text = "".join(o.get("text", "") for o in outputs)
    assert "spacing 0.9 m: free acceleration (0.91, -12.29) m/s^2, apex window 0.41 mm" in text
    assert "1.0 m: 8 of 8 seeds grasp" in text  # the climb at 2 l grasps every time
    assert "success bound" in text
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) == 3
    assert not list(tmp_path.iterdir())  # nothing left in the folder it ran in
