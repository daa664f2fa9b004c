"""A Modelica tool simulates the package, and its result is the FMU's.

The tool is the pure-Python ``modelica`` of PyPI (pinned in ``modelica/tool-requirements.txt``).
It needs Python >= 3.12, so it runs in an interpreter of its own, in a subprocess
(:mod:`brachiation_cosim.modelica_tool`, ``modelica/simulate.py``). CI names that interpreter
in ``BRACHIATION_MODELICA_PYTHON`` (``.ci/run`` installs it) and the tests fail without it
there; elsewhere they look for the default environment or a Python >= 3.12 with the tool, and
skip, saying how to install it, when there is none.

The tool simulates the models of ``Brachiation.Examples`` as a user would load them (the
directory package, the model's experiment annotation for stop time and interval), with its
initialization of the arming done as ``modelica/simulate.py`` says. The FMU runs the same
scenario in co-simulation, stepped at the example's interval, its inputs set from the same
:class:`~brachiation_cosim.modelica_codegen.Example`.

Numerics (both tightened from the examples' Tolerance=1e-10 to leave the bounds a wide margin):
the tool integrates with SciPy's DOP853 at rtol = atol = 1e-12, its events located by SciPy's
root finder on the dense output; the FMU with its Dormand-Prince 5(4) at ``tolerance`` =
1e-12, steps of at most 10 ms, its events located on the dense output to 1e-14 s. Measured
(largest difference on the 10 ms grid): free swing 1.8e-10 rad, 2.5e-9 rad/s, 4.7e-11 m,
2.3e-10 J; grasp (the capture height passed with grip false, then two grasps) 1.4e-11 rad,
2.3e-10 rad/s, 2.6e-12 m, 1.2e-10 J, the impact loss 3.5e-11 J, the pivot 2.9e-14 m.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from brachiation_cosim import modelica_tool
from brachiation_cosim.errors import ModelicaToolError
from brachiation_cosim.modelica_codegen import EXAMPLES, Example
from conftest import new_instance

#: The two integrators' tolerances (relative = absolute).
TOOL_TOLERANCE = 1e-12
FMU_TOLERANCE = 1e-12
STATES = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3")
#: Largest difference allowed between the tool and the FMU, by variable.
BOUNDS = {
    **dict.fromkeys(("theta1", "theta2", "theta3"), 1e-8),  # rad
    **dict.fromkeys(("omega1", "omega2", "omega3"), 1e-7),  # rad/s
    **dict.fromkeys(("x_ee", "y_ee", "x_pivot", "y_pivot"), 1e-8),  # m
    **dict.fromkeys(("energy", "impact_loss_J"), 1e-7),  # J
    "u_applied": 1e-12,  # N.m
    **dict.fromkeys(("grasp_count", "support_arm"), 0),
}
INTEGERS = ("grasp_count", "support_arm")
EXAMPLE = {example.name: example for example in EXAMPLES}


@pytest.fixture(scope="module")
def modelica_python():
    """The interpreter with the tool (see the module's docstring for when it skips)."""
    try:
        python = modelica_tool.find_modelica_python()
    except ModelicaToolError as error:
        pytest.fail(str(error))
    if python is None:
        if os.environ.get("CI"):
            pytest.fail(
                f"CI must provide the Modelica tool: {modelica_tool.ENVIRONMENT_VARIABLE} is "
                "not set and none was found (.ci/run installs it)"
            )
        pytest.skip(
            "no Python >= 3.12 with modelica=="
            f"{modelica_tool.pinned_version()} here: run python -m "
            f"brachiation_cosim.modelica_tool install, or set "
            f"{modelica_tool.ENVIRONMENT_VARIABLE}"
        )
    return python


@pytest.fixture(scope="module")
def tool_results(modelica_python):
    """The tool's result of each example, by name (run once for the module)."""
    results = {}

    def result(name: str) -> dict:
        if name not in results:
            results[name] = modelica_tool.simulate(
                f"Brachiation.Examples.{name}",
                python=modelica_python,
                tolerance=TOOL_TOLERANCE,
                method="DOP853",
            )
        return results[name]

    return result


def _run_fmu(unzipped, vr: dict[str, int], example: Example) -> dict[str, np.ndarray]:
    """The example in the FMU (co-simulation), every output on the example's grid."""
    fmu, _log = new_instance(unzipped, "cs", f"modelica_{example.name}")
    reals = [name for name in BOUNDS if name not in INTEGERS]
    rows = []

    def sample() -> None:
        values = fmu.getReal([vr[n] for n in reals])
        rows.append([*values, *fmu.getInteger([vr[n] for n in INTEGERS])])

    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        for name, value in example.start_values.items():
            fmu.setReal([vr[name]], [value])
        fmu.setReal([vr["tolerance"]], [FMU_TOLERANCE])
        fmu.setReal([vr["u"]], [example.torque_at(0.0)])
        fmu.setBoolean([vr["grip"]], [example.grip_at(0.0)])
        fmu.exitInitializationMode()
        sample()
        steps = round(example.stop_time / example.interval)
        for k in range(steps):
            t = k * example.interval
            fmu.setReal([vr["u"]], [example.torque_at(t)])
            fmu.setBoolean([vr["grip"]], [example.grip_at(t)])
            fmu.doStep(t, example.interval)
            sample()
        fmu.terminate()
    finally:
        fmu.freeInstance()
    table = np.array(rows)
    return {name: table[:, k] for k, name in enumerate([*reals, *INTEGERS])}


def _tool_outputs(result: dict) -> dict[str, np.ndarray]:
    return {name: np.array(result["variables"][f"robot.{name}"]) for name in BOUNDS}


@pytest.mark.parametrize("name", list(EXAMPLE))
def test_tool_simulates_the_example_as_the_fmu_does(name, tool_results, fmu_unzipped, fmu_vr):
    example = EXAMPLE[name]
    result = tool_results(name)
    assert result["tool"]["version"] == modelica_tool.pinned_version()
    assert result["settings"]["method"] == "DOP853"
    assert result["settings"]["rtol"] == result["settings"]["atol"] == TOOL_TOLERANCE
    # stop time and interval come from the example's experiment annotation
    assert result["settings"]["stop"] == example.stop_time
    assert result["settings"]["interval"] == example.interval
    grid = np.array(result["time"])
    steps = round(example.stop_time / example.interval)
    np.testing.assert_allclose(grid, np.arange(steps + 1) * example.interval, atol=1e-12)

    tool = _tool_outputs(result)
    fmu = _run_fmu(fmu_unzipped, fmu_vr, example)
    worst = {n: float(np.max(np.abs(tool[n] - fmu[n]))) for n in BOUNDS}
    failing = {n: d for n, d in worst.items() if not d <= BOUNDS[n]}
    assert not failing, f"tool vs FMU beyond the bounds: {failing} (all: {worst})"


def test_free_swing_saturates_and_never_grasps(tool_results):
    example = EXAMPLE["FreeSwing"]
    result = tool_results("FreeSwing")
    out = _tool_outputs(result)
    grid = np.array(result["time"])
    assert result["initial"] == {"robot.armed": False}  # starts on the line: not armed
    np.testing.assert_array_equal(out["u_applied"][grid < 0.1], 30.0)  # 40 N.m saturated
    assert out["grasp_count"].max() == 0 and set(out["support_arm"]) == {1.0}
    assert example.grip_from is None and out["x_pivot"].max() == out["y_pivot"].max() == 0.0
    # the swing is real: the arm moves far from the start pose and the gripper off the line
    assert np.ptp(out["theta1"]) > 1.0 and out["y_ee"].min() < -0.5


def test_grasp_example_disarms_then_grasps_twice(tool_results):
    """The events the example is made for, as the tool saw them: armed at the start, the
    capture height passed with grip false (no grasp), re-armed, then two grasps."""
    example = EXAMPLE["Grasp"]
    result = tool_results("Grasp")
    out = _tool_outputs(result)
    grid = np.array(result["time"])
    assert result["initial"] == {"robot.armed": True}  # starts 5 cm below the line
    captures = [e["time"] for e in result["events"] if "capture_tolerance >= 0" in e["cause"]]
    assert len(captures) == 3 and captures[0] < example.grip_from < captures[1]
    assert np.all(out["grasp_count"][grid < captures[1]] == 0)
    changes = np.flatnonzero(np.diff(out["grasp_count"])) + 1
    assert [out["support_arm"][k] for k in (0, *changes)] == [1, 3, 1]
    assert out["grasp_count"][-1] == 2
    # each grasp: between the two grid times around the located event, the pivot is where
    # the gripper was (at the capture height), and the loss is a real impact
    for k, capture in zip(changes, captures[1:], strict=True):
        assert grid[k - 1] < capture <= grid[k]
        assert out["y_pivot"][k] == pytest.approx(-1e-3, abs=1e-9)
    assert out["impact_loss_J"][-1] > out["impact_loss_J"][changes[1] - 1] > 1.0


def test_named_interpreter_without_the_tool_is_an_error(monkeypatch):
    """An interpreter named in BRACHIATION_MODELICA_PYTHON must have the tool: this one
    (the test suite's) has not, and says so instead of being skipped."""
    monkeypatch.setenv(modelica_tool.ENVIRONMENT_VARIABLE, sys.executable)
    if modelica_tool.tool_version(sys.executable) is not None:
        pytest.skip("this interpreter has the Modelica tool")
    with pytest.raises(ModelicaToolError, match="does not run modelica=="):
        modelica_tool.find_modelica_python()


def test_pinned_version_is_the_requirement():
    pins = modelica_tool.TOOL_REQUIREMENTS.read_text(encoding="utf-8")
    assert f"modelica[sim]=={modelica_tool.pinned_version()}" in pins.splitlines()
    assert modelica_tool.default_environment().name == f"modelica-{modelica_tool.pinned_version()}"
