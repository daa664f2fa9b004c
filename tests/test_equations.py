"""The single source of the equations (:mod:`brachiation_cosim.equations`) and its copies.

- the Lagrangian derivation equals the paper's D, H, G (section 2.1) with g3 corrected, and
  the printed g3 is not what the Lagrangian gives (the typo);
- D is symmetric positive definite;
- the generated Python code equals the SymPy expressions, and every generated file (C,
  Python, Modelica) is what the generator gives today;
- :func:`model.linearize` agrees with central finite differences;
- :func:`model.grasp_transition` keeps every link end point and conserves the angular
  momentum about the new pivot, both computed here independently from the rod geometry;
- the energy is conserved along :func:`model.state_derivative` without friction, and its
  rate is the power balance u*omega2 - sum(fv_i*omega_i^2) with friction.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from brachiation_cosim import model
from brachiation_cosim.codegen import blocks, check_generated, generated_files
from brachiation_cosim.equations import derive, paper_terms
from brachiation_cosim.generated import robot_equations as generated
from conftest import random_parameters

N_SAMPLES = 25


@pytest.fixture(scope="module")
def e():
    return derive()


def _random_parameters(rng: np.random.Generator) -> model.RobotParameters:
    return random_parameters(rng)


def _random_state(rng: np.random.Generator, max_rate: float = 5.0) -> np.ndarray:
    return np.concatenate([rng.uniform(-math.pi, math.pi, 3), rng.uniform(-max_rate, max_rate, 3)])


# ------------------------------------------------------------------ the paper's terms
def test_derived_terms_equal_the_paper_with_g3_corrected(e):
    mass, coriolis, gravity = paper_terms(e.symbols)
    for name, derived, printed in (
        ("D", e.mass_matrix, mass),
        ("H", e.coriolis, coriolis),
        ("G", e.gravity, gravity),
    ):
        difference = (derived - printed).applyfunc(lambda x: sp.simplify(sp.expand_trig(x)))
        assert difference == sp.zeros(*derived.shape), f"{name} differs: {difference}"


def test_printed_g3_is_not_what_the_lagrangian_gives(e):
    """The paper prints g3 = m3 g l cos(theta1 + theta2)/2; the tree gives theta1 + theta3."""
    s = e.symbols
    th1, th2, th3 = s.theta
    printed_g3 = s.m3 * s.g * s.l * sp.cos(th1 + th2) / 2
    corrected_g3 = s.m3 * s.g * s.l * sp.cos(th1 + th3) / 2
    assert sp.simplify(e.gravity[2] - corrected_g3) == 0
    assert sp.simplify(e.gravity[2] - printed_g3) != 0
    # Numerically, at a pose where it matters (body and free arm at different angles):
    values = {th1: -1.0, th2: 0.7, th3: -0.4, s.m3: 1.0, s.g: 9.81, s.l: 0.5}
    assert abs(float((e.gravity[2] - printed_g3).subs(values))) > 0.1
    # G must be the gradient of the potential V; with the printed g3 it is not the gradient
    # of anything: its mixed partials d g1/d theta3 and d g3/d theta1 disagree.
    assert sp.simplify(sp.diff(e.potential_energy, th3) - corrected_g3) == 0
    g1 = paper_terms(s)[2][0]
    assert sp.simplify(sp.diff(g1, th3) - sp.diff(corrected_g3, th1)) == 0
    assert sp.simplify(sp.diff(g1, th3) - sp.diff(printed_g3, th1)) != 0


# ------------------------------------------------------------------ the mass matrix
def test_mass_matrix_symmetric_positive_definite(e):
    assert (e.mass_matrix - e.mass_matrix.T).applyfunc(sp.simplify) == sp.zeros(3, 3)
    rng = np.random.default_rng(11)
    for _ in range(200):
        params = _random_parameters(rng)
        theta = rng.uniform(-math.pi, math.pi, 3)
        mass = generated.mass_matrix(params.physical, theta)
        np.testing.assert_array_equal(mass, mass.T)
        assert np.linalg.eigvalsh(mass).min() > 0.0


def test_kinetic_energy_is_the_mass_matrix_quadratic_form(e):
    omega = sp.Matrix(e.symbols.omega)
    quadratic = (omega.T * e.mass_matrix * omega)[0, 0] / 2
    assert sp.simplify(quadratic - e.kinetic_energy) == 0


# ------------------------------------------------------------------ generated copies
def test_generated_python_equals_sympy_expressions():
    e = derive()
    s = e.symbols
    rng = np.random.default_rng(5)
    batch = 7
    theta = rng.uniform(-math.pi, math.pi, (3, batch))
    omega = rng.uniform(-5.0, 5.0, (3, batch))
    params = _random_parameters(rng).physical
    args = (*s.theta, *s.omega, *s.parameters)
    for block in blocks(e):
        function = getattr(generated, block.name)
        result = function(params, theta, omega) if block.uses_omega else function(params, theta)
        result = result if isinstance(result, tuple) else (result,)
        assert len(result) == len(block.outputs), block.name
        for out, got in zip(block.outputs, result, strict=True):
            evaluate = sp.lambdify(args, out.matrix, modules="numpy")
            for k in range(batch):
                expected = np.array(
                    evaluate(*theta[:, k], *omega[:, k], *params), dtype=float
                ).reshape(out.matrix.shape)
                value = got[..., k].reshape(out.matrix.shape)
                np.testing.assert_allclose(
                    value, expected, rtol=1e-12, atol=1e-12, err_msg=out.name
                )


def test_every_generated_file_is_up_to_date():
    files = generated_files()
    names = {p.name for p in files}
    assert {"robot_equations.h", "robot_equations.c", "robot_equations.py", "Robot.mo"} <= names
    stale = check_generated()
    assert not stale, f"stale generated files {stale}: run python -m brachiation_cosim.codegen"


# ------------------------------------------------------------------ linearization
def test_linearize_matches_central_differences():
    rng = np.random.default_rng(7)
    params = _random_parameters(rng)
    step = 1e-6
    for _ in range(N_SAMPLES):
        x = _random_state(rng)
        u = rng.uniform(-20.0, 20.0)
        f, f_x, f_u = model.linearize(x, u, params)
        np.testing.assert_allclose(f, model.state_derivative(x, u, params), rtol=1e-13, atol=1e-12)
        numeric_x = np.empty((6, 6))
        for j in range(6):
            dx = np.zeros(6)
            dx[j] = step
            numeric_x[:, j] = (
                model.state_derivative(x + dx, u, params)
                - model.state_derivative(x - dx, u, params)
            ) / (2 * step)
        numeric_u = (
            model.state_derivative(x, u + step, params)
            - model.state_derivative(x, u - step, params)
        ) / (2 * step)
        # Central differences: truncation ~ step^2 * f''' and rounding ~ eps * |f| / step.
        scale = max(1.0, np.abs(f).max())
        np.testing.assert_allclose(f_x, numeric_x, rtol=1e-6, atol=1e-6 * scale)
        np.testing.assert_allclose(f_u[:, 0], numeric_u, rtol=1e-6, atol=1e-8)


def test_linearize_batch_equals_single_samples():
    rng = np.random.default_rng(8)
    params = _random_parameters(rng)
    xs = np.stack([_random_state(rng) for _ in range(5)], axis=1)  # (6, n)
    us = rng.uniform(-10.0, 10.0, 5)
    f, f_x, f_u = model.linearize(xs, us, params)
    assert f.shape == (5, 6) and f_x.shape == (5, 6, 6) and f_u.shape == (5, 6, 1)
    for k in range(5):
        f1, f_x1, f_u1 = model.linearize(xs[:, k], us[k], params)
        np.testing.assert_allclose(f[k], f1, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(f_x[k], f_x1, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(f_u[k], f_u1, rtol=1e-14, atol=1e-14)


def test_state_derivative_single_state_equals_batch():
    """The single-state fast path (cofactor 3x3 solve) agrees with the batched solve."""
    rng = np.random.default_rng(21)
    params = _random_parameters(rng)
    xs = np.stack([_random_state(rng, max_rate=8.0) for _ in range(20)], axis=1)
    us = rng.uniform(-30.0, 30.0, 20)
    batch = model.state_derivative(xs, us, params)
    for k in range(20):
        single = model.state_derivative(xs[:, k], us[k], params)
        np.testing.assert_allclose(single, batch[:, k], rtol=1e-12, atol=1e-10)


# ------------------------------------------------------------------ independent mechanics
def _rods(x: np.ndarray, params: model.RobotParameters, pivot: np.ndarray):
    """Each rod as (mass, base, tip, centre, centre velocity, absolute angular rate).

    Written out from the geometry (not from the generated code): arm 1 from the pivot along
    theta1; body and free arm from the shoulder along theta1 + theta2 and theta1 + theta3.
    Link 1 and 3 masses follow the labelling (m1 holds, m3 is free).
    """
    th1, th2, th3, w1, w2, w3 = x
    length = params.l

    def unit(a):
        return np.array([math.cos(a), math.sin(a)])

    def normal(a):
        return np.array([-math.sin(a), math.cos(a)])

    shoulder = pivot + length * unit(th1)
    shoulder_velocity = length * w1 * normal(th1)
    rods = [(params.m1, pivot, shoulder, np.zeros(2), th1, w1)]
    for mass, angle, rate in ((params.m2, th1 + th2, w1 + w2), (params.m3, th1 + th3, w1 + w3)):
        rods.append(
            (mass, shoulder, shoulder + length * unit(angle), shoulder_velocity, angle, rate)
        )
    result = []
    for mass, base, tip, base_velocity, angle, rate in rods:
        centre = (base + tip) / 2
        centre_velocity = base_velocity + length / 2 * rate * normal(angle)
        result.append((mass, base, tip, centre, centre_velocity, rate))
    return result


def _angular_momentum(rods, point: np.ndarray, length: float) -> float:
    """Angular momentum of the rods about a fixed point, kg m^2/s (z component)."""
    total = 0.0
    for mass, _, _, centre, centre_velocity, rate in rods:
        r = centre - point
        total += mass * (r[0] * centre_velocity[1] - r[1] * centre_velocity[0])
        total += mass * length**2 / 12 * rate
    return total


def _kinetic_energy(rods, length: float) -> float:
    return sum(
        0.5 * m * float(v @ v) + 0.5 * (m * length**2 / 12) * w**2 for m, _, _, _, v, w in rods
    )


def test_grasp_transition_keeps_end_points_and_angular_momentum():
    rng = np.random.default_rng(13)
    for _ in range(N_SAMPLES):
        params = _random_parameters(rng)
        x = _random_state(rng, max_rate=4.0)
        x_new, params_new, loss = model.grasp_transition(x, params)
        assert params_new.m1 == params.m3 and params_new.m3 == params.m1
        assert params_new.m2 == params.m2 and params_new.l == params.l
        # The holding arm's angle around the hanging pose, the relative angles around 0.
        assert -1.5 * math.pi <= x_new[0] < 0.5 * math.pi
        assert np.all(np.abs(x_new[1:3]) <= math.pi)

        before = _rods(x, params, pivot=np.zeros(2))
        old_gripper = before[2][2]
        after = _rods(x_new, params_new, pivot=old_gripper)
        # Relabelling: new arm 1 is the old arm 3 (pivot <-> gripper), the body stays.
        np.testing.assert_allclose(after[0][1], before[2][2], atol=1e-12)  # new pivot
        np.testing.assert_allclose(after[0][2], before[0][2], atol=1e-12)  # shoulder
        np.testing.assert_allclose(after[1][2], before[1][2], atol=1e-12)  # body tip
        np.testing.assert_allclose(after[2][2], before[0][1], atol=1e-12)  # new free gripper
        # A plastic impulse at the new pivot only: angular momentum about it is conserved.
        momentum_before = _angular_momentum(before, old_gripper, params.l)
        momentum_after = _angular_momentum(after, old_gripper, params.l)
        assert momentum_after == pytest.approx(momentum_before, rel=1e-10, abs=1e-12)
        # The kinetic energy lost is what the function reports, and never negative.
        lost = _kinetic_energy(before, params.l) - _kinetic_energy(after, params.l)
        assert loss == pytest.approx(lost, rel=1e-9, abs=1e-12)
        assert loss >= -1e-12


def test_grasp_transition_is_lossless_at_rest():
    params = model.RobotParameters()
    x = np.array([-2.5, 0.3, 1.2, 0.0, 0.0, 0.0])
    x_new, _, loss = model.grasp_transition(x, params)
    assert loss == pytest.approx(0.0, abs=1e-14)
    np.testing.assert_allclose(x_new[3:], 0.0, atol=1e-14)


# ------------------------------------------------------------------ energy
def test_energy_conserved_without_friction():
    params = model.RobotParameters(fv1=0.0, fv2=0.0, fv3=0.0)
    x0 = np.array([-2.2, 0.8, -0.5, 0.0, 0.0, 0.0])
    solution = solve_ivp(
        lambda t, x: model.state_derivative(x, 0.0, params),
        (0.0, 2.0),
        x0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        dense_output=False,
        t_eval=np.linspace(0.0, 2.0, 41),
    )
    assert solution.success
    energy = model.mechanical_energy(solution.y, params)
    # The FMU's criterion: drift <= 1e-8 (m1 + m2 + m3) g l.
    bound = 1e-8 * (params.m1 + params.m2 + params.m3) * params.g * params.l
    assert np.max(np.abs(energy - energy[0])) <= bound
    # ... and the motion is not trivial (it swings through a large range).
    assert np.ptp(solution.y[0]) > 1.0


def test_energy_rate_is_the_power_balance(e):
    """dE/dt along f equals u*omega2 - sum(fv_i*omega_i^2) (gravity and Coriolis do no work)."""
    s = e.symbols
    total = e.kinetic_energy + e.potential_energy
    gradient = sp.lambdify(
        (*s.theta, *s.omega, *s.parameters),
        [sp.diff(total, v) for v in (*s.theta, *s.omega)],
        modules="numpy",
    )
    rng = np.random.default_rng(17)
    for _ in range(N_SAMPLES):
        params = _random_parameters(rng)
        x = _random_state(rng)
        u = rng.uniform(-20.0, 20.0)
        xdot = model.state_derivative(x, u, params)
        rate = float(np.dot(gradient(*x, *params.physical), xdot))
        friction = np.array([params.fv1, params.fv2, params.fv3])
        power = u * x[4] - float(np.sum(friction * x[3:] ** 2))
        assert rate == pytest.approx(power, rel=1e-9, abs=1e-9)


def test_relabelled_holding_angle_is_centred_on_the_hanging_pose():
    """A grasp at the stretched pose gives the new holding arm an angle near -pi on either
    side of the line (never +pi), so the next swing, from about -pi to 0, stays continuous."""
    params = model.RobotParameters()
    for arm3_angle in (-0.01, 0.0, 0.01):  # old arm 3 slightly down, level, slightly up
        x = np.array([0.02, -0.6, arm3_angle - 0.02, 0.0, 0.0, 0.0])
        x_new, _, _ = model.grasp_transition(x, params)
        assert x_new[0] == pytest.approx(-math.pi + arm3_angle, abs=1e-12)
