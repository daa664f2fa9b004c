"""The Modelica package ``modelica/Brachiation`` against the single source of the equations.

pymoca parses the package and its CasADi backend turns the continuous part of
``Brachiation.Robot`` (the equations between events: the when-clause of the grasp and the
initial equation left out, the discrete variables as the constants they are between events)
into a DAE residual F(x, der(x), algebraics, u, p) = 0, the form a Modelica tool starts from.
The tests solve that residual for der(x) and the algebraic variables (outputs and the impact's
rates included) at random states, inputs, parameters and support frames with Newton's method,
as a tool would have to, and compare with :mod:`brachiation_cosim.model` and, when the FMU is
available, with the FMU's model-exchange derivatives through fmpy. A Modelica tool simulates
the whole hybrid model in ``tests/test_modelica_tool.py``.

pymoca 0.12's CasADi backend needs casadi < 3.8 (it divides with ``MX.__div__``, which casadi
3.8 dropped; 3.6.7 and 3.7.2 work); the dev extra pins that.
"""

from __future__ import annotations

import copy
import ctypes
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from brachiation_cosim import model
from brachiation_cosim.codegen import check_generated
from brachiation_cosim.equations import derive, grasp_expressions, wrapped_angle
from brachiation_cosim.modelica_codegen import (
    INTERFACE,
    MODELICA_PACKAGE_DIR,
    generate_robot_model,
    generated_modelica_files,
)
from brachiation_cosim.modelica_codegen import RATES_AFTER as RATES_AFTER_SYMBOLS
from conftest import random_parameters

pymoca_parser = pytest.importorskip("pymoca.parser", reason="pymoca is in the dev extra")
from pymoca import ast as pymoca_ast  # noqa: E402

#: Random samples per comparison; every sample is a fresh state, input and parameter set.
N_SAMPLES = 40
#: Agreement of two double-precision evaluations of the same equations written differently
#: (Newton on the DAE residual vs a direct 3x3 solve): relative to the size of the values.
RTOL = 1e-10
ATOL = 1e-10

PARAMETER_ORDER = ("m1", "m2", "m3", "l", "g", "fv1", "fv2", "fv3", "tau_max", "capture_tolerance")
STATE_ORDER = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3")
OUTPUT_ORDER = ("x_ee", "y_ee", "energy", "u_applied")
RATES_AFTER = tuple(w.name for w in RATES_AFTER_SYMBOLS)
#: The discrete Reals the continuous equations read: constants between events, parameters of
#: the continuous DAE here (the pivot's world position, the holding and the free arm's masses).
DISCRETE_CONSTANTS = ("x_pivot", "y_pivot", "m_hold", "m_free")
#: The discrete variables no continuous equation reads (pymoca would fail on a missing one).
DISCRETE_ONLY = ("armed", "grip", "grasp_count", "support_arm", "impact_loss_J")


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def parsed_tree():
    """The whole package, parsed by pymoca from the files on disk (as a tool loads it)."""
    tree = None
    for path in sorted(MODELICA_PACKAGE_DIR.glob("*.mo")):
        parsed = pymoca_parser.parse(path.read_text(encoding="utf-8"))
        assert parsed is not None, f"pymoca could not parse {path}"
        if tree is None:
            tree = parsed
        else:
            tree.extend(parsed)
    return tree


def _robot_class(tree):
    return tree.classes["Brachiation"].classes["Robot"]


def _is_assert(equation) -> bool:
    return isinstance(equation, pymoca_ast.Function) and equation.name == "assert"


@pytest.fixture(scope="module")
def casadi_model(parsed_tree):
    """``Brachiation.Robot`` as a pymoca CasADi model (balanced-system check on)."""
    ca = pytest.importorskip("casadi", reason="casadi (dev extra) runs pymoca's CasADi backend")
    if not hasattr(ca.MX, "__div__"):
        pytest.fail(
            f"casadi {ca.__version__} lacks MX.__div__, which pymoca's CasADi backend uses: "
            "install casadi<3.8 (see the dev extra)"
        )
    from pymoca.backends.casadi.api import generate_model

    return generate_model(
        _continuous_tree(parsed_tree), "Brachiation.Robot", {"check_balanced": True}
    )


def _continuous_tree(tree):
    """A copy with the continuous part of ``Brachiation.Robot`` only.

    pymoca's CasADi backend translates neither ``pre`` nor ``assert``: the when-clause (the
    grasp), the initial equation (the arming) and the parameter asserts contribute no
    continuous equation and are left out (the asserts are checked on the syntax tree, the
    events by a Modelica tool); the discrete Reals the equations read become parameters,
    and their ``pre(v)`` is ``v``, as at any time but within an event iteration.
    """
    tree = copy.deepcopy(tree)
    robot = _robot_class(tree)
    robot.equations = [
        eq
        for eq in robot.equations
        if not _is_assert(eq) and not isinstance(eq, pymoca_ast.WhenEquation)
    ]
    robot.initial_equations = []
    for name in DISCRETE_ONLY:
        del robot.symbols[name]
    for name in DISCRETE_CONSTANTS:
        robot.symbols[name].prefixes = ["parameter"]
    # between events pre(v) = v: the continuous equations read the discrete state through it
    robot.equations = [_without_pre(eq) for eq in robot.equations]
    return tree


def _without_pre(node):
    """``node`` with every ``pre(v)`` replaced by ``v`` (in place; returns the node)."""
    operator = getattr(node, "operator", None)  # a function's name is a ComponentRef
    if isinstance(node, pymoca_ast.Expression) and getattr(operator, "name", operator) == "pre":
        (operand,) = node.operands
        return _without_pre(operand)
    if isinstance(node, pymoca_ast.Expression):
        node.operands = [_without_pre(o) for o in node.operands]
    elif isinstance(node, pymoca_ast.Equation):
        node.left, node.right = _without_pre(node.left), _without_pre(node.right)
    return node


class DaeSolver:
    """Solve the model's DAE residual for der(x) and the algebraic variables.

    Newton's method from a generic guess, as a tool without symbolic manipulation would do
    it (1 to 1.5 spread over the unknowns: all ones make the bilinear rows singular). The
    unknowns enter as explicit definitions (D, the bias, the outputs, the impact's matrices)
    and the bilinear rows D*der(omega) = ... and Dg*omega_after = ...: the first steps make
    the definitions exact, the next ones the bilinear unknowns, the last confirms (measured:
    5 or 6 iterations). The stop test is a step at rounding level (1e-14 relative).
    """

    def __init__(self, m):
        import casadi as ca

        self.state_names = [v.symbol.name() for v in m.states]
        self.der_names = [v.symbol.name() for v in m.der_states]
        self.alg_names = [v.symbol.name() for v in m.alg_states]
        self.input_names = [v.symbol.name() for v in m.inputs]
        self.parameter_names = [v.symbol.name() for v in m.parameters]
        self.constants = np.array([float(v.value) for v in m.constants])
        n_der, n_alg = len(self.der_names), len(self.alg_names)
        z = ca.MX.sym("z", n_der + n_alg)
        x = ca.MX.sym("x", len(self.state_names))
        u = ca.MX.sym("u", len(self.input_names))
        p = ca.MX.sym("p", len(self.parameter_names))
        residual = m.dae_residual_function(0.0, x, z[:n_der], z[n_der:], u, self.constants, p)
        self.n_der = n_der
        self.function = ca.Function("F", [z, x, u, p], [residual, ca.jacobian(residual, z)])

    def solve(self, x: dict[str, float], u: dict[str, float], p: dict[str, float]):
        xv = [x[n] for n in self.state_names]
        uv = [u[n] for n in self.input_names]
        pv = [p[n] for n in self.parameter_names]
        z = np.linspace(1.0, 1.5, self.function.size1_in(0))
        for _ in range(50):
            residual, jac = (np.array(a) for a in self.function(z, xv, uv, pv))
            step = np.linalg.solve(jac, -residual.ravel())
            z = z + step
            if np.max(np.abs(step)) <= 1e-14 * (1.0 + np.max(np.abs(z))):
                break
        else:
            raise AssertionError(f"Newton did not converge at x={x}, u={u}, p={p}")
        residual = np.array(self.function(z, xv, uv, pv)[0]).ravel()
        assert np.max(np.abs(residual)) < 1e-9, f"residual {residual} after Newton"
        der = dict(zip(self.der_names, z[: self.n_der], strict=True))
        alg = dict(zip(self.alg_names, z[self.n_der :], strict=True))
        return der, alg


@pytest.fixture(scope="module")
def dae_solver(casadi_model):
    return DaeSolver(casadi_model)


def _random_cases(seed: int, n: int):
    """Random states, inputs (a third beyond the torque limit) and parameters."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        params = random_parameters(rng, with_tau_max=True)
        theta = rng.uniform(-math.pi, math.pi, 3)
        omega = rng.uniform(-6.0, 6.0, 3)
        u = rng.uniform(-1.5, 1.5) * params.tau_max
        yield np.concatenate([theta, omega]), u, params


def _dae_parameters(params, support_arm: int = 1, pivot=(0.0, 0.0)) -> dict[str, float]:
    """The DAE's parameters: the physical ones, and the discrete state between events (the
    masses by role for the physical arm that holds the line, the pivot's world position)."""
    holding, free = (params.m1, params.m3) if support_arm == 1 else (params.m3, params.m1)
    return {
        **params.as_dict(),
        "capture_tolerance": 1e-3,
        "m_hold": holding,
        "m_free": free,
        "x_pivot": pivot[0],
        "y_pivot": pivot[1],
    }


def _expected(x, u, params, support_arm: int = 1, pivot=(0.0, 0.0)):
    """Derivatives and outputs from the Python model (generated from the same source), whose
    arm 1 is the holding arm; outputs in the world frame."""
    if support_arm == 3:
        params = params.with_values(m1=params.m3, m3=params.m1)
    u_applied = float(np.clip(u, -params.tau_max, params.tau_max))
    xdot = model.state_derivative(x, u_applied, params)
    gripper = model.gripper_position(x[:3], params)
    total_mass = params.m1 + params.m2 + params.m3
    outputs = {
        "x_ee": pivot[0] + gripper[0],
        "y_ee": pivot[1] + gripper[1],
        "energy": float(model.mechanical_energy(x, params)) + total_mass * params.g * pivot[1],
        "u_applied": u_applied,
    }
    return xdot, outputs


# --------------------------------------------------------------------------- tests
def test_generated_modelica_files_are_up_to_date():
    modelica_files = set(generated_modelica_files())
    assert {p.name for p in modelica_files} == {
        "package.mo",
        "package.order",
        "Robot.mo",
        "Examples.mo",
    }
    stale = modelica_files & set(check_generated())
    assert not stale, (
        f"stale Modelica files {sorted(str(p) for p in stale)}: "
        "run python -m brachiation_cosim.codegen"
    )


def test_generated_model_follows_the_equations():
    """A change of the source equations changes the generated model (so drift is caught)."""
    e = derive()
    s = e.symbols
    th1, th2 = s.theta[0], s.theta[1]
    text = generate_robot_model(e)

    def bias3_line(model_text: str) -> str:
        (line,) = [ln for ln in model_text.splitlines() if ln.startswith("  bias3 = ")]
        return line

    assert "cos(theta1 + theta3)" in bias3_line(text)
    assert "cos(theta1 + theta2)" not in bias3_line(text)
    # The paper's printed g3 (the typo) would give a different, detectable model text.
    typo = e.gravity.copy()
    typo[2] = s.m3 * s.g * s.l * sp.cos(th1 + th2) / 2
    changed = generate_robot_model(dataclasses.replace(e, gravity=typo))
    assert "cos(theta1 + theta2)" in bias3_line(changed)
    assert [ln for ln in changed.splitlines() if ln not in text.splitlines()] == [
        bias3_line(changed)
    ]


def test_generated_impact_follows_the_extended_mass_matrix():
    """The impact's equations are printed from the derivation's extended mass matrix: a
    change of it (a heavier pivot block) changes them, and nothing else."""
    e = derive()
    text = generate_robot_model(e)
    heavier = e.extended_mass_matrix.copy()
    heavier[0, 0] = heavier[0, 0] * 2
    changed = generate_robot_model(dataclasses.replace(e, extended_mass_matrix=heavier))
    new_lines = [ln for ln in changed.splitlines() if ln not in text.splitlines()]
    assert new_lines and all(ln.startswith(("  Dg", "  Pg")) for ln in new_lines), new_lines


def test_package_parses_and_declares_the_interface(parsed_tree):
    robot = _robot_class(parsed_tree)
    assert set(parsed_tree.classes["Brachiation"].classes) == {"Robot", "Examples"}
    public = {name: sym for name, sym in robot.symbols.items() if sym.visibility.name == "PUBLIC"}
    assert list(public) == [v.name for v in INTERFACE]
    for v in INTERFACE:
        sym = public[v.name]
        prefix = {"parameter": "parameter", "input": "input", "output": "output"}[v.causality]
        # pymoca keeps the type prefix as written, without the space ("discreteoutput")
        assert "".join(sym.prefixes) == ("discrete" if v.discrete else "") + prefix, v.name
        assert sym.type.name == v.type, v.name
        assert sym.comment == v.description, v.name
    assert {v.type for v in INTERFACE} == {"Real", "Integer", "Boolean"}
    assert [v.name for v in INTERFACE if v.discrete] == [
        "x_pivot",
        "y_pivot",
        "impact_loss_J",
        "grasp_count",
        "support_arm",
    ]


def test_flattened_interface_units_and_start_values(casadi_model):
    m = casadi_model
    variables = {v.symbol.name(): v for v in [*m.states, *m.alg_states, *m.inputs, *m.parameters]}
    assert [v.symbol.name() for v in m.states] == list(STATE_ORDER)
    assert [v.symbol.name() for v in m.inputs] == ["u"]
    assert [v.symbol.name() for v in m.parameters] == [*PARAMETER_ORDER, *DISCRETE_CONSTANTS]
    assert set(OUTPUT_ORDER) <= {v.symbol.name() for v in m.alg_states}
    for v in INTERFACE:
        if v.type != "Real" or v.discrete:  # not in the continuous DAE
            continue
        flat = variables[v.name]
        assert flat.unit == v.unit, v.name
        if v.causality == "parameter":
            assert float(flat.value) == float(v.start), v.name
    assert float(variables["capture_tolerance"].value) == 1e-3
    starts = {name: float(variables[name].start) for name in STATE_ORDER}
    assert starts == dict(zip(STATE_ORDER, model.PAPER_START_STATE, strict=True))
    assert all(bool(variables[name].fixed) for name in STATE_ORDER)


def test_parameter_checks_are_asserted(parsed_tree):
    """The model refuses the parameter values the FMU refuses (masses, l, g and the capture
    band > 0, the band shorter than l; friction and torque limit >= 0)."""
    asserted = {}
    for eq in _robot_class(parsed_tree).equations:
        if _is_assert(eq):
            condition = eq.arguments[0]
            name = condition.operands[0].name
            bound = condition.operands[1]
            asserted.setdefault(name, set()).add(
                (condition.operator, bound.value if hasattr(bound, "value") else bound.name)
            )
    assert asserted == {
        **{n: {(">", 0)} for n in ("m1", "m2", "m3", "l", "g")},
        **{n: {(">=", 0)} for n in ("fv1", "fv2", "fv3", "tau_max")},
        "capture_tolerance": {(">", 0), ("<", "l")},
    }


@pytest.mark.parametrize(
    ("support_arm", "pivot"),
    [(1, (0.0, 0.0)), (3, (0.73, -1e-3)), (1, (-1.4, 0.0))],
    ids=["start", "after-one-grasp", "after-two-grasps"],
)
def test_modelica_equations_match_python_model(dae_solver, support_arm, pivot):
    for x, u, params in _random_cases(seed=2 + support_arm, n=N_SAMPLES):
        p = _dae_parameters(params, support_arm, pivot)
        der, alg = dae_solver.solve(dict(zip(STATE_ORDER, x, strict=True)), {"u": u}, p)
        xdot, outputs = _expected(x, u, params, support_arm, pivot)
        got = np.array([der[f"der({n})"] for n in STATE_ORDER])
        np.testing.assert_allclose(got, xdot, rtol=RTOL, atol=ATOL * np.max(np.abs(xdot)))
        for name in OUTPUT_ORDER:
            assert math.isclose(alg[name], outputs[name], rel_tol=RTOL, abs_tol=ATOL), name


@pytest.mark.parametrize("support_arm", [1, 3])
def test_modelica_impact_matches_grasp_transition(dae_solver, support_arm):
    """The impact's rates and energy in the DAE are those of the Python impact model (the
    FMU's KKT system), at random states: relabelled, the rates after the grasp."""
    relabel = np.array(grasp_expressions().relabel_matrix, dtype=float)
    for x, u, params in _random_cases(seed=7 + support_arm, n=N_SAMPLES):
        p = _dae_parameters(params, support_arm, (0.3, -1e-3))
        _, alg = dae_solver.solve(dict(zip(STATE_ORDER, x, strict=True)), {"u": u}, p)
        labelled = params if support_arm == 1 else params.with_values(m1=params.m3, m3=params.m1)
        expected, _, loss = model.grasp_transition(x, labelled)
        after = relabel @ np.array([alg[name] for name in RATES_AFTER])
        scale = max(1.0, float(np.max(np.abs(expected[3:]))))
        np.testing.assert_allclose(after, expected[3:], rtol=0, atol=RTOL * scale)
        lost = alg["kinetic_energy"] - alg["kinetic_energy_after"]
        assert lost == pytest.approx(loss, rel=1e-9, abs=1e-10 * alg["kinetic_energy"])
        assert lost >= -1e-12 * alg["kinetic_energy"]


def test_relabelling_is_the_python_models():
    """The relabelling the model's reinit prints (angles wrapped, rates mapped) is that of
    :func:`brachiation_cosim.model.grasp_transition`, at random states and near the cuts."""
    e, grasp = derive(), grasp_expressions()
    s = e.symbols
    theta = sp.Matrix(s.theta)
    angles = grasp.relabel_matrix * theta + grasp.relabel_offset
    wrapped = [wrapped_angle(a, c) for a, c in zip(angles, grasp.wrap_centres, strict=True)]
    relabel = sp.lambdify(list(s.theta), wrapped, modules="math")
    rng = np.random.default_rng(11)
    params = model.RobotParameters()
    thetas = [rng.uniform(-2 * math.pi, 2 * math.pi, 3) for _ in range(200)]
    # just beside the cut of the holding arm's new angle (theta1 + theta3 + pi = pi/2 + 2 pi k)
    thetas += [np.array([-1.2, 0.4, 1.2 - math.pi / 2 + d]) for d in (-1e-9, 1e-9)]
    for th in thetas:
        x = np.concatenate([th, rng.uniform(-3.0, 3.0, 3)])
        expected, _, _ = model.grasp_transition(x, params)
        np.testing.assert_allclose(relabel(*th), expected[:3], rtol=0, atol=1e-13)


def test_modelica_equations_at_rest_in_the_start_pose(dae_solver):
    """At the paper's start pose with u = 0: the DAE's energy is zero (all on the line)."""
    x = dict(zip(STATE_ORDER, model.PAPER_START_STATE, strict=True))
    params = model.RobotParameters()
    der, alg = dae_solver.solve(x, {"u": 0.0}, _dae_parameters(params))
    assert abs(alg["energy"]) < 1e-12
    assert alg["y_ee"] == pytest.approx(0.0, abs=1e-12)
    assert alg["x_ee"] == pytest.approx(-2 * params.l, rel=1e-12)
    xdot, _ = _expected(model.PAPER_START_STATE, 0.0, params)
    np.testing.assert_allclose([der[f"der({n})"] for n in STATE_ORDER], xdot, rtol=RTOL)


# --------------------------------------------------------------------------- vs the FMU
@pytest.fixture(scope="module")
def fmu_file(request) -> Path:
    fmu_module = pytest.importorskip(
        "brachiation_cosim.fmu", reason="the FMU builder (brachiation_cosim.fmu) is not there yet"
    )
    try:  # the session fixture of tests/conftest.py builds it once for all tests
        return Path(request.getfixturevalue("fmu_path"))
    except pytest.FixtureLookupError:
        return Path(fmu_module.default_fmu_path())


def test_interface_matches_fmu_model_description(fmu_file):
    from fmpy import read_model_description

    md = read_model_description(str(fmu_file))
    fmu_vars = {v.name: v for v in md.modelVariables}
    for v in INTERFACE:
        assert v.name in fmu_vars, f"{v.name} is not a variable of the FMU"
        fv = fmu_vars[v.name]
        assert fv.causality == v.causality, v.name
        assert fv.unit == v.unit or (fv.declaredType and fv.declaredType.unit == v.unit), v.name
        assert fv.description == v.description, v.name
        assert fv.type == v.type, v.name
        assert (fv.variability == "discrete") == (v.discrete or v.type == "Boolean"), v.name
        if fv.start is None:  # computed; a discrete output's Modelica start is its initial value
            assert v.start is None or v.discrete, v.name
        elif v.type == "Boolean":
            assert fv.start == v.start, v.name
        else:
            expected = -math.pi if v.start == "-pi" else float(v.start)
            assert float(fv.start) == pytest.approx(expected, rel=1e-15), v.name
    missing = {v.name for v in md.modelVariables} - {v.name for v in INTERFACE}
    assert missing == {"tolerance", *(f"der({n})" for n in STATE_ORDER)}


def test_modelica_equations_match_fmu_derivatives(fmu_file, dae_solver, tmp_path):
    from fmpy import extract, read_model_description

    from conftest import new_instance

    md = read_model_description(str(fmu_file))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu, _log = new_instance(
        extract(str(fmu_file), str(tmp_path / "unzipped")), "me", "modelica_check"
    )
    try:
        nx = len(md.derivatives)
        assert nx == 6
        der_names = [d.variable.name for d in md.derivatives]
        state_names = [d.variable.derivative.name for d in md.derivatives]
        for x, u, params in _random_cases(seed=3, n=N_SAMPLES // 2):
            state = dict(zip(STATE_ORDER, x, strict=True))
            fmu.reset()
            fmu.setupExperiment(startTime=0.0)
            settings = {**params.as_dict(), **state, "u": u}
            fmu.setReal([vr[n] for n in settings], list(settings.values()))
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            fmu.enterContinuousTimeMode()
            derivatives = (ctypes.c_double * nx)()
            fmu.getDerivatives(derivatives, nx)
            fmu_der = dict(zip(state_names, list(derivatives), strict=True))
            outputs = dict(
                zip(OUTPUT_ORDER, fmu.getReal([vr[n] for n in OUTPUT_ORDER]), strict=True)
            )
            der, alg = dae_solver.solve(state, {"u": u}, _dae_parameters(params))
            for name in STATE_ORDER:
                scale = max(1.0, abs(fmu_der[name]))
                assert math.isclose(
                    der[f"der({name})"], fmu_der[name], rel_tol=RTOL, abs_tol=ATOL * scale
                ), (name, der_names)
            for name in OUTPUT_ORDER:
                assert math.isclose(alg[name], outputs[name], rel_tol=RTOL, abs_tol=ATOL), name
    finally:
        fmu.terminate()
        fmu.freeInstance()


def test_modelica_printer_writes_modelica_syntax():
    """Powers with primaries only (no x^-2, x^y^z), real division, and no unknown names."""
    from brachiation_cosim.modelica_codegen import modelica_code

    e = derive()
    s = e.symbols
    length, m1, m2, th1 = s.l, s.m1, s.m2, s.theta[0]
    assert modelica_code(length**-2, e) == "1/l^2"
    assert modelica_code((m1 + m2) ** 2, e) == "(m1 + m2)^2"
    assert modelica_code(length ** sp.Rational(3, 2), e) == "l^(3/2)"
    assert modelica_code(length ** (m1**2), e) == "l^(m1^2)"
    assert modelica_code(sp.sqrt(length) * sp.pi, e) == "pi*sqrt(l)"
    assert modelica_code(m1 / (3 * m2), e) == "m1/(3*m2)"
    for unsupported in (sp.Abs(th1), sp.I * th1, sp.Symbol("zz") * th1, sp.sign(th1)):
        with pytest.raises(ValueError):
            modelica_code(unsupported, e)
