"""The single source of the robot's equations: a SymPy derivation from the Lagrangian.

Everything else that evaluates the dynamics (the C code of the FMU, the Python model the
controllers use, the Modelica package) is generated from the expressions built here by
:mod:`brachiation_cosim.codegen`, and a test fails when a generated copy drifts.

Geometry (the paper's Fig. 1, with the convention of ``shared/design-card.md``): three uniform
rods of equal length ``l``. Arm 1 hangs from the support line at the pivot (the origin of the
support frame, x along the line, y up); its far end is the *shoulder*, where the body (link 2,
actuated joint 2) and the free arm (link 3, passive joint 3) are hinged. ``theta1`` is the
absolute angle of arm 1 from +x, ``theta2`` and ``theta3`` are relative to arm 1. The free
gripper is the far end of link 3. Potential energy is zero on the support line.

The equations are ``D(theta) theta_dd + H(theta, omega) + G(theta) = P u - F_v omega`` with
``P = [0, 1, 0]^T`` (eq. 1-3 of the paper).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

__all__ = [
    "Symbols",
    "RobotExpressions",
    "GraspExpressions",
    "derive",
    "grasp_expressions",
    "wrapped_angle",
    "paper_terms",
]


@dataclass(frozen=True)
class Symbols:
    """SymPy symbols of the model, in the order the generated code takes them."""

    theta: tuple[sp.Symbol, sp.Symbol, sp.Symbol]
    omega: tuple[sp.Symbol, sp.Symbol, sp.Symbol]
    u: sp.Symbol
    m1: sp.Symbol
    m2: sp.Symbol
    m3: sp.Symbol
    l: sp.Symbol  # noqa: E741 - the paper's name for the link length
    g: sp.Symbol
    fv: tuple[sp.Symbol, sp.Symbol, sp.Symbol]

    @property
    def parameters(self) -> tuple[sp.Symbol, ...]:
        """Physical parameters in the fixed order (m1, m2, m3, l, g, fv1, fv2, fv3)."""
        return (self.m1, self.m2, self.m3, self.l, self.g, *self.fv)


#: Names of the physical parameters, in the order of :attr:`Symbols.parameters`.
PARAMETER_NAMES: tuple[str, ...] = ("m1", "m2", "m3", "l", "g", "fv1", "fv2", "fv3")


def make_symbols() -> Symbols:
    theta = sp.symbols("theta1 theta2 theta3", real=True)
    omega = sp.symbols("omega1 omega2 omega3", real=True)
    m1, m2, m3, length, g = sp.symbols("m1 m2 m3 l g", positive=True)
    fv = sp.symbols("fv1 fv2 fv3", nonnegative=True)
    u = sp.Symbol("u", real=True)
    return Symbols(theta, omega, u, m1, m2, m3, length, g, fv)


@dataclass(frozen=True)
class RobotExpressions:
    """Symbolic model of the robot. All vectors are column matrices.

    Attributes
    ----------
    mass_matrix : D(theta), 3x3, kg m^2.
    coriolis : H(theta, omega), 3x1, N m.
    gravity : G(theta), 3x1, N m.
    friction : F_v omega, 3x1, N m.
    input_map : P, 3x1 (torque acts on joint 2 only).
    shoulder_position, gripper_position, body_tip_position : 2x1, m, support frame.
    gripper_velocity : 2x1, m/s.
    gripper_jacobian : d(gripper_position)/d(theta), 2x3, m/rad.
    kinetic_energy, potential_energy : scalars, J.
    extended_mass_matrix : 5x5 mass matrix in (pivot_x, pivot_y, theta1..3) with the pivot
        free; used by the grasp impact model.
    extended_gripper_jacobian : 2x5 Jacobian of the gripper position in those coordinates.
    """

    symbols: Symbols
    mass_matrix: sp.Matrix
    coriolis: sp.Matrix
    gravity: sp.Matrix
    friction: sp.Matrix
    input_map: sp.Matrix
    shoulder_position: sp.Matrix
    gripper_position: sp.Matrix
    body_tip_position: sp.Matrix
    gripper_velocity: sp.Matrix
    gripper_jacobian: sp.Matrix
    kinetic_energy: sp.Expr
    potential_energy: sp.Expr
    extended_mass_matrix: sp.Matrix
    extended_gripper_jacobian: sp.Matrix

    @property
    def bias(self) -> sp.Matrix:
        """H + G + F_v omega: everything on the left of D theta_dd = P u - bias."""
        return self.coriolis + self.gravity + self.friction


def _speed_squared(pivot_velocity, terms) -> sp.Expr:
    """|v|^2 of v = pivot_velocity + sum_k c_k n(a_k), with n(a) = (-sin a, cos a).

    Written with n(a).n(b) = cos(a - b), so the kinetic energy needs no trigonometric
    simplification (SymPy's simplify of the whole energy is slow and its run time depends
    on the hash seed).
    """
    vx, vy = pivot_velocity
    total = vx**2 + vy**2
    for c, a in terms:
        total += 2 * c * (-vx * sp.sin(a) + vy * sp.cos(a))
    for c1, a1 in terms:
        for c2, a2 in terms:
            total += c1 * c2 * sp.cos(a1 - a2)
    return total


def _rod(mass, length, base, base_terms, pivot_velocity, angle, angular_rate):
    """Kinetic energy, centre and far end of a uniform rod hinged at ``base``.

    ``base_terms`` is the velocity of the base as (coefficient, angle) terms on top of the
    pivot's velocity (see :func:`_speed_squared`).
    """
    direction = sp.Matrix([sp.cos(angle), sp.sin(angle)])
    centre_terms = [*base_terms, (angular_rate * length / 2, angle)]
    translational = mass * _speed_squared(pivot_velocity, centre_terms) / 2
    rotational = mass * length**2 / 12 * angular_rate**2 / 2
    centre = base + direction * length / 2
    return translational + rotational, centre, base + direction * length


def _lagrangian_parts(s: Symbols, pivot, pivot_velocity, rates):
    th1, th2, th3 = s.theta
    w1, w2, w3 = rates
    a1, a2, a3 = th1, th1 + th2, th1 + th3
    r1, r2, r3 = w1, w1 + w2, w1 + w3
    t1, c1, shoulder = _rod(s.m1, s.l, pivot, [], pivot_velocity, a1, r1)
    shoulder_terms = [(s.l * r1, a1)]
    t2, c2, body_tip = _rod(s.m2, s.l, shoulder, shoulder_terms, pivot_velocity, a2, r2)
    t3, c3, gripper = _rod(s.m3, s.l, shoulder, shoulder_terms, pivot_velocity, a3, r3)
    kinetic = sp.expand(t1 + t2 + t3)
    potential = s.g * (s.m1 * c1[1] + s.m2 * c2[1] + s.m3 * c3[1])
    return kinetic, potential, shoulder, body_tip, gripper


def _hessian(expr, variables) -> sp.Matrix:
    n = len(variables)
    return sp.Matrix(n, n, lambda i, j: sp.simplify(sp.diff(expr, variables[i], variables[j])))


@lru_cache(maxsize=1)
def derive() -> RobotExpressions:
    """Derive the equations of motion from the Lagrangian (cached; takes a few seconds)."""
    s = make_symbols()
    origin = sp.zeros(2, 1)
    kinetic, potential, shoulder, body_tip, gripper = _lagrangian_parts(
        s, origin, sp.zeros(2, 1), s.omega
    )
    theta, omega = list(s.theta), list(s.omega)
    mass = _hessian(kinetic, omega)
    # Coriolis/centrifugal terms with Christoffel symbols of the first kind.
    coriolis = sp.zeros(3, 1)
    for i in range(3):
        term = 0
        for j in range(3):
            for k in range(3):
                christoffel = sp.diff(mass[i, j], theta[k]) - sp.diff(mass[j, k], theta[i]) / 2
                term += christoffel * omega[j] * omega[k]
        coriolis[i] = sp.simplify(term)
    gravity = sp.Matrix([sp.simplify(sp.diff(potential, q)) for q in theta])
    friction = sp.Matrix([s.fv[i] * omega[i] for i in range(3)])
    gripper_jacobian = gripper.jacobian(theta).applyfunc(sp.simplify)

    # Extended coordinates for the impact: the holding gripper free to translate.
    px, py, vx, vy = sp.symbols("pivot_x pivot_y pivot_vx pivot_vy", real=True)
    ext_kinetic, _, _, _, ext_gripper = _lagrangian_parts(
        s, sp.Matrix([px, py]), sp.Matrix([vx, vy]), s.omega
    )
    ext_rates = [vx, vy, *omega]
    extended_mass = _hessian(ext_kinetic, ext_rates)
    extended_jacobian = ext_gripper.jacobian([px, py, *theta]).applyfunc(sp.simplify)

    return RobotExpressions(
        symbols=s,
        mass_matrix=mass,
        coriolis=coriolis,
        gravity=gravity,
        friction=friction,
        input_map=sp.Matrix([0, 1, 0]),
        shoulder_position=shoulder.applyfunc(sp.simplify),
        gripper_position=gripper.applyfunc(sp.simplify),
        body_tip_position=body_tip.applyfunc(sp.simplify),
        gripper_velocity=(gripper_jacobian * sp.Matrix(omega)).applyfunc(sp.simplify),
        gripper_jacobian=gripper_jacobian,
        kinetic_energy=sp.factor_terms(kinetic),
        potential_energy=sp.simplify(potential),
        extended_mass_matrix=extended_mass,
        extended_gripper_jacobian=extended_jacobian,
    )


@dataclass(frozen=True)
class GraspExpressions:
    """The grasp as expressions: the impact map in the joint rates, and the relabelling.

    The impact is that of :attr:`RobotExpressions.extended_mass_matrix` ``M`` and
    :attr:`RobotExpressions.extended_gripper_jacobian` ``J`` (the FMU solves their KKT system
    ``[M -J^T; J 0][qd+; Lambda] = [M qd-; 0]`` numerically): after the impact the free
    gripper is at rest, ``J qd+ = 0``, so ``qd+ = T omega+`` with ``T = [-J_p^-1 J_theta; I]``
    spanning the null space of ``J``, and ``T^T J^T = 0`` removes the impulse:
    ``(T^T M T) omega+ = (T^T M E) omega-`` with ``E = [0; I]`` (the pivot is at rest before).
    That is the conservation of the angular momentum about the new pivot; the two matrices
    are printed as they are, a 3x3 system like eq. 1.

    Attributes
    ----------
    pivoted_mass_matrix : sympy.Matrix
        ``T^T M T``, 3x3, kg m^2: the inertia about the free gripper, in the joint rates of the
        current labelling (symmetric, positive definite).
    momentum_map : sympy.Matrix
        ``T^T M E``, 3x3, kg m^2: the angular momentum about the free gripper of the rates
        before the impact.
    relabel_matrix : sympy.Matrix
        ``R``, 3x3: in the new support frame (old arm 3 holding) the angles are
        ``R theta + relabel_offset``, wrapped by :func:`wrapped_angle` around
        ``wrap_centres``, and the rates are ``R omega+``.
    relabel_offset : sympy.Matrix
        3x1, rad.
    wrap_centres : sympy.Matrix
        3x1, rad: the holding arm's angle around the hanging pose (a swing below the line,
        from about -pi to about 0, never crosses the cut), the relative angles around 0.
    """

    pivoted_mass_matrix: sp.Matrix
    momentum_map: sp.Matrix
    relabel_matrix: sp.Matrix
    relabel_offset: sp.Matrix
    wrap_centres: sp.Matrix


def wrapped_angle(angle: sp.Expr, centre: sp.Expr) -> sp.Expr:
    """``angle`` wrapped to ``[centre - pi, centre + pi)`` (floored modulo, as Python's ``%``)."""
    return sp.Mod(angle - centre + sp.pi, 2 * sp.pi) - sp.pi + centre


def _reduce_trig(expr: sp.Expr, angles) -> sp.Expr:
    """``expr`` with the sums of angles expanded and sin^2 = 1 - cos^2 applied, simplified.

    Exact identities only; far faster than :func:`sympy.simplify` on these products of the
    Jacobian and the mass matrix (the absolute angle theta1 cancels here: the inertia about
    a point of the body does not depend on the body's orientation).
    """
    expr = sp.expand(sp.expand_trig(expr))
    for q in angles:
        expr = sp.expand(expr.subs(sp.sin(q) ** 2, 1 - sp.cos(q) ** 2))
    return sp.factor_terms(sp.trigsimp(expr))


@lru_cache(maxsize=4)
def _impact_matrices(
    mass: sp.ImmutableMatrix, jacobian: sp.ImmutableMatrix, angles: tuple[sp.Symbol, ...]
) -> tuple[sp.Matrix, sp.Matrix]:
    n_pivot = jacobian.rows
    j_pivot, j_theta = jacobian[:, :n_pivot], jacobian[:, n_pivot:]
    null_space = sp.Matrix.vstack(-j_pivot.inv() * j_theta, sp.eye(len(angles)))
    rates = sp.Matrix.vstack(sp.zeros(n_pivot, len(angles)), sp.eye(len(angles)))
    pivoted = (null_space.T * mass * null_space).applyfunc(lambda x: _reduce_trig(x, angles))
    momentum = (null_space.T * mass * rates).applyfunc(lambda x: _reduce_trig(x, angles))
    return pivoted, momentum


def grasp_expressions(e: RobotExpressions | None = None) -> GraspExpressions:
    """The grasp's impact map and relabelling from the derivation (cached; about a second).

    Parameters
    ----------
    e : RobotExpressions, optional
        The derivation (default: :func:`derive`).

    Returns
    -------
    GraspExpressions
        The matrices of the impact in the joint rates and the relabelling to the new
        support frame, as :func:`brachiation_cosim.model.grasp_transition` applies them.
    """
    e = e or derive()
    pivoted, momentum = _impact_matrices(
        sp.ImmutableMatrix(e.extended_mass_matrix),
        sp.ImmutableMatrix(e.extended_gripper_jacobian),
        tuple(e.symbols.theta),
    )
    return GraspExpressions(
        pivoted_mass_matrix=pivoted,
        momentum_map=momentum,
        relabel_matrix=sp.Matrix([[1, 0, 1], [0, 1, -1], [0, 0, -1]]),
        relabel_offset=sp.Matrix([sp.pi, -sp.pi, 0]),
        wrap_centres=sp.Matrix([-sp.pi / 2, 0, 0]),
    )


def paper_terms(s: Symbols | None = None) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix]:
    """D, H, G exactly as printed in section 2.1 of the paper, with g3 corrected.

    The printed g3 reads ``m3 g l cos(theta1 + theta2) / 2``; the Lagrangian of the tree gives
    ``cos(theta1 + theta3)`` (link 3 hinges on link 1, not on link 2), which is used here.
    """
    s = s or make_symbols()
    th1, th2, th3 = s.theta
    w1, w2, w3 = s.omega
    m1, m2, m3, length, g = s.m1, s.m2, s.m3, s.l, s.g
    l2 = length**2
    c2, c3 = sp.cos(th2), sp.cos(th3)
    d11 = m1 * l2 / 3 + 4 * m2 * l2 / 3 + m2 * l2 * c2 + 4 * m3 * l2 / 3 + m3 * l2 * c3
    d12 = m2 * l2 / 3 + m2 * l2 * c2 / 2
    d13 = m3 * l2 / 3 + m3 * l2 * c3 / 2
    mass = sp.Matrix([[d11, d12, d13], [d12, m2 * l2 / 3, 0], [d13, 0, m3 * l2 / 3]])
    s2, s3 = sp.sin(th2), sp.sin(th3)
    h1 = (
        -m2 * l2 * s2 * w2**2 / 2
        - m2 * l2 * s2 * w1 * w2
        - m3 * l2 * s3 * w3**2 / 2
        - m3 * l2 * s3 * w1 * w3
    )
    coriolis = sp.Matrix([h1, m2 * l2 * s2 * w1**2 / 2, m3 * l2 * s3 * w1**2 / 2])
    g1 = (
        m1 * g * length * sp.cos(th1) / 2
        + m2 * g * length * sp.cos(th1 + th2) / 2
        + m2 * g * length * sp.cos(th1)
        + m3 * g * length * sp.cos(th1 + th3) / 2
        + m3 * g * length * sp.cos(th1)
    )
    gravity = sp.Matrix(
        [
            g1,
            m2 * g * length * sp.cos(th1 + th2) / 2,
            m3 * g * length * sp.cos(th1 + th3) / 2,  # corrected: the paper prints th1 + th2
        ]
    )
    return mass, coriolis, gravity
