"""The FMI 3.0 counterparts of tests/test_fmu_errors.py and of the life-cycle checks of
tests/test_fmu_conformance.py: every bad input and every call in the wrong state gives
fmi3Error and one logged message naming the function and the culprit, never a crash; the
instance stays usable afterwards."""

from __future__ import annotations

import math
from ctypes import (
    byref,
    c_bool,
    c_char_p,
    c_double,
    c_int,
    c_size_t,
    c_uint,
    c_void_p,
    create_string_buffer,
)

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from test_fmu_errors import BAD_PARAMETERS

from brachiation_cosim import fmu_variables as fv

FMI3_OK, FMI3_ERROR = 0, 3
VR3 = {v.name: v.vr for v in fv.FMI3_VARIABLES}


def _raw(fmu, function: str, argtypes: list, *args) -> int:
    """Call an FMI 3.0 function directly (no fmpy wrapper); returns the status."""
    f = getattr(fmu.dll, function)
    f.restype = c_int
    f.argtypes = [c_void_p, *argtypes]
    return f(fmu.component, *args)


def _raising(fmu, function: str, argtypes: list, *args) -> None:
    """_raw, raising on fmi3Error as fmpy's own wrappers do."""
    status = _raw(fmu, function, argtypes, *args)
    if status >= FMI3_ERROR:
        raise FMICallException(function=function, status=status)


def _usable(fmu, name: str | None = None) -> None:
    """After a rejected call the instance still initializes and steps to finite values (and
    the variable `name`, if given, still has its start value: nothing was stored)."""
    fmu.enterInitializationMode(startTime=0.0)
    fmu.exitInitializationMode()
    if name is not None:
        assert fmu.getFloat64([VR3[name]]) == [float(fv.variable(name).start)]
    fmu.doStep(0.0, 0.01)
    values = fmu.getFloat64([VR3[n] for n in ("theta1", "omega1", "energy", "x_ee")])
    assert all(math.isfinite(v) for v in values)


@pytest.mark.parametrize(("name", "value", "expected"), BAD_PARAMETERS)
def test_bad_value_is_rejected_with_a_message_naming_it(open_fmu3, name, value, expected):
    fmu, log = open_fmu3("cs", initialize=False)
    with pytest.raises(FMICallException):
        fmu.setFloat64([VR3[name]], [value])
    errors = log.messages(3)
    assert len(errors) == 1 and errors[0].startswith("fmi3SetFloat64: ") and expected in errors[0]
    _usable(fmu, name)


def test_rejected_call_changes_nothing(open_fmu3):
    fmu, _ = open_fmu3("cs", initialize=False)
    fmu.enterInitializationMode(startTime=0.0)
    with pytest.raises(FMICallException):  # the second value is bad: the first is not stored
        fmu.setFloat64([VR3["m1"], VR3["m2"]], [5.0, -1.0])
    assert fmu.getFloat64([VR3["m1"], VR3["m2"]]) == [1.0, 2.0]


def test_bad_combination_is_rejected_at_end_of_initialization(open_fmu3):
    fmu, log = open_fmu3("cs", initialize=False)
    fmu.enterInitializationMode(startTime=0.0)
    fmu.setFloat64([VR3["capture_tolerance"]], [0.7])  # larger than l = 0.5
    with pytest.raises(FMICallException):
        fmu.exitInitializationMode()
    assert any(m.startswith("fmi3ExitInitializationMode: capture_tolerance")
               for m in log.messages(3))  # fmt: skip


@pytest.mark.parametrize("h", [0.0, -0.01, math.nan, math.inf])
def test_bad_step_size_is_rejected(open_fmu3, h):
    fmu, log = open_fmu3("cs")
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, h)
    assert any("fmi3DoStep: communicationStepSize" in m for m in log.messages(3))
    fmu.doStep(0.0, 0.01)  # still usable
    assert math.isfinite(fmu.getFloat64([VR3["theta1"]])[0])


def test_communication_point_and_stop_time(open_fmu3):
    fmu, log = open_fmu3("cs")
    with pytest.raises(FMICallException):
        fmu.doStep(0.5, 0.01)
    assert "currentCommunicationPoint" in log.messages(3)[-1]
    fmu, log = open_fmu3("cs", initialize=False)
    fmu.enterInitializationMode(startTime=0.0, stopTime=0.05)
    fmu.exitInitializationMode()
    t = 0.0
    for _ in range(5):
        fmu.doStep(t, 0.01)
        t += 0.01
    with pytest.raises(FMICallException):
        fmu.doStep(t, 0.01)
    assert "goes past stopTime" in log.messages(3)[-1]


def test_a_failed_step_is_the_error_state_until_a_state_is_restored(open_fmu3):
    fmu, log = open_fmu3("cs", {"omega1": 1e140})
    saved = fmu.getFMUState()
    before = fmu.getFloat64([VR3["theta1"], VR3["omega1"], VR3["time"]])
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, 0.01)
    assert "fmi3DoStep: integrator failed" in log.messages(3)[-1]
    assert fmu.getFloat64([VR3["theta1"], VR3["omega1"], VR3["time"]]) == before
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, 0.01)
    assert "not allowed in state 'error'" in log.messages(3)[-1]
    fmu.setFMUState(saved)
    fmu.freeFMUState(saved)
    fmu.reset()
    _usable(fmu)


def _wrong_state_calls():
    """(description, kind, instance options, initialize, call, expected words)."""
    double = (c_double * 6)()
    return [
        ("doStep before initialization", "cs", {}, False, lambda f: f.doStep(0.0, 0.01),
         "fmi3DoStep: not allowed in state 'instantiated'"),
        ("parameter after initialization", "cs", {}, True,
         lambda f: f.setFloat64([VR3["m1"]], [2.0]), "m1 can only be set before"),
        ("state after initialization", "me", {}, True,
         lambda f: f.setFloat64([VR3["theta2"]], [0.1]), "theta2 can only be set before"),
        ("initialization twice", "cs", {}, True, lambda f: f.enterInitializationMode(),
         "fmi3EnterInitializationMode: not allowed"),
        ("exit initialization before enter", "cs", {}, False,
         lambda f: f.exitInitializationMode(), "fmi3ExitInitializationMode: not allowed"),
        ("get before initialization", "cs", {}, False, lambda f: f.getFloat64([VR3["theta1"]]),
         "fmi3GetFloat64: not allowed in state 'instantiated'"),
        ("doStep after terminate", "cs", {}, True,
         lambda f: (f.terminate(), f.doStep(0.0, 0.01)), "fmi3DoStep: not allowed"),
        ("ME function on a CS instance", "cs", {}, True,
         lambda f: _raising(f, "fmi3EnterContinuousTimeMode", []),
         "only for Model Exchange"),
        ("CS function on an ME instance", "me", {}, True,
         lambda f: _raising(f, "fmi3EnterStepMode", []),
         "fmi3EnterStepMode: only for Co-Simulation"),
        ("continuous states in event mode", "me", {}, True,
         lambda f: f.setContinuousStates(double, 6),
         "fmi3SetContinuousStates: not allowed in state 'event mode'"),
        ("setTime before initialization", "me", {}, False, lambda f: f.setTime(0.1),
         "fmi3SetTime: not allowed"),
        ("event mode without eventModeUsed", "cs", {}, True, lambda f: f.enterEventMode(),
         "fmi3EnterEventMode: the instance was created with eventModeUsed=false"),
        ("doStep in event mode", "cs", {"eventModeUsed": True}, True,
         lambda f: f.doStep(0.0, 0.01), "fmi3DoStep: not allowed in state 'event mode'"),
        ("update discrete states in step mode", "cs", {}, True,
         lambda f: f.updateDiscreteStates(),
         "fmi3UpdateDiscreteStates: not allowed in state 'step mode'"),
        ("scheduled execution function", "cs", {}, True,
         lambda f: _raising(f, "fmi3ActivateModelPartition", [c_uint, c_double], 0, 0.0),
         "fmi3ActivateModelPartition: only for Scheduled Execution"),
    ]


@pytest.mark.parametrize("index", range(len(_wrong_state_calls())))
def test_calls_in_the_wrong_state_are_rejected(open_fmu3, index):
    description, kind, options, initialize, call, expected = _wrong_state_calls()[index]
    fmu, log = open_fmu3(kind, initialize=initialize, **options)
    with pytest.raises(FMICallException):
        call(fmu)
    errors = log.messages(3)
    assert len(errors) == 1 and expected in errors[0], (description, errors)


def test_bad_value_references_and_arrays_are_rejected(open_fmu3):
    fmu, log = open_fmu3("cs")
    calls = [
        (lambda: fmu.getFloat64([999]), "fmi3GetFloat64: unknown Float64 value reference 999"),
        (lambda: fmu.setFloat64([VR3["x_ee"]], [0.0]), "x_ee is an output"),
        (lambda: fmu.setFloat64([VR3["der(omega1)"]], [0.0]), "der(omega1) is an output"),
        (lambda: fmu.setFloat64([VR3["time"]], [1.0]), "the independent variable"),
        (lambda: fmu.setFloat64([VR3["z_arm"]], [1.0]), "is an event indicator"),
        (lambda: fmu.getInt32([VR3["m1"]]), "unknown Int32 value reference 0"),
        (lambda: fmu.setInt32([VR3["grasp_count"]], [3]), "not settable"),
        (lambda: fmu.getBoolean([7]), "unknown Boolean value reference 7"),
        (lambda: fmu.setBoolean([VR3["u"]], [True]), "unknown Boolean value reference"),
        (lambda: fmu.getFloat32([VR3["u"]]), "fmi3GetFloat32: the model has no Float32"),
        (lambda: fmu.setInt64([VR3["u"]], [1]), "fmi3SetInt64: the model has no Int64"),
        (lambda: fmu.getString([0]), "the model has no String variables"),
        (lambda: fmu.getFloat64([VR3["u"]], nValues=2), "2 values for 1 value references"),
        (lambda: fmu.getDirectionalDerivative([VR3["energy"]], [VR3["m1"]], [1.0]),
         "fmi3GetDirectionalDerivative: m1 is a fixed parameter, a known only in Init"),
        (lambda: fmu.getDirectionalDerivative([VR3["energy"]], [VR3["x_ee"]], [1.0]),
         "x_ee is not a known (u, a state, or a parameter in Initialization Mode)"),
        (lambda: fmu.getDirectionalDerivative([VR3["m2"]], [VR3["u"]], [1.0]),
         "m2 is not an unknown"),
        (lambda: fmu.getDirectionalDerivative([VR3["energy"]], [VR3["u"]], [1.0], 2),
         "nSeed 1 and nSensitivity 2, expected 1 and 1"),
        (lambda: fmu.getAdjointDerivative([VR3["energy"]], [VR3["m1"]], [1.0], 1),
         "fmi3GetAdjointDerivative: m1 is a fixed parameter"),
        (lambda: fmu.getAdjointDerivative([VR3["energy"]], [VR3["u"]], [math.nan], 1),
         "seed for energy is not finite"),
        (lambda: fmu.getOutputDerivatives([VR3["theta1"]], [2]),
         "order 2 of theta1 not available (maxOutputDerivativeOrder=1)"),
        (lambda: fmu.deserializeFMUState(b"not a state at all" * 10),
         "not a serialized BrachiationRobot state"),
    ]
    for call, expected in calls:
        before = len(log.records)
        with pytest.raises(FMICallException):
            call()
        new = [m for s, _, m in log.records[before:] if s >= 3]
        assert len(new) == 1 and expected in new[0], (expected, new)
    fmu.doStep(0.0, 0.01)
    assert np.all(np.isfinite(fmu.getFloat64([VR3["theta1"], VR3["energy"]])))


def test_what_the_fmu_does_not_provide_is_a_clean_error(open_fmu3):
    fmu, log = open_fmu3("cs")
    size = c_size_t()
    for function, argtypes, args, expected in [
        ("fmi3GetNumberOfVariableDependencies", [c_uint, c_void_p], (0, byref(size)),
         "providesPerElementDependencies=false"),
        ("fmi3EnterConfigurationMode", [], (), "no structural parameters"),
        ("fmi3ExitConfigurationMode", [], (), "not allowed in state 'step mode'"),
        ("fmi3GetShiftDecimal", [c_void_p, c_size_t, c_void_p], (None, 0, None), "no clocks"),
        ("fmi3SetClock", [c_void_p, c_size_t, c_void_p], (None, 1, None), "NULL value"),
        ("fmi3EvaluateDiscreteStates", [], (), "not allowed in state 'step mode'"),
    ]:
        assert _raw(fmu, function, argtypes, *args) == FMI3_ERROR, function
        assert log.messages(3)[-1].startswith(function) and expected in log.messages(3)[-1]
    empty = (c_uint * 0)()
    assert _raw(fmu, "fmi3GetClock", [c_void_p, c_size_t, c_void_p], empty, 0, None) == FMI3_OK
    # no Scheduled Execution interface: NULL, with a message
    dll = fmu.dll
    dll.fmi3InstantiateScheduledExecution.restype = c_void_p
    messages = []
    from fmpy.fmi3 import fmi3LogMessageCallback

    logger = fmi3LogMessageCallback(lambda env, s, c, m: messages.append(m.decode()))
    dll.fmi3InstantiateScheduledExecution.argtypes = [c_char_p, c_char_p, c_char_p, c_bool,
                                                      c_bool, c_void_p, fmi3LogMessageCallback,
                                                      c_void_p, c_void_p, c_void_p]  # fmt: skip
    assert dll.fmi3InstantiateScheduledExecution(
        b"se", fv.MODEL_GUID.encode(), b"", False, False, None, logger, None, None, None
    ) is None
    assert "no Scheduled Execution interface" in messages[-1]


def test_non_finite_continuous_states_are_rejected_in_me(open_fmu3):
    fmu, log = open_fmu3("me")
    fmu.enterContinuousTimeMode()
    with pytest.raises(FMICallException):
        fmu.setContinuousStates((c_double * 6)(-3.0, 0.0, math.nan, 0.0, 0.0, 0.0), 6)
    assert "fmi3SetContinuousStates: theta3 must be finite" in log.messages(3)[-1]
    with pytest.raises(FMICallException):
        fmu.setContinuousStates((c_double * 5)(), 5)
    assert "expected 6 states, got 5" in log.messages(3)[-1]
    with pytest.raises(FMICallException):
        fmu.setTime(math.nan)


def test_foreign_and_corrupted_fmu_states_are_refused(open_fmu3):
    fmu, log = open_fmu3("cs", {"grip": True})
    other, _ = open_fmu3("cs")
    theirs = other.getFMUState()
    with pytest.raises(FMICallException):
        fmu.setFMUState(theirs)
    assert "not an FMU state of BrachiationRobot instance 'test0'" in log.messages(3)[-1]
    junk = create_string_buffer(1024)
    assert _raw(fmu, "fmi3SetFMUState", [c_void_p], junk) == FMI3_ERROR
    state = fmu.getFMUState()
    blob = bytearray(fmu.serializeFMUState(state))
    blob[40] ^= 0x10
    with pytest.raises(FMICallException):
        fmu.deserializeFMUState(bytes(blob))
    assert "checksum mismatch" in log.messages(3)[-1]
    with pytest.raises(FMICallException):
        fmu.deserializeFMUState(bytes(blob[:-1]))
    assert _raw(fmu, "fmi3SerializeFMUState", [c_void_p, c_void_p, c_size_t], state, None,
                8) == FMI3_ERROR  # fmt: skip
    assert "NULL buffer" in log.messages(3)[-1]
    fmu.freeFMUState(state)
    other.freeFMUState(theirs)


def test_wrong_instantiation_token_fails_to_instantiate(fmu3_unzipped):
    from fmpy.fmi3 import FMU3Slave

    messages = []
    fmu = FMU3Slave(guid="{00000000-0000-0000-0000-000000000000}",
                    unzipDirectory=str(fmu3_unzipped), modelIdentifier="BrachiationRobot",
                    instanceName="wrong_token")  # fmt: skip
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate(logMessage=lambda env, s, c, m: messages.append(m.decode()))
    assert "instantiationToken '{00000000" in messages[-1]
    fmu.freeLibrary()


# ---- the life-cycle functions in every state --------------------------------------------------

EVERY_STATE = frozenset(
    {"instantiated", "initialization", "event", "continuous-time", "step", "terminated",
     "error"}  # fmt: skip
)
#: States each life-cycle function is allowed in (FMI 3.0's state machine, as this FMU has
#: it: no Configuration Mode, no clocks).
ALLOWED = {
    "enterInitializationMode": {"instantiated"},
    "exitInitializationMode": {"initialization"},
    "enterEventMode": {"event", "continuous-time", "step"},  # CS: with eventModeUsed
    "enterContinuousTimeMode": {"event"},  # ME
    "enterStepMode": {"event"},  # CS
    "terminate": {"event", "continuous-time", "step"},
    "reset": EVERY_STATE,
    "freeInstance": EVERY_STATE,
}
LIFECYCLE_STATES = {
    "cs": ("instantiated", "initialization", "event", "step", "terminated", "error"),
    "me": ("instantiated", "initialization", "event", "continuous-time", "terminated"),
}
ONLY_FOR = {"enterContinuousTimeMode": "me", "enterStepMode": "cs"}


def _instance_in(kind: str, state: str, fmu3_unzipped):
    from conftest import new_instance3

    options = {"eventModeUsed": True} if kind == "cs" else {}
    fmu, log = new_instance3(fmu3_unzipped, kind, f"{kind}-{state}", **options)
    if state == "instantiated":
        return fmu, log
    if state == "error":
        fmu.setFloat64([VR3["omega1"]], [1e140])  # the first step overflows
    fmu.enterInitializationMode(startTime=0.0)
    if state == "initialization":
        return fmu, log
    fmu.exitInitializationMode()  # Event Mode, in both interfaces here
    if state in ("step", "error") or (state == "terminated" and kind == "cs"):
        fmu.enterStepMode()
    if state == "error":
        with pytest.raises(FMICallException):
            fmu.doStep(0.0, 0.01)
    if state == "continuous-time" or (state == "terminated" and kind == "me"):
        fmu.enterContinuousTimeMode()
    if state == "terminated":
        fmu.terminate()
    return fmu, log


@pytest.mark.parametrize("function", sorted(ALLOWED))
@pytest.mark.parametrize("kind", ["cs", "me"])
def test_life_cycle_functions_in_every_state(fmu3_unzipped, kind, function):
    for state in LIFECYCLE_STATES[kind]:
        fmu, log = _instance_in(kind, state, fmu3_unzipped)
        if function == "freeInstance":
            fmu.freeInstance()
            continue
        name = "fmi3" + function[0].upper() + function[1:]
        if function == "enterInitializationMode":
            status = _raw(fmu, name, [c_bool, c_double, c_double, c_bool, c_double], False, 0.0,
                          0.0, False, 0.0)  # fmt: skip
        else:
            status = _raw(fmu, name, [])
        if ONLY_FOR.get(function, kind) != kind:
            assert status == FMI3_ERROR and "only for" in log.messages(3)[-1], state
        elif state in ALLOWED[function]:
            assert status == FMI3_OK, (state, log.messages(3))
        else:
            assert status == FMI3_ERROR, state
            assert "not allowed in state" in log.messages(3)[-1], (state, log.messages(3))
        if function == "reset":  # back to instantiated, with the defaults: a new run works
            fmu.enterInitializationMode(startTime=0.0)
            fmu.exitInitializationMode()
            assert fmu.getFloat64([VR3["theta1"], VR3["omega1"]]) == [-math.pi, 0.0]
        fmu.freeInstance()
