"""``brachiation-cosim run`` end to end, in subprocesses (as a user runs it)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _run_cli(args: list[str], fmu_path: Path | None, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["MPLBACKEND"] = "Agg"
    if fmu_path is not None:
        env["BRACHIATION_FMU"] = str(fmu_path)
    return subprocess.run(
        [sys.executable, "-m", "brachiation_cosim.cli", "run", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def paper_outputs(fmu_path, tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("paper")
    done = _run_cli(["--preset", "paper", "--out", str(out), "--animate"], fmu_path, out)
    return out, done


def test_paper_run_writes_all_outputs(paper_outputs) -> None:
    out, done = paper_outputs
    assert done.returncode == 0, done.stderr
    for name in (
        "trajectory.csv",
        "metrics.json",
        "joints.png",
        "xy.png",
        "torque.png",
        "brachiation.gif",
    ):
        assert (out / name).stat().st_size > 0, name
    assert "min distance to target" in done.stdout
    with (out / "trajectory.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 300
    for column in (
        "time",
        "theta1",
        "theta2",
        "theta3",
        "omega1",
        "omega2",
        "omega3",
        "u",
        "x_ee",
        "y_ee",
    ):
        assert column in rows[0]
    assert float(rows[1]["time"]) == pytest.approx(0.01)
    metrics = json.loads((out / "metrics.json").read_text())
    for key in (
        "success",
        "min_target_distance_m",
        "time_of_min_distance_s",
        "gripper_speed_at_min_m_s",
        "max_abs_u_Nm",
        "energy_input_J",
        "constraint_violations",
        "qp_failures",
        "controller_step_ms",
        "grasps",
    ):
        assert key in metrics, key
    assert set(metrics["controller_step_ms"]) == {"p50", "p95", "p99", "p99.9", "max"}
    assert metrics["success"] is False  # the paper's controller does not reach the target
    assert metrics["max_abs_u_Nm"] <= 30.0
    assert metrics["max_abs_u_Nm"] == pytest.approx(
        max(abs(float(r["u"])) for r in rows), rel=1e-12
    )


def test_plant_param_changes_the_plant_only(fmu_path, tmp_path) -> None:
    done = _run_cli(
        ["--stop-time", "0.5", "--out", str(tmp_path), "--plant-param", "m2=2.2"],
        fmu_path,
        tmp_path,
    )
    assert done.returncode == 0, done.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["plant_parameters"]["m2"] == 2.2
    assert metrics["config"]["model"]["m2"] == 2.0  # the controller keeps its nominal model
    assert metrics["samples"] == 50


def _assert_clean_error(done: subprocess.CompletedProcess, *fragments: str) -> None:
    assert done.returncode == 2, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


BAD_CONFIGS = [
    ("colour = 1\n", "colour"),
    ("preset = 'paper'\n[paper_lmpc]\nhorizon = -1\n", "paper_lmpc.horizon"),
    ("preset = 'paper'\n[paper_lmpc]\nQ = [[1, 0], [0, -5]]\n", "paper_lmpc.Q"),
    ("stop_time = 'x'\n", "stop_time"),
    ("preset = 'paper'\n[paper_lmpc]\nsample_time = -0.01\n", "paper_lmpc.sample_time"),
    # Without a preset the command runs grasp_window: another kind's table is named as such.
    ("[paper_lmpc]\nhorizon = 2\n", "paper_lmpc: a table of the controller kind"),
]


@pytest.mark.parametrize(("text", "key"), BAD_CONFIGS)
def test_bad_config_exits_2_with_one_line(tmp_path: Path, text: str, key: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    done = _run_cli(["--config", str(path), "--out", str(tmp_path / "o")], None, tmp_path)
    _assert_clean_error(done, key, "bad.toml")


def test_unknown_plant_parameter_exits_2_naming_it(fmu_path, tmp_path) -> None:
    done = _run_cli(["--plant-param", "m9=1", "--out", str(tmp_path)], fmu_path, tmp_path)
    _assert_clean_error(done, "'m9'")


def test_malformed_plant_parameter_and_unknown_preset_exit_2(tmp_path) -> None:
    _assert_clean_error(_run_cli(["--plant-param", "m2"], None, tmp_path), "m2", "NAME=VALUE")
    _assert_clean_error(_run_cli(["--preset", "nope"], None, tmp_path), "'nope'")
    _assert_clean_error(_run_cli(["--stop-time", "-1"], None, tmp_path), "stop_time")
    beyond_reach = ["--preset", "tuned", "--target-dx", "1.2"]
    _assert_clean_error(_run_cli(beyond_reach, None, tmp_path), "target_dx <= 2 l")


def test_cycles_enable_grip_and_report_the_grasp(fmu_path, tmp_path) -> None:
    # The paper controller's swing crosses the line ~6 cm short of the target after ~0.89 s:
    # with --cycles 1 the gripper closes there; the transfer is recorded and fails the criterion.
    done = _run_cli(["--preset", "paper", "--cycles", "1", "--out", str(tmp_path)], fmu_path,
                    tmp_path)
    assert done.returncode == 0, done.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert len(metrics["grasps"]) == 1
    grasp = metrics["grasps"][0]
    for key in (
        "time_s",
        "target_distance_m",
        "gripper_speed_m_s",
        "energy_input_J",
        "impact_loss_J",
    ):
        assert key in grasp, key
    assert 0.8 < grasp["time_s"] < 1.0
    assert 0.03 < grasp["target_distance_m"] < 0.1
    assert grasp["success"] is False and metrics["success"] is False
    assert metrics["samples"] < 100  # the run stopped at the grasp


def test_planning_warnings_name_the_swing_and_the_spacing() -> None:
    """An offline swing the planner did not find is reported on stderr by ``run``: one line
    naming the swing, its residual, and (below 2 l) that the spacing is not supported."""
    from brachiation_cosim.run import planning_warnings

    metrics = {
        "planning": {
            "offline_swings": [
                {"converged": True, "terminal_residual": 2e-5},
                {"converged": False, "terminal_residual": 0.48},
            ]
        }
    }
    lines = planning_warnings(metrics, target_dx=0.8, arm_length=0.5)
    assert len(lines) == 1
    assert "swing 2" in lines[0] and "0.48" in lines[0] and "below 2 l" in lines[0]
    assert "below 2 l" not in planning_warnings(metrics, target_dx=1.0, arm_length=0.5)[0]
    assert planning_warnings({}, target_dx=1.0, arm_length=0.5) == []


def test_grasp_window_run_writes_the_estimate_figure(fmu_path, tmp_path) -> None:
    # A plant off the model: the CLI run succeeds, and estimate.png shows the controller's
    # estimate of the plant; metrics.json carries the estimate's history.
    args = ["--preset", "grasp_window", "--plant-param", "m2=2.2", "--plant-param", "fv2=0.03",
            "--out", str(tmp_path)]
    done = _run_cli(args, fmu_path, tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["success"] is True
    estimate = metrics["planning"]["estimate"]
    # One update per sample, one history entry per 10 samples.
    assert estimate["updates"] >= 10 * (len(estimate["history"]) - 1) and len(
        estimate["history"]) >= 8
    assert abs(estimate["parameters"]["m2"] - 2.2) < 0.02
    assert (tmp_path / "estimate.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("assignment", "message"),
    [
        ("m1=-1", "m1 must be positive, got -1"),
        ("l=0", "l must be positive, got 0"),
        ("g=-9.81", "g must be non-negative"),
        ("fv1=-1", "fv1 must be non-negative"),
        ("tolerance=0", "tolerance must be within"),
    ],
)
def test_a_value_the_fmu_refuses_is_its_one_line_error(fmu_path, tmp_path, assignment,
                                                       message) -> None:
    # The FMU logs why it refuses the value; the command passes that on, exit 2.
    name = assignment.split("=")[0]
    done = _run_cli(["--plant-param", assignment, "--out", str(tmp_path)], fmu_path, tmp_path)
    _assert_clean_error(done, f"plant parameter {name}", message)
    config = tmp_path / "plant.toml"
    config.write_text(f"[plant]\n{assignment.replace('=', ' = ')}\n")
    done = _run_cli(["--config", str(config), "--out", str(tmp_path)], fmu_path, tmp_path)
    _assert_clean_error(done, f"plant parameter {name}", message)


def test_non_finite_numbers_an_unreachable_target_and_a_non_fmu_exit_2(fmu_path, tmp_path):
    _assert_clean_error(_run_cli(["--stop-time", "inf"], None, tmp_path), "stop_time", "finite")
    _assert_clean_error(_run_cli(["--noise", "nan"], None, tmp_path), "noise_std", "finite")
    _assert_clean_error(_run_cli(["--target-dx", "5"], None, tmp_path), "target_dx", "2 l")
    paper_far = ["--preset", "paper", "--target-dx", "5"]
    _assert_clean_error(_run_cli(paper_far, None, tmp_path), "target_dx", "reach")
    _assert_clean_error(_run_cli(["--deadline", "-1"], None, tmp_path), "deadline_s", "> 0")
    not_fmu = tmp_path / "plant.fmu"
    not_fmu.write_text("not a zip file")
    done = _run_cli(["--fmu", str(not_fmu), "--out", str(tmp_path / "o")], None, tmp_path)
    _assert_clean_error(done, "plant.fmu", "not an FMU")


def test_the_summary_leads_with_the_verdict_and_its_reason(fmu_path, tmp_path) -> None:
    # The tuned controller with a 10 % heavier body closes on target but too fast.
    done = _run_cli(["--preset", "tuned", "--plant-param", "m2=2.2", "--out", str(tmp_path)],
                    fmu_path, tmp_path)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[1].startswith("result") and "FAILED: grasp 1" in lines[1]
    assert "0.355 m/s (limit 0.1 m/s)" in lines[1]
    assert not any(line.startswith("min distance") for line in lines)  # judged by the grasp
    assert any(line.startswith("command wall time") for line in lines)


def test_the_verdict_of_each_kind_of_failure() -> None:
    from brachiation_cosim.results import verdict

    base = {"success": False, "success_criterion": {"distance_m": 0.01, "speed_m_s": 0.1,
                                                     "cycles": 2},
            "grasps": [], "torque_violations": 0, "joint_violations": 0,
            "max_abs_theta_rad": 3.0, "min_target_distance_m": 0.05}
    ok = {"index": 1, "time_s": 1.0, "target_distance_m": 0.001, "gripper_speed_m_s": 0.05,
          "success": True}
    assert verdict({**base, "grasps": [ok]}) == "FAILED: 1 of 2 grasps before the end of the run"
    assert "joint beyond" in verdict({**base, "grasps": [ok, ok], "joint_violations": 3})
    assert verdict({**base, "success": True}).startswith("success: 2 of 2")
    no_grasps = {**base, "success_criterion": {**base["success_criterion"], "cycles": 0}}
    assert "never came within 10 mm" in verdict(no_grasps)
    fast = {**ok, "index": 2, "gripper_speed_m_s": 0.46, "success": False}
    assert "grasp 2" in verdict({**no_grasps, "grasps": [ok, fast]})


def test_runs_keep_blas_and_openmp_to_one_thread(monkeypatch) -> None:
    # Whatever the caller's thread settings, a run computes on one BLAS/OpenMP thread.
    from threadpoolctl import threadpool_info, threadpool_limits

    from brachiation_cosim import run

    seen = []
    monkeypatch.setattr(
        run, "_execute",
        lambda *a, **k: seen.append([i["num_threads"] for i in threadpool_info()]) or (None, {}),
    )
    from brachiation_cosim.config import resolve_config

    with threadpool_limits(limits=2):
        run.execute(resolve_config({}, preset="paper"))
    assert seen and seen[0] and all(n == 1 for n in seen[0])


def test_metrics_say_complete_version_and_command(paper_outputs) -> None:
    import brachiation_cosim

    out, _ = paper_outputs
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] is True
    assert metrics["version"] == brachiation_cosim.__version__
    assert metrics["command_line"][:2] == ["brachiation-cosim", "run"]
    assert not list(out.glob(".staging-*"))


def test_version_flag(tmp_path) -> None:
    import brachiation_cosim

    done = subprocess.run([sys.executable, "-m", "brachiation_cosim.cli", "--version"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and brachiation_cosim.__version__ in done.stdout


def test_outputs_are_whole_or_the_previous_ones(fmu_path, tmp_path, monkeypatch) -> None:
    from brachiation_cosim import results
    from brachiation_cosim.config import resolve_config
    from brachiation_cosim.run import execute

    config = resolve_config({"stop_time": 0.3}, preset="paper")
    execute(config, tmp_path, animate=True, fmu_path=fmu_path)
    first = (tmp_path / "metrics.json").read_text()
    assert (tmp_path / "brachiation.gif").is_file()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt  # as Ctrl-C while the figures are drawn

    with monkeypatch.context() as patch:
        patch.setattr(results, "write_figures", interrupted)
        with pytest.raises(KeyboardInterrupt):
            execute(config, tmp_path, fmu_path=fmu_path)
    # Nothing of the interrupted run: the first run's files, whole, and no staging folder.
    assert (tmp_path / "metrics.json").read_text() == first
    assert (tmp_path / "brachiation.gif").is_file()
    assert not list(tmp_path.glob(".staging-*"))
    # A new run replaces the run files: the GIF it does not write is gone.
    execute(config, tmp_path, fmu_path=fmu_path)
    assert not (tmp_path / "brachiation.gif").exists()
    assert json.loads((tmp_path / "metrics.json").read_text())["complete"] is True


def test_a_second_run_into_a_busy_folder_exits_2(fmu_path, tmp_path) -> None:
    from brachiation_cosim.run import _output_lock

    with _output_lock(tmp_path):
        done = _run_cli(["--stop-time", "0.2", "--out", str(tmp_path)], fmu_path, tmp_path)
    _assert_clean_error(done, "another run is writing")
    assert not (tmp_path / "metrics.json").exists()


def test_a_reader_that_goes_away_ends_the_command_quietly(fmu_path, tmp_path) -> None:
    # `brachiation-cosim run ... | head -1`: no traceback and no error line.
    env = {**os.environ, "BRACHIATION_FMU": str(fmu_path), "MPLBACKEND": "Agg",
           "PYTHONPATH": str(REPO)}
    env.pop("PYTHONUNBUFFERED", None)  # stdout block-buffered, as in a plain shell
    process = subprocess.Popen(
        [sys.executable, "-m", "brachiation_cosim.cli", "run", "--stop-time", "0.3", "--out",
         str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=tmp_path,
    )
    process.stdout.close()  # the reader is gone before the command prints anything
    _, stderr = process.communicate(timeout=120)
    assert process.returncode in (0, 1)
    assert b"Traceback" not in stderr and b"Broken pipe" not in stderr
