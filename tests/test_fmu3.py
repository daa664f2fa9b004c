"""The FMI 3.0 FMU: the same plant as the FMI 2.0 FMU, built from the same sources.

- Its model description is valid (fmpy's validate_fmu) and has the FMI 2.0 FMU's variables,
  units, defaults and dependencies (and FMI 3.0's independent variable and event indicators).
- It matches the FMI 2.0 FMU on the free swing and through a grasp (same integrator settings):
  in Co-Simulation step by step, in Model Exchange under fmpy's CVode, and with the grasp
  handled by the importer (Event Mode) or reported by an early return.
- Directional derivatives equal the FMI 2.0 FMU's; adjoint derivatives are their transpose;
  FMU states round-trip bit for bit, serialized too.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import zipfile
from ctypes import c_double

import fmpy
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from brachiation_cosim import fmu_variables as fv
from brachiation_cosim.model import STATE_NAMES
from conftest import FMU_PARAMETERS

STATES = STATE_NAMES
#: The free gripper 5 cm below the line, swinging up: with grip it grasps after ~0.1 s.
RISING = dict(
    zip(STATES, [-math.pi / 2, 0.3, math.asin(0.9) + math.pi / 2, 0.0, 0.0, 4.0], strict=True)
)
#: FMI 2.0 against FMI 3.0, same sources and integrator settings: the issue's bound.
SAME_PLANT = 1e-9
#: Value references of the FMI 3.0 FMU's variables (test_variable_names_of_the_table checks
#: them against the built FMU's).
VR3 = {v.name: v.vr for v in fv.FMI3_VARIABLES}
REALS = [*STATES, "x_ee", "y_ee", "energy", "u_applied", "x_pivot", "y_pivot", "impact_loss_J"]


@pytest.fixture(scope="module")
def descriptions(fmu_path, fmu3_path):
    return read_model_description(str(fmu_path)), read_model_description(str(fmu3_path))


# ---- the model description ------------------------------------------------------------------


def test_validate_fmu_reports_nothing(fmu3_path):
    assert validate_fmu(str(fmu3_path)) == []


def test_same_variables_units_and_defaults_as_the_fmi2_fmu(descriptions):
    md2, md3 = descriptions
    assert md3.fmiVersion == "3.0" and md3.guid == md2.guid  # instantiationToken
    types = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}

    def unit(v):
        return v.unit or (v.declaredType.unit if v.declaredType is not None else None)

    v3 = {v.name: v for v in md3.modelVariables}
    for v in md2.modelVariables:
        w = v3.pop(v.name)
        assert (w.valueReference, w.type, w.causality, w.variability, w.initial) == (
            v.valueReference, types[v.type], v.causality, v.variability, v.initial
        ), v.name  # fmt: skip
        assert (unit(w), w.start, w.min, w.max, w.description) == (
            unit(v), v.start, v.min, v.max, v.description
        ), v.name  # fmt: skip
        if v.derivative is not None:
            assert w.derivative.name == v.derivative.name
    # FMI 3.0 only: the independent variable and the event indicators
    assert sorted(v3) == ["time", "z_arm", "z_capture"]
    assert v3["time"].causality == "independent" and unit(v3["time"]) == "s"
    assert [e.variable.name for e in md3.eventIndicators] == ["z_capture", "z_arm"]
    assert md2.numberOfEventIndicators == len(md3.eventIndicators)
    units2 = {u.name: [(d.name, d.factor) for d in u.displayUnits] for u in md2.unitDefinitions}
    units3 = {u.name: [(d.name, d.factor) for d in u.displayUnits] for u in md3.unitDefinitions}
    assert units3 == {**units2, "s": []}
    assert md3.defaultExperiment.stopTime == md2.defaultExperiment.stopTime


def _structure(unknowns) -> dict[str, dict[str, str]]:
    return {
        u.variable.name: dict(zip([d.name for d in u.dependencies],
                                  u.dependenciesKind or ["dependent"] * len(u.dependencies),
                                  strict=True))  # fmt: skip
        for u in unknowns
    }


def test_same_model_structure_as_the_fmi2_fmu(descriptions):
    md2, md3 = descriptions
    for section in ("outputs", "derivatives", "initialUnknowns"):
        assert _structure(getattr(md3, section)) == _structure(getattr(md2, section)), section
    assert _structure(md3.eventIndicators) == {
        "z_capture": {"theta1": "dependent", "theta3": "dependent"},
        "z_arm": {"theta1": "dependent", "theta3": "dependent"},
    }


def test_capabilities(fmu3_path):
    """The flags as written (fmpy maps FMI 3.0's names onto FMI 2.0's)."""
    import xml.etree.ElementTree as ET

    with zipfile.ZipFile(fmu3_path) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    for tag in ("ModelExchange", "CoSimulation"):
        flags = root.find(tag).attrib
        assert flags["modelIdentifier"] == "BrachiationRobot"
        for name in ("providesDirectionalDerivatives", "providesAdjointDerivatives",
                     "canGetAndSetFMUState", "canSerializeFMUState"):  # fmt: skip
            assert flags[name] == "true", (tag, name)
    cs = root.find("CoSimulation").attrib
    assert cs["hasEventMode"] == cs["mightReturnEarlyFromDoStep"] == "true"
    assert cs["providesIntermediateUpdate"] == "false" and cs["maxOutputDerivativeOrder"] == "1"
    assert root.find("ModelExchange").attrib["needsCompletedIntegratorStep"] == "true"


def test_only_the_fmi3_functions_are_exported(fmu3_path, tmp_path):
    if shutil.which("nm") is None:
        pytest.skip("nm (binutils) not found")
    binary = tmp_path / "BrachiationRobot.so"
    with zipfile.ZipFile(fmu3_path) as zf:
        binary.write_bytes(zf.read(f"binaries/{fmpy.platform_tuple}/BrachiationRobot.so"))
        names = set(zf.namelist())
    assert {"sources/fmi3_glue.c", "sources/model.c", "sources/buildDescription.xml"} <= names
    assert "sources/fmi2_glue.c" not in names
    listing = subprocess.run(["nm", "-D", "--defined-only", str(binary)], capture_output=True,
                             text=True, check=True).stdout  # fmt: skip
    exported = {line.split()[-1] for line in listing.splitlines() if line.strip()}
    assert exported and all(n.startswith("fmi3") for n in exported), sorted(exported)
    header = (fmpy.__file__.rsplit("/", 1)[0]) + "/c-code/fmi3Functions.h"
    declared = {
        line.split()[-1].rstrip(";")
        for line in open(header).read().splitlines()
        if line.startswith("FMI3_Export")
    }
    assert exported == declared  # every function of the standard, nothing else


# ---- the same numbers as the FMI 2.0 FMU -------------------------------------------------------


def _run_cs(fmu, vr, get, steps: int, u=lambda t: 0.0, h: float = 0.01) -> np.ndarray:
    """States and outputs at every communication point of `steps` steps of h."""
    rows = [get([vr[n] for n in REALS])]
    for k in range(steps):
        set_real = fmu.setFloat64 if hasattr(fmu, "setFloat64") else fmu.setReal
        set_real([vr["u"]], [u(k * h)])
        fmu.doStep(k * h, h)
        rows.append(get([vr[n] for n in REALS]))
    return np.array(rows)


@pytest.mark.parametrize("case", ["free swing", "grasp"])
def test_co_simulation_matches_the_fmi2_fmu(open_fmu, open_fmu3, fmu_vr, case):
    start = {"theta1": -2.0, "fv1": 0.0, "fv2": 0.0, "fv3": 0.0}
    if case == "grasp":
        start = {**RISING, "grip": True}
    torque = (lambda t: 0.0) if case == "free swing" else (lambda t: 3.0 * math.sin(8.0 * t))
    fmu2, _ = open_fmu("cs", start)
    fmu3, _ = open_fmu3("cs", start)
    a = _run_cs(fmu2, fmu_vr, fmu2.getReal, 100, torque)
    b = _run_cs(fmu3, fmu_vr, fmu3.getFloat64, 100, torque)
    difference = np.max(np.abs(a - b))
    print(f"{case}: max |FMI 2.0 - FMI 3.0| over 1 s of CS = {difference:.3g}")
    assert difference <= SAME_PLANT
    counts = (fmu2.getInteger([fmu_vr["grasp_count"]]), fmu3.getInt32([fmu_vr["grasp_count"]]))
    assert counts == (([1], [1]) if case == "grasp" else ([0], [0]))


def _simulate(path, fmi_type: str, **kwargs):
    return fmpy.simulate_fmu(str(path), fmi_type=fmi_type, stop_time=0.6, output_interval=0.01,
                             output=REALS + ["grasp_count"], **kwargs)  # fmt: skip


@pytest.mark.parametrize("case", ["free swing", "grasp"])
@pytest.mark.parametrize("fmi_type", ["ModelExchange", "CoSimulation"])
def test_simulate_fmu_runs_it_as_it_runs_the_fmi2_fmu(fmu_path, fmu3_path, fmi_type, case):
    """fmpy.simulate_fmu, both interfaces; ME with the same CVode settings for both FMUs."""
    start = {"theta1": -2.0} if case == "free swing" else {**RISING, "grip": True}
    options = {"relative_tolerance": 1e-10} if fmi_type == "ModelExchange" else {}
    r2 = _simulate(fmu_path, fmi_type, start_values=start, **options)
    r3 = _simulate(fmu3_path, fmi_type, start_values=start, **options)
    assert len(r2) == len(r3)
    difference = max(np.max(np.abs(r2[n] - r3[n])) for n in REALS)
    print(f"{fmi_type}, {case}: max |FMI 2.0 - FMI 3.0| = {difference:.3g}")
    assert difference <= SAME_PLANT
    assert r3["grasp_count"][-1] == (1 if case == "grasp" else 0)


def test_co_simulation_in_event_mode_matches_the_grasp_inside_the_step(fmu_path, fmu3_path):
    """simulate_fmu with Event Mode and early return: the step stops at the grasp, the
    importer's fmi3UpdateDiscreteStates applies it; the same trajectory as the grasp inside the
    step (the continuation starts from the same state and step proposal)."""
    start = {**RISING, "grip": True}
    inside = _simulate(fmu3_path, "CoSimulation", start_values=start)
    event = _simulate(fmu3_path, "CoSimulation", start_values=start, use_event_mode=True,
                      early_return_allowed=True)  # fmt: skip
    regular = np.isin(event["time"], inside["time"])  # event mode also records the event
    assert len(event) > len(inside)
    difference = max(np.max(np.abs(event[n][regular][-50:] - inside[n][-50:])) for n in REALS)
    print(f"event mode against inside the step: {difference:.3g}")
    assert difference <= SAME_PLANT
    assert event["grasp_count"][-1] == 1


def test_the_step_stops_at_the_grasp_in_event_mode(open_fmu3, open_fmu, fmu_vr):
    fmu, log = open_fmu3("cs", {**RISING, "grip": True}, eventModeUsed=True,
                         earlyReturnAllowed=True)  # fmt: skip
    fmu.enterStepMode()  # Event Mode after initialization
    t, steps = 0.0, 0
    while True:
        event, terminate, early, last = fmu.doStep(t, 0.01)
        steps += 1
        if event:
            break
        t = last
        assert steps < 100, "no grasp"
    assert early and t < last < t + 0.01 and not terminate
    before = fmu.getFloat64([VR3["y_ee"], VR3["time"], VR3["z_capture"]])
    assert fmu.getInt32([fmu_vr["grasp_count"]]) == [0]  # not applied yet
    assert before[1] == last
    assert 0.0 <= before[2] <= 1e-9 and before[0] == pytest.approx(-1e-3, abs=1e-9)
    fmu.enterEventMode()
    need, terminate, _, changed, next_defined, _ = fmu.updateDiscreteStates()
    assert changed and not need and not terminate and not next_defined
    assert fmu.getInt32([fmu_vr["grasp_count"]]) == [1]
    fmu.enterStepMode()
    fmu.doStep(last, 0.01 * steps - last)  # to the regular point
    # the FMI 2.0 FMU, grasping inside its step, is at the same place
    fmu2, _ = open_fmu("cs", {**RISING, "grip": True})
    for k in range(steps):
        fmu2.doStep(0.01 * k, 0.01)
    a = np.array(fmu2.getReal([fmu_vr[n] for n in REALS]))
    b = np.array(fmu.getFloat64([fmu_vr[n] for n in REALS]))
    assert np.max(np.abs(a - b)) <= SAME_PLANT


def test_early_return_after_the_grasp(open_fmu3, fmu_vr):
    fmu, _ = open_fmu3("cs", {**RISING, "grip": True}, earlyReturnAllowed=True)
    t = 0.0
    for _ in range(100):
        event, _, early, last = fmu.doStep(t, 0.01)
        assert not event  # no Event Mode: nothing for the importer to do
        if early:
            break
        assert last == pytest.approx(t + 0.01, abs=1e-15)
        t = last
    assert early and t < last < t + 0.01
    assert fmu.getInt32([fmu_vr["grasp_count"]]) == [1]  # applied, at the event time
    assert fmu.getFloat64([fmu_vr["y_pivot"]])[0] == pytest.approx(-1e-3, abs=1e-9)


def test_event_indicators_as_variables_and_through_the_me_interface(open_fmu3, fmu_vr):
    fmu, _ = open_fmu3("me", RISING)
    fmu.enterContinuousTimeMode()
    z = (c_double * 2)()
    fmu.getEventIndicators(z, 2)
    y_ee = fmu.getFloat64([fmu_vr["y_ee"]])[0]
    assert list(z) == fmu.getFloat64([VR3["z_capture"], VR3["z_arm"]])
    assert list(z) == pytest.approx([y_ee + 1e-3, y_ee + 2e-3], abs=1e-15)
    assert fmu.getNumberOfEventIndicators() == 2 and fmu.getNumberOfContinuousStates() == 6
    fmu.setTime(0.25)
    assert fmu.getFloat64([VR3["time"]]) == [0.25]


# ---- partial derivatives ------------------------------------------------------------------------


def _random_state(rng: np.random.Generator) -> dict[str, float]:
    x = np.concatenate([rng.uniform(-math.pi, math.pi, 3), rng.uniform(-4.0, 4.0, 3)])
    return {**dict(zip(STATES, x, strict=True)), "u": float(rng.uniform(-20.0, 20.0))}


def _unknowns(md) -> list[str]:
    return [u.variable.name for u in (*md.outputs, *md.derivatives) if u.variable.type != "Int32"
            and u.variable.type != "Integer"]  # fmt: skip


def test_directional_derivatives_equal_the_fmi2_fmus(open_fmu, open_fmu3, fmu_vr, descriptions):
    unknowns = [fmu_vr[n] for n in _unknowns(descriptions[0])]
    knowns = [fmu_vr[n] for n in ("u", *STATES)]
    rng = np.random.default_rng(31)
    for _ in range(3):
        start = _random_state(rng)
        fmu2, _ = open_fmu("cs", start)
        fmu3, _ = open_fmu3("cs", start)
        for k in knowns:
            assert fmu3.getDirectionalDerivative(unknowns, [k], [1.0]) == \
                fmu2.getDirectionalDerivative(unknowns, [k], [1.0])  # fmt: skip


def _jacobian(fmu, unknowns, knowns) -> np.ndarray:
    return np.column_stack([fmu.getDirectionalDerivative(unknowns, [k], [1.0]) for k in knowns])


@pytest.mark.parametrize("mode", ["after initialization", "initialization"])
def test_adjoint_derivatives_are_the_transposed_jacobian(open_fmu3, fmu_vr, descriptions, mode):
    """seed^T J against J from directional derivatives, with the parameters as knowns in
    Initialization Mode (finite differences there: the same ones both ways)."""
    names = _unknowns(descriptions[1])
    unknowns = [fmu_vr[n] for n in names]
    known_names = ["u", *STATES] + (list(FMU_PARAMETERS[:9]) if mode == "initialization" else [])
    knowns = [fmu_vr[n] for n in known_names]
    rng = np.random.default_rng(32)
    start = _random_state(rng)
    if mode == "initialization":
        fmu, _ = open_fmu3("cs", initialize=False)
        fmu.enterInitializationMode(startTime=0.0)
        fmu.setFloat64([fmu_vr[n] for n in start], list(start.values()))
    else:
        fmu, _ = open_fmu3("me", start)
    jacobian = _jacobian(fmu, unknowns, knowns)
    for _ in range(3):
        seed = rng.normal(size=len(unknowns))
        adjoint = np.array(fmu.getAdjointDerivative(unknowns, knowns, list(seed), len(knowns)))
        expected = seed @ jacobian
        scale = np.maximum(np.abs(expected), 1.0)
        assert np.max(np.abs(adjoint - expected) / scale) <= 1e-12
    # a single unknown's row, and the sizes checked
    row = fmu.getAdjointDerivative([unknowns[-1]], knowns, [1.0], len(knowns))
    np.testing.assert_allclose(row, jacobian[-1], rtol=1e-12, atol=1e-12)


def test_model_structure_matches_the_jacobian(open_fmu3, fmu_vr, descriptions):
    """What ModelStructure declares (the same as FMI 2.0's, test above) shows in the FMI 3.0
    Jacobian, and nothing undeclared does."""
    md3 = descriptions[1]
    declared = _structure((*md3.outputs, *md3.derivatives))
    names = [n for n in _unknowns(md3)]
    knowns = ["u", *STATES]
    rng = np.random.default_rng(33)
    stack = []
    for _ in range(3):
        fmu, _ = open_fmu3("cs", _random_state(rng))
        stack.append(_jacobian(fmu, [fmu_vr[n] for n in names], [fmu_vr[k] for k in knowns]))
    stack = np.array(stack)
    for i, unknown in enumerate(names):
        for j, known in enumerate(knowns):
            if known in declared[unknown]:
                assert np.any(stack[:, i, j] != 0.0), (unknown, known)
            else:
                assert np.all(stack[:, i, j] == 0.0), (unknown, known)


def test_output_derivatives_equal_the_fmi2_fmus(open_fmu, open_fmu3, fmu_vr):
    outputs = [n for n in REALS]
    start = _random_state(np.random.default_rng(34))
    fmu2, _ = open_fmu("cs", start)
    fmu3, _ = open_fmu3("cs", start)
    vrs = [fmu_vr[n] for n in outputs]
    assert fmu3.getOutputDerivatives(vrs, [1] * len(vrs)) == \
        fmu2.getRealOutputDerivatives(vrs, [1] * len(vrs))  # fmt: skip


# ---- FMU state -----------------------------------------------------------------------------------


def test_fmu_state_round_trip_continues_bit_for_bit(open_fmu3, fmu_vr):
    fmu, _ = open_fmu3("cs", {**RISING, "grip": True})
    for k in range(5):
        fmu.doStep(0.01 * k, 0.01)
    state = fmu.getFMUState()
    blob = fmu.serializeFMUState(state)
    vrs = [fmu_vr[n] for n in REALS]
    first = []
    for k in range(5, 30):  # through the grasp
        fmu.doStep(0.01 * k, 0.01)
        first.append(fmu.getFloat64(vrs))
    assert fmu.getInt32([fmu_vr["grasp_count"]]) == [1]
    for restored in (state, fmu.deserializeFMUState(blob)):
        fmu.setFMUState(restored)
        again = []
        for k in range(5, 30):
            fmu.doStep(0.01 * k, 0.01)
            again.append(fmu.getFloat64(vrs))
        assert again == first
        fmu.freeFMUState(restored)
    other, _ = open_fmu3("cs")
    moved = other.deserializeFMUState(blob)
    other.setFMUState(moved)
    other.freeFMUState(moved)
    other.doStep(0.05, 0.01)
    assert other.getFloat64(vrs) == first[0]


def test_the_serialized_form_is_the_fmi2_fmus(open_fmu, open_fmu3):
    """The same ModelData behind both glues: a state moves between the two FMUs."""
    fmu2, _ = open_fmu("cs", RISING)
    fmu3, _ = open_fmu3("cs", RISING)
    s2, s3 = fmu2.getFMUstate(), fmu3.getFMUState()
    assert bytes(fmu2.serializeFMUstate(s2)) == fmu3.serializeFMUState(s3)
    fmu2.freeFMUstate(s2)
    fmu3.freeFMUState(s3)


def test_variable_names_of_the_table(fmu_vr, descriptions):
    assert VR3 == {v.name: v.valueReference for v in descriptions[1].modelVariables}
    assert VR3 == {**fmu_vr, "time": 60, "z_capture": 61, "z_arm": 62}
