"""The plant FMU: standard conformance, accuracy, derivatives, FMU state, instances.

Every test runs against the FMU built from the working tree once per session (``fmu_path``
in conftest.py). References are independent of the C code: scipy's DOP853 on the Python
model (:mod:`brachiation_cosim.model`) and central finite differences of the FMU itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from brachiation_cosim import model

STATES = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3")
NO_FRICTION = {"fv1": 0.0, "fv2": 0.0, "fv3": 0.0}
H = 0.01  # communication step, s (the controller's sample period)


def _vrs(fmu_vr: dict[str, int], names) -> list[int]:
    return [fmu_vr[n] for n in names]


def _run_cs(fmu, fmu_vr, n_steps: int, h: float = H, u: float | None = None) -> np.ndarray:
    """Step a CS instance n_steps times from t = 0; returns the states after each step."""
    out = np.empty((n_steps, 6))
    t = 0.0
    for k in range(n_steps):
        if u is not None:
            fmu.setReal([fmu_vr["u"]], [u])
        fmu.doStep(t, h)
        t = (k + 1) * h  # the time the FMU keeps (a product, not an accumulated sum)
        out[k] = fmu.getReal(_vrs(fmu_vr, STATES))
    return out


def test_validate_fmu_reports_nothing(fmu_path):
    assert validate_fmu(str(fmu_path)) == []


def test_simulates_in_fmpy_as_me_and_cs(fmu_path):
    kwargs = dict(stop_time=1.0, output_interval=0.01, output=list(STATES))
    cs = simulate_fmu(str(fmu_path), fmi_type="CoSimulation", **kwargs)
    me = simulate_fmu(str(fmu_path), fmi_type="ModelExchange", **kwargs)
    assert cs["time"][-1] == pytest.approx(1.0) and me["time"][-1] == pytest.approx(1.0)
    for name in STATES:
        assert np.all(np.isfinite(cs[name])) and np.all(np.isfinite(me[name]))
        # CVode runs at the DefaultExperiment tolerance (1e-8): agreement far below a swing
        assert abs(cs[name][-1] - me[name][-1]) < 1e-5
    assert abs(cs["theta1"][-1] - cs["theta1"][0]) > 0.5  # it did swing


@pytest.fixture(scope="module")
def free_swing_reference():
    """DOP853 (rtol = atol = 1e-12) on the Python model, friction off, u = 0."""
    params = model.RobotParameters(**NO_FRICTION)
    return solve_ivp(
        lambda t, x: model.state_derivative(x, 0.0, params),
        (0.0, 1.0),
        model.PAPER_START_STATE,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        dense_output=True,
    )


def test_free_swing_matches_dop853_with_default_settings(open_fmu, fmu_vr, free_swing_reference):
    fmu, _ = open_fmu("cs", NO_FRICTION)
    states = _run_cs(fmu, fmu_vr, 100)
    for t in (0.5, 1.0):
        k = round(t / H) - 1
        error = np.max(np.abs(states[k, :3] - free_swing_reference.sol(t)[:3]))
        assert error <= 1e-6, f"angle error {error:.3e} rad at t = {t} s"


def test_cs_result_does_not_depend_on_communication_step(open_fmu, fmu_vr):
    # 1 s in 10 ms, 1 ms and uneven steps: the internal integrator's accuracy decides
    ends = {}
    for steps in ([0.01] * 100, [0.001] * 1000, [0.3, 0.0137, 0.2863, 0.4]):
        fmu, _ = open_fmu("cs")
        t = 0.0
        for h in steps:
            fmu.doStep(t, h)
            t += h
        ends[len(steps)] = np.array(fmu.getReal(_vrs(fmu_vr, STATES)))
    reference = ends[100]
    for n, end in ends.items():
        assert np.max(np.abs(end - reference)) < 1e-8, f"{n} steps"


def test_energy_is_conserved_without_friction_over_10_s(open_fmu, fmu_vr):
    fmu, _ = open_fmu("cs", NO_FRICTION)
    p = model.RobotParameters()
    bound = 1e-8 * (p.m1 + p.m2 + p.m3) * p.g * p.l
    e0 = fmu.getReal([fmu_vr["energy"]])[0]
    worst = 0.0
    for k in range(1000):
        fmu.doStep(k * H, H)
        worst = max(worst, abs(fmu.getReal([fmu_vr["energy"]])[0] - e0))
    assert worst <= bound, f"max |E - E0| = {worst:.3e} J > {bound:.3e} J"


def _random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    theta = rng.uniform(-math.pi, math.pi, (n, 3))
    omega = rng.uniform(-4.0, 4.0, (n, 3))
    return np.hstack([theta, omega])


def test_outputs_equal_the_python_model_at_random_states(open_fmu, fmu_vr):
    """energy = T + V, gripper position and state derivative, computed independently."""
    rng = np.random.default_rng(2)
    masses = {"m1": 1.3, "m2": 2.2, "m3": 0.8, "l": 0.45, "fv1": 0.02, "fv2": 0.0, "fv3": 0.05}
    params = model.RobotParameters(**masses)
    derivative_names = [f"der({n})" for n in STATES]
    for x in _random_states(rng, 10):
        u = float(rng.uniform(-20, 20))
        fmu, _ = open_fmu("cs", {**masses, **dict(zip(STATES, x, strict=True)), "u": u})
        energy, x_ee, y_ee = fmu.getReal(_vrs(fmu_vr, ["energy", "x_ee", "y_ee"]))
        assert energy == pytest.approx(float(model.mechanical_energy(x, params)), abs=1e-12)
        np.testing.assert_allclose([x_ee, y_ee], model.gripper_position(x, params), atol=1e-14)
        np.testing.assert_allclose(
            fmu.getReal(_vrs(fmu_vr, derivative_names)),
            model.state_derivative(x, u, params),
            rtol=1e-11,
            atol=1e-11,
        )


UNKNOWNS = tuple(f"der({n})" for n in STATES) + ("x_ee", "y_ee", "energy", "u_applied")
KNOWNS = STATES + ("u",)


def _column_errors(analytic: np.ndarray, numeric: np.ndarray) -> np.ndarray:
    """Relative error per column (each known), scaled by the column's largest entry."""
    scale = np.maximum(np.max(np.abs(numeric), axis=0), 1e-12)
    return np.max(np.abs(analytic - numeric), axis=0) / scale


def test_directional_derivatives_match_central_differences_me(open_fmu, fmu_vr):
    rng = np.random.default_rng(5)
    fmu, _ = open_fmu("me")
    fmu.enterContinuousTimeMode()
    unknown_vrs = _vrs(fmu_vr, UNKNOWNS)
    for x in _random_states(rng, 5):
        u = float(rng.uniform(-25, 25))
        analytic = np.empty((len(UNKNOWNS), len(KNOWNS)))
        numeric = np.empty_like(analytic)
        for j, known in enumerate(KNOWNS):
            fmu.setContinuousStates((ctypes_array(x)), 6)
            fmu.setReal([fmu_vr["u"]], [u])
            analytic[:, j] = fmu.getDirectionalDerivative(unknown_vrs, [fmu_vr[known]], [1.0])
            # central differences, step 1e-5: truncation ~1e-10, rounding ~1e-11 (relative)
            step = 1e-5
            values = []
            for sign in (1.0, -1.0):
                xp, up = x.copy(), u
                if known == "u":
                    up = u + sign * step
                else:
                    xp[j] += sign * step
                fmu.setContinuousStates(ctypes_array(xp), 6)
                fmu.setReal([fmu_vr["u"]], [up])
                values.append(np.array(fmu.getReal(unknown_vrs)))
            numeric[:, j] = (values[0] - values[1]) / (2 * step)
        errors = _column_errors(analytic, numeric)
        assert np.all(errors <= 1e-6), dict(zip(KNOWNS, errors, strict=True))


def ctypes_array(x: np.ndarray):  # noqa: ANN201 - a ctypes double array
    from ctypes import c_double

    return (c_double * len(x))(*x)


def test_directional_derivatives_match_central_differences_cs(open_fmu, fmu_vr):
    """In CS the knowns are set as start values (states) or as the input u."""
    rng = np.random.default_rng(6)
    unknown_vrs = _vrs(fmu_vr, UNKNOWNS)
    x = _random_states(rng, 1)[0]
    u = 12.5
    fmu, _ = open_fmu("cs", {**dict(zip(STATES, x, strict=True)), "u": u})
    analytic = np.column_stack(
        [fmu.getDirectionalDerivative(unknown_vrs, [fmu_vr[k]], [1.0]) for k in KNOWNS]
    )
    step = 1e-5
    numeric = np.empty_like(analytic)
    for j, known in enumerate(KNOWNS):
        values = []
        for sign in (1.0, -1.0):
            start = {**dict(zip(STATES, x, strict=True)), "u": u}
            start[known] += sign * step
            probe, _ = open_fmu("cs", start)
            values.append(np.array(probe.getReal(unknown_vrs)))
        numeric[:, j] = (values[0] - values[1]) / (2 * step)
    errors = _column_errors(analytic, numeric)
    assert np.all(errors <= 1e-6), dict(zip(KNOWNS, errors, strict=True))
    # a combined seed is the same linear combination of the columns
    seed = rng.normal(size=len(KNOWNS))
    combined = fmu.getDirectionalDerivative(unknown_vrs, _vrs(fmu_vr, KNOWNS), list(seed))
    np.testing.assert_allclose(combined, analytic @ seed, rtol=1e-12, atol=1e-12)


def test_saturated_input_has_zero_derivative_and_is_clamped(open_fmu, fmu_vr):
    fmu, log = open_fmu("cs", {"u": 45.0})
    u_applied = fmu.getReal([fmu_vr["u_applied"]])[0]
    assert u_applied == 30.0
    d_u = fmu.getDirectionalDerivative(
        _vrs(fmu_vr, ["der(omega2)", "u_applied"]), [fmu_vr["u"]], [1.0]
    )
    assert d_u == [0.0, 0.0]
    fmu.setReal([fmu_vr["u"]], [-50.0])
    assert fmu.getReal([fmu_vr["u_applied"]])[0] == -30.0
    warnings = [m for m in log.messages(1) if "tau_max" in m]
    assert len(warnings) == 1 and "saturated" in warnings[0]  # once per instance
    # the plant sees exactly the clamped torque
    clamped, _ = open_fmu("cs", {"u": -30.0})
    np.testing.assert_array_equal(_run_cs(fmu, fmu_vr, 10), _run_cs(clamped, fmu_vr, 10))


def test_fmu_state_restore_continues_bit_identically(open_fmu, fmu_vr):
    fmu, _ = open_fmu("cs")
    _run_cs(fmu, fmu_vr, 30, u=3.0)
    state = fmu.getFMUstate()
    t0 = 30 * H

    def continue_from_here(instance) -> np.ndarray:
        rows = []
        for k in range(40):
            instance.setReal([fmu_vr["u"]], [3.0 - 0.1 * k])
            instance.doStep(t0 + k * H, H)
            rows.append(instance.getReal(_vrs(fmu_vr, STATES + ("energy", "x_ee"))))
        return np.array(rows)

    first = continue_from_here(fmu)
    fmu.setFMUstate(state)
    second = continue_from_here(fmu)
    np.testing.assert_array_equal(first, second)

    # serialized, de-serialized into a fresh instance: the same again
    fmu.setFMUstate(state)
    blob = fmu.serializeFMUstate(state)
    fmu.freeFMUstate(state)
    other, _ = open_fmu("cs")
    restored = other.deSerializeFMUstate(blob)
    other.setFMUstate(restored)
    other.freeFMUstate(restored)
    np.testing.assert_array_equal(first, continue_from_here(other))


def test_100_instances_in_one_process_are_independent_and_correct(open_fmu, fmu_vr):
    rng = np.random.default_rng(11)
    n, steps = 100, 20
    starts = rng.uniform(-math.pi, -math.pi / 2, n)
    torques = rng.uniform(-5, 5, n)
    instances = [open_fmu("cs", {"theta1": s})[0] for s in starts]
    results = np.empty((n, steps, 6))
    for k in range(steps):  # interleaved: every instance steps once per round
        for i, fmu in enumerate(instances):
            fmu.setReal([fmu_vr["u"]], [torques[i]])
            fmu.doStep(k * H, H)
            results[i, k] = fmu.getReal(_vrs(fmu_vr, STATES))
    params = model.RobotParameters()
    for i in range(n):
        alone, _ = open_fmu("cs", {"theta1": starts[i]})
        np.testing.assert_array_equal(results[i], _run_cs(alone, fmu_vr, steps, u=torques[i]))
        alone.terminate()
        if i % 25 == 0:  # and a few against the independent reference
            x0 = np.array([starts[i], 0, 0, 0, 0, 0])
            ref = solve_ivp(
                lambda t, x, u=torques[i]: model.state_derivative(x, u, params),
                (0, steps * H),
                x0,
                method="DOP853",
                rtol=1e-12,
                atol=1e-12,
            )
            assert np.max(np.abs(results[i, -1] - ref.y[:, -1])) < 1e-8
