"""Every bad input to the FMU gives fmi2Error and a logged message naming the culprit, never a
crash or a silent NaN; the instance stays usable afterwards."""

from __future__ import annotations

import math
from ctypes import c_double, c_int, c_void_p

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

BAD_PARAMETERS = [
    ("m1", 0.0, "m1 must be positive"),
    ("m2", -1.0, "m2 must be positive"),
    ("m3", -0.5, "m3 must be positive"),
    ("l", 0.0, "l must be positive"),
    ("fv1", -0.01, "fv1 must be non-negative"),
    ("fv2", -1.0, "fv2 must be non-negative"),
    ("fv3", -1e-9, "fv3 must be non-negative"),
    ("tau_max", -1.0, "tau_max must be non-negative"),
    ("g", math.nan, "g must be finite"),
    ("m1", math.inf, "m1 must be finite"),
    ("theta1", math.nan, "theta1 must be finite"),
    ("omega3", -math.inf, "omega3 must be finite"),
    ("tolerance", 0.0, "tolerance must be within"),
    ("tolerance", 0.5, "tolerance must be within"),
    ("capture_tolerance", 0.0, "capture_tolerance must be positive"),
    ("u", math.nan, "u must be finite"),
]


@pytest.fixture(scope="module")
def fmu_start(fmu_path) -> dict[str, str]:
    from fmpy import read_model_description

    md = read_model_description(str(fmu_path))
    return {v.name: v.start for v in md.modelVariables if v.start is not None}


def _assert_usable(fmu, fmu_vr, name: str | None = None, start: float | None = None) -> None:
    """After a rejected call the instance still initializes and steps to finite values (and
    the variable `name`, if given, still has its start value: nothing was stored)."""
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    if name is not None:
        assert fmu.getReal([fmu_vr[name]])[0] == start
    fmu.doStep(0.0, 0.01)
    values = fmu.getReal([fmu_vr[n] for n in ("theta1", "omega1", "energy", "x_ee")])
    assert all(math.isfinite(v) for v in values)


@pytest.mark.parametrize(("name", "value", "expected"), BAD_PARAMETERS)
def test_bad_value_is_rejected_with_a_message_naming_it(
    open_fmu, fmu_vr, fmu_start, name, value, expected
):
    fmu, log = open_fmu("cs", initialize=False)
    fmu.setupExperiment(startTime=0.0)
    with pytest.raises(FMICallException):
        fmu.setReal([fmu_vr[name]], [value])
    errors = log.messages(3)
    assert len(errors) == 1 and expected in errors[0], errors
    _assert_usable(fmu, fmu_vr, name, float(fmu_start[name]))


def test_rejected_call_changes_nothing(open_fmu, fmu_vr):
    fmu, _ = open_fmu("cs", initialize=False)
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException):  # the second value is bad: the first is not stored
        fmu.setReal([fmu_vr["m1"], fmu_vr["m2"]], [5.0, -1.0])
    assert fmu.getReal([fmu_vr["m1"], fmu_vr["m2"]]) == [1.0, 2.0]


def test_bad_combination_is_rejected_at_end_of_initialization(open_fmu, fmu_vr):
    fmu, log = open_fmu("cs", initialize=False)
    fmu.enterInitializationMode()
    fmu.setReal([fmu_vr["capture_tolerance"]], [0.7])  # larger than l = 0.5
    with pytest.raises(FMICallException):
        fmu.exitInitializationMode()
    assert any("capture_tolerance" in m and "l" in m for m in log.messages(3))


@pytest.mark.parametrize("h", [0.0, -0.01, math.nan, math.inf])
def test_bad_step_size_is_rejected(open_fmu, fmu_vr, h):
    fmu, log = open_fmu("cs")
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, h)
    assert any("communicationStepSize" in m for m in log.messages(3))
    fmu.doStep(0.0, 0.01)  # still usable
    assert math.isfinite(fmu.getReal([fmu_vr["theta1"]])[0])


def test_communication_point_must_match_the_fmu_time(open_fmu):
    fmu, log = open_fmu("cs")
    with pytest.raises(FMICallException):
        fmu.doStep(0.5, 0.01)
    assert any("currentCommunicationPoint" in m for m in log.messages(3))


def _raw(fmu, function: str, args: list) -> None:
    """Call an FMI function fmpy does not bind for this interface; raise on fmi2Error."""
    f = getattr(fmu.dll, function)
    f.restype = c_int
    f.argtypes = [c_void_p] + [t for t, _ in args]
    status = f(fmu.component, *[v for _, v in args])
    if status >= 3:
        raise FMICallException(function=function, status=status)


def _wrong_state_calls(fmu_vr):
    """(description, instance kind, initialize, call, expected words in the message)."""
    return [
        ("doStep before initialization", "cs", False, lambda f: f.doStep(0.0, 0.01),
         "fmi2DoStep: not allowed in state 'instantiated'"),
        ("parameter after initialization", "cs", True,
         lambda f: f.setReal([fmu_vr["m1"]], [2.0]), "m1 can only be set before"),
        ("state after initialization", "cs", True,
         lambda f: f.setReal([fmu_vr["theta2"]], [0.1]), "theta2 can only be set before"),
        ("initialization twice", "cs", True, lambda f: f.enterInitializationMode(),
         "fmi2EnterInitializationMode: not allowed"),
        ("exit initialization before enter", "cs", False, lambda f: f.exitInitializationMode(),
         "fmi2ExitInitializationMode: not allowed"),
        ("get before initialization", "cs", False, lambda f: f.getReal([fmu_vr["theta1"]]),
         "fmi2GetReal: not allowed"),
        ("doStep after terminate", "cs", True,
         lambda f: (f.terminate(), f.doStep(0.0, 0.01)), "fmi2DoStep: not allowed"),
        ("ME function on a CS instance", "cs", True,
         lambda f: _raw(f, "fmi2EnterContinuousTimeMode", []), "only for Model Exchange"),
        ("CS function on an ME instance", "me", True,
         lambda f: _raw(f, "fmi2DoStep", [(c_double, 0.0), (c_double, 0.01), (c_int, 1)]),
         "only for Co-Simulation"),
        ("continuous states in event mode", "me", True,
         lambda f: f.setContinuousStates((c_double * 6)(), 6),
         "fmi2SetContinuousStates: not allowed in state 'event mode'"),
        ("setTime before initialization", "me", False, lambda f: f.setTime(0.1),
         "fmi2SetTime: not allowed"),
    ]


@pytest.mark.parametrize("index", range(11))
def test_calls_in_the_wrong_state_are_rejected(open_fmu, fmu_vr, index):
    description, kind, initialize, call, expected = _wrong_state_calls(fmu_vr)[index]
    fmu, log = open_fmu(kind, initialize=initialize)
    with pytest.raises(FMICallException):
        call(fmu)
    assert any(expected in m for m in log.messages(3)), (description, log.messages(3))


def test_bad_value_references_are_rejected(open_fmu, fmu_vr):
    fmu, log = open_fmu("cs")
    calls = [
        (lambda: fmu.getReal([999]), "unknown Real value reference 999"),
        (lambda: fmu.setReal([fmu_vr["x_ee"]], [0.0]), "x_ee is an output"),
        (lambda: fmu.setReal([fmu_vr["der(omega1)"]], [0.0]), "der(omega1) is an output"),
        (lambda: fmu.getInteger([fmu_vr["m1"]]), "unknown Integer value reference"),
        (lambda: fmu.setInteger([fmu_vr["grasp_count"]], [3]), "not settable"),
        (lambda: fmu.getBoolean([7]), "unknown Boolean value reference 7"),
        (lambda: fmu.setBoolean([fmu_vr["u"]], [True]), "unknown Boolean value reference"),
        (lambda: fmu.getString([0]), "no String variables"),
        (
            lambda: fmu.getDirectionalDerivative([fmu_vr["energy"]], [fmu_vr["m1"]], [1.0]),
            "m1 is a fixed parameter, a known only in Initialization Mode",
        ),
        (
            lambda: fmu.getDirectionalDerivative([fmu_vr["energy"]], [fmu_vr["x_ee"]], [1.0]),
            "x_ee is not a known",
        ),
        (
            lambda: fmu.getDirectionalDerivative([fmu_vr["m2"]], [fmu_vr["u"]], [1.0]),
            "m2 is not an unknown",
        ),
    ]
    for call, expected in calls:
        before = len(log.records)
        with pytest.raises(FMICallException):
            call()
        new = [m for s, _, m in log.records[before:] if s >= 3]
        assert len(new) == 1 and expected in new[0], (expected, new)
    fmu.doStep(0.0, 0.01)
    assert np.all(np.isfinite(fmu.getReal([fmu_vr["theta1"], fmu_vr["energy"]])))


def test_non_finite_continuous_states_are_rejected_in_me(open_fmu, fmu_vr):
    fmu, log = open_fmu("me")
    fmu.enterContinuousTimeMode()
    bad = (c_double * 6)(-3.0, 0.0, math.nan, 0.0, 0.0, 0.0)
    with pytest.raises(FMICallException):
        fmu.setContinuousStates(bad, 6)
    assert any("theta3 must be finite" in m for m in log.messages(3))
    with pytest.raises(FMICallException):
        fmu.setContinuousStates((c_double * 5)(), 5)
    assert any("expected 6 states" in m for m in log.messages(3))
    with pytest.raises(FMICallException):
        fmu.setTime(math.nan)


def test_corrupt_serialized_state_is_rejected(open_fmu):
    fmu, log = open_fmu("cs")
    with pytest.raises(FMICallException):
        fmu.deSerializeFMUstate(b"not a state at all" * 10)
    assert any("not a serialized BrachiationRobot state" in m for m in log.messages(3))


def test_wrong_guid_fails_to_instantiate(fmu_unzipped):
    from fmpy.fmi2 import FMU2Slave

    fmu = FMU2Slave(
        guid="{00000000-0000-0000-0000-000000000000}",
        unzipDirectory=str(fmu_unzipped),
        modelIdentifier="BrachiationRobot",
        instanceName="wrong_guid",
    )
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate()
    fmu.freeLibrary()
