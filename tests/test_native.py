"""The compiled kernels of :mod:`brachiation_cosim.native` against the numpy code they replace.

References: the numpy code each kernel replaces, kept as the ``numpy`` attribute of the
function that dispatches to it (:func:`brachiation_cosim.native.accelerated`):
``tuned.prediction_model``, ``discrete_model.rk4_step_with_jacobians``,
``discrete_model.rollout_with_feedback``, ``discrete_model.lqr_recursion``,
``discrete_model.closed_loop_sensitivities``, and the kernels of ``mpc.c``
(``lmpc_core.condensed_qp``, whose numpy code builds on ``lmpc_core.condense``,
``lmpc_core.condensed_solution`` and ``discrete_model.gripper_output_map``; plus a check against the
QP that ``LinearTimeVaryingMPC.solve`` builds), and the grasp-window controller's
(``grasp_window_problem.rollout_with_jacobians``, ``grasp_window_problem.swing_step_qp``,
``estimation._joint_update``), on random states and on the first sample of its offline plans
at 2 l and 1.8 l; and a closed-loop grasp-window run with and without the kernels.

Tolerance: ``rtol = 1e-12`` per element, with ``atol = 1e-12`` times the largest magnitude
of the reference array (an element much smaller than the others carries the rounding of the
large terms it is computed from). The C code follows numpy's evaluation order but its sums
of products cannot follow BLAS's, so agreement is to rounding: the largest deviation
measured, relative to the largest magnitude of its array, was 2.5e-15 (all four kernels;
the rollout without feedback agreed bit for bit). The swing step's gradient is the
exception to that scale: near a converged plan it is the small difference of larger terms,
so it is compared relative to a bound on those terms (see ``_assert_swing_qp_close``).

States are random (seeded) over the joint range with rates up to 6 rad/s; the parameters
are the defaults and a non-default set (unequal arm masses m1 != m3, other length and
gravity, larger and unequal friction).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from brachiation_cosim import model, native
from brachiation_cosim.controllers import discrete_model as dm
from brachiation_cosim.controllers import swing_planner as sp
from brachiation_cosim.controllers import tuned
from brachiation_cosim.controllers.lmpc_core import (
    LinearTimeVaryingMPC,
    condense,
    condensed_qp,
    condensed_solution,
    input_blocking_matrix,
)
from brachiation_cosim.model import RobotParameters

if not native.available():
    pytest.skip(
        f"native kernels unavailable: {native.unavailable_reason()}", allow_module_level=True
    )

RTOL = 1e-12
REPO = Path(__file__).resolve().parent.parent

PARAMETERS = {
    "default": RobotParameters(),
    "changed": RobotParameters(
        m1=0.7, m2=2.6, m3=1.4, l=0.45, g=9.78, fv1=0.05, fv2=0.03, fv3=0.02
    ),
}


@pytest.fixture(params=sorted(PARAMETERS))
def params(request: pytest.FixtureRequest) -> RobotParameters:
    return PARAMETERS[request.param]


def assert_close(actual: np.ndarray, desired: np.ndarray) -> None:
    desired = np.asarray(desired)
    assert np.shape(actual) == desired.shape
    scale = float(np.max(np.abs(desired))) if desired.size else 0.0
    np.testing.assert_allclose(actual, desired, rtol=RTOL, atol=RTOL * scale)


def random_states(rng: np.random.Generator, count: int) -> np.ndarray:
    return np.concatenate([
        rng.uniform(-np.pi, np.pi, (3, count)),
        rng.uniform(-6.0, 6.0, (3, count)),
    ])


def random_mpc_data(rng: np.random.Generator, n: int, m: int, p: int, N: int) -> dict:
    # A near the identity (a discretised model), so that gamma stays of moderate size.
    weights = rng.normal(size=(N, p, p))
    return {
        "x0": rng.normal(size=n),
        "A": np.eye(n) + 0.05 * rng.normal(size=(N, n, n)),
        "B": rng.normal(size=(N, n, m)),
        "c": rng.normal(size=(N, n)),
        "C": rng.normal(size=(N, p, n)),
        "d": rng.normal(size=(N, p)),
        "r": rng.normal(size=(N, p)),
        "Q": weights @ weights.transpose(0, 2, 1),  # symmetric positive semi-definite
    }


# -- the kernels ---------------------------------------------------------------------------


@pytest.mark.parametrize("count", [1, 7, 30, 100])
@pytest.mark.parametrize("T", [0.01, 0.05])
def test_prediction_model_matches_numpy(params: RobotParameters, count: int, T: float):
    rng = np.random.default_rng(count)
    x_bar = random_states(rng, count)
    u_bar = rng.uniform(-25.0, 25.0, count)
    for actual, desired in zip(
        native.prediction_model(x_bar, u_bar, params, T),
        tuned.prediction_model.numpy(x_bar, u_bar, params, T),
        strict=True,
    ):
        assert_close(actual, desired)


def test_prediction_model_takes_friction_and_parameters_into_account():
    """Guards against a kernel that ignores params: the two sets give different models."""
    rng = np.random.default_rng(3)
    x_bar = random_states(rng, 5)
    u_bar = rng.uniform(-5.0, 5.0, 5)
    a_default = native.prediction_model(x_bar, u_bar, PARAMETERS["default"], 0.01)[0]
    a_changed = native.prediction_model(x_bar, u_bar, PARAMETERS["changed"], 0.01)[0]
    assert np.max(np.abs(a_default - a_changed)) > 1e-4
    frictionless = PARAMETERS["changed"].with_values(fv1=0.0, fv2=0.0, fv3=0.0)
    a_free = native.prediction_model(x_bar, u_bar, frictionless, 0.01)[0]
    assert np.max(np.abs(a_free - a_changed)) > 1e-5


@pytest.mark.parametrize("count", [1, 7, 100])
def test_rk4_step_with_jacobians_matches_numpy(params: RobotParameters, count: int):
    rng = np.random.default_rng(100 + count)
    x = random_states(rng, count)
    u = rng.uniform(-25.0, 25.0, count)
    for actual, desired in zip(
        native.rk4_step_with_jacobians(x, u, 0.01, params),
        dm.rk4_step_with_jacobians.numpy(x, u, 0.01, params),
        strict=True,
    ):
        assert_close(actual, desired)


@pytest.mark.parametrize("count", [1, 8])
def test_rk4_step_per_parameters_matches_numpy_and_the_batched_step(count: int):
    rng = np.random.default_rng(200 + count)
    x = random_states(rng, 1)[:, 0]
    sets = np.array([
        PARAMETERS["default"].physical if k % 2 == 0 else PARAMETERS["changed"].physical
        for k in range(count)
    ]) * rng.uniform(0.9, 1.1, (count, 8))
    actual = native.rk4_step_per_parameters(x, 3.5, 0.01, sets)
    assert_close(actual, dm.rk4_step_per_parameters.numpy(x, 3.5, 0.01, sets))
    # Each column is the RK4 step of its own parameters, as the batched kernel computes it.
    for k, row in enumerate(sets):
        params = RobotParameters(**dict(zip(model.PHYSICAL_NAMES, row, strict=True)))
        step = native.rk4_step_with_jacobians(x[:, None], [3.5], 0.01, params)[0][:, 0]
        assert_close(actual[:, k], step)


def test_physical_names_are_the_order_of_the_generated_functions():
    from brachiation_cosim.equations import PARAMETER_NAMES

    params = PARAMETERS["changed"]
    assert model.PHYSICAL_NAMES == PARAMETER_NAMES
    assert params.physical == tuple(getattr(params, n) for n in model.PHYSICAL_NAMES)


def _planner_setup(params: RobotParameters, count: int, seed: int):
    """A rollout as the planner does it: LQR gains along a nominal swing, a perturbed start
    and feedforward, a torque bound that binds at some samples."""
    rng = np.random.default_rng(seed)
    h = 0.01
    start = np.asarray(model.PAPER_START_STATE, dtype=float)
    torques = 3.0 * np.sin(np.linspace(0.0, 3.0, count)) + rng.normal(0.0, 0.5, count)
    nominal, _ = dm.rollout_with_feedback.numpy(
        start, np.zeros((6, count + 1)), torques, np.zeros((count, 1, 6)), h, np.inf, params
    )
    _, a_mat, b_mat = dm.rk4_step_with_jacobians.numpy(nominal[:, :-1], torques, h, params)
    gains = dm.lqr_recursion.numpy(
        a_mat, b_mat, sp._ROLLOUT_Q, sp._ROLLOUT_R, 100.0 * sp._ROLLOUT_Q
    )[0]
    perturbed = start + rng.normal(0.0, 0.05, 6)
    return perturbed, nominal, torques + rng.normal(0.0, 1.0, count), gains, h


@pytest.mark.parametrize("count", [1, 30, 100])
def test_rollout_with_feedback_matches_the_planner_closure(params: RobotParameters, count: int):
    start, nominal, torques, gains, h = _planner_setup(params, count, 200 + count)
    limit = 4.0
    states, applied = native.rollout_with_feedback(
        start, nominal, torques, gains, h, limit, params
    )
    ref_states, ref_applied = dm.rollout_with_feedback.numpy(
        start, nominal, torques, gains, h, limit, params
    )
    assert_close(states, ref_states)
    assert_close(applied, ref_applied)
    if count == 100:  # the test covers the saturation too
        assert np.any(np.abs(ref_applied) == limit)
        assert np.any(np.abs(ref_applied) < limit)


@pytest.mark.parametrize("count", [1, 100])
def test_rollout_without_feedback_is_a_plain_rk4_rollout(params: RobotParameters, count: int):
    rng = np.random.default_rng(300 + count)
    start = random_states(rng, 1)[:, 0]
    torques = rng.uniform(-10.0, 10.0, count)
    nominal = rng.normal(size=(6, count + 1))  # ignored with zero gains
    states, applied = native.rollout_with_feedback(
        start, nominal, torques, np.zeros((count, 1, 6)), 0.01, np.inf, params
    )
    x = start
    for k, u in enumerate(torques):
        x = dm.rk4_step(x, u, 0.01, params)
        assert_close(states[:, k + 1], x)
    np.testing.assert_array_equal(applied, torques)


def test_rollout_of_no_samples_is_the_start():
    start = np.arange(6.0)
    states, applied = native.rollout_with_feedback(
        start, start[:, None], np.empty(0), np.empty((0, 1, 6)), 0.01, 1.0, RobotParameters()
    )
    np.testing.assert_array_equal(states, start[:, None])
    assert applied.shape == (0,)


def test_condense_gives_the_qp_of_the_ltv_mpc():
    """The straightforward condensing (numpy) plus the R and u_ref terms is the QP that
    LinearTimeVaryingMPC.solve hands to ProxSuite (built by the condensed_qp kernel)."""
    n, m, p, N = 6, 1, 10, 30
    rng = np.random.default_rng(7)
    data = random_mpc_data(rng, n, m, p, N)
    R = np.array([[0.01]])
    u_ref = rng.normal(size=(N, m))
    mpc = LinearTimeVaryingMPC(n, m, p, N, u_min=-1e6, u_max=1e6)
    mpc.solve(**data, R=R, u_ref=u_ref)
    qp = mpc.last_problem
    assert qp is not None
    _, _, _, _, hessian_outputs, gradient_outputs, _ = condense(**data)
    r_full = np.eye(N) * R[0, 0]
    hessian = hessian_outputs + 2.0 * r_full
    assert_close(0.5 * (hessian + hessian.T), qp.H)
    assert_close(gradient_outputs - 2.0 * r_full @ u_ref[:, 0], qp.g)


def assert_close_where_finite(actual: np.ndarray, desired: np.ndarray) -> None:
    """assert_close on the finite entries; the infinite ones (lifted or inactive bound rows)
    must be the same."""
    finite = np.isfinite(desired)
    np.testing.assert_array_equal(actual[~finite], desired[~finite])
    assert_close(actual[finite], desired[finite])


def random_qp_case(
    rng: np.random.Generator, n: int, m: int, p: int, N: int, Nu: int,
    states: tuple[int, ...], outputs: tuple[int, ...], centred: bool,
) -> tuple[dict, native.CondensedQP, native.CondensedQP]:
    """Stage data, input weights and references, output bounds (some infinite), and two
    identical QP structures (for the kernel and for numpy). The state and output bounds are
    tight enough for the free response to break some of them, reachably or not."""
    data = random_mpc_data(rng, n, m, p, N)
    weights = rng.normal(size=(N, m, m))
    data["R"] = weights @ weights.transpose(0, 2, 1) + 0.1 * np.eye(m)
    data["u_ref"] = rng.normal(size=(N, m))
    y_min = -rng.uniform(0.5, 3.0, (N, len(outputs)))
    y_max = rng.uniform(0.5, 3.0, (N, len(outputs)))
    y_min[::3] = -np.inf  # inactive rows, and rows bounded on one side
    y_max[::2] = np.inf
    data["y_min"], data["y_max"] = y_min, y_max
    centre = rng.normal(0.0, 0.5, m) if not centred else np.zeros(m)
    half = rng.uniform(0.5, 2.0, m)
    x_min = -rng.uniform(0.5, 3.0, len(states))
    x_max = rng.uniform(0.5, 3.0, len(states))
    structures = [
        native.CondensedQP(
            n, m, p, N, Nu, centre - half, centre + half, states, x_min, x_max, outputs
        )
        for _ in range(2)
    ]
    return data, structures[0], structures[1]


QP_CASES = {
    "tuned controller": (6, 1, 10, 30, 30, (0, 1, 2), (7,)),
    "no bounded outputs": (6, 1, 10, 30, 30, (0, 1, 2), ()),
    "paper LMPC": (6, 1, 2, 2, 2, (0, 1, 2), ()),
    "paper LMPC, blocked": (6, 1, 2, 3, 1, (0, 1, 2), ()),
    "two inputs, blocked": (4, 2, 3, 5, 3, (1, 3), (0, 2)),
    "N = 1": (1, 1, 1, 1, 1, (0,), (0,)),
    "no bounded states": (3, 2, 2, 4, 1, (), (1,)),
}
BUFFERS = (
    "x_free", "gamma", "hessian", "gradient", "constraints", "lower", "upper", "row_present"
)


@pytest.mark.parametrize("case", sorted(QP_CASES))
@pytest.mark.parametrize("centred", [True, False])
def test_condensed_qp_matches_numpy(case: str, centred: bool):
    """The kernel (backward recursion) and numpy (y_gain' Q y_gain, blocking by matrices)
    give the same QP, lifted rows included."""
    n, m, p, N, Nu, states, outputs = QP_CASES[case]
    data, qp, reference = random_qp_case(
        np.random.default_rng(500 + n * N + Nu), n, m, p, N, Nu, states, outputs, centred
    )
    constant, relaxed = native.condensed_qp(**data, qp=qp)
    ref_constant, ref_relaxed = condensed_qp.numpy(**data, qp=reference)
    for name in BUFFERS:
        assert_close_where_finite(getattr(qp, name), getattr(reference, name))
    assert constant == pytest.approx(ref_constant, rel=RTOL)
    assert relaxed == ref_relaxed
    np.testing.assert_array_equal(qp.hessian, qp.hessian.T)


def test_condensed_qp_cases_lift_rows_and_leave_rows_inactive():
    """Guards the cases above: together they include lifted rows, inactive (infinite) rows
    and finite ones."""
    relaxed, inactive, finite = 0, 0, 0
    for n, m, p, N, Nu, states, outputs in QP_CASES.values():
        for centred in (True, False):
            data, qp, _ = random_qp_case(
                np.random.default_rng(500 + n * N + Nu), n, m, p, N, Nu, states, outputs,
                centred,
            )
            relaxed += native.condensed_qp(**data, qp=qp)[1]
            lower, upper = qp.lower[qp.n_var :], qp.upper[qp.n_var :]
            inactive += int(np.sum(np.isinf(lower) & np.isinf(upper)))
            finite += int(np.sum(np.isfinite(lower) & np.isfinite(upper)))
    assert relaxed > 0 and inactive > relaxed and finite > 0


def test_condensed_qp_weighs_the_symmetric_part_of_q():
    """An unsymmetric Q gives the QP of its symmetric part (as numpy's symmetrised
    y_gain' Q y_gain does) in the Hessian, and the same gradient and constant as numpy."""
    n, m, p, N, Nu, states, outputs = QP_CASES["two inputs, blocked"]
    data, qp, reference = random_qp_case(
        np.random.default_rng(7), n, m, p, N, Nu, states, outputs, True
    )
    data["Q"] = data["Q"] + np.random.default_rng(8).normal(size=data["Q"].shape)
    native.condensed_qp(**data, qp=qp)
    condensed_qp.numpy(**data, qp=reference)
    for name in BUFFERS:
        assert_close_where_finite(getattr(qp, name), getattr(reference, name))


def test_blocked_qp_of_the_ltv_mpc_is_the_blocked_condensed_prediction():
    """The control horizon (Nu < N) by the kernel's folding is the QP of the blocking
    matrix M: M' (H + 2 R) M (symmetrised), M' (g - 2 R u_ref) and rows gamma M (at unit norm)."""
    n, m, p, N, Nu = 6, 1, 2, 5, 2
    rng = np.random.default_rng(9)
    data = random_mpc_data(rng, n, m, p, N)
    R = np.array([[0.3]])
    u_ref = rng.normal(size=(N, m))
    mpc = LinearTimeVaryingMPC(
        n, m, p, N, u_min=-1e3, u_max=1e3, x_min=[-50.0] * 3 + [-np.inf] * 3,
        x_max=[50.0] * 3 + [np.inf] * 3, control_horizon=Nu,
    )
    mpc.solve(**data, R=R, u_ref=u_ref)
    problem = mpc.last_problem
    blocking = input_blocking_matrix(N, Nu, m)
    x_free, gamma, _, _, hessian, gradient, _ = condense(**data)
    r_full = R[0, 0] * np.eye(N)
    hessian = blocking.T @ (hessian + 2.0 * r_full) @ blocking
    assert_close(problem.H, 0.5 * (hessian + hessian.T))
    assert_close(problem.g, blocking.T @ (gradient - 2.0 * r_full @ u_ref[:, 0]))
    # The state rows are scaled to unit norm, their bounds with them.
    rows = (gamma[1:, :3] @ blocking).reshape(3 * N, Nu)
    scale = 1.0 / np.linalg.norm(rows, axis=1)
    assert_close(problem.C[Nu:], rows * scale[:, None])
    assert_close(problem.l[Nu:], (-50.0 - x_free[1:, :3].reshape(-1)) * scale)


def test_condensed_qp_takes_per_stage_data_given_once():
    """Data shared by all stages may be given once (broadcast, as LinearTimeVaryingMPC.solve
    documents): the same QP as stacked copies."""
    n, m, p, N, Nu, states, outputs = QP_CASES["two inputs, blocked"]
    data, qp, reference = random_qp_case(
        np.random.default_rng(12), n, m, p, N, Nu, states, outputs, True
    )
    once = {key: data[key][0] for key in ("A", "B", "c", "C", "d", "r", "Q", "R", "u_ref")}
    stacked = {key: np.repeat(value[np.newaxis], N, axis=0) for key, value in once.items()}
    native.condensed_qp(**{**data, **once}, qp=qp)
    native.condensed_qp(**{**data, **stacked}, qp=reference)
    for name in BUFFERS:
        np.testing.assert_array_equal(getattr(qp, name), getattr(reference, name))


@pytest.mark.parametrize("case", ["tuned controller", "two inputs, blocked", "N = 1"])
def test_condensed_solution_matches_numpy(case: str):
    n, m, p, N, Nu, states, outputs = QP_CASES[case]
    rng = np.random.default_rng(600 + n * N)
    data, qp, _ = random_qp_case(rng, n, m, p, N, Nu, states, outputs, True)
    native.condensed_qp(**data, qp=qp)
    v = rng.normal(size=qp.n_var)
    result = native.condensed_solution(v, qp)
    reference = condensed_solution.numpy(v, qp)
    for actual, desired in zip(result[:3], reference[:3], strict=True):
        assert_close(actual, desired)
    assert result[3] == pytest.approx(reference[3], rel=RTOL)
    assert isinstance(result[3], float)


@pytest.mark.parametrize("count", [1, 7, 30])
def test_gripper_output_map_matches_numpy(params: RobotParameters, count: int):
    rng = np.random.default_rng(700 + count)
    points = random_states(rng, count)
    for actual, desired in zip(
        native.gripper_output_map(points, params),
        dm.gripper_output_map.numpy(points, params),
        strict=True,
    ):
        assert_close(actual, desired)


def test_gripper_output_map_linearises_the_gripper_position_and_velocity(
    params: RobotParameters,
):
    """rows x + offsets is (position, velocity) at the points, and their first-order
    approximation nearby (the error shrinks with the square of the step)."""
    rng = np.random.default_rng(11)
    points = random_states(rng, 5)
    rows, offsets = native.gripper_output_map(points, params)

    def outputs(x: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [model.gripper_position(x[:3], params), model.gripper_velocity(x, params)]
        ).T

    step = rng.normal(size=points.shape)
    np.testing.assert_allclose(
        np.einsum("kij,jk->ki", rows, points) + offsets, outputs(points), atol=1e-12
    )
    errors = []
    for h in (1e-3, 1e-4):
        moved = points + h * step
        errors.append(
            np.max(np.abs(np.einsum("kij,jk->ki", rows, moved) + offsets - outputs(moved)))
        )
    assert errors[1] < 0.02 * errors[0]


MPC_QP = random_qp_case(np.random.default_rng(0), 3, 1, 2, 4, 4, (0, 1), (1,), True)[:2]
BAD_QP_CALLS = {
    "A": ("A", lambda: native.condensed_qp(
        **{**MPC_QP[0], "A": np.zeros((4, 3, 2))}, qp=MPC_QP[1])),
    "Q": ("Q", lambda: native.condensed_qp(**{**MPC_QP[0], "Q": np.zeros((4, 2))}, qp=MPC_QP[1])),
    **{
        f"stage data: {name}": (name, lambda name=name, value=value: native.condensed_qp(
            **{**MPC_QP[0], name: value}, qp=MPC_QP[1]))
        for name, value in (
            ("x0", np.zeros((3, 1))), ("A", np.zeros((0, 3, 3))), ("B", np.zeros((4, 2, 1))),
            ("c", np.zeros((4, 2))), ("C", np.zeros((4, 2, 2))), ("d", np.zeros((4, 3))),
            ("r", np.zeros((3, 2))),
        )
    },
    "R": ("R", lambda: native.condensed_qp(**{**MPC_QP[0], "R": np.zeros((2, 2))}, qp=MPC_QP[1])),
    "y_max": ("y_max", lambda: native.condensed_qp(
        **{**MPC_QP[0], "y_max": np.zeros((4, 2))}, qp=MPC_QP[1])),
    "v": ("v", lambda: native.condensed_solution(np.zeros(3), MPC_QP[1])),
    "points": ("points", lambda: native.gripper_output_map(np.zeros((3, 4)), P)),
    "control_horizon": ("control_horizon", lambda: native.CondensedQP(
        3, 1, 2, 4, 5, [-1.0], [1.0], (0,), [-1.0], [1.0], ())),
    "state_index": ("state_index", lambda: native.CondensedQP(
        3, 1, 2, 4, 4, [-1.0], [1.0], (3,), [-1.0], [1.0], ())),
    "x_min": ("x_min", lambda: native.CondensedQP(
        3, 1, 2, 4, 4, [-1.0], [1.0], (0, 1), [-1.0], [1.0], ())),
    "output_index": ("output_index", lambda: native.CondensedQP(
        3, 1, 2, 4, 4, [-1.0], [1.0], (), [], [], (0.5,))),
}


def test_the_mpc_kernels_are_dispatched_from_their_numpy_code():
    for function in (condensed_qp, condensed_solution, dm.gripper_output_map):
        assert callable(function.numpy) and function is not function.numpy


# -- argument checks -----------------------------------------------------------------------

P = RobotParameters()
X3 = np.zeros((6, 3))
U3 = np.zeros(3)
G3 = np.zeros((3, 1, 6))
#: a valid swing_step_qp call (n = 3, a segment of stages 2..3, blocks (0, 1)(2))
SWING_QP = {
    "states": np.zeros((6, 4)), "a_mat": np.zeros((3, 6, 6)), "b_mat": np.zeros((3, 6, 1)),
    "torques": U3, "params": P, "torque_weights": np.ones(3), "damping": 0.1, "first": 2,
    "references": np.zeros((2, 4)),
    "weights": np.ones(4), "guard_start": 1, "guard_height": -0.01, "weight_height": 1e6,
    "joint_bound": np.pi, "starts": [0, 2], "trust_region": 1.0, "tau_max": 30.0,
}
#: a valid joint_update call
JOINT_UPDATE = {
    "mean": np.r_[np.zeros(6), 1.0, 2.0, 1.0, 0.5, 0.01, 0.01, 0.01],
    "covariance": np.eye(13), "measured": np.zeros(6), "torque": 0.0, "sample_time": 0.01,
    "nominal": P, "process": np.zeros((13, 13)), "measurement": np.eye(6),
    "lower": np.zeros(7), "upper": np.ones(7), "physical_index": [0, 1, 2, 3, 5, 6, 7],
    "difference_step": 1e-6,
}

BAD_CALLS = {
    "x_bar: rows": ("x_bar", lambda: native.prediction_model(np.zeros((5, 3)), U3, P, 0.01)),
    "x_bar: 1-D": ("x_bar", lambda: native.prediction_model(np.zeros(6), U3, P, 0.01)),
    "u_bar: length": ("u_bar", lambda: native.prediction_model(X3, np.zeros(4), P, 0.01)),
    "u_bar: text": ("u_bar", lambda: native.prediction_model(X3, ["a", "b", "c"], P, 0.01)),
    "x: rows": ("x", lambda: native.rk4_step_with_jacobians(np.zeros((3, 6)), U3, 0.01, P)),
    "u: 2-D": ("u", lambda: native.rk4_step_with_jacobians(X3, np.zeros((3, 1)), 0.01, P)),
    "x: one state": ("x", lambda: native.rk4_step_per_parameters(
        np.zeros(5), 0.0, 0.01, np.zeros((2, 8)))),
    "physical: columns": ("physical", lambda: native.rk4_step_per_parameters(
        np.zeros(6), 0.0, 0.01, np.zeros((2, 7)))),
    "start": ("start", lambda: native.rollout_with_feedback(
        np.zeros(5), np.zeros((6, 4)), U3, G3, 0.01, 1.0, P)),
    "nominal": ("nominal", lambda: native.rollout_with_feedback(
        np.zeros(6), np.zeros((6, 3)), U3, G3, 0.01, 1.0, P)),
    "torques": ("torques", lambda: native.rollout_with_feedback(
        np.zeros(6), np.zeros((6, 4)), np.zeros((3, 1)), G3, 0.01, 1.0, P)),
    "gains": ("gains", lambda: native.rollout_with_feedback(
        np.zeros(6), np.zeros((6, 4)), U3, np.zeros((3, 6)), 0.01, 1.0, P)),
    **{
        f"swing_step_qp: {name}": (name, lambda name=name, value=value: native.swing_step_qp(
            **{**SWING_QP, name: value}))
        for name, value in {
            "torques": np.zeros((3, 1)), "states": np.zeros((6, 3)),
            "a_mat": np.zeros((3, 6, 1)), "b_mat": np.zeros((2, 6, 1)),
            "torque_weights": np.ones(4), "first": 4, "guard_start": 3,
            "references": np.zeros((3, 4)), "weights": np.ones(3), "starts": [0, 2, 1],
        }.items()
    },
    "rollout_with_jacobians: start": ("start", lambda: native.rollout_with_jacobians(
        np.zeros(5), U3, 0.01, P)),
    "rollout_with_jacobians: torques": ("torques", lambda: native.rollout_with_jacobians(
        np.zeros(6), np.zeros((3, 1)), 0.01, P)),
    "swing_step_qp: starts not from 0": ("starts", lambda: native.swing_step_qp(
        **{**SWING_QP, "starts": [1, 2]})),
    "swing_step_qp: starts beyond n": ("starts", lambda: native.swing_step_qp(
        **{**SWING_QP, "starts": [0, 3]})),
    "swing_step_qp: starts 2-D": ("starts", lambda: native.swing_step_qp(
        **{**SWING_QP, "starts": [[0, 1]]})),
    "through_grasp: x": ("x", lambda: native.through_grasp(np.zeros(5), 0.0, 0.01, P, 0.0)),
    **{
        f"joint_update: {name}": (name, lambda name=name, value=value: native.joint_update(
            **{**JOINT_UPDATE, name: value}))
        for name, value in {
            "mean": np.zeros(12), "covariance": np.zeros((13, 6)), "measured": np.zeros(13),
            "process": np.zeros((6, 6)), "measurement": np.zeros((13, 13)),
            "lower": np.zeros(6), "upper": np.zeros(8), "physical_index": [0, 1, 2, 3, 5, 6],
        }.items()
    },
}


@pytest.mark.parametrize("case", sorted(BAD_QP_CALLS) + sorted(BAD_CALLS))
def test_bad_shapes_raise_a_one_line_value_error_naming_the_argument(case: str):
    """The kernels' arguments (BAD_CALLS) and the condensed QP's (BAD_QP_CALLS)."""
    name, call = {**BAD_QP_CALLS, **BAD_CALLS}[case]
    with pytest.raises(ValueError, match=rf"^{name} must ") as excinfo:
        call()
    assert "\n" not in str(excinfo.value)


def test_params_must_be_robot_parameters():
    with pytest.raises(TypeError, match="params must be a RobotParameters"):
        native.prediction_model(X3, U3, (1.0, 2.0), 0.01)


def test_inputs_of_any_layout_are_accepted():
    """Transposed (non-contiguous), read-only, offset and integer inputs are converted or
    passed as they are, not refused."""
    rng = np.random.default_rng(11)
    x = random_states(rng, 4)
    u = rng.uniform(-5.0, 5.0, 4)
    reference = native.prediction_model(x, u, P, 0.01)
    x_t = np.asfortranarray(x)
    u_ro = u.copy()
    u_ro.flags.writeable = False
    for actual, desired in zip(
        native.prediction_model(x_t, u_ro, P, 0.01), reference, strict=True
    ):
        np.testing.assert_array_equal(actual, desired)
    big = np.concatenate([np.ones((2, 4)), x, np.ones((3, 4))])
    offset_view = big[2:8]  # contiguous, but not at the start of its buffer
    for actual, desired in zip(
        native.prediction_model(offset_view, u, P, 0.01), reference, strict=True
    ):
        np.testing.assert_array_equal(actual, desired)
    x_next = native.rk4_step_with_jacobians(np.zeros((6, 2), dtype=int), [0, 1], 0.01, P)[0]
    assert x_next.shape == (6, 2)


# -- building ------------------------------------------------------------------------------

_PROBE = (
    "import sys; from brachiation_cosim import native, model; "
    "print(native.available()); print(str(native.unavailable_reason()).splitlines()[0]); "
    "print(native.library_path())\n"
    "try:\n"
    "    native.prediction_model([[0.0]] * 6, [0.0], model.RobotParameters(), 0.01)\n"
    "except RuntimeError as exc:\n"
    "    print(type(exc).__name__ + ':', str(exc).splitlines()[0])\n"
)


def _probe(cache: Path, **env: str) -> subprocess.Popen[str]:
    environment = {**os.environ, "XDG_CACHE_HOME": str(cache), **env}
    environment["PYTHONPATH"] = os.pathsep.join(
        [str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]
    )
    return subprocess.Popen(
        [sys.executable, "-c", _PROBE], env=environment, cwd=str(cache),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


@pytest.mark.parametrize(
    ("compiler", "cause"),
    [("/nonexistent/cc", "not found on PATH"), ("false", "compiling the native kernels failed")],
)
def test_without_a_working_compiler_the_kernels_are_unavailable(tmp_path, compiler, cause):
    """Import never fails; available() is False and a kernel raises NativeError with the
    cause (the caller falls back to numpy)."""
    process = _probe(tmp_path, CC=compiler)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 0, err
    lines = out.splitlines()
    assert lines[0] == "False"
    assert cause in lines[1]
    assert lines[2] == "None"
    # The package's own error, a RuntimeError.
    assert lines[3].startswith("NativeError: native kernels unavailable:")
    assert cause in lines[3]


def test_concurrent_first_builds_share_one_cache(tmp_path):
    """Two processes building into an empty cache at once both load a complete library, and
    no temporary file is left behind."""
    processes = [_probe(tmp_path) for _ in range(2)]
    results = [process.communicate(timeout=300) for process in processes]
    for process, (out, err) in zip(processes, results, strict=True):
        assert process.returncode == 0, err
        assert out.splitlines()[:2] == ["True", "None"], out
    built = sorted((tmp_path / "brachiation-cosim").iterdir())
    assert [path.name for path in built] == [Path(results[0][0].splitlines()[2]).name]
    assert built[0].name.startswith("brachiation-native-")


def test_accelerated_functions_run_the_kernel_unless_switched_off(monkeypatch):
    """The package's numpy functions dispatch to the kernels, and back with the switch."""
    rng = np.random.default_rng(11)
    x = random_states(rng, 9)
    u = rng.uniform(-20.0, 20.0, 9)
    params = PARAMETERS["changed"]
    calls = []
    kernel = native.rk4_step_with_jacobians

    def spy(*args):
        calls.append("kernel")
        return kernel(*args)

    monkeypatch.setattr(native, "rk4_step_with_jacobians", spy)
    dispatching = native.accelerated(native.rk4_step_with_jacobians)(
        dm.rk4_step_with_jacobians.numpy
    )
    monkeypatch.delenv(native.DISABLE_VARIABLE, raising=False)
    fast = dispatching(x, u, 0.01, params)
    assert calls == ["kernel"]
    monkeypatch.setenv(native.DISABLE_VARIABLE, "0")
    assert not native.enabled()
    slow = dispatching(x, u, 0.01, params)
    assert calls == ["kernel"]  # the numpy code ran
    for a, b in zip(fast, slow, strict=True):
        assert_close(a, b)
    for function in (
        dm.rk4_step_with_jacobians, dm.rollout_with_feedback, dm.lqr_recursion,
        dm.closed_loop_sensitivities, tuned.prediction_model, dm.gripper_output_map,
        condensed_qp, condensed_solution,
    ):
        assert callable(function.numpy) and function is not function.numpy


@pytest.mark.parametrize("count", [1, 30, 100])
def test_lqr_recursion_matches_numpy(params: RobotParameters, count: int):
    _, nominal, torques, _, h = _planner_setup(params, count, 500 + count)
    _, a_mat, b_mat = dm.rk4_step_with_jacobians.numpy(nominal[:, :-1], torques, h, params)
    q = np.diag([100.0] * 3 + [0.1] * 3)
    p_end = 100.0 * sp._ROLLOUT_Q
    gains, costs = native.lqr_recursion(a_mat, b_mat, q, 0.01, p_end)
    ref_gains, ref_costs = dm.lqr_recursion.numpy(a_mat, b_mat, q, 0.01, p_end)
    assert_close(gains, ref_gains)
    assert_close(costs, ref_costs)
    np.testing.assert_array_equal(costs[-1], p_end)
    np.testing.assert_array_equal(costs, costs.transpose(0, 2, 1))  # symmetrised exactly


def test_lqr_recursion_of_no_samples_is_the_terminal_cost():
    p_end = np.diag(np.arange(1.0, 7.0))
    gains, costs = native.lqr_recursion(
        np.empty((0, 6, 6)), np.empty((0, 6, 1)), np.eye(6), 0.1, p_end
    )
    assert gains.shape == (0, 1, 6)
    np.testing.assert_array_equal(costs, p_end[None])


@pytest.mark.parametrize("count", [1, 2, 30, 100])
def test_closed_loop_sensitivities_match_numpy(params: RobotParameters, count: int):
    _, nominal, torques, gains, h = _planner_setup(params, count, 600 + count)
    _, a_mat, b_mat = dm.rk4_step_with_jacobians.numpy(nominal[:, :-1], torques, h, params)
    sens, du = native.closed_loop_sensitivities(a_mat, b_mat, gains)
    ref_sens, ref_du = dm.closed_loop_sensitivities.numpy(a_mat, b_mat, gains)
    assert_close(sens, ref_sens)
    assert_close(du, ref_du)
    # Causality: dv_j moves neither x_k for k <= j nor u_k for k < j.
    k, j = np.indices((count + 1, count))
    assert np.all(sens.transpose(0, 2, 1)[k <= j] == 0.0)
    np.testing.assert_array_equal(np.triu(du, 1), 0.0)
    np.testing.assert_array_equal(np.diag(du), 1.0)


def test_closed_loop_sensitivities_are_the_rollouts_derivative():
    # The planner's use: along an iterate (states, applied torques), the rollout under its
    # feedback from the same start reproduces the iterate at dv = 0; its central differences
    # in one dv component (step 1e-6 N m: truncation ~1e-12, rounding ~1e-10) must match.
    params = RobotParameters()
    _, nominal, torques, gains, h = _planner_setup(params, 40, 700)
    start = nominal[:, 0]
    states, applied = dm.rollout_with_feedback.numpy(
        start, nominal, torques, gains, h, np.inf, params
    )
    _, a_mat, b_mat = dm.rk4_step_with_jacobians.numpy(states[:, :-1], applied, h, params)
    sens, du = native.closed_loop_sensitivities(a_mat, b_mat, gains)
    step, j = 1e-6, 7
    bump = np.zeros(40)
    bump[j] = step
    up = dm.rollout_with_feedback.numpy(start, states, applied + bump, gains, h, np.inf, params)
    down = dm.rollout_with_feedback.numpy(
        start, states, applied - bump, gains, h, np.inf, params
    )
    np.testing.assert_allclose((up[0] - down[0]).T / (2 * step), sens[:, :, j], atol=1e-6)
    np.testing.assert_allclose((up[1] - down[1]) / (2 * step), du[:, j], atol=1e-6)


# -- the grasp-window controller's step and estimator --------------------------------------

def _swing_step_arguments(
    states: np.ndarray, torques: np.ndarray, params: RobotParameters, blocked: bool,
    problem=None, damping: float = 0.1, trust_region: float = 1.0,
) -> tuple:
    """The arguments of grasp_window_problem.swing_step_qp as _SwingProblem.step makes them (the
    grasp-window settings' segment, guard and blocking; references from the problem, or
    random ones)."""
    from brachiation_cosim.controllers.grasp_window_problem import _SwingProblem
    from brachiation_cosim.controllers.grasp_window_settings import GraspWindowSettings

    settings = GraspWindowSettings()
    if problem is None:
        problem = _SwingProblem(settings, params, 2.0 * params.l)
    n = torques.size
    first = max(n - settings.approach_samples, 1)
    start = max(first - settings.guard_samples, 1)
    stages = np.arange(first, n + 1)
    starts = problem._blocking(n)[0] if blocked else None
    _, a, b = dm.rk4_step_with_jacobians(states[:, :n], torques, settings.sample_time, params)
    return (
        states, a, b, torques, params, problem._torque_weights(states, n), damping, first,
        problem._references(n, stages, states), problem.weights, start,
        problem.guard_height, settings.weight_height, np.pi - settings.joint_margin, starts,
        trust_region, params.tau_max,
    )


def _assert_swing_qp_close(arguments: tuple, cost: float = 0.0) -> float:
    """Kernel against numpy; returns the largest deviation relative to each array's scale."""
    from brachiation_cosim.controllers.grasp_window_problem import swing_step_qp

    actual = native.swing_step_qp(*arguments)
    desired = swing_step_qp.numpy(*arguments)
    hessian, gradient, lower, upper, cost_there = desired
    assert_close(actual[0], hessian)
    # The cost at the rollout, a sum of squares: to rounding of its largest term.
    assert actual.cost == pytest.approx(cost_there, rel=1e-12, abs=1e-300)
    # Near a converged plan the gradient is the small difference of the torque cost's
    # terms 2 w u and the outputs' 2 r' W e, and its rounding is theirs: by Cauchy-Schwarz
    # |r' W e| <= sqrt(r' W r) sqrt(e' W e) <= sqrt(max diag(hessian) cost).
    torques, weights_u = arguments[3], arguments[5]
    scale = max(
        float(np.max(np.abs(gradient))), float(np.max(np.abs(2.0 * weights_u * torques))),
        float(np.sqrt(np.max(np.diag(hessian)) * cost)),
    )
    np.testing.assert_allclose(actual[1], gradient, rtol=RTOL, atol=RTOL * scale)
    np.testing.assert_array_equal(actual[2], lower)
    np.testing.assert_array_equal(actual[3], upper)
    return max(
        float(np.max(np.abs(actual[0] - hessian))) / float(np.max(np.abs(hessian))),
        float(np.max(np.abs(actual[1] - gradient))) / scale,
    )


@pytest.mark.parametrize("blocked", [False, True])
@pytest.mark.parametrize("count", [1, 5, 13, 40, 90])
def test_swing_step_qp_matches_numpy_on_random_states(
    params: RobotParameters, count: int, blocked: bool
):
    """Random states over the joint range (so the guard and the joint bounds carry rows)."""
    from brachiation_cosim.controllers.grasp_window_problem import _SwingProblem
    from brachiation_cosim.controllers.grasp_window_settings import GraspWindowSettings

    rng = np.random.default_rng(count)
    states = np.concatenate([
        rng.uniform(-3.6, 3.6, (3, count + 1)), rng.uniform(-6.0, 6.0, (3, count + 1))
    ])
    torques = rng.uniform(-30.0, 30.0, count)
    problem = _SwingProblem(GraspWindowSettings(power_weight=1e-2), params, 2.0 * params.l)
    arguments = _swing_step_arguments(states, torques, params, blocked, problem)
    guard = np.arange(arguments[10], arguments[7])
    if count >= 40:  # the guard's and the bounds' rows are there
        heights = model.gripper_position(states[:3, guard], params)[1]
        assert np.any(heights > problem.guard_height)
        assert np.any(np.abs(states[:3, 1:]) > np.pi)
    _assert_swing_qp_close(arguments)


@pytest.mark.parametrize("count", [0, 1, 30, 90])
def test_rollout_with_jacobians_is_the_rollout_and_its_jacobians(
    params: RobotParameters, count: int
):
    """The states bit for bit those of the planner's rollout (no feedback); the Jacobians
    those of the numpy RK4 step along them."""
    from brachiation_cosim.controllers import grasp_window_problem

    rng = np.random.default_rng(count)
    start = random_states(rng, 1)[:, 0]
    torques = rng.uniform(-10.0, 10.0, count)
    states, a, b = native.rollout_with_jacobians(start, torques, 0.01, params)
    rollout, _ = dm.rollout_with_feedback.numpy(
        start, np.zeros((6, count + 1)), torques, np.zeros((count, 1, 6)), 0.01, np.inf, params
    )
    np.testing.assert_array_equal(states, rollout)
    for actual, desired in zip(
        (states, a, b),
        grasp_window_problem.rollout_with_jacobians.numpy(start, torques, 0.01, params), strict=True
    ):
        assert_close(actual, desired)
    if count:
        _, a_np, b_np = dm.rk4_step_with_jacobians.numpy(rollout[:, :-1], torques, 0.01, params)
        assert_close(a, a_np)
        assert_close(b, b_np)


@pytest.fixture(scope="module", params=[1.0, 0.9], ids=["2 l", "1.8 l"])
def first_sample(request: pytest.FixtureRequest) -> tuple:
    """The first sample of the grasp-window controller's offline plan at 2 l and 1.8 l: its
    problem, start state and torques."""
    from brachiation_cosim.config import resolve_config

    config = resolve_config({"target_dx": request.param}, preset="grasp_window")
    controller = config.build_controller()
    return controller._problem, controller.start_state, controller._torques.copy()


@pytest.mark.parametrize("blocked", [False, True])
@pytest.mark.parametrize("perturbed", [False, True])
def test_swing_step_qp_matches_numpy_on_the_offline_plan(
    first_sample: tuple, blocked: bool, perturbed: bool
):
    from brachiation_cosim.controllers import grasp_window_problem

    problem, start, torques = first_sample
    if perturbed:  # away from the optimum: a gradient of its own size
        torques = torques + np.random.default_rng(5).normal(0.0, 0.3, torques.size)
    states = problem.rollout(start, torques)
    # the rollout and its Jacobians in one pass: the planner's rollout and Jacobians
    fused = grasp_window_problem.rollout_with_jacobians(start, torques, 0.01, problem.params)
    np.testing.assert_array_equal(fused[0], states)
    _, a, b = dm.rk4_step_with_jacobians(states[:, :-1], torques, 0.01, problem.params)
    assert_close(fused[1], a)
    assert_close(fused[2], b)
    arguments = _swing_step_arguments(
        states, torques, problem.params, blocked, problem,
        *(() if blocked else (1.0, np.inf)),  # the offline plan's step: no trust region
    )
    cost = problem.cost(start, torques)
    _assert_swing_qp_close(arguments, cost)
    # The QP's own cost is the problem's, so that the line search can take it from there.
    assert native.swing_step_qp(*arguments).cost == pytest.approx(cost, rel=1e-12)


def test_swing_step_qp_gives_the_step_of_the_numpy_code(first_sample: tuple, monkeypatch):
    """The controller's step (QP solved) with the kernel and with the numpy code."""
    from brachiation_cosim.controllers import grasp_window_problem

    problem, start, torques = first_sample
    fast = problem.step(start, torques, 0.1, 1.0, blocked=True)
    for name in ("swing_step_qp", "rollout_with_jacobians"):
        monkeypatch.setattr(grasp_window_problem, name, getattr(grasp_window_problem, name).numpy)
    slow = problem.step(start, torques, 0.1, 1.0, blocked=True)
    np.testing.assert_allclose(fast, slow, rtol=0.0, atol=1e-9)


def _estimator_calls(params: RobotParameters, count: int) -> list[tuple]:
    """The arguments of estimation._joint_update along a noisy swing of a perturbed plant."""
    from brachiation_cosim.controllers import estimation

    rng = np.random.default_rng(2)
    estimator = estimation.JointEstimator(params, 0.01)
    plant = params.with_values(m2=1.1 * params.m2, fv2=params.fv2 + 0.02)
    x = np.asarray(model.PAPER_START_STATE, dtype=float)
    estimator.start(x)
    calls = []
    for k in range(count):
        u = 3.0 * np.sin(0.1 * k)
        x = dm.rk4_step(x, u, 0.01, plant)
        measured = x + rng.normal(0.0, [1e-3] * 3 + [1e-2] * 3)
        calls.append((
            estimator.mean.copy(), estimator.covariance.copy(), measured, u, 0.01,
            estimator.nominal, estimator._process, estimator._measurement,
            estimator._lower, estimator._upper, estimation._PHYSICAL_INDEX,
            estimation.DIFFERENCE_STEP,
        ))
        estimator.update(measured, u)
    return calls


def test_joint_update_matches_numpy_along_a_swing(params: RobotParameters):
    from brachiation_cosim.controllers.estimation import _joint_update

    for arguments in _estimator_calls(params, 60):
        for actual, desired in zip(
            native.joint_update(*arguments), _joint_update.numpy(*arguments), strict=True
        ):
            assert_close(actual, desired)


def test_joint_update_matches_numpy_on_random_filter_states():
    """Random means (states over the joint range) and covariances, clipped parameters."""
    from brachiation_cosim.controllers import estimation

    rng = np.random.default_rng(8)
    base = _estimator_calls(P, 1)[0]
    for _ in range(20):
        mean = np.r_[random_states(rng, 1)[:, 0], base[0][6:] * rng.uniform(0.3, 5.0, 7)]
        mean[6 + 4:] += 0.01  # friction: the nominal is 0 (valid parameters need >= 0)
        root = rng.normal(0.0, 0.05, (13, 13))
        arguments = (mean, root @ root.T, rng.normal(0.0, 1.0, 6), rng.uniform(-20, 20),
                     0.01, PARAMETERS["changed"], *base[6:])
        for actual, desired in zip(
            native.joint_update(*arguments), estimation._joint_update.numpy(*arguments),
            strict=True,
        ):
            assert_close(actual, desired)


def test_joint_update_matches_numpy_with_a_held_torque():
    """A torque written when it was computed: the previous one held for part of the sample
    (two RK4 steps), and the limits of that split (none held, or held all along)."""
    from brachiation_cosim.controllers import estimation

    rng = np.random.default_rng(4)
    for arguments in _estimator_calls(P, 20)[5::5]:
        for held_time in (0.0, 1e-3, 4.5e-3, 0.01):
            extended = (*arguments, rng.uniform(-5.0, 5.0), held_time)
            for actual, desired in zip(
                native.joint_update(*extended), estimation._joint_update.numpy(*extended),
                strict=True,
            ):
                assert_close(actual, desired)
    # Held for none of the sample is one step under its torque; held all along, under the
    # held one.
    np.testing.assert_array_equal(native.joint_update(*arguments, 7.0, 0.0)[0],
                                  native.joint_update(*arguments)[0])
    held_all_along = list(arguments)
    held_all_along[3] = 7.0
    np.testing.assert_array_equal(native.joint_update(*arguments, 7.0, 0.02)[0],
                                  native.joint_update(*held_all_along)[0])


@pytest.mark.parametrize("params", list(PARAMETERS.values()), ids=list(PARAMETERS))
def test_through_grasp_matches_numpy(params: RobotParameters):
    """Random states, torques and capture times, the sample's ends included."""
    from brachiation_cosim.controllers import estimation

    rng = np.random.default_rng(6)
    states = random_states(rng, 40)
    for k in range(states.shape[1]):
        capture = (0.0, 0.01, rng.uniform(0.0, 0.01))[k % 3]
        torque = rng.uniform(-20.0, 20.0)
        assert_close(native.through_grasp(states[:, k], torque, 0.01, params, capture),
                     estimation._through_grasp.numpy(states[:, k], torque, 0.01, params,
                                                     capture))


def test_through_grasp_many_is_through_grasp_case_by_case():
    """The batch against the single kernel (bit for bit: the same C function per case) and
    against numpy, with a model per case and capture times at and between the sample's
    ends; a bad shape is refused."""
    from brachiation_cosim.controllers import estimation

    rng = np.random.default_rng(8)
    count = 9
    states = random_states(rng, count).T
    models = [RobotParameters(m1=rng.uniform(0.9, 1.1), m2=rng.uniform(1.8, 2.2),
                              l=rng.uniform(0.48, 0.52)) for _ in range(count)]
    physicals = np.array([m.physical for m in models])
    times = np.r_[0.0, 0.01, rng.uniform(0.0, 0.01, count - 2)]
    batch = native.through_grasp_many(states, 3.0, 0.01, physicals, times)
    for k in range(count):
        np.testing.assert_array_equal(
            batch[k], native.through_grasp(states[k], 3.0, 0.01, models[k], times[k]))
    assert_close(batch, estimation._through_grasp_many.numpy(states, 3.0, 0.01, physicals,
                                                             times))
    assert native.through_grasp_many(np.zeros((0, 6)), 0.0, 0.01, np.zeros((0, 8)),
                                     np.zeros(0)).shape == (0, 6)
    with pytest.raises(ValueError, match="physicals"):
        native.through_grasp_many(states, 3.0, 0.01, physicals[:, :7], times)


def test_the_grasp_window_kernels_are_dispatched_from_their_numpy_code():
    from brachiation_cosim.controllers.estimation import (
        _joint_through_grasp,
        _joint_update,
        _through_grasp,
        _through_grasp_many,
    )
    from brachiation_cosim.controllers.grasp_window_problem import (
        rollout_with_jacobians,
        swing_step_qp,
    )

    for function in (swing_step_qp, rollout_with_jacobians, _joint_update, _through_grasp,
                     _through_grasp_many, _joint_through_grasp):
        assert callable(function.numpy) and function is not function.numpy


_CLOSED_LOOP = (
    "from brachiation_cosim.config import resolve_config\n"
    "from brachiation_cosim.run import execute\n"
    "_, metrics = execute(resolve_config({}, preset='grasp_window'))\n"
    "print(repr(metrics['grasps'][0]['gripper_speed_m_s']))\n"
)


def test_grasp_window_closed_loop_is_the_same_without_the_kernels():
    """A grasp-window run with the kernels and with BRACHIATION_COSIM_NATIVE=0 (numpy
    throughout, in a subprocess) grasps at the same speed."""
    environment = {**os.environ, native.DISABLE_VARIABLE: "0"}
    environment["PYTHONPATH"] = os.pathsep.join(
        [str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]
    )
    slow = subprocess.Popen(
        [sys.executable, "-c", _CLOSED_LOOP], env=environment, cwd=str(REPO),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    from brachiation_cosim.config import resolve_config
    from brachiation_cosim.run import execute

    _, metrics = execute(resolve_config({}, preset="grasp_window"))
    out, err = slow.communicate(timeout=600)
    assert slow.returncode == 0, err
    speed = float(out.strip().splitlines()[-1])
    assert abs(speed - metrics["grasps"][0]["gripper_speed_m_s"]) < 1e-9


@pytest.mark.parametrize("blocked", [False, True])
def test_swing_step_qp_matches_numpy_with_a_clearance_and_a_grasp_pull(
    params: RobotParameters, blocked: bool
):
    """A new attempt's terms: the clearance's rows where the gripper rises above its height,
    and the pull of one stage towards a planned grasp state, kernel against numpy."""
    from brachiation_cosim.controllers.grasp_window_problem import _SwingProblem
    from brachiation_cosim.controllers.grasp_window_settings import GraspWindowSettings

    rng = np.random.default_rng(17)
    count = 60
    states = np.concatenate([
        rng.uniform(-3.0, 3.0, (3, count + 1)), rng.uniform(-6.0, 6.0, (3, count + 1))
    ])
    torques = rng.uniform(-30.0, 30.0, count)
    settings = GraspWindowSettings()
    problem = _SwingProblem(settings, params, 2.0 * params.l, guard_from_start=True,
                            grasp_state=(8, rng.normal(size=6)))
    arguments = _swing_step_arguments(states, torques, params, blocked, problem)
    first = arguments[7]
    end = problem._clearance_end(first)
    height = problem.guard_height - settings.retry_clearance
    stage = problem._grasp_stage(count)
    # The clearance carries rows: the random states put the gripper above its height.
    assert end > 2 and np.any(problem._heights(states, slice(1, end)) > height)
    extra = (end, height, stage, problem.grasp_state[1], problem._grasp_weights)
    without = native.swing_step_qp(*arguments)
    with_terms = native.swing_step_qp(*arguments, *extra)
    assert not np.allclose(with_terms[0], without[0])  # the terms are there
    assert with_terms.cost > without.cost
    _assert_swing_qp_close((*arguments, *extra))
    with pytest.raises(ValueError, match="grasp_stage"):
        native.swing_step_qp(*arguments, end, height, count + 1, *extra[3:])


def test_joint_through_grasp_matches_numpy_through_real_grasps():
    """The joint estimator's step through each grasp of a noisy three-transfer run at 1.6 l
    (a plant off its model): the kernel against the numpy code, from the filter as it was."""
    from brachiation_cosim.config import resolve_config
    from brachiation_cosim.controllers import estimation
    from brachiation_cosim.run import execute

    seen = []
    original = estimation.JointEstimator.through_grasp

    def record(self, measured, applied_torque):
        swapped = np.array(estimation._SWAPPED)
        seen.append((
            self.mean.copy(), self.covariance.copy(), np.array(measured, dtype=float),
            float(applied_torque), self.sample_time, self.nominal, self._process.copy(),
            self._measurement, self._lower[swapped], self._upper[swapped],
            estimation._PHYSICAL_INDEX, estimation._IMPACT_INDEX, swapped,
            estimation.DIFFERENCE_STEP,
        ))
        return original(self, measured, applied_torque)

    config = resolve_config({"target_dx": 0.8, "cycles": 3, "stop_time": 10.0, "seed": 3,
                             "noise_std": 1e-3, "noise_rate_std": 1e-2,
                             "plant": {"m2": 2.1, "l": 0.49}}, preset="grasp_window")
    try:
        estimation.JointEstimator.through_grasp = record
        _, metrics = execute(config)
    finally:
        estimation.JointEstimator.through_grasp = original
    assert len(metrics["grasps"]) >= 2 and len(seen) >= 2
    # The capture time and its variance come from least-squares parabolas through misfits
    # that agree to rounding, but the fits use their small differences: the curvature (the
    # time's variance, in the covariance) agrees to ~1e-9 of the largest entry, and the
    # corrected mean to ~1e-11 (measured over 32 grasps of such runs: 7.5e-10, 2.4e-12).
    for arguments in seen:
        mean, covariance = native.joint_through_grasp(*arguments)
        desired_mean, desired_covariance = estimation._joint_through_grasp.numpy(*arguments)
        np.testing.assert_allclose(mean, desired_mean, rtol=0.0,
                                   atol=1e-10 * np.max(np.abs(desired_mean)))
        np.testing.assert_allclose(covariance, desired_covariance, rtol=0.0,
                                   atol=1e-8 * np.max(np.abs(desired_covariance)))
    with pytest.raises(ValueError, match="swapped"):
        native.joint_through_grasp(*seen[0][:12], np.arange(6), seen[0][13])
