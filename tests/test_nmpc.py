"""The nonlinear MPC (IPOPT and real-time iteration) and the ``compare`` command.

The dynamics are checked against the project's numpy model, the solutions against a
closed-form linear-quadratic solution and against each other, the torque bound in closed
loop against the FMU, and one ``compare`` task end to end (short horizon, short run).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from brachiation_cosim import model
from brachiation_cosim.controllers.discrete_model import rk4_step
from brachiation_cosim.controllers.nmpc import NMPCSettings, NonlinearMPC
from brachiation_cosim.errors import ConfigError

#: IPOPT solves to tol = 1e-8 (its scaled KKT error); the RTI's QP to 1e-9.
SOLUTION_TOL = 1e-6
HANGING = np.array([-math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])


def _states(count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(-math.pi, math.pi, (count, 3)), rng.uniform(-4.0, 4.0, (count, 3))]
    )


def test_the_casadi_rk4_step_is_the_project_s_rk4_step() -> None:
    from brachiation_cosim.analysis.energy_reference import casadi_rk4_step

    params = model.RobotParameters(m2=2.3, fv2=0.05)
    step = casadi_rk4_step(0.01)
    for x, u in zip(_states(20), np.linspace(-30.0, 30.0, 20), strict=True):
        expected = rk4_step(x, u, 0.01, params)
        got = np.array(step(x, u, params.physical)).reshape(-1)
        assert np.max(np.abs(got - expected)) <= 1e-12 * max(1.0, np.max(np.abs(expected)))


def test_the_linearised_shooting_matches_differences_of_the_model() -> None:
    controller = NonlinearMPC(horizon=3, solver="rti")
    params = controller.params
    nodes = _states(4, seed=1)
    inputs = np.array([1.5, -2.0, 0.3])
    controller._x_guess, controller._u_guess = nodes.copy(), inputs.copy()
    A, B, c, C, d = controller._linearisation(np.asarray(params.physical))
    h = 1e-6
    for j in range(3):
        x, u = nodes[j], inputs[j]
        fd_a = np.column_stack([
            (rk4_step(x + h * e, u, 0.01, params) - rk4_step(x - h * e, u, 0.01, params)) / (2 * h)
            for e in np.eye(6)
        ])
        fd_b = (rk4_step(x, u + h, 0.01, params) - rk4_step(x, u - h, 0.01, params)) / (2 * h)
        np.testing.assert_allclose(A[j], fd_a, atol=1e-7)
        np.testing.assert_allclose(B[j, :, 0], fd_b, atol=1e-7)
        np.testing.assert_allclose(
            A[j] @ x + B[j, :, 0] * u + c[j], rk4_step(x, u, 0.01, params), atol=1e-12
        )
        y = nodes[j + 1]
        np.testing.assert_allclose(C[j][:, :3], model.gripper_jacobian(y[:3], params), atol=1e-12)
        np.testing.assert_allclose(C[j] @ y + d[j], model.gripper_position(y[:3], params),
                                   atol=1e-12)


def _linear_quadratic_solution(x0: np.ndarray, horizon: int, Q: np.ndarray, R: float,
                               target: np.ndarray) -> np.ndarray:
    """The unconstrained optimum of the paper's cost on the model linearised at the hanging
    equilibrium (differences of the numpy RK4 step, the numpy kinematics): least squares."""
    params = model.RobotParameters()
    h = 1e-6
    A = np.column_stack([
        (rk4_step(HANGING + h * e, 0.0, 0.01, params)
         - rk4_step(HANGING - h * e, 0.0, 0.01, params)) / (2 * h)
        for e in np.eye(6)
    ])
    B = (rk4_step(HANGING, h, 0.01, params) - rk4_step(HANGING, -h, 0.01, params)) / (2 * h)
    C = np.zeros((2, 6))
    C[:, :3] = model.gripper_jacobian(HANGING[:3], params)
    p0 = model.gripper_position(HANGING[:3], params)
    # Stacked prediction of the deviations: dx_j = A^j dx_0 + sum_i A^(j-1-i) B u_i.
    rows, offsets = [], []
    for j in range(1, horizon + 1):
        gains = np.column_stack([
            np.linalg.matrix_power(A, j - 1 - i) @ B if i < j else np.zeros(6)
            for i in range(horizon)
        ])
        rows.append(C @ gains)
        offsets.append(p0 + C @ np.linalg.matrix_power(A, j) @ (x0 - HANGING) - target)
    G, e = np.vstack(rows), np.concatenate(offsets)
    W = np.kron(np.eye(horizon), Q)
    return np.linalg.solve(G.T @ W @ G + R * np.eye(horizon), -G.T @ W @ e)


@pytest.mark.parametrize("solver", ["ipopt", "rti"])
def test_near_the_hanging_equilibrium_the_nmpc_is_the_linear_quadratic_optimum(
    solver: str,
) -> None:
    # The hanging pose is an equilibrium at u = 0, and its gripper lies at x = 0 below the
    # pivot. Only the horizontal error is weighted and the target is x* = 0 (on the line, its
    # height unweighted): the residuals are of the order of the deviation, so the NLP is the
    # linear-quadratic problem up to terms of second order in it.
    Q, R, N = np.diag([1e4, 0.0]), 1e-3, 6
    controller = NonlinearMPC(horizon=N, solver=solver, Q=Q, R=R, target_dx=1e-12, tol=1e-12)
    x0 = HANGING + 1e-4 * np.array([1.0, -2.0, 0.5, 3.0, -1.0, 2.0])
    expected = _linear_quadratic_solution(x0, N, Q, R, controller.target)
    solution = controller.solve(x0)
    assert solution.solved
    assert np.max(np.abs(expected)) > 0.1  # a torque the test can see
    np.testing.assert_allclose(solution.u, expected, rtol=0, atol=1e-5 * np.max(np.abs(expected)))
    assert solution.relaxed_state_bounds == 0


def test_the_iterated_real_time_iteration_converges_to_the_ipopt_solution() -> None:
    x0 = np.array([-2.5, 0.4, -0.3, 1.0, -0.5, 0.2])
    for R in (1.0, 1e-2):
        ipopt = NonlinearMPC(horizon=5, solver="ipopt", R=R).solve(x0)
        rti = NonlinearMPC(horizon=5, solver="rti", R=R).solve(x0, iterations=15)
        assert ipopt.solved and rti.solved
        np.testing.assert_allclose(rti.u, ipopt.u, atol=SOLUTION_TOL)
        np.testing.assert_allclose(rti.x, ipopt.x, atol=SOLUTION_TOL)
        assert ipopt.objective == pytest.approx(rti.objective, rel=1e-9)


@pytest.mark.parametrize("kind", ["nmpc", "nmpc_rti"])
def test_the_torque_bound_holds_in_closed_loop(kind: str, fmu_path) -> None:
    from brachiation_cosim.config import resolve_config
    from brachiation_cosim.run import execute

    # R = 1e-4 asks for far more than tau_max (the paper's 30 N m): the bound is active.
    config = resolve_config({
        "preset": "paper", "controller": kind, "stop_time": 0.25,
        kind: {"horizon": 5, "R": 1e-4},
    })
    result, metrics = execute(config, fmu_path=fmu_path)
    tau_max = config.model.tau_max
    assert np.all(np.isfinite(result.u_command))
    assert np.max(np.abs(result.u_command)) <= tau_max
    assert np.max(np.abs(result.u_command)) >= tau_max - 1e-6
    assert metrics["torque_violations"] == 0
    assert metrics["qp_failures"] == 0


def test_the_settings_are_checked_by_name() -> None:
    from brachiation_cosim.config import resolve_config

    config = resolve_config({"preset": "paper", "controller": "nmpc_rti"})
    assert config.settings.solver == "rti" and config.settings.horizon == 2
    with pytest.raises(ConfigError, match="nmpc.solver"):
        resolve_config({"preset": "paper", "controller": "nmpc", "nmpc": {"solver": "sqp"}})
    with pytest.raises(ConfigError, match="nmpc.horizon"):
        resolve_config({"preset": "paper", "controller": "nmpc", "nmpc": {"horizon": 0}})
    with pytest.raises(ConfigError, match="tol"):
        NMPCSettings(tol=0.0).validate()


def test_compare_runs_end_to_end(fmu_path, tmp_path, capsys) -> None:
    from brachiation_cosim.cli import main

    out = tmp_path / "cmp"
    status = main([
        "compare", "--tasks", "paper", "--stop-time", "0.05", "--repeats", "2",
        "--horizons", "2,4", "--sweep-time", "0.03", "--fmu", str(fmu_path),
        "--out", str(out), "--quiet",
    ])
    assert status == 0
    report = json.loads((out / "compare.json").read_text())
    entries = report["tasks"]["paper"]["controllers"]
    assert list(entries) == ["paper_lmpc", "nmpc", "nmpc_rti"]
    for entry in entries.values():
        assert entry["samples"] == 5 and entry["horizon"] == 2
        assert entry["solver_failures"] == 0 and entry["max_abs_u_Nm"] <= 30.0
        assert len(entry["time_per_sample_rounds_median_ms"]) == 2
        assert entry["max_torque_difference_between_rounds_Nm"] <= 1e-6
    assert entries["nmpc"]["nlp_iterations"]["median"] >= 1
    assert entries["nmpc_rti"]["nlp_iterations"]["max"] == 1
    assert set(report["sweep"]["controllers"]["nmpc"]) == {"2", "4"}
    page = (out / "compare.html").read_text()
    assert page.count("data:image/png;base64,") == 2 and "<table>" in page
    assert "| NMPC (IPOPT) | 2 |" in (out / "compare.md").read_text()
    assert "task paper:" in capsys.readouterr().out


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--tasks", "nosuch"], "--tasks: unknown task 'nosuch'"),
        (["--repeats", "0"], "--repeats: must be at least 1"),
        (["--horizons", "2,x"], "--horizons: expected integers"),
        (["--controllers", "tuned"], "--controllers: unknown controller 'tuned'"),
        (["--tasks", "paper,five,nosuch"], "--tasks: unknown task 'nosuch'"),
        (["--tasks", "paper", "--controllers", "grasp_window"],
         "--controllers: none of them is compared on task 'paper'"),
    ],
)
def test_compare_refuses_bad_arguments_in_one_line(arguments, message, tmp_path, capsys) -> None:
    from brachiation_cosim.cli import main

    assert main(["compare", *arguments, "--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("brachiation-cosim compare: error: ")
    assert message in err[0]
