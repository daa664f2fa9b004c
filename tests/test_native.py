"""The compiled kernels of :mod:`brachiation_cosim.native` against the numpy code they replace.

References: the numpy code each kernel replaces, kept as the ``numpy`` attribute of the
function that dispatches to it (:func:`brachiation_cosim.native.accelerated`):
``tuned.prediction_model``, ``swing_planner.rk4_step_with_jacobians``,
``swing_planner.rollout_with_feedback`` and ``lmpc_core.condense`` (plus a check against the
QP that ``LinearTimeVaryingMPC.solve`` builds).

Tolerance: ``rtol = 1e-12`` per element, with ``atol = 1e-12`` times the largest magnitude
of the reference array (an element much smaller than the others carries the rounding of the
large terms it is computed from). The C code follows numpy's evaluation order but its sums
of products cannot follow BLAS's, so agreement is to rounding: the largest deviation
measured, relative to the largest magnitude of its array, was 2.5e-15 (all four kernels;
the rollout without feedback agreed bit for bit).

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
from brachiation_cosim.controllers import swing_planner as sp
from brachiation_cosim.controllers import tuned
from brachiation_cosim.controllers.lmpc_core import LinearTimeVaryingMPC, condense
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
        sp.rk4_step_with_jacobians.numpy(x, u, 0.01, params),
        strict=True,
    ):
        assert_close(actual, desired)


def _planner_setup(params: RobotParameters, count: int, seed: int):
    """A rollout as the planner does it: LQR gains along a nominal swing, a perturbed start
    and feedforward, a torque bound that binds at some samples."""
    rng = np.random.default_rng(seed)
    h = 0.01
    start = np.asarray(model.PAPER_START_STATE, dtype=float)
    torques = 3.0 * np.sin(np.linspace(0.0, 3.0, count)) + rng.normal(0.0, 0.5, count)
    nominal, _ = sp.rollout_with_feedback.numpy(
        start, np.zeros((6, count + 1)), torques, np.zeros((count, 1, 6)), h, np.inf, params
    )
    _, a_mat, b_mat = sp.rk4_step_with_jacobians.numpy(nominal[:, :-1], torques, h, params)
    gains = sp._lqr_gains(a_mat, b_mat, sp._ROLLOUT_Q, sp._ROLLOUT_R, 100.0 * sp._ROLLOUT_Q)
    perturbed = start + rng.normal(0.0, 0.05, 6)
    return perturbed, nominal, torques + rng.normal(0.0, 1.0, count), gains, h


@pytest.mark.parametrize("count", [1, 30, 100])
def test_rollout_with_feedback_matches_the_planner_closure(params: RobotParameters, count: int):
    start, nominal, torques, gains, h = _planner_setup(params, count, 200 + count)
    limit = 4.0
    states, applied = native.rollout_with_feedback(
        start, nominal, torques, gains, h, limit, params
    )
    ref_states, ref_applied = sp.rollout_with_feedback.numpy(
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
        x = sp.rk4_step(x, u, 0.01, params)
        assert_close(states[:, k + 1], x)
    np.testing.assert_array_equal(applied, torques)


def test_rollout_of_no_samples_is_the_start():
    start = np.arange(6.0)
    states, applied = native.rollout_with_feedback(
        start, start[:, None], np.empty(0), np.empty((0, 1, 6)), 0.01, 1.0, RobotParameters()
    )
    np.testing.assert_array_equal(states, start[:, None])
    assert applied.shape == (0,)


@pytest.mark.parametrize(
    ("n", "m", "p", "N"), [(6, 1, 10, 30), (6, 1, 10, 1), (4, 2, 3, 5), (1, 1, 1, 1)]
)
def test_condense_matches_numpy(n: int, m: int, p: int, N: int):
    data = random_mpc_data(np.random.default_rng(400 + n * N), n, m, p, N)
    result = native.condense(**data)
    reference = condense.numpy(**data)
    for actual, desired in zip(result[:-1], reference[:-1], strict=True):
        assert_close(actual, desired)
    assert result.constant_outputs == pytest.approx(reference[-1], rel=RTOL)
    assert isinstance(result.constant_outputs, float)


def test_condense_gives_the_qp_of_the_ltv_mpc():
    """hessian/gradient plus the R and u_ref terms (kept in Python) are the QP that
    LinearTimeVaryingMPC.solve hands to ProxSuite."""
    n, m, p, N = 6, 1, 10, 30
    rng = np.random.default_rng(7)
    data = random_mpc_data(rng, n, m, p, N)
    R = np.array([[0.01]])
    u_ref = rng.normal(size=(N, m))
    mpc = LinearTimeVaryingMPC(n, m, p, N, u_min=-1e6, u_max=1e6)
    mpc.solve(**data, R=R, u_ref=u_ref)
    qp = mpc.last_problem
    assert qp is not None
    result = native.condense(**data)
    r_full = np.eye(N) * R[0, 0]
    hessian = result.hessian_outputs + 2.0 * r_full
    assert_close(0.5 * (hessian + hessian.T), qp.H)
    assert_close(result.gradient_outputs - 2.0 * r_full @ u_ref[:, 0], qp.g)


# -- argument checks -----------------------------------------------------------------------

P = RobotParameters()
X3 = np.zeros((6, 3))
U3 = np.zeros(3)
G3 = np.zeros((3, 1, 6))
MPC = random_mpc_data(np.random.default_rng(0), 3, 1, 2, 4)

BAD_CALLS = {
    "x_bar: rows": ("x_bar", lambda: native.prediction_model(np.zeros((5, 3)), U3, P, 0.01)),
    "x_bar: 1-D": ("x_bar", lambda: native.prediction_model(np.zeros(6), U3, P, 0.01)),
    "u_bar: length": ("u_bar", lambda: native.prediction_model(X3, np.zeros(4), P, 0.01)),
    "u_bar: text": ("u_bar", lambda: native.prediction_model(X3, ["a", "b", "c"], P, 0.01)),
    "x: rows": ("x", lambda: native.rk4_step_with_jacobians(np.zeros((3, 6)), U3, 0.01, P)),
    "u: 2-D": ("u", lambda: native.rk4_step_with_jacobians(X3, np.zeros((3, 1)), 0.01, P)),
    "start": ("start", lambda: native.rollout_with_feedback(
        np.zeros(5), np.zeros((6, 4)), U3, G3, 0.01, 1.0, P)),
    "nominal": ("nominal", lambda: native.rollout_with_feedback(
        np.zeros(6), np.zeros((6, 3)), U3, G3, 0.01, 1.0, P)),
    "torques": ("torques", lambda: native.rollout_with_feedback(
        np.zeros(6), np.zeros((6, 4)), np.zeros((3, 1)), G3, 0.01, 1.0, P)),
    "gains": ("gains", lambda: native.rollout_with_feedback(
        np.zeros(6), np.zeros((6, 4)), U3, np.zeros((3, 6)), 0.01, 1.0, P)),
    "x0": ("x0", lambda: native.condense(**{**MPC, "x0": np.zeros((3, 1))})),
    "A": ("A", lambda: native.condense(**{**MPC, "A": np.zeros((4, 3, 2))})),
    "A: no stages": ("A", lambda: native.condense(**{**MPC, "A": np.zeros((0, 3, 3))})),
    "B": ("B", lambda: native.condense(**{**MPC, "B": np.zeros((4, 2, 1))})),
    "c": ("c", lambda: native.condense(**{**MPC, "c": np.zeros(3)})),
    "C": ("C", lambda: native.condense(**{**MPC, "C": np.zeros((4, 2, 2))})),
    "d": ("d", lambda: native.condense(**{**MPC, "d": np.zeros((4, 3))})),
    "r": ("r", lambda: native.condense(**{**MPC, "r": np.zeros((3, 2))})),
    "Q": ("Q", lambda: native.condense(**{**MPC, "Q": np.zeros((4, 2))})),
}


@pytest.mark.parametrize("case", sorted(BAD_CALLS))
def test_bad_shapes_raise_a_one_line_value_error_naming_the_argument(case: str):
    name, call = BAD_CALLS[case]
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
    "    print('RuntimeError:', str(exc).splitlines()[0])\n"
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
    """Import never fails; available() is False and a kernel raises RuntimeError with the
    cause (the caller falls back to numpy)."""
    process = _probe(tmp_path, CC=compiler)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 0, err
    lines = out.splitlines()
    assert lines[0] == "False"
    assert cause in lines[1]
    assert lines[2] == "None"
    assert lines[3].startswith("RuntimeError: native kernels unavailable:")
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
        sp.rk4_step_with_jacobians.numpy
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
        sp.rk4_step_with_jacobians, sp.rollout_with_feedback, tuned.prediction_model, condense
    ):
        assert callable(function.numpy) and function is not function.numpy
