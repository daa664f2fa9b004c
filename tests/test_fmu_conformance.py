"""FMI 2.0 conformance of the plant FMU beyond the issue's list: what a careful importer (or
the FMI standard's tables) expects of a well-made FMU.

- ModelStructure is the truth: every declared dependency shows in the Jacobian the FMU
  computes, and nothing undeclared does (Outputs and Derivatives with u and the states as
  knowns; InitialUnknowns in Initialization Mode, where the parameters are knowns too).
- Serialized FMU states are checked before they are trusted (checksum, size, content), and
  pointers that are not FMU states are refused.
- fmi2SetDebugLogging switches the declared categories; the status inquiries, fmi2CancelStep
  and the not-declared capabilities answer cleanly; a defined stopTime is honoured.
- Which variables may be set in which state (the standard's tables); display units; only the
  fmi2 functions are exported from the binary.
"""

from __future__ import annotations

import math
import shutil
import struct
import subprocess
import zipfile
from ctypes import POINTER, byref, c_char, c_double, c_int, c_void_p, create_string_buffer

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

from brachiation_cosim.fmu import FMU_SOURCE_DIR
from brachiation_cosim.model import STATE_NAMES
from conftest import FMU_PARAMETERS

STATES = STATE_NAMES
PARAMETERS = FMU_PARAMETERS
FMI2_OK, FMI2_DISCARD, FMI2_ERROR = 0, 2, 3
#: fmi2StatusKind
DO_STEP_STATUS, PENDING_STATUS, LAST_SUCCESSFUL_TIME, TERMINATED = 0, 1, 2, 3


@pytest.fixture(scope="module")
def model_description(fmu_path):
    return read_model_description(str(fmu_path))


def _raw(fmu, function: str, argtypes: list, *args) -> int:
    """Call an FMI function directly (fmpy raises on fmi2Discard); returns the status."""
    f = getattr(fmu.dll, function)
    f.restype = c_int
    f.argtypes = [c_void_p, *argtypes]
    return f(fmu.component, *args)


def _random_state(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.uniform(-math.pi, math.pi, 3), rng.uniform(-4.0, 4.0, 3)])


# ---- ModelStructure against the computed Jacobian --------------------------------------------


def _declared(unknowns) -> dict[str, dict[str, str]]:
    """{unknown name: {known name: dependenciesKind}} of a ModelStructure section (the Real
    unknowns: directional derivatives exist for those only)."""
    out = {}
    for unknown in unknowns:
        if unknown.variable.type != "Real":
            continue
        kinds = unknown.dependenciesKind or ["dependent"] * len(unknown.dependencies)
        out[unknown.variable.name] = {
            v.name: k for v, k in zip(unknown.dependencies, kinds, strict=True)
        }
    return out


def _jacobian(fmu, fmu_vr, unknowns: list[str], knowns: list[str]) -> np.ndarray:
    unknown_vrs = [fmu_vr[n] for n in unknowns]
    return np.column_stack(
        [fmu.getDirectionalDerivative(unknown_vrs, [fmu_vr[k]], [1.0]) for k in knowns]
    )


def _assert_structure(jacobians: list[np.ndarray], unknowns, knowns, declared) -> None:
    """Zero where nothing is declared (exactly), nonzero somewhere where something is, and a
    'constant' factor the same at every point."""
    stack = np.array(jacobians)
    for i, unknown in enumerate(unknowns):
        for j, known in enumerate(knowns):
            values = stack[:, i, j]
            kind = declared[unknown].get(known)
            if kind is None:
                assert np.all(values == 0.0), f"d{unknown}/d{known} = {values} not declared"
            else:
                assert np.any(values != 0.0), f"d{unknown}/d{known} declared, always 0"
            if kind == "constant":
                assert np.all(values == values[0]), f"d{unknown}/d{known} is not constant"


def test_outputs_and_derivatives_dependencies_match_the_jacobian_me_and_cs(
    open_fmu, fmu_vr, model_description
):
    declared = {**_declared(model_description.outputs), **_declared(model_description.derivatives)}
    unknowns = sorted(declared, key=lambda n: fmu_vr[n])
    knowns = ["u", *STATES]
    rng = np.random.default_rng(21)
    me, _ = open_fmu("me")
    me.enterContinuousTimeMode()
    jacobians = []
    for k in range(4):
        x, u = _random_state(rng), float(rng.uniform(-20.0, 20.0))
        me.setContinuousStates((c_double * 6)(*x), 6)
        me.setReal([fmu_vr["u"]], [u])
        jacobians.append(_jacobian(me, fmu_vr, unknowns, knowns))
        if k < 2:  # the same in CS, at a communication point
            cs, _ = open_fmu("cs", {**dict(zip(STATES, x, strict=True)), "u": u})
            np.testing.assert_array_equal(_jacobian(cs, fmu_vr, unknowns, knowns), jacobians[-1])
    _assert_structure(jacobians, unknowns, knowns, declared)


def test_initial_unknowns_dependencies_match_the_jacobian_in_initialization_mode(
    open_fmu, fmu_vr, model_description
):
    """In Initialization Mode the parameters are knowns (initial="exact"), and the initial
    unknowns depend on them; the FMU gives those derivatives (by central differences) and
    they agree with differences of fresh instances."""
    declared = _declared(model_description.initialUnknowns)
    unknowns = sorted(declared, key=lambda n: fmu_vr[n])
    knowns = [*PARAMETERS, "u", *STATES]
    rng = np.random.default_rng(22)
    jacobians = []
    for u in (float(rng.uniform(-20.0, 20.0)), 45.0, float(rng.uniform(-20.0, 20.0))):
        x = _random_state(rng)  # (u = 45 N.m saturates: u_applied then depends on tau_max)
        fmu, _ = open_fmu("cs", initialize=False)
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([fmu_vr[n] for n in (*STATES, "u")], [*x, u])
        jacobians.append(_jacobian(fmu, fmu_vr, unknowns, knowns))
    _assert_structure(jacobians, unknowns, knowns, declared)

    # the parameter columns against differences of the outputs of freshly set up instances
    start = {**dict(zip(STATES, x, strict=True)), "u": u}
    defaults = {
        v.name: float(v.start) for v in model_description.modelVariables if v.name in PARAMETERS
    }
    last = jacobians[-1]
    for j, name in enumerate(PARAMETERS[:9]):
        step = 1e-5 * max(abs(defaults[name]), 1.0)
        values = []
        for sign in (1.0, -1.0):
            probe, _ = open_fmu("cs", initialize=False)
            probe.setupExperiment(startTime=0.0)
            probe.enterInitializationMode()
            probe.setReal([fmu_vr[n] for n in start], list(start.values()))
            probe.setReal([fmu_vr[name]], [defaults[name] + sign * step])
            values.append(np.array(probe.getReal([fmu_vr[n] for n in unknowns])))
        numeric = (values[0] - values[1]) / (2 * step)
        scale = max(np.max(np.abs(numeric)), 1e-12)
        assert np.max(np.abs(last[:, j] - numeric)) <= 1e-6 * scale, name


def test_parameters_are_not_knowns_after_initialization(open_fmu, fmu_vr):
    fmu, log = open_fmu("cs")
    with pytest.raises(FMICallException):
        fmu.getDirectionalDerivative([fmu_vr["der(omega1)"]], [fmu_vr["m1"]], [1.0])
    assert "a known only in Initialization Mode" in log.messages(3)[-1]


# ---- serialized FMU states ------------------------------------------------------------------


def _fnv1a(data: bytes) -> int:
    h = 2166136261
    for b in data:
        h = ((h ^ b) * 16777619) & 0xFFFFFFFF
    return h


def _serialized(fmu) -> bytes:
    state = fmu.getFMUstate()
    blob = bytes(fmu.serializeFMUstate(state))
    fmu.freeFMUstate(state)
    return blob


def test_corrupted_truncated_or_extended_serialized_states_are_refused(open_fmu, fmu_vr):
    fmu, log = open_fmu("cs", {"theta1": -2.0, "grip": True})
    fmu.doStep(0.0, 0.05)
    blob = _serialized(fmu)
    rng = np.random.default_rng(3)
    for position in [0, 8, 12, *rng.choice(np.arange(16, len(blob)), 12, replace=False)]:
        corrupted = bytearray(blob)
        corrupted[position] ^= 0x04  # one bit
        with pytest.raises(FMICallException):
            fmu.deSerializeFMUstate(bytes(corrupted))
    for length in (0, 7, 15, 16, len(blob) - 1):
        with pytest.raises(FMICallException):
            fmu.deSerializeFMUstate(blob[:length])
    with pytest.raises(FMICallException):
        fmu.deSerializeFMUstate(blob + b"\0" * 8)
    assert any("checksum mismatch" in m for m in log.messages(3))
    # the intact state still restores, and the instance carries on
    state = fmu.deSerializeFMUstate(blob)
    fmu.setFMUstate(state)
    fmu.freeFMUstate(state)
    fmu.doStep(0.05, 0.01)
    assert all(math.isfinite(v) for v in fmu.getReal([fmu_vr[n] for n in STATES]))


def test_a_state_with_a_valid_checksum_but_impossible_content_is_refused(open_fmu):
    """A well-formed byte array whose content is impossible (here: every payload byte 0xFF,
    i.e. NaN parameters and states) is refused by the content check, not only the checksum."""
    fmu, log = open_fmu("cs")
    blob = _serialized(fmu)
    payload = b"\xff" * (len(blob) - 16)
    header = blob[:8] + struct.pack("=II", len(payload), _fnv1a(payload))
    with pytest.raises(FMICallException):
        fmu.deSerializeFMUstate(header + payload)
    assert "invalid state" in log.messages(3)[-1]
    # sanity of the format understood above: the genuine payload gives the genuine checksum
    assert struct.unpack("=I", blob[12:16])[0] == _fnv1a(blob[16:])


def test_model_exchange_fmu_state_round_trip(open_fmu, fmu_vr):
    """canGetAndSetFMUstate holds in ME too: a state saved in continuous-time mode brings back
    the continuous states, the input and what follows from them, also via the byte array."""
    fmu, _ = open_fmu("me", {"grip": True})
    fmu.enterContinuousTimeMode()
    x = np.array([-1.3, 0.4, 2.5, 0.7, -1.2, 2.5])
    fmu.setContinuousStates((c_double * 6)(*x), 6)
    fmu.setReal([fmu_vr["u"]], [7.0])
    names = [*STATES, "u", "energy", "x_ee", *(f"der({n})" for n in STATES)]
    expected = fmu.getReal([fmu_vr[n] for n in names])
    saved = fmu.getFMUstate()
    blob = fmu.serializeFMUstate(saved)
    fmu.setContinuousStates((c_double * 6)(*np.zeros(6)), 6)
    fmu.setReal([fmu_vr["u"]], [-3.0])
    fmu.setFMUstate(saved)
    assert fmu.getReal([fmu_vr[n] for n in names]) == expected
    fmu.freeFMUstate(saved)
    other, _ = open_fmu("me")
    other.enterContinuousTimeMode()
    restored = other.deSerializeFMUstate(blob)
    other.setFMUstate(restored)
    other.freeFMUstate(restored)
    assert other.getReal([fmu_vr[n] for n in names]) == expected
    assert other.getBoolean([fmu_vr["grip"]]) == [True]


def test_pointers_that_are_not_fmu_states_are_refused(open_fmu):
    fmu, log = open_fmu("cs")
    junk = create_string_buffer(1024)  # zeros: not a state of this FMU
    for function, args, argtypes in [
        ("fmi2SetFMUstate", [junk], [c_void_p]),
        ("fmi2SerializedFMUstateSize", [junk, byref(c_int())], [c_void_p, c_void_p]),
        (
            "fmi2SerializeFMUstate",
            [junk, create_string_buffer(4096), 4096],
            [c_void_p, POINTER(c_char), c_int],
        ),
    ]:
        assert _raw(fmu, function, argtypes, *args) == FMI2_ERROR, function
        assert "not an FMU state of BrachiationRobot" in log.messages(3)[-1]


# ---- logging, status inquiries, capabilities, stop time --------------------------------------


#: The free gripper 5 cm below the line, swinging up: with grip it grasps after ~0.1 s.
RISING = dict(
    zip(STATES, [-math.pi / 2, 0.3, math.asin(0.9) + math.pi / 2, 0.0, 0.0, 4.0], strict=True)
)


def _saturate_and_grasp(fmu, fmu_vr) -> None:
    fmu.setReal([fmu_vr["u"]], [45.0])  # beyond tau_max: the saturation warning
    fmu.setReal([fmu_vr["u"]], [0.0])
    for k in range(30):
        fmu.doStep(k * 0.01, 0.01)
    assert fmu.getInteger([fmu_vr["grasp_count"]])[0] == 1


def _categories(log) -> set[str]:
    return {category for _, category, _ in log.records}


def test_set_debug_logging_switches_the_declared_categories(open_fmu, fmu_vr):
    start = {**RISING, "grip": True}
    # default (loggingOn false): warnings yes, events no
    fmu, log = open_fmu("cs", start)
    _saturate_and_grasp(fmu, fmu_vr)
    assert _categories(log) == {"logStatusWarning"}
    # only the listed categories
    fmu, log = open_fmu("cs", start)
    fmu.setDebugLogging(True, ["logEvents"])
    _saturate_and_grasp(fmu, fmu_vr)
    assert _categories(log) == {"logEvents"}
    # all on, then one off
    fmu, log = open_fmu("cs", start)
    fmu.setDebugLogging(True, [])
    fmu.setDebugLogging(False, ["logEvents"])
    _saturate_and_grasp(fmu, fmu_vr)
    assert _categories(log) == {"logStatusWarning"}
    # all off: errors are still reported (they are the only explanation of an fmi2Error)
    fmu, log = open_fmu("cs", start)
    fmu.setDebugLogging(False, [])
    _saturate_and_grasp(fmu, fmu_vr)
    assert log.records == []
    with pytest.raises(FMICallException):
        fmu.setDebugLogging(True, ["logEverything"])
    assert "unknown log category 'logEverything'" in log.messages(3)[-1]


def test_status_inquiries_and_undeclared_capabilities(open_fmu, fmu_vr):
    fmu, log = open_fmu("cs")
    fmu.doStep(0.0, 0.01)
    fmu.doStep(0.01, 0.02)
    time = c_double()
    assert (
        _raw(fmu, "fmi2GetRealStatus", [c_int, c_void_p], LAST_SUCCESSFUL_TIME, byref(time))
        == FMI2_OK
    )
    assert time.value == pytest.approx(0.03, abs=1e-15)
    flag = c_int(7)
    assert _raw(fmu, "fmi2GetBooleanStatus", [c_int, c_void_p], TERMINATED, byref(flag)) == FMI2_OK
    assert flag.value == 0
    status = c_int()
    assert (
        _raw(fmu, "fmi2GetStatus", [c_int, c_void_p], DO_STEP_STATUS, byref(status)) == FMI2_DISCARD
    )
    assert (
        _raw(fmu, "fmi2GetRealStatus", [c_int, c_void_p], PENDING_STATUS, byref(time))
        == FMI2_DISCARD
    )
    # NULL output pointers and the not-declared capabilities: fmi2Error, logged, no crash
    assert (
        _raw(fmu, "fmi2GetRealStatus", [c_int, c_void_p], LAST_SUCCESSFUL_TIME, None) == FMI2_ERROR
    )
    assert "NULL value pointer" in log.messages(3)[-1]
    assert _raw(fmu, "fmi2CancelStep", []) == FMI2_ERROR
    with pytest.raises(FMICallException):
        fmu.setRealInputDerivatives([fmu_vr["u"]], [1], [1.0])
    assert "canInterpolateInputs=false" in log.messages(3)[-1]
    with pytest.raises(FMICallException):
        fmu.getRealOutputDerivatives([fmu_vr["theta1"]], [2])
    assert "order 2 of theta1 not available (maxOutputDerivativeOrder=1)" in log.messages(3)[-1]
    with pytest.raises(FMICallException):
        fmu.getRealOutputDerivatives([fmu_vr["der(omega1)"]], [1])
    assert "der(omega1) is not a Real output" in log.messages(3)[-1]
    fmu.doStep(0.03, 0.01)  # all of that left the instance usable


def test_output_derivatives_match_differences_of_the_outputs(open_fmu, fmu_vr, model_description):
    """maxOutputDerivativeOrder=1: d/dt of every Real output at a communication point (input
    held) against the one-sided second-order difference (-3 y0 + 4 y1 - y2) / (2 h) of two
    short steps, h = 1e-5 s (truncation ~h^2 times the third derivative, far below 1e-6)."""
    assert model_description.coSimulation.maxOutputDerivativeOrder == 1
    outputs = [
        v.name
        for v in model_description.modelVariables
        if v.causality == "output" and v.type == "Real"
    ]
    vrs = [fmu_vr[n] for n in outputs]
    rng = np.random.default_rng(8)
    for _ in range(3):
        x, u = _random_state(rng), float(rng.uniform(-20.0, 20.0))
        fmu, _ = open_fmu("cs", {**dict(zip(STATES, x, strict=True)), "u": u, "tolerance": 1e-13})
        fmu.doStep(0.0, 0.01)
        analytic = np.array(fmu.getRealOutputDerivatives(vrs, [1] * len(vrs)))
        h = 1e-5
        y0 = np.array(fmu.getReal(vrs))
        fmu.doStep(0.01, h)
        y1 = np.array(fmu.getReal(vrs))
        fmu.doStep(0.01 + h, h)
        y2 = np.array(fmu.getReal(vrs))
        numeric = (-3 * y0 + 4 * y1 - y2) / (2 * h)
        scale = np.maximum(np.abs(numeric), 1.0)
        errors = np.abs(analytic - numeric) / scale
        assert np.all(errors < 1e-6), dict(zip(outputs, errors, strict=True))
    assert analytic[outputs.index("u_applied")] == 0.0


def test_co_simulation_functions_refuse_a_model_exchange_instance(open_fmu):
    fmu, log = open_fmu("me")
    time = c_double()
    for function, argtypes, args in [
        ("fmi2GetRealStatus", [c_int, c_void_p], (LAST_SUCCESSFUL_TIME, byref(time))),
        ("fmi2CancelStep", [], ()),
        (
            "fmi2SetRealInputDerivatives",
            [c_void_p, c_int, c_void_p, c_void_p],
            (None, 0, None, None),
        ),
        (
            "fmi2GetRealOutputDerivatives",
            [c_void_p, c_int, c_void_p, c_void_p],
            (None, 0, None, None),
        ),
        ("fmi2DoStep", [c_double, c_double, c_int], (0.0, 0.01, 1)),
    ]:
        assert _raw(fmu, function, argtypes, *args) == FMI2_ERROR, function
        assert "only for Co-Simulation" in log.messages(3)[-1]


def test_a_defined_stop_time_is_honoured(open_fmu, fmu_vr):
    """FMI 2.0 (fmi2SetupExperiment): with stopTimeDefined, computing past stopTime is an
    error. Accumulated float time (fmpy) that ends within 1e-9 relative of it is accepted."""
    fmu, log = open_fmu("cs", initialize=False)
    fmu.setupExperiment(startTime=0.0, stopTime=0.1)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    t = 0.0
    for _ in range(10):  # 10 x 0.01 summed is 0.09999999999999999
        fmu.doStep(t, 0.01)
        t += 0.01
    with pytest.raises(FMICallException):
        fmu.doStep(t, 0.01)
    assert "goes past stopTime" in log.messages(3)[-1]
    assert fmu.getReal([fmu_vr["theta1"]])[0] != -math.pi  # the steps before did happen

    bad, log = open_fmu("cs", initialize=False)
    with pytest.raises(FMICallException):
        bad.setupExperiment(startTime=1.0, stopTime=0.5)
    assert "stopTime" in log.messages(3)[-1]


def test_a_failed_step_leaves_the_fmu_at_the_last_communication_point(open_fmu, fmu_vr):
    """An integration failure (here: rates so large that the dynamics overflow) gives
    fmi2Error; fmi2LastSuccessfulTime and the state are those of the last communication
    point, and fmi2SetFMUstate brings the instance back."""
    fmu, log = open_fmu("cs", {"omega1": 1e140})
    saved = fmu.getFMUstate()
    before = fmu.getReal([fmu_vr[n] for n in STATES])
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, 0.01)
    assert "integrator failed" in log.messages(3)[-1]
    time = c_double(-1.0)
    assert (
        _raw(fmu, "fmi2GetRealStatus", [c_int, c_void_p], LAST_SUCCESSFUL_TIME, byref(time))
        == FMI2_OK
    )
    assert time.value == 0.0
    assert fmu.getReal([fmu_vr[n] for n in STATES]) == before
    with pytest.raises(FMICallException):  # error state: no more steps ...
        fmu.doStep(0.0, 0.01)
    fmu.setFMUstate(saved)  # ... until a state is restored
    fmu.freeFMUstate(saved)
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, 0.01)  # the same state fails the same way
    fmu.reset()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 0.01)
    assert math.isfinite(fmu.getReal([fmu_vr["theta1"]])[0])


def test_a_long_communication_step_is_no_failure(open_fmu, fmu_vr):
    """One doStep of 12000 s (1.2 million internal steps of at most 10 ms) completes; the
    step budget that makes a broken setup fail instead of hanging counts on top of what the
    span needs. With friction the robot ends hanging at rest: the minimum of the energy,
    -g (m1 l/2 + (m2 + m3) 3l/2)."""
    fmu, _ = open_fmu("cs")
    fmu.doStep(0.0, 12000.0)
    g, l_ = 9.81, 0.5
    assert fmu.getReal([fmu_vr["energy"]])[0] == pytest.approx(
        -g * (1.0 * l_ / 2 + (2.0 + 1.0) * 1.5 * l_), abs=1e-9
    )


# ---- which variable may be set in which state -------------------------------------------------


def test_inputs_are_settable_in_every_state_the_standard_allows(open_fmu, fmu_vr):
    """u (continuous input) and grip (discrete input): instantiated, initialization, step
    complete (CS), event and continuous-time mode (ME). grip in continuous-time mode goes
    beyond the standard's table (discrete inputs change in event mode) and is accepted: the
    capture logic reads it at the next step end or event."""
    for kind in ("cs", "me"):
        fmu, _ = open_fmu(kind, initialize=False)
        fmu.setReal([fmu_vr["u"]], [1.0])
        fmu.setBoolean([fmu_vr["grip"]], [True])
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([fmu_vr["u"]], [2.0])
        fmu.setBoolean([fmu_vr["grip"]], [False])
        fmu.exitInitializationMode()
        modes = ["step complete"] if kind == "cs" else ["event", "continuous-time"]
        for mode in modes:
            if mode == "continuous-time":
                fmu.enterContinuousTimeMode()
            fmu.setReal([fmu_vr["u"]], [3.0])
            fmu.setBoolean([fmu_vr["grip"]], [True])
            assert fmu.getReal([fmu_vr["u"], fmu_vr["u_applied"]]) == [3.0, 3.0]
            assert fmu.getBoolean([fmu_vr["grip"]]) == [True]


@pytest.mark.parametrize("kind", ["cs", "me"])
def test_parameters_and_state_start_values_are_fixed_after_initialization(open_fmu, fmu_vr, kind):
    fmu, log = open_fmu(kind)
    if kind == "me":
        fmu.enterContinuousTimeMode()
    for name in (*PARAMETERS, "theta1", "omega2"):
        with pytest.raises(FMICallException):
            fmu.setReal([fmu_vr[name]], [0.4])
        assert f"{name} can only be set before the end of initialization" in log.messages(3)[-1]
    fmu.terminate()
    with pytest.raises(FMICallException):  # nothing is settable once terminated
        fmu.setReal([fmu_vr["u"]], [1.0])


# ---- model description and binary -------------------------------------------------------------


def test_angles_display_in_degrees(model_description):
    units = {u.name: u for u in model_description.unitDefinitions}
    for unit, display in (("rad", "deg"), ("rad/s", "deg/s"), ("rad/s2", "deg/s2")):
        (shown,) = units[unit].displayUnits
        assert shown.name == display and shown.factor == pytest.approx(180.0 / math.pi)
    variables = {v.name: v for v in model_description.modelVariables}
    for name in ("theta1", "theta3", "omega2"):
        assert variables[name].declaredType.displayUnit in ("deg", "deg/s")


def test_only_the_fmi2_functions_are_exported(fmu_path, tmp_path):
    if shutil.which("nm") is None:
        pytest.skip("nm (binutils) not found")
    with zipfile.ZipFile(fmu_path) as zf:
        binary = tmp_path / "BrachiationRobot.so"
        binary.write_bytes(zf.read("binaries/linux64/BrachiationRobot.so"))
    listing = subprocess.run(
        ["nm", "-D", "--defined-only", str(binary)], capture_output=True, text=True, check=True
    ).stdout
    exported = {line.split()[-1] for line in listing.splitlines() if line.strip()}
    assert exported and all(name.startswith("fmi2") for name in exported), sorted(
        n for n in exported if not n.startswith("fmi2")
    )
    assert {"fmi2Instantiate", "fmi2DoStep", "fmi2GetDerivatives"} <= exported


# ---- the life-cycle functions in every state ---------------------------------------------------

#: Every state of the FMI 2.0 life cycle an instance can be in.
EVERY_STATE = frozenset(
    {"instantiated", "initialization", "event", "continuous-time", "step complete",
     "terminated", "error"}
)
#: States each life-cycle function is allowed in (FMI 2.0, sections 3.2.3 and 4.2.4).
ALLOWED = {
    "setupExperiment": {"instantiated"},
    "enterInitializationMode": {"instantiated"},
    "exitInitializationMode": {"initialization"},
    "terminate": {"event", "continuous-time", "step complete"},
    "reset": EVERY_STATE,
    "freeInstance": EVERY_STATE,
}
LIFECYCLE_STATES = {
    "cs": ("instantiated", "initialization", "step complete", "terminated", "error"),
    "me": ("instantiated", "initialization", "event", "continuous-time", "terminated"),
}


def _instance_in(kind: str, state: str, fmu_path, fmu_unzipped, fmu_vr):
    """A fresh instance (not from open_fmu: some cases free it) driven into `state`."""
    from conftest import new_instance

    fmu, log = new_instance(fmu_unzipped, kind, f"{kind}-{state}")
    if state == "instantiated":
        return fmu, log
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    if state == "error":
        fmu.setReal([fmu_vr["omega1"]], [1e140])  # the first step overflows
    if state == "initialization":
        return fmu, log
    fmu.exitInitializationMode()
    if state == "error":
        with pytest.raises(FMICallException):
            fmu.doStep(0.0, 0.01)
        return fmu, log
    if state == "continuous-time" or (state == "terminated" and kind == "me"):
        fmu.enterContinuousTimeMode()
    if state == "terminated":
        fmu.terminate()
    return fmu, log


def _call(fmu, function: str) -> int:
    args = {"setupExperiment": [c_int, c_double, c_double, c_int, c_double]}
    values = {"setupExperiment": (0, 0.0, 0.0, 0, 0.0)}
    if function == "freeInstance":
        fmu.freeInstance()
        return FMI2_OK
    name = "fmi2" + function[0].upper() + function[1:]
    return _raw(fmu, name, args.get(function, []), *values.get(function, ()))


@pytest.mark.parametrize("function", sorted(ALLOWED))
@pytest.mark.parametrize("kind", ["cs", "me"])
def test_life_cycle_functions_in_every_state(fmu_path, fmu_unzipped, fmu_vr, kind, function):
    for state in LIFECYCLE_STATES[kind]:
        fmu, log = _instance_in(kind, state, fmu_path, fmu_unzipped, fmu_vr)
        status = _call(fmu, function)
        if function == "freeInstance":
            fmu.freeLibrary()
            continue
        if state in ALLOWED[function]:
            assert status == FMI2_OK, (state, log.messages(3))
        else:
            assert status == FMI2_ERROR, state
            assert "not allowed in state" in log.messages(3)[-1], (state, log.messages(3))
        if function == "reset":  # back to instantiated, with the defaults: a new run works
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            assert fmu.getReal([fmu_vr["theta1"], fmu_vr["omega1"]]) == [-math.pi, 0.0]
            if kind == "cs":
                fmu.doStep(0.0, 0.01)
        fmu.freeInstance()
        fmu.freeLibrary()


def test_declared_capabilities(model_description):
    """The capability flags match what the C code does (each is exercised by a test here or
    in test_fmu*.py); fmpy's validate_fmu (test_fmu.py) checks the causality / variability /
    initial combinations, start values and the set of InitialUnknowns."""
    config = (FMU_SOURCE_DIR / "config.h").read_text()
    assert f"#define NZ {model_description.numberOfEventIndicators}" in config
    for interface in (model_description.modelExchange, model_description.coSimulation):
        assert interface.modelIdentifier == "BrachiationRobot"
        assert not interface.needsExecutionTool
        assert not interface.canBeInstantiatedOnlyOncePerProcess
        assert not interface.canNotUseMemoryManagementFunctions
        assert interface.canGetAndSetFMUstate and interface.canSerializeFMUstate
        assert interface.providesDirectionalDerivative
    cs = model_description.coSimulation
    assert cs.canHandleVariableCommunicationStepSize and not cs.canInterpolateInputs
    assert not cs.canRunAsynchronuously and cs.maxOutputDerivativeOrder == 1
    assert not model_description.modelExchange.completedIntegratorStepNotNeeded
    experiment = model_description.defaultExperiment
    assert float(experiment.startTime) == 0.0 and float(experiment.stepSize) == 0.01


def test_instances_run_in_parallel_threads(open_fmu, fmu_vr):
    """No global state, so instances in concurrent threads (ctypes releases the GIL during
    each FMI call, so the C code does run in parallel) give what each gives alone."""
    from concurrent.futures import ThreadPoolExecutor

    torques = [-6.0, -2.0, 2.0, 6.0]
    instances = [open_fmu("cs", {"theta1": -2.5})[0] for _ in torques]

    def run(index: int) -> np.ndarray:
        fmu = instances[index]
        rows = []
        for k in range(300):
            fmu.setReal([fmu_vr["u"]], [torques[index] * math.sin(0.05 * k)])
            fmu.doStep(k * 0.01, 0.01)
            rows.append(fmu.getReal([fmu_vr[n] for n in STATES]))
        return np.array(rows)

    with ThreadPoolExecutor(max_workers=len(torques)) as pool:
        parallel = list(pool.map(run, range(len(torques))))
    instances[:] = [open_fmu("cs", {"theta1": -2.5})[0] for _ in torques]
    for index in range(len(torques)):
        np.testing.assert_array_equal(parallel[index], run(index))


def test_external_names_of_the_sources_carry_the_model_identifier(tmp_path):
    """A source-code FMU may be linked statically with others (fmi2 functions prefixed by
    FMI2_FUNCTION_PREFIX): every other external name of its objects carries the model
    identifier (BrachiationRobot_..., or brachiation_... for the generated equations), so two
    FMUs' internals cannot clash. The same for the FMI 3.0 glue (fmi3 functions)."""
    from brachiation_cosim.fmu import fmi_include_dir, source_files

    if shutil.which("gcc") is None or shutil.which("nm") is None:
        pytest.skip("gcc or nm not found")
    names = set()
    sources = {**source_files(), **source_files(fmi_version=3)}  # both glues
    for name, path in sources.items():
        if not name.endswith(".c"):
            continue
        obj = tmp_path / (name + ".o")
        cmd = ["gcc", "-std=c99", "-O2", "-c", f"-I{fmi_include_dir()}", f"-I{FMU_SOURCE_DIR}",
               f"-I{FMU_SOURCE_DIR / 'generated'}", str(path), "-o", str(obj)]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True)
        listing = subprocess.run(["nm", "-g", "--defined-only", str(obj)], check=True,
                                 capture_output=True, text=True).stdout  # fmt: skip
        names |= {line.split()[-1] for line in listing.splitlines() if len(line.split()) == 3}
    foreign = sorted(n for n in names if not n.startswith(("fmi2", "fmi3", "BrachiationRobot_",
                                                            "brachiation_")))  # fmt: skip
    assert not foreign and "BrachiationRobot_model_advance" in names, foreign
