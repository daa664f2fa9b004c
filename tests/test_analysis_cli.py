"""The analyze command line and the three-way comparison through the FMU."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from brachiation_cosim.analysis.linearizations import FmuLinearizer, compare_linearizations
from brachiation_cosim.analysis.trajectory import REQUIRED_COLUMNS, free_swing_trajectory
from brachiation_cosim.model import RobotParameters, state_derivative

PARAMS = RobotParameters()


def _analyze(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "brachiation_cosim.cli", "analyze", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_three_linearizations_agree_along_a_trajectory(fmu_path):
    traj = free_swing_trajectory(stop_time=2.0)
    comparison = compare_linearizations(traj, PARAMS, fmu_path, max_samples=60)
    assert comparison.methods == ("analytic", "FMU directional", "FMU central differences")
    assert len(comparison.max_disagreement) == 3
    for key, (value, _) in comparison.max_disagreement.items():
        assert value < 1e-6, key


def test_fmu_derivatives_equal_the_python_model_with_changed_parameters(fmu_path):
    params = PARAMS.with_values(m2=2.7, l=0.4, fv2=0.05)
    x = np.array([-2.0, 0.7, -0.4, 1.5, -3.0, 2.0])
    with FmuLinearizer(fmu_path, params) as fmu:
        np.testing.assert_allclose(
            fmu.derivatives(x, 4.0), state_derivative(x, 4.0, params), rtol=1e-12, atol=1e-12
        )


def _write_trajectory_csv(path, stop_time=1.0):
    traj = free_swing_trajectory(stop_time=stop_time)
    lines = [",".join([*REQUIRED_COLUMNS, "x_ee", "y_ee"])]
    for t, x, u in zip(traj.time, traj.states, traj.inputs, strict=True):
        lines.append(",".join(repr(float(v)) for v in (t, *x, u, 0.0, 0.0)))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_analyze_writes_report_html_and_json(tmp_path, fmu_path):
    csv_path = _write_trajectory_csv(tmp_path / "trajectory.csv")
    out = tmp_path / "report"
    done = _analyze("--trajectory", str(csv_path), "--out", str(out), "--fmu", str(fmu_path))
    assert done.returncode == 0, done.stderr
    for name in ("report.md", "report.html", "analysis.json"):
        assert (out / name).stat().st_size > 0
    html = (out / "report.html").read_text()
    sources = re.findall(r'<img[^>]*src="([^"]*)"', html)
    assert sources and all(s.startswith("data:image/png;base64,") for s in sources)
    data = json.loads((out / "analysis.json").read_text())
    for entry in [*data["equilibria"], data["start_pose"]]:
        for key in (
            "name",
            "state",
            "ctrb_rank",
            "ctrb_singular_values",
            "eigenvalues",
            "weakest_mode",
        ):
            assert key in entry
        assert all(len(pair) == 2 for pair in entry["eigenvalues"])  # [re, im]
    assert data["equilibria"][0]["name"].startswith("hanging")
    assert data["start_pose"]["ctrb_rank"] == 4
    samples = data["trajectory"]["samples"]
    assert len(data["trajectory"]["ctrb_rank"]) == samples == 101
    assert len(data["trajectory"]["ctrb_smallest_singular_value"]) == samples
    comparison = data["linearization_comparison"]["max_relative_disagreement"]
    assert set(comparison) == {
        "analytic vs FMU directional",
        "analytic vs FMU central differences",
        "FMU directional vs FMU central differences",
    }
    assert all(v["value"] < 1e-6 for v in comparison.values())
    for figure in data["figures"].values():
        assert (out / figure).is_file()
    assert "## What a 2-sample horizon can steer" in (out / "report.md").read_text()


def test_foreign_csv_exits_2_naming_the_missing_columns(tmp_path):
    foreign = tmp_path / "foreign.csv"
    foreign.write_text("date,price\n2024-01-01,3\n2024-01-02,4\n2024-01-03,5\n")
    done = _analyze("--trajectory", str(foreign), "--out", str(tmp_path / "o"), "--no-fmu")
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "missing column(s) time, theta1, theta2, theta3, omega1, omega2, omega3, u" in lines[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "args",
    [
        ["--trajectory", "x.csv", "--preset", "paper"],
        ["--preset", "no-such-preset", "--no-fmu"],
    ],
)
def test_bad_arguments_exit_2(tmp_path, args):
    done = _analyze(*args, "--out", str(tmp_path / "o"))
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_a_simulate_csv_is_analysed_by_its_u_applied_column(tmp_path, fmu_path):
    # `simulate --out` names its torque column u_applied; `analyze --trajectory` takes it.
    swing = tmp_path / "swing.csv"
    env = {**__import__("os").environ, "BRACHIATION_FMU": str(fmu_path), "MPLBACKEND": "Agg"}
    made = subprocess.run(
        [sys.executable, "-m", "brachiation_cosim.cli", "simulate", "--stop-time", "0.5",
         "--out", str(swing)], capture_output=True, text=True, timeout=120, env=env,
    )
    assert made.returncode == 0, made.stderr
    assert "u_applied" in swing.read_text().splitlines()[0].split(",")
    done = _analyze("--trajectory", str(swing), "--out", str(tmp_path / "o"), "--no-fmu")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "o" / "analysis.json").is_file()
