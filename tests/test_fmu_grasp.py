"""Grasp and release in the FMU: the capture event, the impact model, the
relabelling to the new support frame, ME/CS agreement and the discrete state in FMU states."""

from __future__ import annotations

import math
from ctypes import c_double

import numpy as np
import pytest
from fmpy import simulate_fmu

from brachiation_cosim import model

STATES = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3")
NO_FRICTION = {"fv1": 0.0, "fv2": 0.0, "fv3": 0.0}
CAPTURE = 1e-3  # the FMU's default capture_tolerance, m
H = 0.01

#: Arm 1 hanging, body bent, the free gripper 5 cm below the line and swinging up fast: it
#: reaches the capture height after about 0.1 s.
RISING = dict(zip(STATES, [-math.pi / 2, 0.3, math.asin(0.9) + math.pi / 2, 0.0, 0.0, 4.0],
                  strict=True))


def _state(fmu, fmu_vr) -> np.ndarray:
    return np.array(fmu.getReal([fmu_vr[n] for n in STATES]))


def _discrete(fmu, fmu_vr) -> tuple:
    reals = fmu.getReal([fmu_vr[n] for n in ("x_pivot", "y_pivot", "impact_loss_J")])
    ints = fmu.getInteger([fmu_vr["grasp_count"], fmu_vr["support_arm"]])
    return (*reals, *ints)


def _step_until_grasp(fmu, fmu_vr, max_steps: int = 100):
    """Step until grasp_count changes; returns (k, energy before, energy after) or None."""
    for k in range(max_steps):
        energy_before = fmu.getReal([fmu_vr["energy"]])[0]
        fmu.doStep(k * H, H)
        if fmu.getInteger([fmu_vr["grasp_count"]])[0] > 0:
            return k, energy_before, fmu.getReal([fmu_vr["energy"]])[0]
    return None


def test_grip_false_never_grasps(open_fmu, fmu_vr):
    fmu, _ = open_fmu("cs", RISING)  # grip defaults to false
    heights = []
    for k in range(150):
        fmu.doStep(k * H, H)
        heights.append(fmu.getReal([fmu_vr["y_ee"]])[0])
        assert _discrete(fmu, fmu_vr) == (0.0, 0.0, 0.0, 0, 1)
    # the gripper did pass the capture height (upwards) in that time: a grasp was possible
    assert min(heights) < -2 * CAPTURE and max(heights) > 0.0


def test_energy_changes_exactly_by_the_impact_loss(open_fmu, fmu_vr):
    fmu, _ = open_fmu("cs", {**RISING, **NO_FRICTION, "grip": True})
    found = _step_until_grasp(fmu, fmu_vr)
    assert found is not None, "no grasp within 1 s"
    _, energy_before, energy_after = found
    x_pivot, y_pivot, loss, count, arm = _discrete(fmu, fmu_vr)
    assert (count, arm) == (1, 3)
    assert loss > 0.1  # a real impact (the gripper arrives at ~1 m/s)
    # without friction only the impact changes the energy (to the integrator's accuracy)
    assert energy_after - energy_before == pytest.approx(-loss, abs=1e-9)
    assert y_pivot == pytest.approx(-CAPTURE, abs=1e-9)  # the grasp is at the capture height
    assert x_pivot != 0.0


def _world_points(theta: np.ndarray, pivot: tuple[float, float]) -> dict[str, np.ndarray]:
    points = model.link_endpoints(theta, model.RobotParameters())
    return {k: np.asarray(v) + np.asarray(pivot) for k, v in points.items()}


def _state_at_capture_height(theta1: float, theta2: float, omega: np.ndarray,
                             y_pivot: float = 0.0) -> np.ndarray:
    """A state whose free gripper is exactly at world y = -CAPTURE (with the given pivot)."""
    l_ = model.RobotParameters().l
    phi3 = math.asin((-CAPTURE - y_pivot) / l_ - math.sin(theta1))  # absolute angle of link 3
    return np.array([theta1, theta2, phi3 - theta1, *omega])


def _me_at_grasp(open_fmu, fmu_vr, x_capture: np.ndarray, start: dict):
    """ME instance armed from `start`, then moved to x_capture and through the event."""
    fmu, _ = open_fmu("me", {**start, "grip": True})
    fmu.newDiscreteStates()  # the initial event iteration (the start is below: armed)
    assert fmu.getInteger([fmu_vr["grasp_count"]])[0] == 0
    fmu.enterContinuousTimeMode()
    fmu.setContinuousStates((c_double * 6)(*x_capture), 6)
    energy_before = fmu.getReal([fmu_vr["energy"]])[0]
    fmu.enterEventMode()
    info = fmu.newDiscreteStates()
    return fmu, energy_before, info


def test_grasp_applies_the_python_impact_model_and_keeps_the_configuration(open_fmu, fmu_vr):
    x_capture = _state_at_capture_height(-1.3, 0.4, np.array([0.7, -1.2, 2.5]))
    fmu, energy_before, info = _me_at_grasp(open_fmu, fmu_vr, x_capture, RISING)
    assert info[3], "valuesOfContinuousStatesChanged must report the relabelling"
    x_pivot, y_pivot, loss, count, arm = _discrete(fmu, fmu_vr)
    assert (count, arm) == (1, 3)

    expected_state, _, expected_loss = model.grasp_transition(x_capture, model.RobotParameters())
    np.testing.assert_allclose(_state(fmu, fmu_vr), expected_state, rtol=0, atol=1e-12)
    assert loss == pytest.approx(expected_loss, rel=1e-12)
    assert fmu.getReal([fmu_vr["energy"]])[0] == pytest.approx(energy_before - loss, abs=1e-12)

    # the same physical configuration: every link end point stays where it was
    old = _world_points(x_capture[:3], (0.0, 0.0))
    new = _world_points(_state(fmu, fmu_vr)[:3], (x_pivot, y_pivot))
    np.testing.assert_allclose(new["pivot"], old["gripper"], atol=1e-12)
    np.testing.assert_allclose(new["gripper"], old["pivot"], atol=1e-12)
    np.testing.assert_allclose(new["shoulder"], old["shoulder"], atol=1e-12)
    np.testing.assert_allclose(new["body_tip"], old["body_tip"], atol=1e-12)
    world_gripper = fmu.getReal([fmu_vr["x_ee"], fmu_vr["y_ee"]])
    np.testing.assert_allclose(world_gripper, old["pivot"], atol=1e-12)


def test_grasp_with_the_gripper_at_rest_loses_nothing(open_fmu, fmu_vr):
    theta = _state_at_capture_height(-1.1, -0.5, np.zeros(3))[:3]
    jacobian = model.gripper_jacobian(theta, model.RobotParameters())
    null = np.cross(jacobian[0], jacobian[1])  # joint rates that leave the gripper at rest
    omega = 2.0 * null / np.linalg.norm(null)
    x_capture = np.concatenate([theta, omega])
    fmu, energy_before, _ = _me_at_grasp(open_fmu, fmu_vr, x_capture, RISING)
    _, _, loss, count, _ = _discrete(fmu, fmu_vr)
    assert count == 1
    params = model.RobotParameters()
    kinetic = model.mechanical_energy(x_capture, params) - model.mechanical_energy(
        np.concatenate([theta, np.zeros(3)]), params
    )
    assert abs(loss) < 1e-12 * kinetic and kinetic > 0.1  # moving, yet nothing lost
    assert fmu.getReal([fmu_vr["energy"]])[0] == pytest.approx(energy_before, abs=1e-12)
    w1, w2, w3 = omega
    np.testing.assert_allclose(_state(fmu, fmu_vr)[3:], [w1 + w3, w2 - w3, -w3], atol=1e-12)


def test_second_grasp_hands_back_to_arm_1(open_fmu, fmu_vr):
    x_capture = _state_at_capture_height(-1.3, 0.4, np.array([0.7, -1.2, 2.5]))
    fmu, _, _ = _me_at_grasp(open_fmu, fmu_vr, x_capture, RISING)
    x_pivot, y_pivot, loss1, _, _ = _discrete(fmu, fmu_vr)
    fmu.enterContinuousTimeMode()
    # the new free gripper (physical arm 1) dips below the band (arming) ...
    below = _state_at_capture_height(-1.4, 0.2, np.zeros(3), y_pivot=y_pivot + 0.05)
    fmu.setContinuousStates((c_double * 6)(*below), 6)
    fmu.enterEventMode()
    fmu.newDiscreteStates()
    assert fmu.getInteger([fmu_vr["grasp_count"]])[0] == 1
    # ... and comes up to the capture height again
    fmu.enterContinuousTimeMode()
    x2 = _state_at_capture_height(-1.2, 0.1, np.array([-0.4, 0.9, 1.8]), y_pivot=y_pivot)
    fmu.setContinuousStates((c_double * 6)(*x2), 6)
    fmu.enterEventMode()
    fmu.newDiscreteStates()
    x_pivot2, y_pivot2, loss_total, count, arm = _discrete(fmu, fmu_vr)
    assert (count, arm) == (2, 1)
    params_arm3_holds = model.RobotParameters().with_values(m1=1.0, m3=1.0)  # m1 = m3 here
    _, _, loss2 = model.grasp_transition(x2, params_arm3_holds)
    assert loss_total == pytest.approx(loss1 + loss2, rel=1e-12)
    assert y_pivot2 == pytest.approx(-CAPTURE, abs=1e-12)
    assert x_pivot2 != pytest.approx(x_pivot)


def test_unequal_arm_masses_swap_with_the_support(open_fmu, fmu_vr):
    """With m1 != m3 the equations after the grasp use the swapped masses."""
    masses = {"m1": 1.5, "m3": 0.7}
    x_capture = _state_at_capture_height(-1.3, 0.4, np.array([0.7, -1.2, 2.5]))
    fmu, energy_before, _ = _me_at_grasp(open_fmu, fmu_vr, x_capture, {**RISING, **masses})
    params = model.RobotParameters(**masses)
    x_new, params_new, loss = model.grasp_transition(x_capture, params)
    np.testing.assert_allclose(_state(fmu, fmu_vr), x_new, atol=1e-12)
    _, y_pivot, fmu_loss, _, _ = _discrete(fmu, fmu_vr)
    assert fmu_loss == pytest.approx(loss, rel=1e-12)
    m_total = params.m1 + params.m2 + params.m3
    energy_new = float(model.mechanical_energy(x_new, params_new)) + m_total * params.g * y_pivot
    assert fmu.getReal([fmu_vr["energy"]])[0] == pytest.approx(energy_new, abs=1e-12)
    np.testing.assert_allclose(
        fmu.getReal([fmu_vr[f"der({n})"] for n in STATES]),
        model.state_derivative(x_new, 0.0, params_new),
        rtol=1e-11,
        atol=1e-11,
    )


def _cs_grasp_time(open_fmu, fmu_vr, start: dict) -> float:
    """CS grasp time by bisection on the length of a first step from t = 0, s."""
    fmu, _ = open_fmu("cs", start)
    initial = fmu.getFMUstate()
    low, high = 0.0, 0.3
    for _ in range(45):
        mid = 0.5 * (low + high)
        fmu.setFMUstate(initial)
        fmu.doStep(0.0, mid)
        if fmu.getInteger([fmu_vr["grasp_count"]])[0] > 0:
            high = mid
        else:
            low = mid
    fmu.freeFMUstate(initial)
    return high


def test_me_and_cs_agree_on_the_grasp_time(fmu_path, open_fmu, fmu_vr):
    start = {**RISING, "grip": True}
    result = simulate_fmu(
        str(fmu_path),
        fmi_type="ModelExchange",
        stop_time=0.3,
        output_interval=0.01,
        start_values=start,
        output=["grasp_count", "x_pivot"],
        relative_tolerance=1e-10,
    )
    after = np.flatnonzero(result["grasp_count"] > 0)
    assert after.size > 0, "ME run did not grasp"
    t_me = result["time"][after[0]]  # fmpy records a row at the event time
    t_cs = _cs_grasp_time(open_fmu, fmu_vr, start)
    assert 0.0 < t_cs < 0.3
    assert abs(t_me - t_cs) < 1e-6, (t_me, t_cs)


def test_fmu_state_restores_the_discrete_state(open_fmu, fmu_vr):
    fmu, _ = open_fmu("cs", {**RISING, "grip": True})
    fmu.doStep(0.0, 0.05)
    saved = fmu.getFMUstate()
    saved_discrete = _discrete(fmu, fmu_vr)
    assert saved_discrete[3] == 0
    fmu.doStep(0.05, 0.2)
    after_grasp = (_discrete(fmu, fmu_vr), _state(fmu, fmu_vr))
    assert after_grasp[0][3] == 1
    fmu.setFMUstate(saved)
    assert _discrete(fmu, fmu_vr) == saved_discrete
    fmu.doStep(0.05, 0.2)
    assert _discrete(fmu, fmu_vr) == after_grasp[0]
    np.testing.assert_array_equal(_state(fmu, fmu_vr), after_grasp[1])
    fmu.freeFMUstate(saved)


def test_repeated_grasps_conserve_energy_plus_impact_loss(fmu_path):
    """From the paper's pose with grip on and friction off the robot falls, swings and grasps
    several times; T + V + (cumulative impact loss) stays constant, and ME agrees with CS."""
    runs = {}
    for interface in ("CoSimulation", "ModelExchange"):
        runs[interface] = simulate_fmu(
            str(fmu_path),
            fmi_type=interface,
            stop_time=5.0,
            output_interval=0.01,
            start_values={"grip": True, **NO_FRICTION},
            output=["energy", "impact_loss_J", "grasp_count", "support_arm", "x_pivot"],
            relative_tolerance=1e-10,  # CVode (ME); CS uses the FMU's own default
        )
    cs, me = runs["CoSimulation"], runs["ModelExchange"]
    assert cs["grasp_count"][-1] >= 3  # several transfers, both arms holding in turn
    assert set(cs["support_arm"]) == {1, 3}
    invariant = cs["energy"] + cs["impact_loss_J"]
    assert np.max(np.abs(invariant - invariant[0])) < 1e-7
    assert cs["impact_loss_J"][-1] > 1.0
    assert me["grasp_count"][-1] == cs["grasp_count"][-1]
    assert me["x_pivot"][-1] == pytest.approx(cs["x_pivot"][-1], abs=1e-6)


def test_grasp_is_located_inside_the_step_whatever_the_communication_step(open_fmu, fmu_vr):
    """The event is found on the integrator's dense output, not at a communication point:
    10 ms steps, 1 ms steps and one 0.3 s step give the same pivot and post-grasp state."""
    results = []
    for steps in ([0.01] * 30, [0.001] * 300, [0.3]):
        fmu, _ = open_fmu("cs", {**RISING, "grip": True})
        t = 0.0
        for h in steps:
            fmu.doStep(t, h)
            t += h
        results.append((_discrete(fmu, fmu_vr), _state(fmu, fmu_vr)))
    (reference, reference_state), *others = results
    assert reference[3] == 1
    for discrete, state in others:
        assert discrete[3:] == reference[3:]
        np.testing.assert_allclose(discrete[:3], reference[:3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(state, reference_state, rtol=0, atol=1e-8)
